"""Field tracks: roads over distance, the rigid disc that rolls over them, and synthetic ones.

:class:`Road` is the field path of DESIGN.md: the elevation of each track (the strip one
side's wheels roll on) over the distance ``x`` along it, on a uniform grid, with the track's
lateral position. :func:`disc_envelope` is what a rigid wheel of a given radius makes of a
track: the height of its centre as it rolls over it (Fuchs et al. 2025, Fig. 3 and 14).

The merry-go-round of Fuchs et al. 2025 (section 3.1): a circuit driven at constant speed,
with obstacles that the left and right wheels meet at different places, over a rough
background (ISO 8608 spectrum, waviness 2). The rear wheels meet what the front wheels met one
wheelbase later. :func:`merry_go_round_road` gives it as a :class:`Road`;
:func:`track_drive` gives pan motion made from it directly (the tyre's contact patch smoothing
what is shorter than it), for demos and tests of the rig alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from drivefiles import TimeHistory
from rig_models import DRIVE_CHANNELS, LENGTH_UNIT, WHEELS, RigModel
from rigdrive.errors import InputError
from rigdrive.filter_design import butterworth_sections
from rigdrive.inverse import cosine_taper

__all__ = [
    "TRACK_TOLERANCE", "Road", "WheelPath", "disc_envelope", "disc_erosion",
    "merry_go_round_profile", "merry_go_round_road", "track_drive",
]

FloatArray = npt.NDArray[np.float64]

#: A wheel rolls on a track when its lateral position lies this close to the track's (m).
TRACK_TOLERANCE = 0.1


@dataclass(frozen=True, eq=False)
class Road:
    """Elevation of one or more tracks over distance, on a uniform grid.

    Parameters
    ----------
    start
        ``x`` of the first sample, m.
    step
        Grid step along ``x``, m.
    elevation
        ``(n_tracks, n)`` elevation of each track, m (z up).
    tracks
        Track names (``"left"``, ``"right"``; a column ``z_<name>`` in ``road.csv``).
    track_y
        Lateral position of each track, m (y left, as in the model files).
    meta
        Free information: speed, radii, source, notes (the sidecar JSON of a road file).

    Raises
    ------
    InputError
        If the shapes do not agree, the step is not positive, a value is not finite or a
        track name repeats.
    """

    start: float
    step: float
    elevation: FloatArray
    tracks: tuple[str, ...]
    track_y: tuple[float, ...]
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        elevation = np.asarray(self.elevation, dtype=np.float64)
        if elevation.ndim != 2 or elevation.shape[1] < 2:
            raise InputError(f"road elevation must be (n_tracks, n >= 2), got {elevation.shape}")
        if not len(self.tracks) == len(self.track_y) == elevation.shape[0]:
            raise InputError(
                f"road has {elevation.shape[0]} elevation rows but {len(self.tracks)} track "
                f"names and {len(self.track_y)} lateral positions"
            )
        if len(set(self.tracks)) != len(self.tracks):
            raise InputError(f"road track names repeat: {self.tracks}")
        if not (math.isfinite(self.step) and self.step > 0 and math.isfinite(self.start)):
            raise InputError(f"road grid must have a finite start and a positive step, got "
                             f"start {self.start!r} m, step {self.step!r} m")
        if not np.isfinite(elevation).all() or not np.isfinite(self.track_y).all():
            raise InputError("road elevation and track positions must be finite")
        object.__setattr__(self, "elevation", elevation)

    @property
    def x(self) -> FloatArray:
        """Distance along the tracks of every sample, m."""
        return self.start + self.step * np.arange(self.elevation.shape[1], dtype=np.float64)

    @property
    def end(self) -> float:
        """``x`` of the last sample, m."""
        return float(self.start + self.step * (self.elevation.shape[1] - 1))

    def track_for(self, wheel: str, y: float) -> int:
        """The track a wheel at lateral position ``y`` rolls on (index into :attr:`tracks`).

        Parameters
        ----------
        wheel
            The wheel (FL, FR, RL, RR), named in the message.
        y
            Its lateral position, m.

        Raises
        ------
        InputError
            If no track lies within :data:`TRACK_TOLERANCE` of ``y`` (naming the nearest).
        """
        distance = np.abs(np.asarray(self.track_y) - y)
        nearest = int(np.argmin(distance))
        if distance[nearest] > TRACK_TOLERANCE:
            raise InputError(
                f"wheel {wheel} at y = {y:+.3f} m has no track within {TRACK_TOLERANCE:g} m: "
                f"the nearest, {self.tracks[nearest]!r}, lies at y = "
                f"{self.track_y[nearest]:+.3f} m ({distance[nearest]:.3f} m away)"
            )
        return nearest

    def wheel_path(self, track: int, radius: float) -> WheelPath:
        """The centre path (less the radius) of a rigid wheel of ``radius`` rolling on a track.

        Parameters
        ----------
        track
            Index into :attr:`tracks`.
        radius
            Wheel radius, m.
        """
        return WheelPath(self.x, disc_envelope(self.elevation[track], self.step, radius))


class WheelPath:
    """A wheel centre's height over distance (m; 0 on a level road at 0), smooth between
    grid points.

    The envelope is interpolated by a cubic spline, not linearly: a tyre damper sees the
    path's slope, and a piecewise-linear path would make that slope jump at every grid point.
    Beyond the grid the path holds its end values.

    Parameters
    ----------
    x
        Distance along the track of the grid points, m, increasing.
    height
        The wheel centre's height at each, m.
    """

    def __init__(self, x: FloatArray, height: FloatArray) -> None:
        from scipy.interpolate import CubicSpline

        self._range = (float(x[0]), float(x[-1]))
        self._spline = CubicSpline(x, height)

    def __call__(self, positions: npt.ArrayLike, derivative: int = 0) -> FloatArray:
        """Height (m) at ``positions`` (m along the track), or its first or second
        derivative along ``x`` (0 beyond the grid, where the height is held)."""
        values = np.asarray(positions, dtype=np.float64)
        low, high = self._range
        heights = np.asarray(self._spline(np.clip(values, low, high), derivative),
                             dtype=np.float64)
        if derivative:
            heights[(values < low) | (values > high)] = 0.0
        return heights


def disc_envelope(elevation: npt.ArrayLike, step: float, radius: float) -> FloatArray:
    """Height of a rigid disc's centre, less its radius, as it rolls over a profile.

    ``E(x) = max over |u - x| <= r of z(u) + sqrt(r^2 - (u - x)^2) - r``: the disc rests on
    the highest point within its reach, so it bridges what is narrower than it and rounds
    off edges (Fuchs et al. 2025, Fig. 3). A grey dilation with the disc's arc as structuring
    element (``scipy.ndimage``); beyond the ends the profile is held level.

    Parameters
    ----------
    elevation
        Profile (n,) on a uniform grid, m.
    step
        Grid step, m.
    radius
        Disc radius, m.

    Returns
    -------
    numpy.ndarray
        (n,) envelope, m; equal to the profile where it is level.

    Raises
    ------
    InputError
        If the radius or step is not positive.
    """
    from scipy import ndimage

    return np.asarray(ndimage.grey_dilation(np.asarray(elevation, dtype=np.float64),
                                            structure=_disc_arc(step, radius), mode="nearest"),
                      dtype=np.float64)


def disc_erosion(path: npt.ArrayLike, step: float, radius: float) -> FloatArray:
    """The highest profile over which a rigid disc's centre (less its radius) stays at or
    below ``path``: ``min over |x - u| <= r of path(x) + r - sqrt(r^2 - (u - x)^2)``.

    Its :func:`disc_envelope` is ``path`` wherever ``path`` is an envelope at all; what the
    disc bridged (a dip narrower than it) comes out as the disc's own arc, the highest of the
    profiles it cannot tell apart (Fuchs et al. 2025, Fig. 14).

    Parameters
    ----------
    path
        Disc centre height less its radius (n,) on a uniform grid, m.
    step
        Grid step, m.
    radius
        Disc radius, m.

    Returns
    -------
    numpy.ndarray
        (n,) profile, m.

    Raises
    ------
    InputError
        If the radius or step is not positive.
    """
    from scipy import ndimage

    return np.asarray(ndimage.grey_erosion(np.asarray(path, dtype=np.float64),
                                           structure=_disc_arc(step, radius), mode="nearest"),
                      dtype=np.float64)


def _disc_arc(step: float, radius: float) -> FloatArray:
    """The lower arc of a disc, ``sqrt(r^2 - u^2) - r`` on the grid: a structuring element."""
    if not (radius > 0 and step > 0):
        raise InputError(f"disc radius and grid step must be positive, got {radius!r} m, "
                         f"{step!r} m")
    reach = int(radius // step)
    offsets = step * np.arange(-reach, reach + 1)
    arc: FloatArray = np.sqrt(np.maximum(radius**2 - offsets**2, 0.0)) - radius
    return arc


def merry_go_round_profile(length: float, *, obstacle_height: float = 0.08,
                           obstacle_length: float = 0.5, obstacle_spacing: float = 9.0,
                           roughness: float = 16e-6, spatial_step: float = 0.01,
                           seed: int = 0) -> tuple[FloatArray, FloatArray]:
    """Left and right track profiles of a merry-go-round circuit.

    Parameters
    ----------
    length
        Track length in m.
    obstacle_height, obstacle_length
        Half-cosine obstacles (m); heights vary by +-25 %.
    obstacle_spacing
        Mean distance between obstacles on one side (m); the other side is offset by half.
    roughness
        ISO 8608 ``Gd(n0)`` in m^3 at 0.1 cycles/m (16e-6 is class A/B: a worn field road).
    spatial_step
        Profile resolution in m.
    seed
        Random seed (roughness, obstacle heights and positions).

    Returns
    -------
    x, profiles
        Positions (n,) and the left and right profiles (2, n), in m.
    """
    rng = np.random.default_rng(seed)
    n = int(length / spatial_step)
    x: FloatArray = np.arange(n, dtype=np.float64) * spatial_step
    # Roughness: ISO 8608 displacement PSD Gd(n) = Gd(n0) (n / n0)^-2, drawn in frequency.
    wavenumber = np.fft.rfftfreq(n, spatial_step)
    density = np.zeros_like(wavenumber)
    band = (wavenumber > 0.01) & (wavenumber < 10.0)
    density[band] = roughness * (wavenumber[band] / 0.1) ** -2
    amplitude = np.sqrt(density * n / (2 * spatial_step))
    phases = np.exp(2j * np.pi * rng.random((2, wavenumber.size)))
    profiles = np.fft.irfft(amplitude * phases, n, axis=-1)
    for side in range(2):
        offset = obstacle_spacing * (0.25 + 0.5 * side)
        positions = np.arange(offset, length - obstacle_length, obstacle_spacing)
        positions += rng.uniform(-0.2, 0.2, positions.size) * obstacle_spacing
        for start in positions:
            height = obstacle_height * rng.uniform(0.75, 1.25)
            inside = (x >= start) & (x < start + obstacle_length)
            phase = (x[inside] - start) / obstacle_length
            profiles[side, inside] += height * 0.5 * (1 - np.cos(2 * np.pi * phase))
    return x, profiles


def track_drive(model: RigModel, duration: float, *, speed: float = 7.5 / 3.6,
                contact_length: float = 0.25, band: tuple[float, float] = (0.5, 50.0),
                seed: int = 0, **profile_options: float) -> TimeHistory:
    """Pan commands that reproduce driving over a merry-go-round track.

    Each wheel sees its side's profile at its own longitudinal position (the rear ones a
    wheelbase later), smoothed over the tyre's contact length, band-limited and faded in
    and out like any drive.

    Parameters
    ----------
    model
        The tractor and its rig (rate, wheel positions).
    duration
        Length of the drive, s.
    speed
        Forward speed, m/s.
    contact_length
        Length over which a tyre smooths the profile, m.
    band
        Control band of the drive, Hz.
    seed
        Seed of the track's roughness.
    **profile_options
        Passed to :func:`merry_go_round_profile` (``obstacle_height``, ``obstacle_spacing``, ...).

    Raises
    ------
    InputError
        If the duration is not positive or the speed is not positive.
    """
    from scipy import signal  # imported where used: it costs ~1 s a process

    if duration <= 0 or speed <= 0:
        raise InputError(f"duration and speed must be positive, got {duration:g} s, {speed:g} m/s")
    fs = model.rig.sample_rate
    wheelbase = max(w.position[0] for w in model.wheels.values()) - min(
        w.position[0] for w in model.wheels.values())
    step = 0.01
    x, profiles = merry_go_round_profile(duration * speed + wheelbase + 1.0,
                                         spatial_step=step, seed=seed, **profile_options)
    window = max(1, round(contact_length / step))
    profiles = signal.convolve(profiles, np.ones((1, window)) / window, mode="same")
    t = np.arange(int(duration * fs)) / fs
    front_x = max(w.position[0] for w in model.wheels.values())
    drive = np.empty((len(WHEELS), t.size))
    for row, name in enumerate(WHEELS):
        side = 0 if name.endswith("L") else 1
        travelled = speed * t + wheelbase - (front_x - model.wheels[name].position[0])
        drive[row] = np.interp(travelled, x, profiles[side])
    sos = butterworth_sections(4, band, fs, "bandpass")
    drive = signal.sosfiltfilt(sos, drive - drive.mean(axis=-1, keepdims=True), axis=-1)
    drive *= cosine_taper(t.size, fs, 2.0)
    return TimeHistory(drive, fs, DRIVE_CHANNELS, (LENGTH_UNIT,) * len(WHEELS),
                       {"kind": "track drive", "speed": speed, "seed": seed})


def merry_go_round_road(length: float, *, start: float = -5.0, step: float = 0.005,
                        track_y: Sequence[float] = (0.95, -0.95), seed: int = 0,
                        **profile_options: float) -> Road:
    """The merry-go-round of :func:`merry_go_round_profile` as a two-track :class:`Road`.

    Parameters
    ----------
    length
        Track length in m, from ``start``.
    start
        ``x`` of the road's first sample (negative, so that the rear wheels of a tractor whose
        front wheels start at 0 stand on it).
    step
        Grid step in m.
    track_y
        Lateral positions of the left and right track, m.
    seed
        Random seed (roughness, obstacle heights and positions).
    profile_options
        ``obstacle_height``, ``obstacle_length``, ``obstacle_spacing``, ``roughness`` of
        :func:`merry_go_round_profile`.
    """
    _, profiles = merry_go_round_profile(length, spatial_step=step, seed=seed, **profile_options)
    return Road(start, step, profiles, ("left", "right"), (float(track_y[0]), float(track_y[1])),
                {"source": f"merry-go-round, seed {seed}", **profile_options})
