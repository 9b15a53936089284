"""The one data type that crosses every boundary: a multi-channel, uniformly sampled history."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import InitVar, dataclass, field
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
    copy
        False: ``values``, a 2-D float64 ``numpy.ndarray`` that owns its data, is handed over
        as it is (no copy) and made read-only; the caller must hold no view of it that it
        still writes. For anything else, and by default, the history keeps a copy.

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
    copy: InitVar[bool] = True

    def __post_init__(self, copy: bool) -> None:
        given = self.values
        if (not copy and type(given) is np.ndarray and given.dtype == np.float64
                and given.ndim == 2 and given.base is None):
            values = given
        else:
            with np.errstate(invalid="ignore"):  # a signalling NaN warns; refused by name below
                values = np.array(given, dtype=np.float64, copy=True)
        if values.ndim == 1:
            values = values[np.newaxis, :]
        if values.ndim != 2:
            raise DriveFileError(
                f"values must be 2-D (channels, samples), got shape {values.shape}")
        names, units = _checked_labels(self.names, self.units, values.shape[0])
        if values.shape[1] < 1:
            raise DriveFileError("a time history needs at least one sample")
        fs = float(self.fs)
        if not np.isfinite(fs) or fs <= 0:
            raise DriveFileError(f"sample rate must be positive and finite, got {self.fs!r}")
        # A sum is finite when every value is (one pass, no mask); it may also overflow,
        # so only a sum that is not finite asks for the sample by sample check.
        with np.errstate(over="ignore", invalid="ignore"):
            total = values.sum()
        if not np.isfinite(total) and not np.isfinite(values).all():
            bad = ~np.isfinite(values)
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

        Parameters
        ----------
        name
            The channel.

        Raises
        ------
        DriveFileError
            If there is no channel of that name.
        """
        row: FloatArray = self.values[self.index(name)]
        return row

    def index(self, name: str) -> int:
        """Return the row of channel ``name``.

        Parameters
        ----------
        name
            The channel.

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
        """Return the unit of channel ``name``.

        Parameters
        ----------
        name
            The channel.
        """
        return self.units[self.index(name)]

    def select(self, names: Sequence[str]) -> TimeHistory:
        """Return a history with only ``names``, in that order.

        Parameters
        ----------
        names
            The channels to keep, in the order wanted.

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
        first = rows[0] if rows else 0
        if rows == list(range(self.n_channels)):
            values = self.values
        elif rows == list(range(first, first + len(rows))):  # rows that lie together: a view
            values = self.values[first:first + len(rows)]
        else:
            values = self.values[rows]
            values.setflags(write=False)
        return self._sharing(values, names, [self.units[r] for r in rows])

    def _sharing(self, values: FloatArray, names: Sequence[str],
                 units: Sequence[str]) -> TimeHistory:
        """A history of ``values``, this history's own or made of them (read-only): on the
        same time base, with the same meta, its labels checked but nothing copied or
        checked again (a copy and a finiteness check of 10 min of 4 channels took 5 ms,
        and a drive read from a session went through five of them)."""
        labels = _checked_labels(names, units, values.shape[0])
        shared = object.__new__(TimeHistory)
        for field_name, value in (("values", values), ("fs", self.fs), ("names", labels[0]),
                                  ("units", labels[1]), ("meta", dict(self.meta))):
            object.__setattr__(shared, field_name, value)
        return shared

    def with_values(self, values: npt.ArrayLike, names: Sequence[str] | None = None,
                    units: Sequence[str] | None = None) -> TimeHistory:
        """Return a history on the same time base with new values (and optionally names, units).

        Parameters
        ----------
        values
            ``(n_channels, n_samples)`` at the same rate.
        names
            New channel names; None: the history's own (``values`` then has as many rows).
        units
            New units; None: the history's own, or none where ``names`` are new.
        """
        new_names = tuple(names) if names is not None else self.names
        new_units = (tuple(units) if units is not None
                     else (self.units if names is None else ()))
        if values is self.values:  # its own values are read-only and checked: shared
            return self._sharing(self.values, new_names, new_units)
        return TimeHistory(np.asarray(values, dtype=np.float64), self.fs, new_names,
                           new_units, self.meta)

    def renamed(self, mapping: Mapping[str, str]) -> TimeHistory:
        """Return a copy with channels renamed by ``mapping`` (names not in it are kept).

        Parameters
        ----------
        mapping
            Old name -> new name.
        """
        return self._sharing(self.values, [mapping.get(n, n) for n in self.names], self.units)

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

        Parameters
        ----------
        frame
            Index: time in s, uniform and increasing; one column per channel (names from the column
            labels).
        units
            Channel -> unit; None: ``frame.attrs["units"]`` as :meth:`to_dataframe` leaves it
            (missing ones: no unit).
        meta
            The history's ``meta``.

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


