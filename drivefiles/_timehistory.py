"""The one data type that crosses every boundary: a multi-channel, uniformly sampled history."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from drivefiles._errors import DriveFileError

if TYPE_CHECKING:
    import pandas as pd

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class TimeHistory:
    """Uniformly sampled channels, channels first: ``values.shape == (n_channels, n_samples)``.

    Parameters
    ----------
    values
        Samples, one row per channel, time on the last axis. Converted to float64.
    fs
        Sample rate in Hz.
    names
        Unique channel names, one per row.
    units
        Unit of each channel (SI inside rigdrive). Defaults to empty strings.
    meta
        Free metadata: source file, header fields.

    Raises
    ------
    DriveFileError
        If values are not finite, empty, not 2-D, names are not unique or ``fs <= 0``.
    """

    values: FloatArray
    fs: float
    names: tuple[str, ...]
    units: tuple[str, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        values = np.array(self.values, dtype=np.float64, copy=True)
        if values.ndim == 1:
            values = values[np.newaxis, :]
        if values.ndim != 2:
            raise DriveFileError(
                f"values must be 2-D (channels, samples), got shape {values.shape}")
        names = tuple(str(n) for n in self.names)
        if len(names) != values.shape[0]:
            raise DriveFileError(
                f"{values.shape[0]} channels of values but {len(names)} names: {names}"
            )
        if len(set(names)) != len(names):
            duplicates = sorted({n for n in names if names.count(n) > 1})
            raise DriveFileError(f"channel names must be unique, repeated: {duplicates}")
        units = tuple(str(u) for u in self.units) if self.units else ("",) * len(names)
        if len(units) != len(names):
            raise DriveFileError(f"{len(names)} channels but {len(units)} units")
        if values.shape[1] < 1:
            raise DriveFileError("a time history needs at least one sample")
        fs = float(self.fs)
        if not np.isfinite(fs) or fs <= 0:
            raise DriveFileError(f"sample rate must be positive and finite, got {self.fs!r}")
        bad = ~np.isfinite(values)
        if bad.any():
            channel, sample = (int(i[0]) for i in np.nonzero(bad))
            raise DriveFileError(
                f"channel {names[channel]!r} has a non-finite value ({values[channel, sample]}) "
                f"at sample {sample} (t = {sample / fs:.6g} s); {int(bad.sum())} such samples"
            )
        values.setflags(write=False)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "fs", fs)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "units", units)
        object.__setattr__(self, "meta", dict(self.meta))

    @property
    def n_channels(self) -> int:
        """Number of channels."""
        return int(self.values.shape[0])

    @property
    def n_samples(self) -> int:
        """Number of samples per channel."""
        return int(self.values.shape[1])

    @property
    def duration(self) -> float:
        """Length in seconds, ``n_samples / fs``."""
        return self.n_samples / self.fs

    @property
    def time(self) -> FloatArray:
        """Sample times in seconds, starting at 0."""
        return np.arange(self.n_samples, dtype=np.float64) / self.fs

    def channel(self, name: str) -> FloatArray:
        """Return the samples of one channel by name.

        Raises
        ------
        DriveFileError
            If there is no channel of that name.
        """
        row: FloatArray = self.values[self.index(name)]
        return row

    def index(self, name: str) -> int:
        """Return the row of channel ``name``.

        Raises
        ------
        DriveFileError
            If there is no channel of that name.
        """
        try:
            return self.names.index(name)
        except ValueError:
            raise DriveFileError(
                f"no channel {name!r}; channels are {', '.join(self.names)}"
            ) from None

    def unit(self, name: str) -> str:
        """Return the unit of channel ``name``."""
        return self.units[self.index(name)]

    def select(self, names: Sequence[str]) -> TimeHistory:
        """Return a history with only ``names``, in that order.

        Raises
        ------
        DriveFileError
            If a channel is missing; the message lists every missing one.
        """
        missing = [n for n in names if n not in self.names]
        if missing:
            raise DriveFileError(
                f"missing channels {missing}; available: {', '.join(self.names)}"
            )
        rows = [self.names.index(n) for n in names]
        return TimeHistory(
            self.values[rows], self.fs, tuple(names), tuple(self.units[r] for r in rows), self.meta
        )

    def with_values(self, values: npt.ArrayLike, names: Sequence[str] | None = None,
                    units: Sequence[str] | None = None) -> TimeHistory:
        """Return a history on the same time base with new values (and optionally names, units)."""
        return TimeHistory(
            np.asarray(values, dtype=np.float64),
            self.fs,
            tuple(names) if names is not None else self.names,
            tuple(units) if units is not None else (self.units if names is None else ()),
            self.meta,
        )

    def renamed(self, mapping: Mapping[str, str]) -> TimeHistory:
        """Return a copy with channels renamed by ``mapping`` (names not in it are kept)."""
        return TimeHistory(
            self.values, self.fs, tuple(mapping.get(n, n) for n in self.names), self.units,
            self.meta,
        )

    def to_dataframe(self) -> pd.DataFrame:
        """Return a DataFrame: index ``time`` in seconds, one column per channel."""
        import pandas as pd

        frame = pd.DataFrame(
            self.values.T.copy(), columns=list(self.names),
            index=pd.Index(self.time, name="time"),
        )
        frame.attrs["units"] = dict(zip(self.names, self.units, strict=True))
        return frame

    @classmethod
    def from_dataframe(cls, frame: pd.DataFrame, units: Mapping[str, str] | None = None,
                       meta: Mapping[str, Any] | None = None) -> TimeHistory:
        """Build a history from a DataFrame whose index is time in seconds.

        Raises
        ------
        DriveFileError
            If the time index is not strictly increasing and uniform (to 1e-3 of a step).
        """
        time = np.asarray(frame.index, dtype=np.float64)
        fs = sample_rate_from_time(time)
        units = dict(units) if units is not None else dict(frame.attrs.get("units", {}))
        names = tuple(str(c) for c in frame.columns)
        return cls(
            frame.to_numpy(dtype=np.float64).T, fs, names,
            tuple(units.get(n, "") for n in names), dict(meta or {}),
        )

    def __repr__(self) -> str:
        return (
            f"TimeHistory({self.n_channels} channels x {self.n_samples} samples at {self.fs:g} Hz"
            f" = {self.duration:g} s: {', '.join(self.names)})"
        )


def sample_rate_from_time(time: npt.ArrayLike, tolerance: float = 1e-3) -> float:
    """Return the sample rate of a uniform time vector.

    Parameters
    ----------
    time
        Sample times in seconds.
    tolerance
        Largest deviation of any step from the mean step, relative to the step; the default
        admits time columns printed with six decimals, and nothing like a missing sample.

    Raises
    ------
    DriveFileError
        If there are fewer than two samples, or time is not strictly increasing and uniform.
    """
    t = np.asarray(time, dtype=np.float64)
    if t.ndim != 1 or t.size < 2:
        raise DriveFileError("a time column needs at least two samples to give a sample rate")
    if not np.all(np.isfinite(t)):
        raise DriveFileError("the time column has non-finite values")
    steps = np.diff(t)
    step = (t[-1] - t[0]) / (t.size - 1)
    if step <= 0 or np.any(steps <= 0):
        first = int(np.argmax(steps <= 0))
        raise DriveFileError(
            f"time is not strictly increasing at sample {first + 1} (t = {t[first + 1]:g} s)")
    deviation = np.abs(steps - step) / step
    worst = int(np.argmax(deviation))
    if deviation[worst] > tolerance:
        raise DriveFileError(
            f"time is not uniform: step {steps[worst]:.9g} s at sample {worst + 1} "
            f"(t = {t[worst + 1]:g} s) against a mean step of {step:.9g} s"
        )
    return float(1.0 / step)
