"""Readers behind optional extras: MDF4 (asammdf, ``rigdrive[mdf]``), TDMS (npTDMS, ``[tdms]``).

Both libraries are imported when a file is read, never at package import. Both formats allow
channels on different time bases; a ``TimeHistory`` has one, so a file whose channels do not
share one uniform raster is refused with the rasters it found (resampling is the caller's
decision, not the reader's).
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import numpy.typing as npt

from drivefiles._errors import DriveFileError, FileFormatError, UnsupportedFormatError
from drivefiles._timehistory import TimeHistory, sample_rate_from_time


class RasterError(FileFormatError):
    """The channels of a file are not on one uniform time base."""


def read_mdf(path: str | os.PathLike[str]) -> TimeHistory:
    """Read every channel of an MDF4 (or MDF3) file that shares one uniform time base.

    Returns
    -------
    TimeHistory
        Channels in file order (masters excluded), names and units as stored; ``meta`` holds
        ``source``, ``format`` and ``start_time`` (the measurement start, ISO 8601).

    Raises
    ------
    UnsupportedFormatError
        If asammdf is not installed (``pip install 'rigdrive[mdf]'``).
    RasterError
        If channels have different time stamps (the message lists each raster and its
        channels).
    DriveFileError
        If the time stamps are not uniform (naming the time of the gap) or samples are not
        finite (naming the channel).
    FileFormatError
        If the file cannot be parsed or holds no channels.
    """
    asammdf = _optional("asammdf", "mdf", "MDF4")
    path = Path(path)
    try:
        mdf = asammdf.MDF(path)
    except Exception as exc:  # asammdf raises many types for a damaged file
        raise FileFormatError(f"{path}: not a readable MDF file ({exc})") from exc
    try:
        signals = [
            (f"group {s.group_index}", s.name, s.unit, s.samples, s.timestamps)
            for s in mdf.iter_channels()
        ]
        start = mdf.header.start_time.isoformat()
    finally:
        mdf.close()
    return _on_one_raster(path, "MDF4", signals, {"start_time": start})


def read_tdms(path: str | os.PathLike[str]) -> TimeHistory:
    """Read every channel of a TDMS file that shares one uniform time base.

    The time base of a channel is its waveform properties (``wf_increment``, ``wf_start_offset``)
    or else a channel named ``time`` (any case) in its group, which is then not a data channel.

    Returns
    -------
    TimeHistory
        Channels in file order, units from ``unit_string``; ``meta`` holds ``source``,
        ``format`` and ``groups`` (group name -> channel names).

    Raises
    ------
    UnsupportedFormatError
        If npTDMS is not installed (``pip install 'rigdrive[tdms]'``).
    RasterError
        If channels have different rasters, or a channel has no time base at all.
    DriveFileError
        If a time channel is not uniform (naming the time of the gap) or samples are not
        finite.
    FileFormatError
        If the file cannot be parsed or holds no channels.
    """
    nptdms = _optional("nptdms", "tdms", "TDMS")
    path = Path(path)
    try:
        tdms = nptdms.TdmsFile.read(path)
    except Exception as exc:  # npTDMS raises many types for a damaged file
        raise FileFormatError(f"{path}: not a readable TDMS file ({exc})") from exc
    signals = []
    groups: dict[str, list[str]] = {}
    for group in tdms.groups():
        time_channels = [c for c in group.channels() if c.name.lower() == "time"]
        groups[group.name] = []
        for channel in group.channels():
            if channel.name.lower() == "time":
                continue
            data = channel[:]
            if "wf_increment" in channel.properties:
                time = _waveform_time(path, f"{group.name}/{channel.name}", channel.properties,
                                      len(data))
            elif time_channels:
                time = np.asarray(time_channels[0][:], dtype=np.float64)
            else:
                raise RasterError(
                    f"{path}: channel {group.name}/{channel.name} has no time base (neither "
                    f"wf_increment nor a 'time' channel in its group)"
                )
            signals.append((f"group {group.name!r}", channel.name,
                            str(channel.properties.get("unit_string", "")), data, time))
            groups[group.name].append(channel.name)
    return _on_one_raster(path, "TDMS", signals, {"groups": groups})


def _waveform_time(path: Path, where: str, properties: Mapping[str, Any],
                   n: int) -> npt.NDArray[np.float64]:
    # Computed here rather than by TdmsChannel.time_track, which raises KeyError when the
    # optional wf_start_offset is absent.
    try:
        step = float(properties["wf_increment"])
        start = float(properties.get("wf_start_offset", 0.0))
    except (TypeError, ValueError):
        raise FileFormatError(
            f"{path}: channel {where}: wf_increment / wf_start_offset are not numbers"
        ) from None
    return start + np.arange(n, dtype=np.float64) * step


def _optional(module: str, extra: str, what: str) -> ModuleType:
    try:
        return importlib.import_module(module)
    except ImportError:
        raise UnsupportedFormatError(
            f"reading {what} files needs {module}: pip install 'rigdrive[{extra}]'"
        ) from None


Signal = tuple[str, str, str, npt.ArrayLike, npt.ArrayLike]


def _on_one_raster(path: Path, fmt: str, signals: Sequence[Signal],
                   extra_meta: dict[str, Any]) -> TimeHistory:
    if not signals:
        raise FileFormatError(f"{path}: the {fmt} file holds no data channels")
    rasters: dict[bytes, tuple[npt.NDArray[np.float64], list[str]]] = {}
    for where, name, _, _, time in signals:
        stamps = np.asarray(time, dtype=np.float64)
        rasters.setdefault(stamps.tobytes(), (stamps, []))[1].append(f"{where}: {name}")
    if len(rasters) > 1:
        described = "; ".join(
            f"{_describe_raster(stamps)} ({', '.join(names)})" for stamps, names in rasters.values()
        )
        raise RasterError(
            f"{path}: the channels are on {len(rasters)} different time bases, a time history "
            f"needs one: {described}"
        )
    (time, _), = rasters.values()
    rows = []
    for where, name, _, samples, _ in signals:
        try:
            rows.append(np.asarray(samples, dtype=np.float64))
        except (TypeError, ValueError):
            raise FileFormatError(
                f"{path}: {where}: channel {name!r} does not hold numbers"
            ) from None
    try:
        fs = sample_rate_from_time(time)
        values = np.vstack(rows)
        return TimeHistory(
            values, fs, tuple(s[1] for s in signals), tuple(s[2] for s in signals),
            {"source": str(path), "format": fmt, "start_offset": float(time[0]), **extra_meta},
        )
    except DriveFileError as exc:
        raise type(exc)(f"{path}: {exc}") from exc


def _describe_raster(stamps: npt.NDArray[np.float64]) -> str:
    if stamps.size < 2:
        return f"{stamps.size} sample"
    return f"{stamps.size} samples at {(stamps.size - 1) / (stamps[-1] - stamps[0]):.6g} Hz"
