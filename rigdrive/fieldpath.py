"""Field paths: the road under a tractor's wheels, identified from its hub accelerations.

The steps of Fuchs et al. 2025, sections 2.2-2.3 (their Fig. 7), with the field model of
:func:`rigdrive.rigs.field_model` (the tractor without bars and actuators):

1. **Wheel centre paths.** From a target, the inverse of the field model
   (:class:`rigdrive.inverse.Inverter`, eqs. 2.6-2.12): the "pan" it finds under each tyre
   spring is the centre path of a rigid wheel, less its radius. From a session, the pans of
   its best run: the rig reproduced the field there, so they are the paths as this tractor's
   tyres felt them on the rig (the rig's lateral bars included: for another tractor on such
   a rig that is what its pans need; as a field path it is off by what the bars change).
2. **Road points** (eqs. 2.16-2.20): each path sample offset by the radius, perpendicular to
   the path, along the distance ``x = v t`` (front wheels at 0 at the first sample, the rear
   ones a wheelbase behind).
3. **Longitudinal correction** (eqs. 2.21-2.22) by ``F_long / k_long``, when longitudinal
   forces and stiffness are given.
4. **Sorting by x and peak elimination**: where the path curves more sharply than the wheel
   the offset points overlap; sorted, they leave spikes, removed by keeping from each kept
   point the first later one reached within :data:`DEFAULT_MAX_GRADIENT`. Between the
   points the road is the straight line, capped by the highest road the wheel's path allows
   (:func:`~rigdrive.tracks.disc_erosion`): across a dip the disc bridged, the line would
   rise into it.
5. **Tracks**: a front and a rear wheel whose lateral positions agree within
   :data:`~rigdrive.tracks.TRACK_TOLERANCE` roll on one track, and their two estimates are
   fused: brought to one level in the waves longer than the band (which neither knows),
   then averaged with weights that fall where the source fades and where a wheel's points
   spread apart (a dip it did not touch, which a smaller wheel may have), and kept below
   both wheels' caps.

Then the **virtual iteration** (their Fig. 8): the model rolls over the road in the field
simulator, the error against the source's accelerations is inverted and added to the paths,
and the road is made again, with the stop rule and verdict of drive iteration
(:class:`rigdrive.iteration.DriveIteration` on the field model, the paper's operator). The
road is not unique (their Fig. 14): what is reported is how close the accelerations came,
never how close the geometry is. The first and last seconds of a road are faded with its
source and the least reliable.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

import drivefiles
from drivefiles import TimeHistory, atomic_path
from rig_models import (
    ACCELERATION_CHANNELS,
    CONTROL_CHANNELS,
    DRIVE_CHANNELS,
    LENGTH_UNIT,
    PAN_CHANNELS,
    WHEELS,
    RigModel,
)
from rigdrive.errors import InputError, SessionError
from rigdrive.filter_design import butterworth_sections
from rigdrive.inverse import (
    InversionSettings,
    Inverter,
    cosine_taper,
    predicted_pan,
)
from rigdrive.iteration import IterationRecord, IterationSettings, StepResult, run_iteration
from rigdrive.metrics import ChannelMetrics
from rigdrive.rigs import (
    FieldSimulator,
    RigBackend,
    field_model,
    wheel_offsets,
    wheel_radii,
)
from rigdrive.tracks import TRACK_TOLERANCE, Road, disc_erosion

if TYPE_CHECKING:
    from rigdrive.session import Session

__all__ = [
    "DEFAULT_MAX_GRADIENT", "ROAD_FORMAT", "LongitudinalForces", "ProfileResult",
    "ProfileSettings", "RoadGeometry", "VirtualField", "check_road_output", "eliminate_peaks",
    "iterate_road", "profile_from_session", "profile_from_target", "read_road", "road_points",
    "session_paths", "sidecar_path", "write_road",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Steepest road slope (dz/dx) the peak elimination keeps: 45 degrees. The merry-go-round's
#: obstacles rise at up to about 0.6, field roads rarely steeper than 1; the spikes that
#: sorting leaves behind are far steeper.
DEFAULT_MAX_GRADIENT = 1.0

ROAD_FORMAT = "rigdrive-road"
_SIDE = {"L": "left", "R": "right"}
_FUSION_FLOOR = 1e-3  # weight of the faded ends of a path, so that one estimate always counts


@dataclass(frozen=True)
class ProfileSettings:
    """How a field path is identified and iterated.

    Parameters
    ----------
    band, taper
        Control band (Hz) and fades (s) of the inverse, as
        :class:`~rigdrive.inverse.InversionSettings`.
    max_gradient
        Peak elimination: the steepest slope kept between road points.
    step
        Grid step of the road, m; ``None``: the distance per source sample, rounded down to
        1, 2 or 5 times a power of ten.
    max_iterations
        Field simulations of the virtual iteration at most (1: evaluate the identified road
        only).
    gain, rms_tolerance, damage_band, basquin_slope
        As :class:`~rigdrive.iteration.IterationSettings` (the paper's operator: its gain).
    """

    band: tuple[float, float] = (0.5, 50.0)
    taper: float = 1.0
    max_gradient: float = DEFAULT_MAX_GRADIENT
    step: float | None = None
    max_iterations: int = 1
    gain: float | None = None
    rms_tolerance: float = 0.05
    damage_band: tuple[float, float] = (0.8, 1.25)
    basquin_slope: float = 5.0

    def __post_init__(self) -> None:
        if not self.max_gradient > 0:
            raise InputError(f"max_gradient must be positive, got {self.max_gradient!r}")
        if self.step is not None and not self.step > 0:
            raise InputError(f"road step must be positive, got {self.step!r} m")
        _ = self.iteration  # validates the rest

    @property
    def inversion(self) -> InversionSettings:
        """Band and fades of the inverse."""
        return InversionSettings(self.band, self.taper)

    @property
    def iteration(self) -> IterationSettings:
        """The drive-iteration settings the virtual iteration runs with."""
        return IterationSettings(
            method="model", gain=self.gain, max_iterations=self.max_iterations,
            rms_tolerance=self.rms_tolerance, damage_band=self.damage_band,
            basquin_slope=self.basquin_slope, band=self.band, taper=self.taper,
        )


@dataclass(frozen=True)
class LongitudinalForces:
    """Longitudinal tyre forces and stiffness for eqs. 2.21-2.22.

    Parameters
    ----------
    forces
        ``(4, n)`` longitudinal force per wheel (N, FL FR RL RR), on the source's time base.
    stiffness
        Longitudinal tyre stiffness per wheel, N/m.
    """

    forces: FloatArray
    stiffness: Mapping[str, float]

    def shift(self, n_samples: int) -> FloatArray:
        """Contact point shift ``c = F_long / k_long`` (4, n), m.

        Parameters
        ----------
        n_samples
            Length of the source the forces must cover.

        Raises
        ------
        InputError
            If the forces do not cover the source or a stiffness is not positive.
        """
        forces = np.asarray(self.forces, dtype=np.float64)
        if forces.shape != (len(WHEELS), n_samples):
            raise InputError(f"longitudinal forces must be (4, {n_samples}) for FL FR RL RR, "
                             f"got {forces.shape}")
        stiffness = np.array([float(self.stiffness.get(w, 0.0)) for w in WHEELS])
        if not np.all(stiffness > 0):
            raise InputError(f"longitudinal stiffness must be positive for every wheel, got "
                             f"{dict(self.stiffness)}")
        shifted: FloatArray = forces / stiffness[:, None]
        return shifted


def _nice_step(distance: float) -> float:
    """The largest 1, 2 or 5 times a power of ten not above ``distance``."""
    decade = 10.0 ** math.floor(math.log10(distance))
    for factor in (5.0, 2.0, 1.0):
        if factor * decade <= distance * (1 + 1e-9):
            return factor * decade
    return decade


# -- steps 2-5: road points, sorting, peaks, tracks ------------------------------------------

def road_points(path: npt.ArrayLike, centre_x: npt.ArrayLike, radius: float) -> FloatArray:
    """Road points under a wheel centre path, Fuchs et al. 2025 eqs. 2.16-2.20.

    Parameters
    ----------
    path
        Height of the wheel centre less its radius (n,), m (0 on a level road).
    centre_x
        Position of the wheel centre along the track (n,), m, increasing.
    radius
        Wheel radius, m.

    Returns
    -------
    numpy.ndarray
        ``(2, n)``: x and z of the contact point, the centre offset by the radius
        perpendicular to the path (towards the road).
    """
    height = np.asarray(path, dtype=np.float64)
    x = np.asarray(centre_x, dtype=np.float64)
    gradient = np.gradient(height, x)  # eq. 2.16
    length = np.sqrt(1.0 + gradient**2)  # |(1, g)|, eq. 2.17
    # (g, -1) r / |(1, g)| from the centre (eqs. 2.18-2.19), plus the radius in z (eq. 2.20).
    return np.vstack([x + radius * gradient / length, height + radius - radius / length])


def eliminate_peaks(x: npt.ArrayLike, z: npt.ArrayLike,
                    max_gradient: float = DEFAULT_MAX_GRADIENT) -> BoolArray:
    """Which sorted road points survive the peak elimination (Fuchs et al. 2025, section 2.3).

    From the first point on, the next point kept is the first one further along whose
    connecting line to the current one is no steeper than ``max_gradient``.

    Parameters
    ----------
    x, z
        Road points sorted by ``x`` (n,), m.
    max_gradient
        Steepest slope kept.

    Returns
    -------
    numpy.ndarray
        (n,) bool, True for the points kept.
    """
    xs = np.asarray(x, dtype=np.float64)
    zs = np.asarray(z, dtype=np.float64)
    keep = np.ones(xs.size, dtype=bool)
    rise = np.abs(np.diff(zs))
    # Where consecutive points are within the gradient the search stops at the next point:
    # only the violations need a search (a loop over them, not over every point).
    violations = np.flatnonzero(rise > max_gradient * np.diff(xs))
    resume = 0
    for current in violations:
        if current < resume:
            continue  # removed already, or the search from an earlier point passed it
        following = _first_within(xs, zs, int(current), max_gradient)
        keep[current + 1:following] = False
        resume = following
        if following >= xs.size:
            break
    return keep


def _first_within(x: FloatArray, z: FloatArray, current: int, max_gradient: float) -> int:
    """First index after ``current`` reached from it within the gradient (n if none)."""
    width = 64
    start = current + 1
    while start < x.size:
        stop = min(x.size, start + width)
        ok = np.abs(z[start:stop] - z[current]) <= max_gradient * (x[start:stop] - x[current])
        if ok.any():
            return start + int(np.argmax(ok))
        start, width = stop, 2 * width
    return x.size


@dataclass(frozen=True)
class _WheelEstimate:
    """One wheel's road estimate on the road's grid, and how much it counts where."""

    height: FloatArray
    ceiling: FloatArray  # the highest road under the wheel's path (inf where it did not reach)
    weight: FloatArray  # 0 where the wheel did not reach
    removed: int  # road points taken out by the peak elimination


def _wheel_points(path: FloatArray, centre_x: FloatArray, radius: float,
                  shift: FloatArray | None, max_gradient: float
                  ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.intp], int]:
    """Steps 2-4 for one wheel: road points, shifted, sorted, peaks eliminated.

    Returns x and z of the points kept, their sample numbers and how many were removed.
    """
    points = road_points(path, centre_x, radius)
    if shift is not None:
        points[0] += shift  # eq. 2.22
    order = np.argsort(points[0], kind="stable")
    keep = eliminate_peaks(points[0, order], points[1, order], max_gradient)
    kept = order[keep]
    return points[0, kept], points[1, kept], kept, int(keep.size - keep.sum())


def _wheel_estimate(points: tuple[FloatArray, FloatArray, npt.NDArray[np.intp], int],
                    path: FloatArray, centre_x: FloatArray, radius: float, weight: FloatArray,
                    grid: FloatArray, spacing: float) -> _WheelEstimate:
    """One wheel's road on the grid from its points (steps 2-4), below what its path allows.

    Between two road points the grid takes the straight line; where the disc bridged a dip
    that line rises into the disc, so the road is capped by :func:`disc_erosion` of the path
    (the highest road under it). Where the points spread apart the disc did not touch the road
    in between: those stretches weigh ``(spacing / gap)^2`` in the fusion.
    """
    x, z, samples, removed = points
    order = np.argsort(centre_x, kind="stable")
    ceiling = disc_erosion(np.interp(grid, centre_x[order], path[order]), grid[1] - grid[0],
                           radius)
    height = np.minimum(np.interp(grid, x, z), ceiling)
    right = np.clip(np.searchsorted(x, grid), 1, x.size - 1)
    gap = x[right] - x[right - 1]
    touched = np.minimum(1.0, spacing / np.maximum(gap, 1e-12)) ** 2
    inside = (grid >= x[0]) & (grid <= x[-1])
    return _WheelEstimate(height, np.where(inside, ceiling, np.inf),
                          np.interp(grid, x, weight[samples]) * touched * inside, removed)


@dataclass(frozen=True)
class RoadGeometry:
    """What turns wheel centre paths into a road: the tractor, speed and settings.

    Parameters
    ----------
    model
        The tractor the paths belong to (wheel positions and radii).
    speed
        Forward speed, m/s.
    fs
        Sample rate of the paths, Hz.
    settings
        Fades, peak elimination, grid step.
    longitudinal
        Longitudinal forces and stiffness (eqs. 2.21-2.22), if known.

    Raises
    ------
    rig_models.ModelFileError
        If a wheel of ``model`` has no radius.
    InputError
        If the speed is not positive.
    """

    model: RigModel
    speed: float
    fs: float
    settings: ProfileSettings = field(default_factory=ProfileSettings)
    longitudinal: LongitudinalForces | None = None

    def __post_init__(self) -> None:
        wheel_radii(self.model)
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise InputError(f"speed must be positive, got {self.speed!r} m/s")

    @property
    def step(self) -> float:
        """Grid step of the road, m."""
        return self.settings.step or _nice_step(self.speed / self.fs)

    def tracks(self) -> list[tuple[str, float, tuple[str, ...]]]:
        """``(name, y, wheels)`` of every track: one per side where front and rear agree
        within :data:`~rigdrive.tracks.TRACK_TOLERANCE`, else one per wheel."""
        tracks: list[tuple[str, float, tuple[str, ...]]] = []
        for side in ("L", "R"):
            front, rear = self.model.wheels[f"F{side}"], self.model.wheels[f"R{side}"]
            if abs(front.position[1] - rear.position[1]) <= TRACK_TOLERANCE:
                tracks.append((_SIDE[side], 0.5 * (front.position[1] + rear.position[1]),
                               (f"F{side}", f"R{side}")))
            else:
                tracks.append((f"front_{_SIDE[side]}", front.position[1], (f"F{side}",)))
                tracks.append((f"rear_{_SIDE[side]}", rear.position[1], (f"R{side}",)))
        return tracks

    def road(self, paths: npt.ArrayLike, source: str = "") -> tuple[Road, list[str]]:
        """Steps 2-5: the road under four wheel centre paths.

        Parameters
        ----------
        paths
            ``(4, n)`` wheel centre height less the radius, m, FL FR RL RR, at :attr:`fs`.
        source
            Where the paths came from (kept in the road's ``meta``).

        Returns
        -------
        Road, list of str
            The road (``meta``: speed, radii, tracks, source, notes) and notes on what was
            done.
        """
        values = np.asarray(paths, dtype=np.float64)
        if values.ndim != 2 or values.shape[0] != len(WHEELS) or values.shape[1] < 2:
            raise InputError(f"wheel paths must be (4, n >= 2) for FL FR RL RR, got "
                             f"{values.shape}")
        n = values.shape[1]
        radii = wheel_radii(self.model)
        offsets = wheel_offsets(self.model)
        travelled: FloatArray = self.speed * np.arange(n, dtype=np.float64) / self.fs
        weight = cosine_taper(n, self.fs, self.settings.taper) + _FUSION_FLOOR
        shift = self.longitudinal.shift(n) if self.longitudinal is not None else None
        notes = []
        if shift is None:
            notes.append("longitudinal correction (eqs. 2.21-2.22) skipped: no longitudinal "
                         "forces and stiffness given")
        centres = {w: travelled + offsets[w] + (0.0 if shift is None else shift[i])
                   for i, w in enumerate(WHEELS)}  # the shift moves the whole disc (eq. 2.22)
        points = {w: _wheel_points(values[i], travelled + offsets[w], radii[w],
                                   None if shift is None else shift[i],
                                   self.settings.max_gradient)
                  for i, w in enumerate(WHEELS)}
        step = self.step
        first = math.floor(min(p[0][0] for p in points.values()) / step)
        last = math.floor(max(p[0][-1] for p in points.values()) / step + 1e-9)
        grid = step * np.arange(first, last + 1, dtype=np.float64)
        spacing = 2 * self.speed / self.fs
        estimates = {w: _wheel_estimate(points[w], values[i], centres[w], radii[w], weight, grid,
                                        spacing)
                     for i, w in enumerate(WHEELS)}
        removed = sum(e.removed for e in estimates.values())
        notes.append(f"peak elimination (gradient {self.settings.max_gradient:g}) removed "
                     f"{removed} of {n * len(WHEELS)} road points")
        names, positions, rows, members = [], [], [], {}
        for name, y, wheels in self.tracks():
            names.append(name)
            positions.append(y)
            rows.append(_fused([estimates[w] for w in wheels], grid,
                               self.speed / self.settings.band[0]))
            members[name] = {"y": y, "wheels": list(wheels)}
            if len(wheels) == 2:
                notes.append(f"track {name!r} (y = {y:+.3f} m): the {wheels[0]} and {wheels[1]} "
                             "estimates fused")
            else:
                notes.append(f"track {name!r} (y = {y:+.3f} m) from {wheels[0]} alone: front "
                             f"and rear differ by more than {TRACK_TOLERANCE:g} m laterally")
        meta = {
            "format": ROAD_FORMAT, "version": 1, "source": source, "model": self.model.name,
            "speed": self.speed, "speed_kmh": round(3.6 * self.speed, 9), "radius": radii,
            "wheel_x": offsets, "tracks": members, "notes": notes,
            "x_origin": "front wheels at the source's first sample; rear wheels start at "
                        "minus the wheelbase",
        }
        return Road(float(grid[0]), step, np.vstack(rows), tuple(names), tuple(positions),
                    meta), notes


def _fused(estimates: Sequence[_WheelEstimate], grid: FloatArray,
           longest: float) -> FloatArray:
    """One track from the estimates of the wheels on it: the weighted mean where they
    overlap, each alone where it alone reaches, the nearest end value beyond them all.

    Waves longer than ``longest`` (m; below the control band at the speed) are not identified:
    two estimates are first brought to their common long-wave level, measured where both
    wheels touched the road, so that they differ only where they know different things.
    """
    heights = [e.height for e in estimates]
    ceilings = [e.ceiling for e in estimates]
    weights = [e.weight for e in estimates]
    if len(estimates) == 2:
        agreement = weights[0] * weights[1]
        if np.count_nonzero(agreement) > 2:
            difference = np.where(agreement > 0, heights[0] - heights[1], 0.0)
            step = grid[1] - grid[0]
            level = (_long_waves(agreement * difference, step, longest)
                     / np.maximum(_long_waves(agreement, step, longest), 1e-12))
            level = np.interp(grid, grid[agreement > 0], level[agreement > 0])
            heights = [heights[0] - level / 2, heights[1] + level / 2]
            ceilings = [ceilings[0] - level / 2, ceilings[1] + level / 2]
    total = sum(w * h for w, h in zip(weights, heights, strict=True))
    weight = sum(weights)
    covered = weight > 0
    # Below every wheel's ceiling: where one disc bridged a dip that a smaller one touched,
    # the mean would rise into the smaller one.
    mean = np.minimum(total / np.where(covered, weight, 1.0), np.minimum.reduce(ceilings))
    fused: FloatArray = np.interp(grid, grid[covered], mean[covered])
    return fused


def _long_waves(values: FloatArray, step: float, longest: float) -> FloatArray:
    """What of ``values`` is longer than ``longest`` (zero-phase Butterworth low-pass)."""
    from scipy import signal

    rate = 1.0 / step
    cutoff = min(1.0 / longest, 0.4 * rate)
    sos = butterworth_sections(2, cutoff, rate)
    smooth: FloatArray = signal.sosfiltfilt(sos, values, padtype="even",
                                            padlen=min(values.size - 1, round(3 * longest * rate)))
    return smooth


# -- the virtual iteration ---------------------------------------------------------------------

class VirtualField(RigBackend):
    """The field as a rig for the virtual iteration: "drives" are wheel centre paths.

    Playing four paths makes the road under them (:meth:`RoadGeometry.road`) and rolls the
    model over it in the field simulator, without sensor noise. ``pan_*`` of the response are
    the paths the road really gives (the disc envelope of what was made of them).

    Parameters
    ----------
    geometry
        Tractor, speed and settings.
    source
        Named in the roads' ``meta``.
    """

    name = "field-virtual"

    def __init__(self, geometry: RoadGeometry, source: str = "") -> None:
        self.geometry = geometry
        self.source = source
        self.simulator = FieldSimulator(geometry.model, sensor_noise=0.0)
        self.last_road: Road | None = None

    def play(self, drive: TimeHistory) -> TimeHistory:
        """Make the road under ``drive`` (paths as ``drive_*``) and roll over it.

        Parameters
        ----------
        drive
            Wheel centre paths as ``drive_*`` channels, m, at the model's rate.

        Returns
        -------
        TimeHistory
            The field simulator's response, on the drive's time base.

        Raises
        ------
        RigError
            If the rig is closed.
        """
        self.require_open()
        road, _ = self.geometry.road(drive.select(DRIVE_CHANNELS).values, self.source)
        self.last_road = road
        return self.simulator.run(road, self.geometry.speed, drive.n_samples)


@dataclass(frozen=True)
class ProfileResult:
    """A road and how close the model, rolling over it, comes to the source.

    Attributes
    ----------
    road
        The identified road of the best virtual iteration.
    predicted
        The model's hub accelerations over that road (field simulator, no noise).
    metrics
        Per acceleration channel of the source: RMS error and damage ratio of ``predicted``,
        between the fades.
    errors
        Max control-channel RMS error of every virtual iteration (0: the open-loop road).
    best_iteration
        Which iteration the road is from.
    verdict
        The iteration's verdict (as drive iteration's).
    notes
        What was done (source, tracks, skipped steps, peak elimination).
    """

    road: Road
    predicted: TimeHistory
    metrics: dict[str, ChannelMetrics]
    errors: tuple[float, ...]
    best_iteration: int
    verdict: str
    notes: tuple[str, ...]

    @property
    def max_rms_error(self) -> float:
        """Largest RMS error of the control channels (the road's figure of merit)."""
        return max(self.metrics[c].rms_error for c in CONTROL_CHANNELS)


def iterate_road(paths: TimeHistory, reference: TimeHistory, geometry: RoadGeometry, *,
                 source: str = "", notes: Sequence[str] = (),
                 on_step: Callable[[IterationRecord, StepResult], None] | None = None
                 ) -> ProfileResult:
    """The road under ``paths``, corrected until the model reproduces ``reference``.

    Fuchs et al. 2025, Fig. 8: roll over the road, invert the acceleration error with the
    field model, add it to the paths, make the road again; drive iteration's stop rule
    (``geometry.settings.max_iterations`` simulations at most) and verdict.

    Parameters
    ----------
    paths
        First wheel centre paths, channels ``drive_*`` (m) at the model's rate.
    reference
        The accelerations to reproduce (``acc_z_*``; ``acc_y_*`` are compared too).
    geometry
        Tractor, speed and settings.
    source, notes
        Where the paths came from and what was done so far (into the result and the road).
    on_step
        Called after each simulation with the iteration's record and decision (progress).

    Raises
    ------
    InputError
        If the reference does not fit the paths (rate, length, channels).
    """
    field_rig = VirtualField(geometry, source)
    roads: list[Road] = []  # the road of every iteration, in order

    def keep_road(record: IterationRecord, result: StepResult) -> None:
        assert field_rig.last_road is not None
        roads.append(field_rig.last_road)
        if on_step is not None:
            on_step(record, result)

    loop, result = run_iteration(field_model(geometry.model), reference, field_rig,
                                 geometry.settings.iteration, keep_road, first_drive=paths)
    best = loop.best
    assert best.response is not None
    road = roads[best.iteration]
    errors = tuple(r.max_rms_error for r in loop.records if r.response is not None)
    evaluation = {"best_iteration": best.iteration, "verdict": result.verdict,
                  "errors": list(errors),
                  "channels": {n: m.as_dict() for n, m in best.metrics.items()}}
    all_notes = (*notes, *road.meta["notes"])
    road = Road(road.start, road.step, road.elevation, road.tracks, road.track_y,
                {**road.meta, "notes": list(all_notes), "evaluation": evaluation})
    predicted = best.response.select(ACCELERATION_CHANNELS)
    return ProfileResult(road, predicted, dict(best.metrics), errors, best.iteration,
                         result.verdict, tuple(all_notes))


# -- sources ----------------------------------------------------------------------------------

def profile_from_target(target: TimeHistory, model: RigModel, speed: float,
                        settings: ProfileSettings | None = None, *, source: str = "",
                        longitudinal: LongitudinalForces | None = None,
                        on_step: Callable[[IterationRecord, StepResult], None] | None = None
                        ) -> ProfileResult:
    """Identify the road under a field target, open loop as the paper (then iterate).

    Parameters
    ----------
    target
        Hub accelerations of the tractor in the field, ``acc_z_*`` (m/s^2) at the model's
        rate; ``acc_y_*`` are compared too when present.
    model
        The tractor as it was measured, with wheel radii.
    speed
        Forward speed during the measurement, m/s.
    settings
        Inverse, road and iteration settings.
    source
        Named in the road's ``meta``.
    longitudinal
        Longitudinal forces and stiffness for eqs. 2.21-2.22.
    on_step
        Progress callback of the virtual iteration.

    Raises
    ------
    rig_models.ModelFileError
        If a wheel has no radius.
    InputError
        If the target lacks control channels or has another rate.
    """
    settings = settings or ProfileSettings()
    geometry = RoadGeometry(model, speed, model.rig.sample_rate, settings, longitudinal)
    inverter = Inverter(field_model(model), settings.inversion)
    values = inverter.inverse(inverter.control_values(target))
    paths = TimeHistory(values, inverter.fs, DRIVE_CHANNELS, (LENGTH_UNIT,) * len(DRIVE_CHANNELS),
                        {"kind": "wheel centre paths"})
    note = ("wheel centre paths from the target by the field model's inverse (no bars, no "
            "actuator; flights take a smooth path below the wheel)")
    return iterate_road(paths, target, geometry, source=source, notes=[note], on_step=on_step)


def session_paths(session: Session, model: RigModel) -> tuple[TimeHistory, TimeHistory, str]:
    """Wheel centre paths and accelerations of a session's best run.

    The pan positions the response recorded, or, if it has none, the pan motion the position
    loop of the session's model makes of the drive, delayed by its delay.

    Parameters
    ----------
    session
        An open :class:`rigdrive.session.Session`.
    model
        The tractor the paths are to belong to: its wheel positions must be the session's.

    Returns
    -------
    TimeHistory, TimeHistory, str
        Paths (``drive_*``, m), the run's accelerations (``acc_*``) and a note.

    Raises
    ------
    SessionError
        If no run was measured yet, or the session's tractor stands elsewhere than ``model``.
    """
    session_model = session.model
    for wheel in WHEELS:
        here = np.array(model.wheels[wheel].position)
        there = np.array(session_model.wheels[wheel].position)
        if np.max(np.abs(here - there)) > 0.01:
            raise SessionError(
                f"{session.path}: the session's tractor has wheel {wheel} at {tuple(there)}, "
                f"{model.source} at {tuple(here)}: profile a session with its own tractor"
            )
    best = session.best_iteration
    if best is None:
        raise SessionError(f"{session.path}: no measured run yet: a profile needs the pans "
                           "of a run that reproduced the field")
    response = session.response(best)
    drive = session.drive(best)
    if response is None:
        raise SessionError(f"{session.path}: run {best} has no response")
    if all(name in response.names for name in PAN_CHANNELS):
        values = response.select(PAN_CHANNELS).values
        note = f"wheel centre paths: the pan positions of session run {best} (its best)"
    else:
        values = predicted_pan(drive, session_model)
        actuator = session_model.rig.actuator
        if actuator is not None and actuator.delay > 0:
            time = np.arange(drive.n_samples) / drive.fs
            values = np.vstack([np.interp(time - actuator.delay, time, row) for row in values])
        note = (f"wheel centre paths: the pan motion the position loop makes of session run "
                f"{best}'s drive (its best; the response has no pan channels)")
    paths = TimeHistory(values, drive.fs, DRIVE_CHANNELS, (LENGTH_UNIT,) * len(DRIVE_CHANNELS),
                        {"kind": "wheel centre paths", "iteration": best})
    accelerations = response.select([n for n in response.names if n in ACCELERATION_CHANNELS])
    return paths, accelerations, note


def profile_from_session(folder: str | os.PathLike[str], model: RigModel, speed: float,
                         settings: ProfileSettings | None = None,
                         on_step: Callable[[IterationRecord, StepResult], None] | None = None
                         ) -> ProfileResult:
    """Identify the road from a session's best run (see :func:`session_paths`).

    The road is judged against that run's measured accelerations, which reproduced the
    field target.

    Parameters
    ----------
    folder
        The session folder.
    model
        The session's tractor, with wheel radii.
    speed
        Forward speed of the field measurement, m/s.
    settings
        Road and iteration settings.
    on_step
        Progress callback of the virtual iteration.

    Raises
    ------
    SessionError
        If the folder is no session, no run was measured, or the tractor differs.
    rig_models.ModelFileError
        If a wheel has no radius.
    """
    from rigdrive.session import Session

    settings = settings or ProfileSettings()
    session = Session.open(folder)
    paths, accelerations, note = session_paths(session, model)
    if not math.isclose(paths.fs, model.rig.sample_rate, rel_tol=1e-9):
        raise SessionError(f"{folder}: runs at {paths.fs:g} Hz, {model.source} at "
                           f"{model.rig.sample_rate:g} Hz")
    geometry = RoadGeometry(model, speed, paths.fs, settings)
    notes = [note, f"accelerations compared with session run {paths.meta['iteration']}'s "
                   "response (it reproduced the field target)"]
    return iterate_road(paths, accelerations, geometry, source=str(folder), notes=notes,
                        on_step=on_step)


# -- road files ---------------------------------------------------------------------------------

def sidecar_path(path: str | os.PathLike[str]) -> Path:
    """The JSON beside a road file that holds its tracks, speed, radii and source.

    Parameters
    ----------
    path
        The road file.
    """
    return Path(path).with_suffix(".json")


def check_road_output(path: str | os.PathLike[str],
                      inputs: Sequence[str | os.PathLike[str] | None]) -> None:
    """Check a road output and its sidecar before the work (:func:`rigdrive.guards.check_output`:
    writable, none of ``inputs``, not into a session folder).

    Parameters
    ----------
    path
        The road file to write.
    inputs
        The command's input files, none of which may be overwritten.

    Raises
    ------
    InputError
        If the road file has neither a ``.csv`` nor an RPC III suffix, or it or its sidecar
        cannot be written, is an input or lies in a session folder.
    """
    from rigdrive.guards import check_output

    target = Path(path)
    if target.suffix.lower() not in (".csv", *drivefiles.RPC3_EXTENSIONS):
        raise InputError(f"{target}: a road is written as .csv or RPC III "
                         f"({', '.join(drivefiles.RPC3_EXTENSIONS)}), not "
                         f"{target.suffix or 'no suffix'}")
    for file in (target, sidecar_path(target)):
        check_output(file, inputs, what="the road")


def write_road(road: Road, path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """Write a road: CSV (``x [m]``, ``z_<track> [m]``) or RPC III (channels over distance,
    ``DELTA_T`` in m), and its sidecar JSON; both atomically.

    Parameters
    ----------
    road
        The road.
    path
        The road file: ``.csv`` or an RPC III suffix.

    Returns
    -------
    Path, Path
        The road file and the sidecar.

    Raises
    ------
    InputError
        If the suffix is neither ``.csv`` nor an RPC III one.
    """
    import pandas as pd

    target = Path(path)
    check_road_output(target, [])
    names = [f"z_{track}" for track in road.tracks]
    if target.suffix.lower() == ".csv":
        frame = pd.DataFrame(np.vstack([road.x, road.elevation]).T,
                             columns=["x [m]"] + [f"{n} [m]" for n in names])
        with atomic_path(target) as temporary:
            frame.to_csv(temporary, index=False)
    else:
        history = TimeHistory(road.elevation, 1.0 / road.step, tuple(names),
                              ("m",) * len(names))
        drivefiles.write_rpc3(history, target, floating_point=True, allow_any_rate=True)
    sidecar = sidecar_path(target)
    meta = {**road.meta, "format": ROAD_FORMAT, "start": road.start, "step": road.step,
            "tracks": {n: {**dict(road.meta.get("tracks", {}).get(n, {})), "y": y}
                       for n, y in zip(road.tracks, road.track_y, strict=True)}}
    with atomic_path(sidecar) as temporary:
        temporary.write_text(json.dumps(meta, indent=1))
    return target, sidecar


def read_road(path: str | os.PathLike[str]) -> Road:
    """Read a road written by :func:`write_road` (or by hand: see the sidecar's keys).

    Parameters
    ----------
    path
        The road file (``.csv`` or RPC III) with its sidecar beside it.

    Raises
    ------
    InputError
        If the sidecar is missing or names no track positions, the columns do not match its
        tracks, ``x`` is not uniform or a unit is not a length.
    drivefiles.DriveFileError
        If the file is damaged.
    """
    source = Path(path)
    if not source.is_file():
        raise FileNotFoundError(f"{source}: no such road file")
    sidecar = sidecar_path(source)
    try:
        meta = json.loads(sidecar.read_text())
    except FileNotFoundError:
        raise InputError(f"{source}: its sidecar {sidecar.name} is missing; it holds the "
                         "tracks' lateral positions ({\"tracks\": {\"left\": {\"y\": 0.95}, "
                         "...}})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{sidecar}: not valid JSON ({exc})") from exc
    tracks = meta.get("tracks") if isinstance(meta, dict) else None
    if not isinstance(tracks, dict) or not tracks or not all(
            isinstance(t, dict) and isinstance(t.get("y"), int | float) for t in tracks.values()):
        raise InputError(f"{sidecar}: 'tracks' must give every track's lateral position, "
                         "e.g. {\"left\": {\"y\": 0.95}, \"right\": {\"y\": -0.95}}")
    if source.suffix.lower() in drivefiles.RPC3_EXTENSIONS:
        history = drivefiles.read_rpc3(source)
        start, step = float(meta.get("start", 0.0)), 1.0 / history.fs
    else:
        history, start, step = _read_road_csv(source)
    history, _ = _road_in_metres(history, source)
    names = [n.removeprefix("z_") for n in history.names]
    if sorted(names) != sorted(tracks):
        raise InputError(f"{source}: columns {', '.join(history.names)} do not match the "
                         f"tracks of {sidecar.name}: {', '.join(tracks)}")
    return Road(start, step, history.values, tuple(names),
                tuple(float(tracks[n]["y"]) for n in names), {**meta, "file": str(source)})


def _read_road_csv(path: Path) -> tuple[TimeHistory, float, float]:
    import pandas as pd

    try:
        frame = pd.read_csv(path, skipinitialspace=True)
        numbers = frame.apply(pd.to_numeric, errors="raise").to_numpy(dtype=np.float64)
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError, ValueError,
            TypeError) as exc:
        raise InputError(f"{path}: not a readable road CSV ({exc})") from exc
    columns = [str(c).strip() for c in frame.columns]
    if len(columns) < 2 or columns[0] not in ("x [m]", "x") or numbers.shape[0] < 2:
        raise InputError(f"{path}: a road CSV has 'x [m]' first, then 'z_<track> [m]' "
                         f"columns, and at least two rows; got columns {columns}")
    x = numbers[:, 0]
    steps = np.diff(x)
    step = float(np.mean(steps))
    if not (step > 0 and np.all(np.abs(steps - step) <= 1e-6 * step + 1e-12)):
        raise InputError(f"{path}: 'x' must increase in equal steps (a uniform grid)")
    names, units = zip(*(_name_and_unit(c) for c in columns[1:]), strict=True)
    if not all(n.startswith("z_") for n in names):
        raise InputError(f"{path}: elevation columns are named 'z_<track> [m]', got {names}")
    try:
        history = TimeHistory(numbers[:, 1:].T, 1.0 / step, names, units)
    except drivefiles.DriveFileError as exc:
        raise InputError(f"{path}: {exc}") from exc
    return history, float(x[0]), step


def _name_and_unit(column: str) -> tuple[str, str]:
    name, _, unit = column.partition(" [")
    return name.strip(), unit.rstrip("]").strip()


def _road_in_metres(history: TimeHistory, path: Path) -> tuple[TimeHistory, list[str]]:
    from rigdrive.preprocess import to_si

    for name in history.names:
        if not history.unit(name):
            raise InputError(f"{path}: column {name!r} has no unit; write '{name} [m]'")
    converted, notes = to_si(history)
    wrong = [n for n in converted.names if converted.unit(n) != LENGTH_UNIT]
    if wrong:
        raise InputError(f"{path}: columns {', '.join(wrong)} are not lengths "
                         f"({', '.join(history.unit(n) for n in wrong)}); elevations are in m")
    return converted, notes
