"""Readers behind optional extras: MDF4 and MDF3 (asammdf, ``rigdrive[mdf]``), TDMS (npTDMS,
``[tdms]``).

Both libraries are imported when a file is read, never at package import. Both formats hold
groups of channels on their own time bases, text channels and the same name in several groups.
:func:`inventory_mdf` and :func:`inventory_tdms` list every channel with its group, raster and
unit; the readers read only the channels asked for and check only those, so that GPS at 10 Hz or
a status text beside the accelerations never refuses the file. The channels read must share one
raster (resampling is the caller's decision, not the reader's).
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
from drivefiles._inventory import (
    ChannelInfo,
    FileInventory,
    Raster,
    common_raster,
)
from drivefiles._timehistory import TimeHistory, time_unit_factor

# Data types of MDF channels that hold text or bytes, not numbers (asammdf's constants).
_MDF4_TEXT_TYPES = frozenset({6, 7, 8, 9, 10, 11, 12, 17})
_MDF3_TEXT_TYPES = frozenset({7, 8})

#: Names a TDMS time channel may have (any case), besides being found by its unit.
TIME_CHANNEL_NAMES = ("time", "t", "zeit", "timestamp")

#: How finely TDMS timestamps come back, s: npTDMS truncates them to microseconds, and
#: writers that go through float seconds since 1904 lose half a microsecond more.
TIMESTAMP_RESOLUTION = 2e-6

FloatArray = npt.NDArray[np.float64]


def inventory_mdf(path: str | os.PathLike[str]) -> FileInventory:
    """List the data channels of an MDF4 or MDF3 file: group, raster, unit, numbers or text.

    Groups are named by their acquisition name when it is unique, else by their index.

    Parameters
    ----------
    path
        The file (``.mf4`` or ``.mdf``).

    Raises
    ------
    UnsupportedFormatError
        If asammdf is not installed (``pip install 'rigdrive[mdf]'``).
    FileFormatError
        If the file cannot be parsed.
    """
    path = Path(path)
    mdf = _open_mdf(path)
    try:
        return _mdf_inventory(path, mdf)[0]
    finally:
        mdf.close()


def read_mdf(path: str | os.PathLike[str],
             channels: Sequence[str] | None = None) -> TimeHistory:
    """Read channels of an MDF4 (``.mf4``) or MDF3 (``.mdf``) file.

    Parameters
    ----------
    path
        The file.
    channels
        Channel names or ``"Group/Channel"`` to read, in this order; only these are read and
        checked. None: every data channel (they must then share one raster).

    Returns
    -------
    TimeHistory
        Names as asked for (file names when ``channels`` is None, ``Group/Channel`` where a
        name is in several groups), units as stored (the channel's, else its conversion's);
        ``meta`` holds ``source``, ``format``, ``start_offset`` and ``start_time``.

    Raises
    ------
    UnsupportedFormatError
        If asammdf is not installed.
    ChannelNotFoundError
        If a channel is missing or its name is in several groups.
    RasterError
        If the channels read are on different time bases (naming each raster, its offset and
        its channels) or one has no uniform time base.
    FileFormatError
        If the file cannot be parsed, holds no channels, or a channel read holds text.
    DriveFileError
        If samples are not finite (naming the channel).
    """
    path = Path(path)
    mdf = _open_mdf(path)
    try:
        inventory, where = _mdf_inventory(path, mdf)
        chosen = _chosen(inventory, channels)
        raster = common_raster(path, chosen)
        rows = []
        for info in chosen:
            group, index = where[info.key]
            try:
                signal = mdf.get(group=group, index=index)
            except Exception as exc:  # asammdf raises many types for a damaged block
                raise FileFormatError(f"{path}: channel {info.key} cannot be read ({exc})") \
                    from exc
            rows.append(_numbers(path, info, signal.samples))
        start = mdf.header.start_time.isoformat()
    finally:
        mdf.close()
    return _history(path, inventory, chosen, channels, rows, raster, {"start_time": start})


def inventory_tdms(path: str | os.PathLike[str]) -> FileInventory:
    """List the data channels of a TDMS file: group, raster, unit, numbers or text.

    The time base of a channel is its waveform properties (``wf_increment``,
    ``wf_start_offset``, ``wf_xunit_string``), or else the time channel of its group: one
    whose unit (``unit_string`` or ``NI_UnitDescription``) is a time unit, or that holds
    timestamps, or is named ``time``, ``t`` or ``Zeit`` (any case). Time channels are not
    listed as data channels.

    Parameters
    ----------
    path
        The file.

    Raises
    ------
    UnsupportedFormatError
        If npTDMS is not installed (``pip install 'rigdrive[tdms]'``).
    FileFormatError
        If the file cannot be parsed.
    """
    path = Path(path)
    nptdms = _optional("nptdms", "tdms", "TDMS")
    try:
        # Opened here: npTDMS leaves its own handle open when the file is damaged.
        with open(path, "rb") as stream, nptdms.TdmsFile.open(stream) as tdms:
            return _tdms_inventory(path, tdms)[0]
    except DriveFileError:
        raise
    except Exception as exc:  # npTDMS raises many types for a damaged file
        raise FileFormatError(f"{path}: not a readable TDMS file ({exc})") from exc


def read_tdms(path: str | os.PathLike[str],
              channels: Sequence[str] | None = None) -> TimeHistory:
    """Read channels of a TDMS file (time bases as :func:`inventory_tdms` finds them).

    Parameters
    ----------
    path
        The file.
    channels
        Channel names or ``"Group/Channel"`` to read, in this order; only these are read and
        checked. None: every data channel (they must then share one raster).

    Returns
    -------
    TimeHistory
        Names as asked for; units from ``unit_string``, else ``NI_UnitDescription``;
        ``meta`` holds ``source``, ``format``, ``start_offset`` and ``groups`` (group name ->
        data channel names).

    Raises
    ------
    UnsupportedFormatError
        If npTDMS is not installed.
    ChannelNotFoundError
        If a channel is missing or its name is in several groups.
    RasterError
        If the channels read are on different time bases, or one has none.
    FileFormatError
        If the file cannot be parsed, a channel read holds text, or its size in the header
        is more than the file holds.
    DriveFileError
        If samples are not finite.
    """
    path = Path(path)
    nptdms = _optional("nptdms", "tdms", "TDMS")
    try:
        with open(path, "rb") as stream, nptdms.TdmsFile.open(stream) as tdms:
            inventory, where = _tdms_inventory(path, tdms)
            chosen = _chosen(inventory, channels)
            raster = common_raster(path, chosen)
            size = path.stat().st_size
            rows = []
            for info in chosen:
                channel = where[info.key]
                _check_size(path, info, len(channel), channel.dtype, size)
                rows.append(_numbers(path, info, channel[:]))
    except DriveFileError:
        raise
    except Exception as exc:  # npTDMS raises many types for a damaged file
        raise FileFormatError(f"{path}: not a readable TDMS file ({exc})") from exc
    groups: dict[str, list[str]] = {}
    for info in inventory.channels:
        groups.setdefault(info.group, []).append(info.name)
    return _history(path, inventory, chosen, channels, rows, raster, {"groups": groups})


# -- MDF ------------------------------------------------------------------------------------------


def _open_mdf(path: Path) -> Any:
    asammdf = _optional("asammdf", "mdf", "MDF")
    try:
        return asammdf.MDF(path)
    except Exception as exc:  # asammdf raises many types for a damaged file
        raise FileFormatError(f"{path}: not a readable MDF file ({exc})") from exc


def _mdf_inventory(path: Path, mdf: Any) -> tuple[FileInventory, dict[str, tuple[int, int]]]:
    version = str(mdf.version)
    text_types = _MDF4_TEXT_TYPES if version.startswith("4") else _MDF3_TEXT_TYPES
    labels = [str(getattr(g.channel_group, "acq_name", "") or "") for g in mdf.groups]
    infos: list[ChannelInfo] = []
    where: dict[str, tuple[int, int]] = {}
    try:
        for number, group in enumerate(mdf.groups):
            label = labels[number] if labels[number] and labels.count(labels[number]) == 1 \
                else str(number)
            master = mdf.masters_db.get(number)
            members = [(i, c) for i, c in enumerate(group.channels) if i != master]
            if not members:
                continue
            _check_cycles(path, label, group)
            raster = Raster.from_time(mdf.get_master(number)) if master is not None else None
            for index, channel in members:
                info = ChannelInfo(str(channel.name), label, _mdf_unit(channel), raster,
                                   int(channel.data_type) not in text_types, index)
                infos.append(info)
                where[info.key] = (number, index)
    except DriveFileError:
        raise
    except Exception as exc:  # asammdf raises many types for a damaged file
        raise FileFormatError(f"{path}: not a readable MDF file ({exc})") from exc
    if not infos:
        raise FileFormatError(f"{path}: the MDF file holds no data channels")
    fmt = f"MDF{version[0]}"
    return FileInventory(path, fmt, tuple(infos), {"version": version}), where


def _check_cycles(path: Path, label: str, group: Any) -> None:
    """Refuse a group whose record count its data blocks cannot hold, before reading it.

    A damaged cycle count (``cycles_nr = 10**12``) would otherwise size asammdf's buffers.
    """
    header = group.channel_group
    record = int(header.samples_byte_nr) + int(getattr(header, "invalidation_bytes_nr", 0) or 0)
    stored = sum(int(block.original_size or 0) for block in group.data_blocks)
    if int(header.cycles_nr) * record > stored:
        raise FileFormatError(
            f"{path}: group {label} announces {header.cycles_nr} records of {record} bytes, "
            f"but its data blocks hold {stored} bytes"
        )


def _mdf_unit(channel: Any) -> str:
    # MDF4 keeps the unit on the channel; MDF3 (and some MDF4 writers) on its conversion.
    unit = str(getattr(channel, "unit", "") or "")
    if not unit and channel.conversion is not None:
        unit = str(getattr(channel.conversion, "unit", "") or "")
    return unit.strip()


# -- TDMS -----------------------------------------------------------------------------------------


def _tdms_unit(properties: Mapping[str, Any]) -> str:
    return str(properties.get("unit_string") or properties.get("NI_UnitDescription") or "").strip()


def _is_time_channel(channel: Any) -> bool:
    unit = _tdms_unit(channel.properties)
    if unit and time_unit_factor(unit) is not None:
        return True
    if np.issubdtype(channel.dtype, np.datetime64):
        return True
    return str(channel.name).strip().lower() in TIME_CHANNEL_NAMES


def _tdms_inventory(path: Path, tdms: Any) -> tuple[FileInventory, dict[str, Any]]:
    infos: list[ChannelInfo] = []
    where: dict[str, Any] = {}
    size = path.stat().st_size
    for group in tdms.groups():
        members = list(group.channels())
        time_channels = [c for c in members if "wf_increment" not in c.properties
                         and _is_time_channel(c)]
        group_time = None
        resolution = None
        if time_channels:
            clock = time_channels[0]
            _check_size(path, ChannelInfo(clock.name, group.name), len(clock), clock.dtype, size)
            group_time = _tdms_time(path, f"{group.name}/{clock.name}", clock[:],
                                    _tdms_unit(clock.properties))
            if np.issubdtype(clock.dtype, np.datetime64):
                resolution = TIMESTAMP_RESOLUTION
        for index, channel in enumerate(members):
            if channel in time_channels:
                continue
            where_text = f"{group.name}/{channel.name}"
            n = len(channel)
            if "wf_increment" in channel.properties:
                raster = _waveform_raster(path, where_text, channel.properties, n)
            elif group_time is not None:
                raster = Raster.from_time(group_time, resolution)
                if raster.n_samples != n:
                    raster = Raster(n, raster.start, problem=(
                        f"{n} samples against {raster.n_samples} in its group's time channel"))
            else:
                raster = None
            numeric = np.issubdtype(channel.dtype, np.number) or channel.dtype == np.bool_
            info = ChannelInfo(str(channel.name), str(group.name),
                               _tdms_unit(channel.properties), raster, bool(numeric), index)
            infos.append(info)
            where[info.key] = channel
    if not infos:
        raise FileFormatError(f"{path}: the TDMS file holds no data channels")
    return FileInventory(path, "TDMS", tuple(infos)), where


def _tdms_time(path: Path, where: str, values: Any, unit: str) -> FloatArray:
    values = np.asarray(values)
    if np.issubdtype(values.dtype, np.datetime64):
        return (values - values[0]).astype("timedelta64[ns]").astype(np.float64) * 1e-9 \
            if values.size else np.zeros(0)
    factor = time_unit_factor(unit)
    if factor is None:
        raise FileFormatError(f"{path}: time channel {where} has the unit {unit!r}; expected "
                              f"s, ms, us or ns")
    try:
        return np.asarray(values, dtype=np.float64) * factor
    except (TypeError, ValueError):
        raise FileFormatError(f"{path}: time channel {where} does not hold numbers") from None


def _waveform_raster(path: Path, where: str, properties: Mapping[str, Any], n: int) -> Raster:
    # Computed here rather than by TdmsChannel.time_track, which raises KeyError when the
    # optional wf_start_offset is absent.
    try:
        step = float(properties["wf_increment"])
        start = float(properties.get("wf_start_offset", 0.0))
    except (TypeError, ValueError):
        raise FileFormatError(
            f"{path}: channel {where}: wf_increment / wf_start_offset are not numbers"
        ) from None
    x_unit = str(properties.get("wf_xunit_string", "s") or "s")
    factor = time_unit_factor(x_unit)
    if factor is None:
        raise FileFormatError(f"{path}: channel {where}: wf_xunit_string {x_unit!r} is not a "
                              f"time unit (s, ms, us, ns)")
    if not (np.isfinite(step) and step > 0 and np.isfinite(start)):
        return Raster(n, problem=f"wf_increment {step!r} is not a positive step")
    return Raster(n, start * factor, float(1.0 / (step * factor)) if n > 1 else None,
                  "" if n > 1 else "one sample")


# -- shared ---------------------------------------------------------------------------------------


def _optional(module: str, extra: str, what: str) -> ModuleType:
    try:
        return importlib.import_module(module)
    except ImportError:
        raise UnsupportedFormatError(
            f"reading {what} files needs {module}: pip install 'rigdrive[{extra}]'"
        ) from None


def _chosen(inventory: FileInventory, channels: Sequence[str] | None) -> list[ChannelInfo]:
    chosen = inventory.select(channels)
    if channels is None:
        text = [c.key for c in chosen if not c.numeric]
        if text:
            raise FileFormatError(
                f"{inventory.path}: channels {', '.join(text)} hold text, not numbers; select "
                f"the channels to read with a channel map"
            )
    return chosen


def _check_size(path: Path, info: ChannelInfo, n: int, dtype: Any, size: int) -> None:
    # A damaged header may announce any count: check it against the file before allocating.
    itemsize = getattr(np.dtype(dtype), "itemsize", 0) if dtype is not None else 0
    if n * max(itemsize, 1) > size:
        raise FileFormatError(
            f"{path}: channel {info.key} announces {n} values, more than the {size}-byte file "
            f"holds"
        )


def _numbers(path: Path, info: ChannelInfo, samples: Any) -> FloatArray:
    array = np.asarray(samples)
    if not info.numeric or array.dtype.kind not in "biuf":
        raise FileFormatError(f"{path}: channel {info.key!r} does not hold numbers "
                              f"({array.dtype})")
    return np.asarray(array, dtype=np.float64)


def _history(path: Path, inventory: FileInventory, chosen: Sequence[ChannelInfo],
             channels: Sequence[str] | None, rows: Sequence[FloatArray], raster: Raster,
             extra_meta: dict[str, Any]) -> TimeHistory:
    assert raster.fs is not None
    try:
        return TimeHistory(
            np.vstack(rows), raster.fs, inventory.history_names(chosen, channels),
            tuple(c.unit for c in chosen),
            {"source": str(path), "format": inventory.format, "start_offset": raster.start,
             **extra_meta},
        )
    except DriveFileError as exc:
        raise type(exc)(f"{path}: {exc}") from exc