#: Units a time column may have, with their factor to seconds (spellings as labs write them).
TIME_UNITS: dict[str, float] = {
    "s": 1.0, "sec": 1.0, "second": 1.0, "seconds": 1.0,
    "ms": 1e-3, "msec": 1e-3, "millisecond": 1e-3, "milliseconds": 1e-3,
    "us": 1e-6, "\u00b5s": 1e-6, "\u03bcs": 1e-6, "usec": 1e-6, "microseconds": 1e-6,
    "ns": 1e-9, "nsec": 1e-9, "nanoseconds": 1e-9,
}

#: Step-to-step jitter a time base may have beyond its printed resolution, relative to the step.
TIME_JITTER = 1e-3

#: Rates acquisition systems and rig controllers use, in Hz: preferred over other decimal rates
#: when a short, rounded time column fits several.
COMMON_RATES: tuple[float, ...] = tuple(sorted(
    {float(2**k) for k in range(17)} | {409.6, 204.8, 102.4, 51.2, 25.6, 12.8, 6.4}
    | {m * 10.0**k for m in (1, 2, 2.5, 5) for k in range(6)}
))

# Decimals tried when looking for the rounding of printed times; past this, float precision.
_MAX_DECIMALS = 12


def _checked_labels(names: Sequence[str], units: Sequence[str], rows: int
                    ) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Names (one per row, unique) and units (one per name; none given: empty) as tuples.

    Raises
    ------
    DriveFileError
        If the counts disagree or a name repeats.
    """
    checked = tuple(str(n) for n in names)
    if len(checked) != rows:
        raise DriveFileError(f"{rows} channels of values but {len(checked)} names: {checked}")
    if len(set(checked)) != len(checked):
        duplicates = sorted({n for n in checked if checked.count(n) > 1})
        raise DriveFileError(f"channel names must be unique, repeated: {duplicates}")
    spelled = tuple(str(u) for u in units) if units else ("",) * len(checked)
    if len(spelled) != len(checked):
        raise DriveFileError(f"{len(checked)} channels but {len(spelled)} units")
    return checked, spelled


def time_unit_factor(unit: str) -> float | None:
    """Return the factor from ``unit`` to seconds (``"ms"`` -> 1e-3), or None if not a time unit.

    An empty unit is seconds. Brackets and case are ignored (``"[ms]"``, ``"S"``).

    Parameters
    ----------
    unit
        The unit of a time column (``"s"``, ``"[ms]"``, ``"us"``).
    """
    text = unit.strip().strip("[]()").strip()
    if not text:
        return 1.0
    return TIME_UNITS.get(text) or TIME_UNITS.get(text.lower())


def printed_resolution(time: npt.ArrayLike) -> float:
    """Return the step in which times were printed: ``1e-4`` for a column with four decimals.

    The coarsest power of ten of which every time is a multiple (to 1e-6 of that step), up to
    twelve decimals; beyond that the float precision of the largest time.

    Parameters
    ----------
    time
        Sample times in s, as read from a file.
    """
    t = np.asarray(time, dtype=np.float64)

    def multiples(values: npt.NDArray[np.float64], decimals: int) -> bool:
        scaled = values * 10.0**decimals
        return bool(np.all(np.abs(scaled - np.rint(scaled)) <= 1e-6))

    head = t[:1000]  # a cheap first look; the whole column confirms
    for decimals in range(_MAX_DECIMALS + 1):
        if multiples(head, decimals) and multiples(t, decimals):
            return float(10.0**-decimals)
    return _float_resolution(t)


def _float_resolution(t: npt.NDArray[np.float64]) -> float:
    return float(8 * np.finfo(np.float64).eps * max(float(np.max(np.abs(t))), 1e-300))


def sample_rate_from_time(time: npt.ArrayLike, resolution: float | None = None) -> float:
    """Return the sample rate of a uniform time vector, judged against its printed rounding.

    Each step may differ from the mean step by the resolution the times were printed with
    (a time column rounded to four decimals at 1024 Hz steps by 0.0009 and 0.0010 s) plus
    1e-3 of a step of jitter; nothing like a missing sample passes. The rate returned is the
    shortest decimal rate whose sample times, rounded as the column was, are the column
    (1024 Hz, not 1024.0123), or else ``1 / mean step``.

    Parameters
    ----------
    time
        Sample times in seconds.
    resolution
        The rounding of the printed times in seconds (1e-4 for four decimals); default
        :func:`printed_resolution` of ``time``.

    Raises
    ------
    DriveFileError
        If there are fewer than two samples, time is not strictly increasing or not uniform,
        or it is printed too coarsely to tell the samples apart.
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
    if resolution is None:
        resolution = printed_resolution(t)
    printed = resolution
    if resolution > step / 2:
        # Printed as coarsely as the step (1000 Hz with three decimals): such a column can only
        # be exact, and a rounding allowance of a whole step would hide a missing sample.
        resolution = _float_resolution(t)
    deviation = np.abs(steps - step)
    worst = int(np.argmax(deviation))
    if deviation[worst] > resolution + TIME_JITTER * step:
        hint = (f"; the times are printed to {printed:g} s, print more decimals"
                if printed > step * (1 + 1e-9) else "")
        raise DriveFileError(
            f"time is not uniform: step {steps[worst]:.9g} s at sample {worst + 1} "
            f"(t = {t[worst + 1]:g} s) against a mean step of {step:.9g} s{hint}"
        )
    return _shortest_rate(t, 1.0 / step, resolution)


