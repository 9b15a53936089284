"""What a file holds before anything is read: channels, their groups, rasters and units.

Acquisition files (MDF, TDMS) hold groups of channels on their own time bases: accelerations
at 1024 Hz beside GPS at 10 Hz, text and temperature channels. A :class:`FileInventory` lists
them all; a reader given ``channels`` reads and checks only those, so one foreign channel
never refuses the file. A channel is named by its name, or by ``"Group/Channel"`` where the
name alone is in several groups.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from drivefiles._errors import DriveFileError, FileFormatError
from drivefiles._timehistory import sample_rate_from_time


class ChannelNotFoundError(DriveFileError):
    """A requested channel is not in the file, or its name is in several groups."""


class RasterError(FileFormatError):
    """The channels to be read are not on one uniform time base."""


@dataclass(frozen=True)
class Raster:
    """A time base: ``n_samples`` from ``start`` s at ``fs`` Hz (``fs`` None: not uniform)."""

    n_samples: int
    start: float = 0.0
    fs: float | None = None
    problem: str = ""  # why there is no rate (non-uniform, one sample), else ""

    @classmethod
    def from_time(cls, time: npt.ArrayLike, resolution: float | None = None) -> Raster:
        """The raster of sample times in seconds (never raises: a bad time base is noted).

        Parameters
        ----------
        time
            The sample times, s.
        resolution
            How finely the times are stored (their printed step), as for
            :func:`drivefiles.sample_rate_from_time`; None: the float precision.
        """
        stamps = np.asarray(time, dtype=np.float64)
        if stamps.size == 0:
            return cls(0, problem="no samples")
        start = float(stamps[0])
        try:
            return cls(int(stamps.size), start, sample_rate_from_time(stamps, resolution))
        except DriveFileError as exc:
            return cls(int(stamps.size), start, problem=str(exc))

    def same_as(self, other: Raster) -> bool:
        """Same count, rate (1e-9 relative) and start (within 1e-3 of a step).

        Parameters
        ----------
        other
            The raster to compare with.
        """
        if self.fs is None or other.fs is None or self.n_samples != other.n_samples:
            return False
        return (math.isclose(self.fs, other.fs, rel_tol=1e-9)
                and abs(self.start - other.start) <= 1e-3 / self.fs)

    def describe(self) -> str:
        if self.fs is None:
            return f"{self.n_samples} samples, no uniform rate ({self.problem})"
        return f"{self.n_samples} samples at {self.fs:.10g} Hz from {self.start:.6g} s"


@dataclass(frozen=True)
class ChannelInfo:
    """One channel as the file describes it."""

    name: str
    group: str = ""
    unit: str = ""
    raster: Raster | None = None
    numeric: bool = True
    index: int = 0  # position inside its group (file order)

    @property
    def key(self) -> str:
        """``"Group/Channel"``, or the name for files without groups."""
        return f"{self.group}/{self.name}" if self.group else self.name


@dataclass(frozen=True)
class GroupInfo:
    """A group of channels: its name, raster and how many data channels it holds."""

    name: str
    raster: Raster | None
    n_channels: int


@dataclass(frozen=True)
class FileInventory:
    """Every data channel of a file (time channels excluded), in file order."""

    path: Path
    format: str
    channels: tuple[ChannelInfo, ...]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def groups(self) -> tuple[GroupInfo, ...]:
        """Groups in file order with the raster of their first channel."""
        seen: dict[str, list[ChannelInfo]] = {}
        for info in self.channels:
            seen.setdefault(info.group, []).append(info)
        return tuple(GroupInfo(name, members[0].raster, len(members))
                     for name, members in seen.items())

    def find(self, key: str) -> ChannelInfo:
        """Return the channel named ``key``: a channel name, or ``"Group/Channel"``.

        Parameters
        ----------
        key
            A channel name, or ``"Group/Channel"`` where the name is in several groups.

        Raises
        ------
        ChannelNotFoundError
            If no channel has that name, or the name alone is in several groups (the
            message lists the ``Group/Channel`` names to use).
        """
        matches = [c for c in self.channels if c.name == key]
        if not matches:
            matches = [c for c in self.channels if c.group and c.key == key]
        if len(matches) == 1:
            return matches[0]
        if matches:
            raise ChannelNotFoundError(
                f"{self.path}: channel {key!r} is in {len(matches)} groups; name one of "
                + ", ".join(repr(c.key) for c in matches)
            )
        raise ChannelNotFoundError(
            f"{self.path}: no channel {key!r}; channels are {self.describe_names()}"
        )

    def contains(self, key: str) -> bool:
        """Whether :meth:`find` would find exactly one channel ``key``.

        Parameters
        ----------
        key
            A channel name, or ``"Group/Channel"``.
        """
        try:
            self.find(key)
        except ChannelNotFoundError:
            return False
        return True

    def select(self, keys: Sequence[str] | None) -> list[ChannelInfo]:
        """The channels ``keys`` (all when None), refusing repeats and missing ones.

        Parameters
        ----------
        keys
            Channel names or ``"Group/Channel"`` keys, in the order wanted; None: every channel.
        """
        if keys is None:
            return list(self.channels)
        chosen = [self.find(key) for key in keys]
        repeated = sorted({c.key for c in chosen if chosen.count(c) > 1})
        if repeated:
            raise ChannelNotFoundError(f"{self.path}: channel {', '.join(repeated)} requested "
                                       f"twice")
        return chosen

    def describe_names(self) -> str:
        """Channel names for messages, ``Group/Channel`` where a name is in several groups."""
        names = [c.name for c in self.channels]
        return ", ".join(c.key if names.count(c.name) > 1 else c.name for c in self.channels)

    def history_names(self, chosen: Sequence[ChannelInfo],
                      keys: Sequence[str] | None) -> tuple[str, ...]:
        """Names for a history of ``chosen``: the keys asked for, else names made unique.

        Parameters
        ----------
        chosen
            The channels of the history (:meth:`select`).
        keys
            The keys they were asked for by, in order; None: each channel's name, or its
            ``Group/Channel`` key where the name is in several groups.
        """
        if keys is not None:
            return tuple(keys)
        names = [c.name for c in chosen]
        return tuple(c.key if names.count(c.name) > 1 else c.name for c in chosen)


def common_raster(path: Path, chosen: Sequence[ChannelInfo]) -> Raster:
    """The one raster of ``chosen``.

    Raises
    ------
    RasterError
        If a channel has no uniform time base, or the channels' rasters differ; the message
        names each raster (count, rate, offset) with its channels and says what differs.
    """
    rasters: list[tuple[Raster, list[str]]] = []
    for info in chosen:
        raster = info.raster
        if raster is None:
            raise RasterError(f"{path}: channel {info.key} has no time base")
        if raster.fs is None:
            raise RasterError(f"{path}: channel {info.key}: {raster.problem}")
        for known, keys in rasters:
            if known.same_as(raster):
                keys.append(info.key)
                break
        else:
            rasters.append((raster, [info.key]))
    if len(rasters) > 1:
        (first, _), (second, _) = rasters[:2]
        assert first.fs is not None and second.fs is not None
        if first.n_samples == second.n_samples and math.isclose(first.fs, second.fs,
                                                                rel_tol=1e-9):
            differs = (f"the offset differs: {second.start:.6g} s against {first.start:.6g} s "
                       f"({(second.start - first.start) * first.fs:.3g} samples)")
        elif math.isclose(first.fs, second.fs, rel_tol=1e-9):
            differs = (f"the sample counts differ: {second.n_samples} against "
                       f"{first.n_samples}")
        else:
            differs = f"the rates differ: {second.fs:.10g} Hz against {first.fs:.10g} Hz"
        described = "; ".join(f"{raster.describe()} ({', '.join(keys)})"
                              for raster, keys in rasters)
        raise RasterError(
            f"{path}: the channels are on {len(rasters)} different time bases, a time history "
            f"needs one ({differs}): {described}; select channels of one raster with a "
            f"channel map"
        )
    return rasters[0][0]
