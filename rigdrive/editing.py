"""Fatigue editing: a shorter target that keeps its damage (time-correlated damage editing).

Rig time is what a durability test costs. Stretches of a field target that do little damage
(smooth road, standing still) are cut out at the same instants on every channel and the rest
is joined smoothly, so that the rig runs a fraction of the time for the same damage:

1. The target is cut into windows (:data:`DEFAULT_WINDOW` s). One rainflow count of each
   selected channel, band-limited as the session judges it (:func:`rigdrive.metrics.band_limit`),
   gives each window its pseudo-damage (:func:`rigdrive.metrics.pseudo_damage_by_window`,
   Basquin slope as in the session settings).
2. Windows are cut in blocks at least ``min_cut`` long (a shorter cut costs a join for
   little time), the least damaging first: ranked by the largest share of any channel's
   budget ``1 - keep_damage`` they use, and cut as long as every selected channel keeps its
   share. Only low-damage blocks are candidates (at most ``low_damage`` of the mean damage
   per second on every channel, :data:`DEFAULT_LOW_DAMAGE`), so a target of even damage is
   not truncated for the sake of it. A quiet ``lead`` is kept before the first and after
   the last kept window, where the inversion fades the drive in and out.
3. Each cut is joined by a short raised-cosine cross-fade between the signal leaving the
   stretch before and the signal entering the stretch after, both taken from the low-damage
   run, at the instants where the low-frequency content agrees best: the band-limited
   velocity and displacement of every channel, matched on both sides and pulled towards zero
   (a common zero crossing where there is one). The weights sum to one and are smooth, so
   the join makes no step in the signal nor in its integrals (velocity, displacement); how
   far the two sides' low-frequency states still differ is reported per join, since that
   is what a join leaves as a slow transient in the drive.
4. The damage kept is then measured on the edited signal itself, band-limited anew, joins
   included (their own cycles count), never assumed from window sums. A channel short of
   its share asks for more in the next round (a cut breaks the cycles that spanned it);
   when every channel has a surplus, all ask for less; the shortest edit that keeps the
   share on every channel is taken. A target that no cut leaves with its share is left as
   it is, and the result says so.

With a model, the edited target is inverted (:mod:`rigdrive.inverse`) and checked against
the rig's limits: a target whose drive would leave them is refused.

:func:`edit_target` does the work; :func:`write_edited` writes the short target, the kept
intervals (``SHORT.kept.csv``) and the summary (``SHORT.edit.json``, the commit point, with
the sha256 of the file it describes); :func:`load_edit_summary` reads the summary back for a
target path, as ``session start`` stores it and ``rigdrive report`` shows it.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

import drivefiles
from drivefiles import TimeHistory, atomic_path
from rigdrive.errors import DriveLimitError, InputError
from rigdrive.metrics import (
    DEFAULT_BAND,
    band_limit,
    psd,
    pseudo_damage,
    pseudo_damage_by_window,
    rms,
)

if TYPE_CHECKING:
    from rig_models import RigModel

__all__ = [
    "DEFAULT_BLEND", "DEFAULT_KEEP_DAMAGE", "DEFAULT_LEAD", "DEFAULT_LOW_DAMAGE",
    "DEFAULT_MIN_CUT", "DEFAULT_SLOPE", "DEFAULT_WINDOW", "INTERVALS_SUFFIX", "SUMMARY_FORMAT",
    "SUMMARY_SUFFIX", "SUMMARY_VERSION", "EditError", "EditResult", "EditSettings",
    "EditSummaryError", "Join", "KeptInterval", "LimitCheck", "blend_weights", "check_output",
    "edit_target", "intervals_csv", "intervals_path", "load_edit_summary", "summary_path",
    "write_edited",
]

FloatArray = npt.NDArray[np.float64]
logger = logging.getLogger(__name__)

#: Share of each selected channel's pseudo-damage the edited target keeps at least.
DEFAULT_KEEP_DAMAGE = 0.98
#: Window length (s): the unit that is kept or cut.
DEFAULT_WINDOW = 0.5
#: Length (s) of the raised-cosine cross-fade at each join.
DEFAULT_BLEND = 0.1
#: A low-damage run shorter than this (s) is kept: a join is not worth so little time.
DEFAULT_MIN_CUT = 1.0
#: Quiet signal (s) kept before the first and after the last kept window: the inversion fades
#: the drive in and out there (the session's default taper is 1 s).
DEFAULT_LEAD = 1.0
#: A stretch is low-damage when, on every selected channel, it does at most this share of the
#: target's mean damage per second.
DEFAULT_LOW_DAMAGE = 0.5
#: Basquin exponent, as the session's default (``IterationSettings.basquin_slope``).
DEFAULT_SLOPE = 5.0

#: Suffixes of the files written beside the short target.
SUMMARY_SUFFIX = ".edit.json"
INTERVALS_SUFFIX = ".kept.csv"
SUMMARY_FORMAT = "rigdrive-edit"
SUMMARY_VERSION = 1

#: Selection rounds at most (each measures the damage of the edited signal).
_MAX_ROUNDS = 8
#: Join instants searched on each side of a cut: at most about this many candidates.
_JOIN_CANDIDATES = 64
#: A surplus of damage below this fraction of ``1 - keep_damage`` is near enough.
_CLOSE_ENOUGH = 0.1
#: Weight of "near zero" against "both sides agree" in the join cost.
_ZERO_WEIGHT = 0.25
#: A band-limited channel with an RMS below this fraction of its raw RMS has no content.
_SILENT_FRACTION = 1e-9
#: Points per channel of the original's envelope kept in the summary (for the report's plot).
_ENVELOPE_POINTS = 1200
#: Frequencies per channel of the PSD change kept in the summary (log-spaced in the band).
_PSD_POINTS = 60
#: Welch segment length (s) for the PSD change.
_PSD_SEGMENT = 4.0


class EditError(InputError):
    """A target or setting cannot be edited as asked (channels, lengths, shares)."""


class EditSummaryError(InputError):
    """An editing summary is damaged or does not describe the file beside it."""


@dataclass(frozen=True)
class EditSettings:
    """How a target is edited.

    Parameters
    ----------
    keep_damage
        Share of each selected channel's pseudo-damage to keep at least, ``0 < share <= 1``.
    window
        Window length in s.
    blend
        Cross-fade length in s at each join.
    min_cut
        Shortest low-damage run (s) that is cut; at least twice ``blend``.
    lead
        Quiet signal (s) kept before the first and after the last kept window.
    low_damage
        A stretch is cut only if it does at most this share of the target's mean damage per
        second on every selected channel, ``0 < low_damage <= 1``.
    slope
        Basquin exponent ``k`` of the pseudo-damage.
    band
        ``(low, high)`` band in Hz the damage is counted in (the session's control band).
    channels
        Channels whose damage must be kept; ``None``: every channel with content in the band.
        Every channel is cut at the same instants either way.

    Raises
    ------
    EditError
        If a value is outside its range (the message names it).
    """

    keep_damage: float = DEFAULT_KEEP_DAMAGE
    window: float = DEFAULT_WINDOW
    blend: float = DEFAULT_BLEND
    min_cut: float = DEFAULT_MIN_CUT
    lead: float = DEFAULT_LEAD
    low_damage: float = DEFAULT_LOW_DAMAGE
    slope: float = DEFAULT_SLOPE
    band: tuple[float, float] = DEFAULT_BAND
    channels: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        checks = (
            ("keep_damage", 0 < self.keep_damage <= 1, "0 < keep_damage <= 1"),
            ("window", 0 < self.window, "a positive length in s"),
            ("blend", 0 < self.blend, "a positive length in s"),
            ("min_cut", self.min_cut >= 2 * self.blend,
             f"at least twice the blend ({2 * self.blend:g} s)"),
            ("lead", 0 <= self.lead, "a length in s, not negative"),
            ("low_damage", 0 < self.low_damage <= 1, "0 < low_damage <= 1"),
            ("slope", 0 < self.slope, "a positive Basquin exponent"),
        )
        for name, ok, expected in checks:
            value = getattr(self, name)
            if not (math.isfinite(value) and ok):
                raise EditError(f"{name} must be {expected}, got {value!r}")
        if self.channels is not None:
            object.__setattr__(self, "channels", tuple(self.channels))
            if not self.channels:
                raise EditError("channels: none asked for (leave it out to use every channel)")
        object.__setattr__(self, "band", (float(self.band[0]), float(self.band[1])))

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (for the summary)."""
        return {"keep_damage": self.keep_damage, "window": self.window, "blend": self.blend,
                "min_cut": self.min_cut, "lead": self.lead, "low_damage": self.low_damage,
                "slope": self.slope,
                "band": list(self.band),
                "channels": None if self.channels is None else list(self.channels)}


@dataclass(frozen=True)
class KeptInterval:
    """One stretch of the original kept in the edited target, in samples.

    Attributes
    ----------
    start, stop
        ``[start, stop)`` in the original. Joins cross-fade ``blend / 2`` on each side of a
        boundary between two intervals.
    output_start
        Where the stretch begins in the edited target.
    """

    start: int
    stop: int
    output_start: int


@dataclass(frozen=True)
class Join:
    """One join: where it cut and how smooth it is.

    Attributes
    ----------
    exit, entry
        Original samples where the edited signal leaves the stretch before and enters the one
        after (the centres of the two cross-faded pieces); ``entry - exit`` samples are cut.
    output
        Centre of the cross-fade in the edited target.
    step_ratio
        Largest sample-to-sample change in the join, over the original's largest on the same
        channel (worst channel); at most 1 means no step.
    second_difference_ratio
        The same for the second difference.
    state_mismatch
        RMS over channels of the difference of the band-limited velocity and displacement on
        both sides, each in units of its own RMS over the target.
    """

    exit: int
    entry: int
    output: int
    step_ratio: float
    second_difference_ratio: float
    state_mismatch: float


@dataclass(frozen=True)
class LimitCheck:
    """The rig's limits on the drives of the original and of the edited target.

    Attributes
    ----------
    model
        Name of the model the targets were inverted with.
    original_usage, edited_usage
        Peak ``|x| / limit`` over channels for ``stroke``, ``velocity`` and ``acceleration``.
    violations
        What the edited target's drive leaves (empty when within the limits).
    """

    model: str
    original_usage: dict[str, float]
    edited_usage: dict[str, float]
    violations: tuple[str, ...] = ()


@dataclass(frozen=True)
class EditResult:
    """A target edited for damage, and everything measured on it.

    Attributes
    ----------
    edited
        The edited target (every channel of the original, same units and rate); the original
        itself, unchanged, when nothing could be cut.
    changed
        False when the target is left as it is (:attr:`note` says why).
    note
        One sentence on what was done.
    settings
        The settings used.
    channels
        The channels whose damage was kept (measured below).
    original_duration
        Length of the original in s.
    intervals, joins
        Where it cut.
    damage_kept
        Per channel, pseudo-damage of the edited over the original's, both band-limited and
        counted on the whole signal (joins included).
    rms_ratio
        Per channel, band-limited RMS of the edited over the original's.
    psd_frequencies, psd_change_db
        Log-spaced frequencies in the band (Hz) and, per channel, ``10 log10`` of the edited
        target's PSD over the original's there.
    rounds
        Selection rounds made (each measured on the edited signal).
    limits
        The limit check, when a model was given.
    envelope
        Per channel, a min/max envelope ``(time, value)`` of the original (for plots).
    """

    edited: TimeHistory
    changed: bool
    note: str
    settings: EditSettings
    channels: tuple[str, ...]
    original_duration: float
    intervals: tuple[KeptInterval, ...]
    joins: tuple[Join, ...]
    damage_kept: dict[str, float]
    rms_ratio: dict[str, float]
    psd_frequencies: FloatArray
    psd_change_db: dict[str, FloatArray]
    rounds: int
    limits: LimitCheck | None = None
    envelope: dict[str, tuple[FloatArray, FloatArray]] = field(default_factory=dict)

    @property
    def kept_fraction(self) -> float:
        """Edited length over original length."""
        return self.edited.duration / self.original_duration

    def summary(self) -> dict[str, Any]:
        """Everything of the edit as a JSON-ready dict (the ``.edit.json`` summary, without
        the file paths and checksums that :func:`write_edited` adds)."""
        fs = self.edited.fs
        band_psd = {name: _rounded(values) for name, values in self.psd_change_db.items()}
        return {
            "format": SUMMARY_FORMAT, "version": SUMMARY_VERSION,
            "changed": self.changed, "note": self.note,
            "settings": self.settings.as_dict(), "channels": list(self.channels),
            "fs": fs,
            "time": {"original_s": self.original_duration, "kept_s": self.edited.duration,
                     "kept_fraction": self.kept_fraction},
            "damage_kept": dict(self.damage_kept), "rms_ratio": dict(self.rms_ratio),
            "psd_change_db": {
                name: {"min": float(np.min(v)), "median": float(np.median(v)),
                       "max": float(np.max(v))} if v.size else {}
                for name, v in self.psd_change_db.items()},
            "psd_curves": {"frequencies": _rounded(self.psd_frequencies), "channels": band_psd},
            "intervals": [{"start_s": i.start / fs, "stop_s": i.stop / fs,
                           "output_start_s": i.output_start / fs} for i in self.intervals],
            "joins": [{"exit_s": j.exit / fs, "entry_s": j.entry / fs, "output_s": j.output / fs,
                       "step_ratio": j.step_ratio,
                       "second_difference_ratio": j.second_difference_ratio,
                       "state_mismatch": j.state_mismatch} for j in self.joins],
            "limits": _limits_summary(self.limits),
            "rounds": self.rounds,
            "envelope": {name: {"time": _rounded(t), "value": _rounded(v)}
                         for name, (t, v) in self.envelope.items()},
        }


def _rounded(values: FloatArray) -> list[float]:
    """Six significant digits: the summary is for reading and plotting, and stays small."""
    return [float(f"{v:.6g}") for v in np.asarray(values, dtype=np.float64)]


def _limits_summary(limits: LimitCheck | None) -> dict[str, Any]:
    if limits is None:
        return {"checked": False,
                "note": "no model given: the rig's limits were not checked"}
    return {"checked": True, "model": limits.model, "within": not limits.violations,
            "original_usage": limits.original_usage, "edited_usage": limits.edited_usage,
            "violations": list(limits.violations)}


# -- the edit ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Geometry:
    """Sample counts of the settings at one sample rate."""

    window: int
    half_blend: int
    min_cut: int
    lead: int
    search: int
    grid: int  # the join instants lie on multiples of this
    block: int  # windows in the shortest cut
    fs: float

    @classmethod
    def of(cls, settings: EditSettings, fs: float) -> _Geometry:
        window = max(1, round(settings.window * fs))
        half_blend = max(1, round(settings.blend * fs / 2))
        min_cut = max(round(settings.min_cut * fs), 4 * half_blend)
        search = max(half_blend, window // 2)
        grid = max(1, min(half_blend, search // _JOIN_CANDIDATES))
        block = -(-min_cut // window)
        return cls(window, half_blend, min_cut, round(settings.lead * fs), search, grid, block,
                   fs)


def edit_target(target: TimeHistory, settings: EditSettings | None = None, *,
                model: RigModel | None = None, taper: float = 1.0,
                on_progress: Callable[[str], None] | None = None) -> EditResult:
    """Cut the low-damage stretches out of a target, at the same instants on every channel.

    Parameters
    ----------
    target
        The target, any units (damage ratios do not depend on them).
    settings
        How to edit; defaults as :class:`EditSettings`.
    model
        When given, the original and the edited target are inverted with it (their channels
        renamed, converted to SI and resampled as ``session start`` does) and the edited
        target's drive is checked against the rig's limits.
    taper
        Fades (s) of that inversion, as ``session start --taper``.
    on_progress
        Called with one line per selection round.

    Returns
    -------
    EditResult
        The edited target and what was measured on it.

    Raises
    ------
    EditError
        If a selected channel is missing or has no content in the band, or the target is
        shorter than two windows.
    InputError
        If the band does not fit the sample rate.
    DriveLimitError
        If the drive of the edited target leaves the rig's limits (the message says whether
        the original's does too).
    """
    settings = settings or EditSettings()
    report = on_progress or (lambda line: None)
    fs = target.fs
    geometry = _Geometry.of(settings, fs)
    if target.n_samples < 2 * geometry.window:
        raise EditError(
            f"the target is {target.duration:g} s long: editing needs at least two windows "
            f"of {settings.window:g} s"
        )
    channels, limited = _selected_channels(target, settings)
    window_damage = pseudo_damage_by_window(limited, geometry.window, settings.slope)
    original_damage = window_damage.sum(axis=1)  # the whole signal's damage (one count)
    shares = window_damage / original_damage[:, np.newaxis]
    states = _join_states(limited, fs, geometry.grid, settings.band)

    rows = [target.index(c) for c in channels]
    cut, rounds = _best_cut(target.values, rows, limited, original_damage, shares, states,
                            geometry, settings, report)
    if cut is None:
        edited, edited_limited = target.values, limited
        damage_kept = np.ones(len(channels))
        intervals: tuple[KeptInterval, ...] = (KeptInterval(0, target.n_samples, 0),)
        joins: list[Join] = []
        note = (f"no low-damage stretch of {settings.min_cut:g} s or more" if rounds <= 1
                else f"no cut keeps {settings.keep_damage:g} of every channel's damage") \
            + ": the target is left as it is"
    else:
        edited, edited_limited, intervals = cut.edited, cut.edited_limited, cut.intervals
        damage_kept = cut.damage_kept
        joins = _measured_joins(target.values, edited, intervals, cut.exits_entries, states,
                                geometry)
        note = (f"kept {edited.shape[1] / fs:.6g} s of {target.duration:.6g} s in "
                f"{len(intervals)} stretches; every selected channel keeps at least "
                f"{settings.keep_damage:g} of its damage")
    changed = cut is not None
    edited_history = target.with_values(edited)
    rms_ratio = rms(edited_limited) / rms(limited)
    frequencies, psd_change = _psd_change(limited, edited_limited, fs, settings.band)
    limits = None if model is None else _check_limits(target, edited_history, model,
                                                      settings.band, taper)
    return EditResult(
        edited=edited_history, changed=changed, note=note, settings=settings,
        channels=channels, original_duration=target.duration, intervals=tuple(intervals),
        joins=tuple(joins),
        damage_kept={c: float(d) for c, d in zip(channels, damage_kept, strict=True)},
        rms_ratio={c: float(r) for c, r in zip(channels, rms_ratio, strict=True)},
        psd_frequencies=frequencies,
        psd_change_db=dict(zip(channels, psd_change, strict=True)),
        rounds=rounds, limits=limits, envelope=_envelope(target, channels),
    )


@dataclass(frozen=True)
class _Cut:
    """One candidate edit whose damage was measured on the edited signal."""

    intervals: tuple[KeptInterval, ...]
    exits_entries: list[tuple[int, int]]
    edited: FloatArray
    edited_limited: FloatArray
    damage_kept: FloatArray


def _best_cut(values: FloatArray, rows: Sequence[int], limited: FloatArray,
              original_damage: FloatArray, shares: FloatArray, states: FloatArray,
              geometry: _Geometry, settings: EditSettings,
              report: Callable[[str], None]) -> tuple[_Cut | None, int]:
    """The shortest edit found whose measured damage keeps the asked share on every channel
    (None if there is none), and the rounds it took.

    Each round selects by the window shares each channel must keep, joins, and measures. A
    channel short of the asked share asks for more in the next round (cuts break the cycles
    that spanned them); when every channel has a surplus, all ask for less, so that the
    damage kept ends near the asked share instead of far above it.
    """
    keep = settings.keep_damage
    n_samples = values.shape[1]
    needed = np.full(len(rows), keep)
    best: _Cut | None = None
    tried: set[bytes] = set()
    rounds = 0
    for rounds in range(1, _MAX_ROUNDS + 1):
        removed, held_back = _removed_windows(shares, needed, geometry.block,
                                              settings.low_damage)
        runs = _kept_runs(~removed, geometry, n_samples)
        if runs == [(0, n_samples)] or removed.tobytes() in tried:
            break  # nothing to cut, or the shares asked for lead back to a cut already tried
        tried.add(removed.tobytes())
        intervals, exits_entries = _place_joins(runs, states, geometry)
        length = sum(i.stop - i.start for i in intervals)
        # Estimated first on the band-limited signals spliced the same way (no filtering);
        # measured on the edited signal itself, band-limited anew, where the estimate passes.
        ratio = pseudo_damage(_spliced(limited, intervals, geometry.half_blend),
                              settings.slope) / original_damage
        how = "estimated"
        if (ratio >= keep).all():
            edited = _spliced(values, intervals, geometry.half_blend)
            edited_limited = band_limit(edited[rows], geometry.fs, settings.band)
            ratio = pseudo_damage(edited_limited, settings.slope) / original_damage
            how = "measured"
        report(f"round {rounds}: {length / geometry.fs:.6g} s of {n_samples / geometry.fs:.6g}"
               f" s kept, damage kept {ratio.min():.4f} to {ratio.max():.4f} ({how})")
        short = ratio < keep
        if short.any():
            needed[short] = np.minimum(1.0, needed[short] + 1.5 * (keep - ratio[short]) + 1e-3)
            continue
        if best is None or length < best.edited.shape[1]:
            best = _Cut(intervals, exits_entries, edited, edited_limited, ratio)
        surplus = ratio - keep
        if surplus.min() <= _CLOSE_ENOUGH * (1.0 - keep) or not held_back:
            break  # near the share, or every low-damage block is cut already
        needed = np.maximum(0.0, needed - 0.8 * surplus)
    return best, rounds


def _selected_channels(target: TimeHistory,
                       settings: EditSettings) -> tuple[tuple[str, ...], FloatArray]:
    """The channels whose damage is kept, and their band-limited signals."""
    asked = settings.channels
    if asked is not None:
        missing = [c for c in asked if c not in target.names]
        if missing:
            raise EditError(f"channel(s) {', '.join(missing)} not in the target; it has "
                            f"{', '.join(target.names)}")
        if len(set(asked)) != len(asked):
            raise EditError(f"channels asked for more than once: {', '.join(asked)}")
    names = tuple(asked) if asked is not None else target.names
    # Every channel, in order: no copy of the whole target.
    raw = target.values if names == target.names else \
        target.values[[target.index(c) for c in names]]
    limited = band_limit(raw, target.fs, settings.band)
    silent = rms(limited) <= _SILENT_FRACTION * rms(raw)
    if asked is not None and silent.any():
        raise EditError(
            f"channel(s) {', '.join(np.array(names)[silent])} have no content in the band "
            f"{settings.band} Hz: their damage cannot be kept"
        )
    if silent.all():
        raise EditError(f"no channel of the target has content in the band {settings.band} Hz")
    if silent.any():
        logger.info("left out of the damage count (no content in the band): %s",
                    ", ".join(np.array(names)[silent]))
    return tuple(n for n, s in zip(names, silent, strict=True) if not s), limited[~silent]


def _join_states(limited: FloatArray, fs: float, grid: int,
                 band: tuple[float, float]) -> FloatArray:
    """Velocity and displacement in the band per channel, each over its own RMS, on the join
    grid: shape ``(2 n_channels, ceil(n / grid))``, rows ``v0, d0, v1, d1, ...``.

    The band-limited accelerations are taken on the grid (every ``grid``-th sample: the grid
    rate is about 256 Hz, and what lies above its Nyquist frequency is far outside the band)
    and integrated in the frequency domain inside the band only: outside it, ``1/omega**2``
    would raise the filter's residue and the signal's edges above the content.
    """
    from scipy import fft

    on_grid = limited[:, ::grid]
    frequencies = fft.rfftfreq(on_grid.shape[-1], grid / fs)
    inside = (frequencies >= band[0]) & (frequencies <= band[1])
    integrator = np.zeros(frequencies.size, dtype=np.complex128)
    integrator[inside] = 1.0 / (2j * np.pi * frequencies[inside])
    states = np.empty((2 * on_grid.shape[0], on_grid.shape[-1]))
    for row, signal_1d in enumerate(on_grid):
        velocity_spectrum = fft.rfft(signal_1d) * integrator
        for offset, spectrum in enumerate((velocity_spectrum, velocity_spectrum * integrator)):
            state = fft.irfft(spectrum, on_grid.shape[-1])
            states[2 * row + offset] = state / (rms(state) or 1.0)
    return states


def _removed_windows(shares: FloatArray, needed: FloatArray, block: int,
                     low_damage: float) -> tuple[npt.NDArray[np.bool_], bool]:
    """Windows to cut: blocks of ``block`` consecutive windows (a cut worth a join), the
    least damaging first, as long as every channel keeps its ``needed`` share; and whether
    that share held back a low-damage block (if not, asking for less cuts nothing more).

    Only low-damage blocks are cut: those that do at most ``low_damage`` of the target's
    mean damage per second on every channel (cutting a stretch of average damage saves time
    only in proportion to the damage it loses).

    A block's rank is the largest share of any channel's budget ``1 - needed`` it would use,
    so the ranking weighs every channel; a block overlapping blocks already cut costs only
    its new windows. Hand-written: a greedy knapsack over a few thousand blocks, which no
    library of ours does.
    """
    n_windows = shares.shape[1]
    budget = 1.0 - needed
    removed = np.zeros(n_windows, dtype=bool)
    if n_windows < block or not (budget > 0).all():
        return removed, True
    cumulative = np.concatenate((np.zeros((shares.shape[0], 1)), np.cumsum(shares, axis=1)),
                                axis=1)
    block_cost = cumulative[:, block:] - cumulative[:, :-block]
    rank = np.max(block_cost / budget[:, np.newaxis], axis=0)
    candidate = np.max(block_cost, axis=0) <= low_damage * block / n_windows
    spent = np.zeros_like(budget)
    held_back = False
    for first in np.argsort(rank, kind="stable").tolist():
        if not candidate[first]:
            continue
        new = ~removed[first:first + block]
        if not new.any():
            continue
        cost = shares[:, first:first + block][:, new].sum(axis=1)
        if (spent + cost <= budget).all():
            removed[first:first + block] = True
            spent += cost
        else:
            held_back = True
    return removed, held_back


def _kept_runs(kept: npt.NDArray[np.bool_], geometry: _Geometry,
               n_samples: int) -> list[tuple[int, int]]:
    """Runs of kept samples ``[start, stop)``: kept windows, with the short low-damage runs
    between them filled in and the lead added at both ends."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], kept.astype(np.int8), [0]))))
    starts = np.minimum(edges[0::2] * geometry.window, n_samples)
    stops = np.minimum(edges[1::2] * geometry.window, n_samples)
    runs: list[tuple[int, int]] = []
    for start, stop in zip(starts.tolist(), stops.tolist(), strict=True):
        if runs and start - runs[-1][1] < geometry.min_cut:
            runs[-1] = (runs[-1][0], stop)
        else:
            runs.append((start, stop))
    if not runs:
        return [(0, n_samples)]
    first_start = max(0, runs[0][0] - geometry.lead)
    last_stop = min(n_samples, runs[-1][1] + geometry.lead)
    # A leading or trailing cut needs no join, but one shorter than min_cut is not worth it.
    if first_start < geometry.min_cut:
        first_start = 0
    if n_samples - last_stop < geometry.min_cut:
        last_stop = n_samples
    runs[0] = (first_start, runs[0][1])
    runs[-1] = (runs[-1][0], last_stop)
    return runs


def _place_joins(runs: Sequence[tuple[int, int]], states: FloatArray,
                 geometry: _Geometry) -> tuple[tuple[KeptInterval, ...],
                                               list[tuple[int, int]]]:
    """Choose exit and entry instants in each low-damage run between two kept runs.

    The exit lies in the first part of the cut run, the entry in its last part, each at least
    half a blend inside it (so the cross-fade uses only low-damage signal), chosen on the
    grid where the states on both sides agree best and are nearest zero.
    """
    half, grid = geometry.half_blend, geometry.grid
    bounds = [runs[0][0]]
    exits_entries = []
    for (_, cut_start), (cut_stop, _) in itertools.pairwise(runs):
        span = max(half, min(geometry.search, (cut_stop - cut_start - 2 * half) // 2))
        exits = _grid_points(cut_start + half, cut_start + span, grid)
        entries = _grid_points(cut_stop - span, cut_stop - half, grid)
        exit_states = states[:, exits // grid]
        entry_states = states[:, entries // grid]
        difference = exit_states[:, :, np.newaxis] - entry_states[:, np.newaxis, :]
        cost = (np.sum(difference**2, axis=0)
                + _ZERO_WEIGHT * (np.sum(exit_states**2, axis=0)[:, np.newaxis]
                                  + np.sum(entry_states**2, axis=0)[np.newaxis, :]))
        best_exit, best_entry = np.unravel_index(int(np.argmin(cost)), cost.shape)
        exit_at, entry_at = int(exits[best_exit]), int(entries[best_entry])
        bounds += [exit_at, entry_at]
        exits_entries.append((exit_at, entry_at))
    bounds.append(runs[-1][1])
    intervals = []
    output = 0
    for start, stop in zip(bounds[0::2], bounds[1::2], strict=True):
        intervals.append(KeptInterval(start, stop, output))
        output += stop - start
    return tuple(intervals), exits_entries


def _grid_points(low: int, high: int, grid: int) -> npt.NDArray[np.intp]:
    """Multiples of ``grid`` in ``[low, high]``; if there is none (a cut run barely long
    enough), ``low`` itself, whose state is that of the grid point just below it."""
    points = np.arange(-(-low // grid) * grid, high + 1, grid, dtype=np.intp)
    return points if points.size else np.array([low], dtype=np.intp)


def blend_weights(n_samples: int) -> FloatArray:
    """Raised-cosine cross-fade weights rising from near 0 to near 1 over ``n_samples``,
    symmetric (``w[i] + w[n - 1 - i] == 1``), flat at both ends.

    Parameters
    ----------
    n_samples
        Length of the cross-fade.

    Returns
    -------
    numpy.ndarray
        ``(n_samples,)`` weights of the signal faded in.
    """
    return np.asarray(0.5 * (1.0 - np.cos(np.pi * (np.arange(n_samples) + 0.5) / n_samples)))


def _spliced(values: FloatArray, intervals: Sequence[KeptInterval],
             half_blend: int) -> FloatArray:
    """The kept intervals joined by cross-fades of ``2 half_blend`` samples centred on each
    boundary: the signal leaving one interval fades out while the signal entering the next
    fades in, both taken from around the cut instants."""
    weights = blend_weights(2 * half_blend)
    pieces = []
    last = len(intervals) - 1
    for k, interval in enumerate(intervals):
        start = interval.start + (half_blend if k > 0 else 0)
        stop = interval.stop - (half_blend if k < last else 0)
        pieces.append(values[:, start:stop])
        if k < last:
            entry = intervals[k + 1].start
            leaving = values[:, interval.stop - half_blend:interval.stop + half_blend]
            entering = values[:, entry - half_blend:entry + half_blend]
            pieces.append((1.0 - weights) * leaving + weights * entering)
    return np.concatenate(pieces, axis=1)


def _measured_joins(original: FloatArray, edited: FloatArray,
                    intervals: Sequence[KeptInterval], exits_entries: Sequence[tuple[int, int]],
                    states: FloatArray, geometry: _Geometry) -> list[Join]:
    """How smooth each join came out: its differences against the original's largest."""
    largest_step = np.abs(np.diff(original, axis=1)).max(axis=1)
    largest_second = np.abs(np.diff(original, 2, axis=1)).max(axis=1)
    active = largest_step > 0
    # Two samples beyond the cross-fade on each side, so its entry and exit count too.
    reach = geometry.half_blend + 2
    joins = []
    for interval, (exit_at, entry_at) in zip(intervals[1:], exits_entries, strict=True):
        centre = interval.output_start
        region = edited[:, max(0, centre - reach):centre + reach]
        step = np.abs(np.diff(region, axis=1)).max(axis=1)
        second = np.abs(np.diff(region, 2, axis=1)).max(axis=1)
        mismatch = states[:, exit_at // geometry.grid] - states[:, entry_at // geometry.grid]
        joins.append(Join(
            exit_at, entry_at, centre,
            float(np.max(step[active] / largest_step[active])),
            float(np.max(second[active] / np.maximum(largest_second[active], 1e-300))),
            float(np.sqrt(np.mean(mismatch**2))),
        ))
    return joins


def _psd_change(original: FloatArray, edited: FloatArray, fs: float,
                band: tuple[float, float]) -> tuple[FloatArray, FloatArray]:
    """``10 log10(PSD_edited / PSD_original)`` at log-spaced Welch frequencies in the band.

    From the band-limited signals (the band limit is the same on both, so the ratio inside
    the band is that of the raw signals), taken every ``q``-th sample with ``fs / q`` at least
    four times the upper band edge: what folds back lies beyond twice the edge, where the
    band limit has taken it out, and Welch has ``q`` times less to do.
    """
    step = max(1, int(fs // (4.0 * band[1])))
    rate = fs / step
    segment = max(2, min(round(_PSD_SEGMENT * rate), -(-edited.shape[-1] // step)))
    spectra = [psd(TimeHistory(values[:, ::step], rate, tuple(map(str, range(len(values))))),
                   nperseg=segment) for values in (original, edited)]
    frequencies = spectra[0][0]
    inside = np.flatnonzero((frequencies >= band[0]) & (frequencies <= band[1]))
    if inside.size > _PSD_POINTS:
        wanted = np.geomspace(frequencies[inside[0]], frequencies[inside[-1]], _PSD_POINTS)
        inside = np.unique(inside[np.searchsorted(frequencies[inside], wanted).clip(
            0, inside.size - 1)])
    with np.errstate(divide="ignore", invalid="ignore"):
        change = 10.0 * np.log10(spectra[1][1][:, inside] / spectra[0][1][:, inside])
    return frequencies[inside], np.asarray(np.nan_to_num(change, nan=0.0, posinf=0.0,
                                                         neginf=0.0))


def _envelope(target: TimeHistory,
              channels: Sequence[str]) -> dict[str, tuple[FloatArray, FloatArray]]:
    from rigdrive.report import peak_decimate

    time = target.time
    return {c: peak_decimate(time, target.channel(c), _ENVELOPE_POINTS) for c in channels}


def _check_limits(original: TimeHistory, edited: TimeHistory, model: RigModel,
                  band: tuple[float, float], taper: float) -> LimitCheck:
    """Invert both targets as ``session start`` would and compare their limit usage."""
    from rig_models import CONTROL_CHANNELS
    from rigdrive.inverse import InversionSettings, Inverter, limit_usage
    from rigdrive.preprocess import prepare_field_data

    inverter = Inverter(model, InversionSettings(band, taper))
    usage = []
    violations: tuple[str, ...] = ()
    for history in (original, edited):
        prepared, _ = prepare_field_data(history, fs=model.rig.sample_rate,
                                         required=CONTROL_CHANNELS)
        result = inverter.invert(prepared)
        usage.append({q: float(u.max()) for q, u in limit_usage(result.drive, model).items()})
        violations = tuple(str(v) for v in result.violations)
    check = LimitCheck(model.name, usage[0], usage[1], violations)
    if violations:
        original_within = all(u <= 1.0 for u in usage[0].values())
        raise DriveLimitError(
            "the edited target's drive leaves the rig's limits ("
            + ("the original's does not" if original_within else "so does the original's")
            + "): " + "; ".join(violations)
        )
    return check


# -- files ------------------------------------------------------------------------------------

def summary_path(path: str | os.PathLike[str]) -> Path:
    """The editing summary beside a target: ``SHORT.rsp`` -> ``SHORT.rsp.edit.json``.

    Parameters
    ----------
    path
        The short target.
    """
    target = Path(path)
    return target.with_name(target.name + SUMMARY_SUFFIX)


def intervals_path(path: str | os.PathLike[str]) -> Path:
    """The kept-intervals CSV beside a target: ``SHORT.rsp`` -> ``SHORT.rsp.kept.csv``.

    Parameters
    ----------
    path
        The short target.
    """
    target = Path(path)
    return target.with_name(target.name + INTERVALS_SUFFIX)


def intervals_csv(result: EditResult) -> str:
    """The kept intervals as CSV text: one row per stretch, times in s.

    Parameters
    ----------
    result
        An edit.

    Returns
    -------
    str
        Header ``stretch,start [s],stop [s],duration [s],output start [s],output stop [s]``.
    """
    fs = result.edited.fs
    lines = ["stretch,start [s],stop [s],duration [s],output start [s],output stop [s]"]
    for number, interval in enumerate(result.intervals, start=1):
        length = interval.stop - interval.start
        lines.append(f"{number},{interval.start / fs:.6f},{interval.stop / fs:.6f},"
                     f"{length / fs:.6f},{interval.output_start / fs:.6f},"
                     f"{(interval.output_start + length) / fs:.6f}")
    return "\n".join(lines) + "\n"


def check_output(source: str | os.PathLike[str] | None, output: str | os.PathLike[str],
                 inputs: Sequence[str | os.PathLike[str] | None] = ()) -> None:
    """Check, before the edit, the files it writes: the short target, its kept intervals and
    its summary can be written, overwrite neither the source nor another input, and do not go
    into a session folder (:func:`rigdrive.guards.check_output`).

    Parameters
    ----------
    source
        The original target (None: not known).
    output
        The short target to write.
    inputs
        Other files the command reads (channel map, model file).

    Raises
    ------
    InputError
        Naming the file: ``output`` is an input, no writer handles its extension, or a file
        cannot be written there.
    """
    from rigdrive.guards import check_output as check_file

    target = Path(output)
    read = [source, *inputs]
    check_file(target, read, what="the edited target", extensions=drivefiles.WRITERS)
    for companion in (intervals_path(target), summary_path(target)):
        check_file(companion, read, what="the edit summary")


def write_edited(result: EditResult, path: str | os.PathLike[str], *,
                 source: str | os.PathLike[str] | None = None,
                 **write_options: Any) -> dict[str, Any]:
    """Write the edited target, its kept intervals and its summary, each atomically.

    The summary is written last and holds the sha256 of the target it describes, so a crash
    half-way never leaves a summary that describes another file (a summary already beside
    ``path`` is removed first).

    Parameters
    ----------
    result
        The edit.
    path
        The short target; the format by extension (``drivefiles.write``).
    source
        The original file (its path and sha256 go into the summary). It is never written to.
    **write_options
        Passed to ``drivefiles.write``.

    Returns
    -------
    dict
        The summary as written.

    Raises
    ------
    InputError
        If ``path`` is the source file or its format cannot be written (:func:`check_output`).
    """
    from rigdrive.session import sha256

    target = Path(path)
    source_path = Path(source) if source is not None else None
    check_output(source_path, target)
    writer = drivefiles.WRITERS[target.suffix.lower()]
    # The old summary goes only once the new target is complete (the writer is called on the
    # temporary file rather than through drivefiles.write to order the two).
    with atomic_path(target) as temporary:
        writer(result.edited, temporary, **write_options)
        summary_path(target).unlink(missing_ok=True)
    csv_path = intervals_path(target)
    with atomic_path(csv_path) as temporary:
        temporary.write_text(intervals_csv(result), encoding="utf-8")
    summary = result.summary()
    summary["created"] = datetime.now(UTC).isoformat(timespec="seconds")
    summary["source"] = None if source_path is None else {
        "path": str(source_path), "sha256": sha256(source_path)}
    summary["output"] = {"path": target.name, "sha256": sha256(target),
                         "samples": result.edited.n_samples}
    summary["intervals_csv"] = csv_path.name
    with atomic_path(summary_path(target)) as temporary:
        temporary.write_text(json.dumps(summary) + "\n", encoding="utf-8")
    return summary


def load_edit_summary(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The editing summary of a target, when the target came from ``rigdrive edit``.

    Parameters
    ----------
    path
        A target file.

    Returns
    -------
    dict or None
        The summary (see :meth:`EditResult.summary`, plus ``source``, ``output``,
        ``created``, ``intervals_csv``); None when the target has no summary beside it.

    Raises
    ------
    EditSummaryError
        If the summary is unreadable or not an editing summary, or the target differs from
        the file the summary describes (changed since it was edited).
    """
    from rigdrive.session import sha256

    target = Path(path)
    sidecar = summary_path(target)
    if not sidecar.is_file():
        return None
    try:
        summary = json.loads(sidecar.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise EditSummaryError(f"{sidecar}: unreadable editing summary ({exc})") from None
    if not isinstance(summary, dict) or summary.get("format") != SUMMARY_FORMAT:
        raise EditSummaryError(f"{sidecar}: not a rigdrive editing summary")
    if summary.get("version") != SUMMARY_VERSION:
        raise EditSummaryError(f"{sidecar}: editing summary version {summary.get('version')!r},"
                               f" this rigdrive reads version {SUMMARY_VERSION}")
    recorded = (summary.get("output") or {}).get("sha256")
    if recorded != sha256(target):
        raise EditSummaryError(
            f"{sidecar}: describes another file than {target} (its sha256 differs: the target "
            "changed after editing); edit again or remove the summary"
        )
    return summary