def _shortest_rate(t: npt.NDArray[np.float64], estimate: float, resolution: float) -> float:
    """The shortest decimal rate whose grid, shifted, stays within the rounding of ``t``.

    ``1 / mean step`` of a printed column is off in its last digits (1000 Hz comes back as
    999.9999999999999, a four-decimal column at 1024 Hz as 1024.01); the times are the grid
    ``t0 + i / fs`` rounded, so ``t - i / fs`` spreads over at most one rounding step for the
    rate that was meant, and the shortest such rate is the one a person wrote down.
    """
    index = np.arange(t.size, dtype=np.float64)
    allowed = resolution * (1 + 1e-9) + 4 * np.finfo(np.float64).eps * float(np.max(np.abs(t)))

    def fits(candidate: float) -> bool:
        residual = t - index / candidate
        return bool(float(residual.max() - residual.min()) <= allowed)

    # A printed column pins the rate down to about one print step over its whole length.
    window = max(1e-3, 2 * resolution / float(t[-1] - t[0])) * estimate
    near = sorted((r for r in COMMON_RATES if abs(r - estimate) <= window),
                  key=lambda r: abs(r - estimate))
    decimals = [float(f"{estimate:.{digits}g}") for digits in range(1, 18)]
    offsets = t - t[0]
    for candidate in decimals:
        # Written as arange(n) / fs (write_csv does): the rate that gives it bit for bit.
        if np.array_equal(offsets, index / candidate):
            return candidate
    for candidate in (*near, *decimals):
        if abs(candidate - estimate) <= window and fits(candidate):
            return candidate
    return estimate
