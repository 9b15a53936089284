"""Time-domain inversion of the reduced rig model (Fuchs et al. 2025, eqs. 2.6-2.12).

Target hub accelerations in, actuator drives out, in one pass of filtering (DESIGN.md
"Inversion"):

1. hub accelerations -> generalised accelerations by the kinematic least-squares map; drift-free
   integration to velocities and displacements; the lateral and yaw motion that the bars allow
   (no sensor sees it on the rig) from the model's own dynamics;
2. tyre forces ``u = S^-1 B^T C^T (x' - A x)`` (eq. 2.10, Moore-Penrose with more states than
   inputs; ``S^-1`` computed once);
3. pan displacement from force per wheel, the tyre ODE of eq. 2.12; where the target leaves
   a tyre unloaded (the wheel in flight) the pan takes a smooth path below the wheel;
4. the actuator's position loop inverted inside the band, its delay compensated by an advance;
5. band limit, mean and drift removed, cosine tapers, limits checked.

Apart from the flights, steps 1-4 and the zero-phase completion are linear and
time-invariant, and flights are short, so the long signal is cut into blocks with margins
that hold every filter's transient (overlap-save): memory stays bounded for hours of data,
and blocks run side by side on the machine's cores. Within a block, compiled kernels
(:mod:`rigdrive._inverse_kernels`) make one pass for the fill and the high-pass backward,
one for steps 1-4 with their state in registers, and one each way for the low-pass.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeVar

import numpy as np
import numpy.typing as npt

from drivefiles import TimeHistory
from rig_models import (
    ACCELERATION_UNIT,
    CONTROL_CHANNELS,
    COORDINATES,
    DRIVE_CHANNELS,
    LENGTH_UNIT,
    WHEELS,
    RigModel,
    linear_rig,
    static_wheel_loads,
)
from rigdrive.errors import DriveLimitError, InputError
from rigdrive.filter_design import (
    bilinear_sections,
    butterworth_poles,
    butterworth_sections,
    steady_states,
)
from rigdrive.preprocess import normalise_unit

__all__ = [
    # The inverse's input and output channels, re-exported from rig_models on purpose: the
    # inverse speaks in them (``control_channels=CONTROL_CHANNELS``, drives in DRIVE_CHANNELS).
    "CONTROL_CHANNELS", "DRIVE_CHANNELS",
    "InversionResult", "InversionSettings", "Inverter", "LimitViolation", "LimitedStep",
    "check_limits", "cosine_taper", "invert", "limit_usage", "predicted_pan",
    "prepare_kernels", "project_into_limits", "step_within_limits",
]

FloatArray = npt.NDArray[np.float64]

#: Z, phi, theta, alpha: the coordinates the four vertical hub channels see.
_VERTICAL = [COORDINATES.index(name) for name in ("Z", "phi", "theta", "alpha")]
#: Y, psi: restrained by the bars, seen by no vertical channel.
_LATERAL = [COORDINATES.index(name) for name in ("Y", "psi")]
_N_COORDINATES = len(COORDINATES)

# The band limit's filters and where their corners sit against the band's edges.
#: High-pass corner / band's lower edge: the 4th-order Butterworth forward and backward,
#: ``1 / (1 + 0.52^8)``, is 0.5 % below unity at the lower edge.
_HIGHPASS_CORNER_RATIO = 0.52
#: Low-pass corner / band's upper edge: the 8th-order Butterworth forward and backward,
#: ``1 / (1 + 1.33^-16)``, is 1.0 % below unity at the upper edge.
_LOWPASS_CORNER_RATIO = 1.33
#: Highest low-pass corner as a fraction of the rig's rate: a digital Butterworth needs its
#: corner below the Nyquist frequency (0.5); 0.45 leaves it a roll-off to work with.
_HIGHEST_CORNER_FRACTION = 0.45
#: The core runs at this many times the band's upper edge or more: the bilinear transform
#: warps frequency by ``(w T)^2 / 12``, 0.8 % at a twentieth of the rate, so the round trip
#: stays inside 1 %; faster controllers are decimated to it.
_CORE_RATE_PER_BAND_EDGE = 20
#: A block's margin lets the slowest transient decay by ``e^-16 = 1.1e-7`` of its start.
_TRANSIENT_E_FOLDINGS = 16.0
#: ... but at most this long (s): an undamped lateral mode (no bars, no damping) would ring
#: forever.
_LONGEST_MARGIN = 60.0
_Result = TypeVar("_Result")
_Item = TypeVar("_Item")


@dataclass(frozen=True)
class InversionSettings:
    """How a target is turned into a drive.

    Parameters
    ----------
    band
        Control band in Hz. The band limit passes it flat (within 1 %) and rolls off outside
        it; its high-pass edge is also what keeps the integration from drifting.
    taper
        Length (s) of the cosine fade-in and fade-out inside the drive's span.
    """

    band: tuple[float, float] = (0.5, 50.0)
    taper: float = 1.0

    def __post_init__(self) -> None:
        low, high = self.band
        if not 0 < low < high:
            raise InputError(f"band must satisfy 0 < low < high, got {self.band}")
        if not np.isfinite(self.taper) or self.taper < 0:
            raise InputError(f"taper must be a finite number >= 0, got {self.taper:g} s")

    @property
    def highpass_corner(self) -> float:
        """Corner (Hz) of the 4th-order Butterworth high-pass, applied forward and backward.

        Placed so that the pair stays within 0.6 % of unity gain at the band's lower edge.
        """
        return _HIGHPASS_CORNER_RATIO * self.band[0]

    @property
    def lowpass_corner(self) -> float:
        """Corner (Hz) of the 8th-order Butterworth low-pass, applied forward and backward.

        Placed so that the pair stays within about 1 % of unity gain at the band's upper edge.
        """
        return _LOWPASS_CORNER_RATIO * self.band[1]


@dataclass(frozen=True)
class LimitViolation:
    """The worst excursion of one drive channel beyond one rig limit."""

    channel: str
    quantity: str  # "stroke", "velocity" or "acceleration"
    time: float  # s, of the worst sample
    value: float
    limit: float
    samples: int  # how many samples exceed the limit

    def __str__(self) -> str:
        unit = {"stroke": "m", "velocity": "m/s", "acceleration": "m/s^2"}[self.quantity]
        return (
            f"{self.channel}: |{self.quantity}| {abs(self.value):.4g} {unit} at t = "
            f"{self.time:.3f} s exceeds the limit {self.limit:.4g} {unit} "
            f"({self.samples} samples over)"
        )


@dataclass(frozen=True)
class InversionResult:
    """A drive and its check against the rig's limits."""

    drive: TimeHistory
    violations: tuple[LimitViolation, ...] = ()

    @property
    def within_limits(self) -> bool:
        """True when no drive channel leaves the rig's stroke, velocity or acceleration."""
        return not self.violations

    def require_within_limits(self) -> TimeHistory:
        """Return the drive, or raise if it leaves a limit.

        Raises
        ------
        DriveLimitError
            Naming every channel, quantity, time and value over the limit.
        """
        if self.violations:
            raise DriveLimitError(
                "drive exceeds the rig's limits: " + "; ".join(str(v) for v in self.violations)
            )
        return self.drive


def _actuator_section(model: RigModel, fs: float) -> tuple[_Section, tuple[float, float]]:
    """The model's position loop at ``fs`` as one section and its unit steady state (delay
    left out: it only shifts the motion in time); the identity without an actuator."""
    actuator = model.rig.actuator
    if actuator is None:
        return (1.0, 0.0, 0.0, 1.0, 0.0, 0.0), (0.0, 0.0)
    wn = 2 * np.pi * actuator.natural_frequency
    poles = [complex(p) for p in np.roots([1.0, 2 * actuator.damping_ratio * wn, wn**2])]
    return _section_constants(bilinear_sections([], poles, wn**2, fs))


def _limits(model: RigModel) -> tuple[float, float, float]:
    rig = model.rig
    return (float(rig.stroke), float(rig.max_velocity), float(rig.max_acceleration))


_QUANTITIES = ("stroke", "velocity", "acceleration")


def prepare_kernels() -> threading.Thread:
    """Start numba's one-time set-up on a daemon thread, and return the thread.

    A process pays 0.25-0.35 s for it at its first compiled call (numba loads its typing
    and lowering registries), even with every kernel cached on disk. Started before a
    command reads its input, it runs while the reading waits on the disk and numpy, which
    free the GIL. A kernel called meanwhile waits for it (numba's compiler lock), so the
    results do not depend on when it ends.
    """
    from rigdrive import _inverse_kernels as kernels

    thread = threading.Thread(target=kernels.ready, name="rigdrive-kernels", daemon=True)
    thread.start()
    return thread


def predicted_pan(drive: TimeHistory, model: RigModel) -> FloatArray:
    """Pan motion (4, n) the model's position loop makes of a drive (delay left out: it only
    shifts the motion in time). The pans start at rest where the drive starts (a drive need
    not start at neutral).

    Parameters
    ----------
    drive
        Drive channels in m.
    model
        Supplies the position loop (``[rig.actuator]``); without one the pan is the drive.
    """
    if model.rig.actuator is None:
        return drive.values
    from rigdrive import _inverse_kernels as kernels

    return kernels.predicted_pans(np.ascontiguousarray(drive.values),
                                  *_actuator_section(model, drive.fs))


def limit_usage(drive: TimeHistory, model: RigModel) -> dict[str, FloatArray]:
    """Per sample and channel, ``|x| / limit`` for stroke, velocity and acceleration.

    Stroke is taken on the command itself; velocity and acceleration on the pan motion the
    position loop makes of it (:func:`predicted_pan`, central differences), as those limits
    are the actuator's.

    Parameters
    ----------
    drive
        Drive channels in m at the rig's rate.
    model
        Supplies the ``[rig]`` limits and the position loop.
    """
    # Arrays are asked for: numpy's passes make them as fast as a kernel would.
    pan = predicted_pan(drive, model)
    velocity = np.gradient(pan, 1.0 / drive.fs, axis=-1)
    acceleration = np.gradient(velocity, 1.0 / drive.fs, axis=-1)
    return {quantity: np.abs(motion) / limit for quantity, motion, limit in
            zip(_QUANTITIES, (drive.values, velocity, acceleration), _limits(model), strict=True)}


def check_limits(drive: TimeHistory, model: RigModel) -> tuple[LimitViolation, ...]:
    """Check a drive against ``[rig]`` stroke, velocity and acceleration (see
    :func:`limit_usage`); one violation per channel and quantity, at its worst sample.

    Parameters
    ----------
    drive
        Drive channels in m at the rig's rate.
    model
        Supplies the ``[rig]`` limits and the position loop.
    """
    from rigdrive import _inverse_kernels as kernels

    limits = _limits(model)
    values = np.ascontiguousarray(drive.values)
    section, start = _actuator_section(model, drive.fs)
    by_row = np.empty((values.shape[0], 3, 3))
    _on_workers(lambda row: kernels.row_limit_peaks(values, row, section, start, 1.0 / drive.fs,
                                                    limits, by_row[row]),
                range(values.shape[0]))
    violations = []
    for quantity, limit, rows in zip(_QUANTITIES, limits, by_row.transpose(1, 0, 2),
                                     strict=True):
        for row, (worst, at, samples) in enumerate(rows):
            if samples > 0:
                violations.append(LimitViolation(drive.names[row], quantity, int(at) / drive.fs,
                                                 float(worst), limit, int(samples)))
    return tuple(violations)


@dataclass(frozen=True)
class LimitedStep:
    """A drive stepped towards a proposal as far as the rig's limits allow."""

    drive: TimeHistory
    reduced_fraction: float  # share of samples where the step was cut back
    violations: tuple[LimitViolation, ...]  # what is left (empty when the drive is safe)


def step_within_limits(base: TimeHistory, step: FloatArray, model: RigModel, *,
                       window: float = 0.5, passes: int = 12,
                       margin: float = 0.97) -> LimitedStep:
    """``base + alpha(t) step`` with ``alpha`` cut back smoothly where the step would take the
    drive past ``margin`` of a rig limit, and left at one elsewhere.

    ``base`` must be inside the limits (a zero drive, or a drive already checked). Each pass
    halves ``alpha`` over a cosine bump of ``window`` seconds around every sample still
    over; the last pass takes the step out there altogether, leaving ``base``. The window
    is long because ``alpha`` itself must not add velocity: ``alpha' step`` is a velocity.

    Parameters
    ----------
    base
        The drive stepped from, inside the limits.
    step
        The proposed step, (4, n), m.
    model
        Supplies the ``[rig]`` limits and the position loop.
    window
        Length of the cosine bump that cuts ``alpha`` back, s.
    passes
        Halvings at most; the last takes the step out where it is still over.
    margin
        Share of each limit the stepped drive may use.
    """
    from rigdrive import _inverse_kernels as kernels

    section, start = _actuator_section(model, base.fs)
    limits = _limits(model)
    alpha = np.ones_like(step)
    half = max(1, round(window * base.fs / 2))
    values = base.values + step
    over = np.empty(step.shape, dtype=np.bool_)
    for attempt in range(passes):
        if not kernels.over_margin(values, section, start, 1.0 / base.fs, limits, margin, over):
            break
        kernels.cut_back(alpha, over, half, 1.0 if attempt == passes - 1 else 0.5)
        values = base.values + alpha * step
    drive = base.with_values(values)
    return LimitedStep(drive, float(np.mean(alpha < 0.999)), check_limits(drive, model))


#: Corners (Hz) of the zero-phase high-passes that keep :func:`project_into_limits`'s
#: corrections local: an excess of pan acceleration is taken out above the first, one of
#: velocity above the second, so the drive's low-frequency content (what the body feels most)
#: is left alone.
PROJECTION_CORNERS = (6.0, 1.5)
#: Each pass removes this multiple of the excess (a little more than all of it: the
#: high-passes spread it, so one pass alone would leave a few per cent over).
PROJECTION_OVERSHOOT = 1.3
#: How far (s) a correction reaches either side of an excess. The slowest part of it, the
#: 1.5 Hz high-pass run forward and back, decays as ``exp(-6.7 t)``: what lies beyond is
#: below 1e-7 of the correction, so each pass filters only the windows around the excesses.
PROJECTION_REACH = 3.0
#: Excesses smaller than this share of the limit (beyond the margin) are left: they are
#: inside the cut of :func:`step_within_limits` that follows, and after the first each pass
#: takes only about half of what is left (0.5-0.6 of the largest excess stays, on a 10-min
#: step's drive), so chasing them would cost passes over the whole drive.
PROJECTION_TOLERANCE = 0.01


def project_into_limits(drive: TimeHistory, model: RigModel, *, margin: float = 0.95,
                        passes: int = 10) -> TimeHistory:
    """Take the drive's pan velocity and acceleration back inside ``margin`` of the limits by
    removing the high-frequency part of their excess, only around where they exceed.

    Where a step would take a drive past a limit, cutting the whole step back there also
    drops the low-frequency correction the rig needs; the excess of acceleration is almost
    always a short burst of high-frequency content (a linear inverse chasing the impacts of a
    wheel landing, or noise), which this removes instead: the excess beyond the limit,
    integrated to a pan displacement, high-passed (:data:`PROJECTION_CORNERS`), through the
    inverse of the position loop, is subtracted from the drive. Stroke is left to
    :func:`step_within_limits`, which the result still goes through. The drive is changed
    only within :data:`PROJECTION_REACH` of an excess, and not at all where every excess is
    within :data:`PROJECTION_TOLERANCE` of the margin. At the drive's ends the high-passes
    start from the steady state of the end value (a drive fades to rest there).

    Parameters
    ----------
    drive
        Drive channels in m.
    model
        The rig: limits and the position loop that turns drives into pan motion.
    margin
        Share of the limits to stay within (to :data:`PROJECTION_TOLERANCE` of the limit).
    passes
        At most this many corrections.

    Returns
    -------
    TimeHistory
        The drive, unchanged where it is inside the limits.

    Raises
    ------
    InputError
        If the drive does not have the four drive channels' rows.
    """
    from rigdrive import _inverse_kernels as kernels

    fs = drive.fs
    actuator = model.rig.actuator
    command_weights = (0.0, 0.0)
    if actuator is not None:
        wn = 2 * np.pi * actuator.natural_frequency
        command_weights = (2 * actuator.damping_ratio / wn, 1 / wn**2)
    acc_corner, vel_corner = PROJECTION_CORNERS
    acc_pass, acc_steady = _high_pass_section(acc_corner, fs)
    vel_pass, vel_steady = _high_pass_section(vel_corner, fs)
    section, start = _actuator_section(model, fs)
    rig = model.rig
    values = np.array(drive.values, dtype=np.float64)
    if values.shape[0] != len(DRIVE_CHANNELS):
        raise InputError(f"a drive has {len(DRIVE_CHANNELS)} channels, this one "
                         f"{values.shape[0]}")
    # Time-major work arrays, made once: the kernels' lanes are the four channels.
    excess_v, excess_a, command = (np.empty(values.shape[::-1]) for _ in range(3))
    active = np.empty(values.shape[1], dtype=np.bool_)
    reach = round(PROJECTION_REACH * fs)
    tolerance = (PROJECTION_TOLERANCE * rig.max_velocity,
                 PROJECTION_TOLERANCE * rig.max_acceleration)
    for _ in range(passes):
        largest = kernels.pan_excess(values, section, start, 1.0 / fs,
                                     margin * rig.max_velocity, margin * rig.max_acceleration,
                                     excess_v, excess_a, active)
        if largest[0] <= tolerance[0] and largest[1] <= tolerance[1]:
            break
        windows = _windows_around(np.flatnonzero(active), reach, values.shape[1])

        def correct(window: slice) -> None:
            kernels.limit_correction(excess_v[window], excess_a[window], 1.0 / fs, vel_pass,
                                     vel_steady, acc_pass, acc_steady, command_weights,
                                     command[window])

        _on_workers(correct, windows)  # disjoint windows
        for window in windows:
            values[:, window] += PROJECTION_OVERSHOOT * command[window].T
    return drive.with_values(values)


def _high_pass_section(corner: float, fs: float) -> tuple[_Section, tuple[float, float]]:
    """A second-order Butterworth high-pass at ``corner`` Hz as one section, and its unit
    steady state."""
    return _section_constants(butterworth_sections(2, corner, fs, "highpass"))


def _windows_around(samples: npt.NDArray[np.intp], reach: int, n_samples: int) -> list[slice]:
    """Disjoint windows covering every one of ``samples`` (increasing) with ``reach`` samples
    either side, clipped to ``0 .. n_samples``."""
    if samples.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(samples) > 2 * reach)
    firsts = samples[np.concatenate(([0], breaks + 1))]
    lasts = samples[np.concatenate((breaks, [samples.size - 1]))]
    return [slice(max(int(first) - reach, 0), min(int(last) + reach + 1, n_samples))
            for first, last in zip(firsts, lasts, strict=True)]


def cosine_taper(n_samples: int, fs: float, duration: float) -> FloatArray:
    """A window that rises from 0 to 1 over ``duration`` seconds and falls back at the end.

    Parameters
    ----------
    n_samples
        Length of the window.
    fs
        Sample rate, Hz.
    duration
        Length of each fade, s (at most half the window).
    """
    window = np.ones(n_samples)
    rise = _cosine_rise(n_samples, fs, duration)
    if rise.size:
        window[:rise.size] = rise
        window[n_samples - rise.size:] = rise[::-1]
    return window


def _cosine_rise(n_samples: int, fs: float, duration: float) -> FloatArray:
    """The rising fade of :func:`cosine_taper` alone (what the kernels take)."""
    n_fade = min(round(duration * fs), n_samples // 2)
    return 0.5 * (1.0 - np.cos(np.pi * np.arange(n_fade) / max(n_fade, 1)))


_Lanes = tuple[float, float, float, float]
"""One value per lane of a kernel (vertical coordinate or wheel)."""
_Section = tuple[float, float, float, float, float, float]
"""A second-order section ``b0, b1, b2, a0, a1, a2`` (scipy's sos row, ``a0 = 1``)."""
_Pair = tuple[_Section, _Section]
"""Two sections in series: the kernels' unit of a cascade."""


class _IntegratorStage(NamedTuple):
    """One pole pair of the band's high-pass as a trapezoidal state-space section.

    States ``x0, x1`` (a value and its derivative); per sample
    ``x <- transition x + input_gain (u_prev + u)`` and the output is
    ``u + feedback0 x0 + feedback1 x1`` (the second derivative).
    """

    transition: tuple[float, float, float, float]  # row-major 2 x 2
    input_gain: tuple[float, float]
    feedback: tuple[float, float]


class _ChainCoefficients(NamedTuple):
    """Steps 1-4 of the inversion discretised by the trapezoidal rule (the bilinear transform).

    Columns are 4-tuples over the wheels unless named otherwise; ``q``, ``qd``, ``qdd`` are
    the vertical coordinates Z, phi, theta, alpha and their derivatives.
    """

    shaping: _Section
    """``s^2 / B2(s)`` on the vertical accelerations (lanes: coordinates)."""
    integrating: _IntegratorStage
    """``1 / B1(s)`` on the shaped ones: ``q``, ``qd`` as states, ``qdd`` as output."""
    lateral_load: tuple[tuple[float, ...], tuple[float, ...]]
    """Two rows of twelve: the bars' load on Y, psi from ``q``, ``qd``, ``qdd``."""
    lateral_transition: tuple[_Lanes, _Lanes, _Lanes, _Lanes]
    """Columns of the trapezoidal transition of ``[Y, psi, Y', psi']``."""
    lateral_input: tuple[_Lanes, _Lanes]
    """Columns of its input gain (times the sum of this and the previous load)."""
    force_vertical: tuple[_Lanes, ...]
    """Twelve columns: tyre force from ``q``, ``qd``, ``qdd`` (lateral response folded in)."""
    force_lateral: tuple[_Lanes, _Lanes, _Lanes, _Lanes]
    """Four columns: tyre force from the lateral state."""
    tyre_transition: _Lanes
    tyre_input: _Lanes
    tyre_rate: tuple[_Lanes, _Lanes]
    """Deflection rate ``= tyre_rate[0] * force + tyre_rate[1] * deflection``."""
    hub: tuple[_Lanes, _Lanes, _Lanes, _Lanes]
    """Columns: hub height over each wheel from the vertical coordinates."""
    command_weights: tuple[float, float]
    """The position loop inverted: ``command = pan + w0 pan' + w1 pan''``."""
    command_from_rate: _Lanes
    """``w0 + w1 * (-k / c)``: the deflection rate's share of the command."""
    command_from_force_rate: _Lanes
    """``w1 / c``: the force derivative's share of the command, per unit of ``du/dt``."""
    flight_floor: _Lanes
    """A dynamic tyre force below this (N, negative) is a wheel in flight."""
    sample_rate: float


def _trapezoidal(a: FloatArray, b: FloatArray, step: float) -> tuple[FloatArray, FloatArray]:
    """``x' = A x + B u`` by the trapezoidal rule (the bilinear transform in state space):
    ``x[n] = transition x[n-1] + input_gain (u[n-1] + u[n])``."""
    half = 0.5 * step * a
    left = np.eye(a.shape[0]) - half
    transition = np.linalg.solve(left, np.eye(a.shape[0]) + half)
    return (np.asarray(transition, dtype=np.float64),
            np.asarray(np.linalg.solve(left, 0.5 * step * b), dtype=np.float64))


def _integrator_stage(pole: complex, step: float) -> _IntegratorStage:
    """``1 / (s^2 + b1 s + b0)`` of one pole pair, states ``x, x'``, output ``x''``."""
    b1, b0 = -2.0 * pole.real, abs(pole) ** 2
    transition, gain = _trapezoidal(np.array([[0.0, 1.0], [-b0, -b1]]), np.array([0.0, 1.0]),
                                    step)
    return _IntegratorStage(_floats(transition.ravel()), _floats(gain), (-b0, -b1))


def _floats(values: npt.ArrayLike) -> Any:
    """A tuple of Python floats (what the kernels take their constants as)."""
    return tuple(float(v) for v in np.asarray(values, dtype=np.float64).ravel())


def _columns(matrix: FloatArray) -> Any:
    """The columns of a (4, k) matrix as a tuple of 4-tuples."""
    return tuple(_floats(column) for column in np.asarray(matrix).T)


def _pairs(sos: FloatArray) -> Any:
    """Second-order sections as the kernels take them: a tuple of pairs of 6-tuples."""
    rows = [_floats(row) for row in sos]
    return tuple((rows[i], rows[i + 1]) for i in range(0, len(rows), 2))


def _section_constants(sos: FloatArray) -> tuple[_Section, tuple[float, float]]:
    """One section (the first of ``sos``) and its unit steady state, as the kernels take
    them."""
    return _floats(sos[0]), _floats(steady_states(sos)[0])


def _cascade_constants(sos: FloatArray) -> tuple[Any, Any]:
    """A cascade of sections as pairs and the unit steady state of each section, as the
    kernels take them (:func:`~rigdrive._inverse_kernels.zero_phase_four_sections`)."""
    return _pairs(sos), tuple(_floats(row) for row in steady_states(sos))


def _on_workers(task: Callable[[_Item], _Result], items: Sequence[_Item]) -> list[_Result]:
    """``task`` of every item, on up to :attr:`Inverter.workers` threads (the kernels free
    the GIL; the items must not share what they write)."""
    if len(items) <= 1 or Inverter.workers == 1:
        return [task(item) for item in items]
    with ThreadPoolExecutor(max_workers=Inverter.workers) as pool:
        return list(pool.map(task, items))


class _Scratch(threading.local):
    """One thread's block buffers, handed from block to block within one call.

    A fresh page costs a fault, and on a virtual machine the kernel takes microseconds for
    each (copying 236 MB into new memory takes 0.5 s of system time here); faults of
    several threads also queue on one lock. A block that takes its predecessor's buffers
    pays neither.
    """

    def __init__(self) -> None:
        self._arrays: dict[str, npt.NDArray[Any]] = {}

    def take(self, name: str, rows: int, dtype: type = np.float64, *,
             sparse: bool = False) -> npt.NDArray[Any]:
        """A ``(rows, 4)`` buffer of ``dtype``, C-contiguous, its contents undefined.

        ``sparse``: for a buffer written only here and there (the pans around flights), memory
        that takes a page only where it is written (:func:`_sparse_empty`).
        """
        array = self._arrays.get(name)
        if array is None or array.shape[0] < rows:
            array = self._arrays[name] = (_sparse_empty if sparse else np.empty)((rows, 4),
                                                                                  dtype)
        return array[:rows]


def _sparse_empty(shape: tuple[int, int], dtype: type) -> npt.NDArray[Any]:
    """A zeroed array of private anonymous memory in small pages, which the system gives only
    where it is written.

    numpy asks for huge pages for a large array, and one write then takes 2 MiB: on the
    demo's hour (a wheel in flight in 5.5 % of the samples) the pans kept around flights
    took 110 MiB of the inversion so, against 30 MiB in small pages.
    """
    import mmap

    size = max(1, shape[0] * shape[1] * np.dtype(dtype).itemsize)
    if hasattr(mmap, "MAP_PRIVATE"):  # POSIX: private (the default map is shared memory)
        memory = mmap.mmap(-1, size, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    else:
        memory = mmap.mmap(-1, size)
    if hasattr(mmap, "MADV_NOHUGEPAGE"):  # Linux; elsewhere the default pages
        memory.madvise(mmap.MADV_NOHUGEPAGE)
    return np.frombuffer(memory, dtype=dtype, count=shape[0] * shape[1]).reshape(shape)


@dataclass(frozen=True, eq=False)
class _Prepared:
    """A target ready for the blocks: values (4, n), per row the least-squares line's mean
    and slope (per sample, about the middle), and the rise of the fade at either end."""

    values: FloatArray
    mean: FloatArray
    slope: FloatArray
    fade: FloatArray


class Inverter:
    """The linear inverse of one rig model, with every matrix and filter computed once.

    Parameters
    ----------
    model
        The rig model to invert.
    settings
        Band and tapers.

    Notes
    -----
    Signals arrive at the rig's rate. The LTI core runs at an internal rate of
    ``fs / decimation``, twenty times the band's upper edge or more: a controller much faster
    than the band is decimated (``resample_poly``'s linear-phase filters, flat over the band),
    which divides the work. The signal is cut into blocks of at most :attr:`block_seconds`,
    run on up to :attr:`workers` cores; compiled kernels (numba, cached on disk) do the work
    of each, loaded at the first inversion.
    """

    block_seconds = 1024.0
    """Longest processing block; each is padded by :attr:`margin` on either side."""
    workers = min(2, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                  else os.cpu_count() or 1)
    """Blocks processed at once (threads: the kernels release the GIL)."""

    def __init__(self, model: RigModel, settings: InversionSettings | None = None) -> None:
        self.model = model
        self.settings = settings or InversionSettings()
        self.fs = float(model.rig.sample_rate)
        _low, high = self.settings.band
        highest_corner = _HIGHEST_CORNER_FRACTION * self.fs
        if self.settings.lowpass_corner >= highest_corner:
            raise InputError(
                f"band upper edge {high:g} Hz leaves no room for a roll-off below the Nyquist "
                f"frequency of the rig's {self.fs:g} Hz; lower it to at most "
                f"{highest_corner / _LOWPASS_CORNER_RATIO:.4g} Hz"
            )
        self.decimation = max(1, int(self.fs // (_CORE_RATE_PER_BAND_EDGE * high)))
        fs_core = self.fs / self.decimation
        self._fs_core = fs_core
        step = 1.0 / fs_core
        rig = linear_rig(model)
        # Step 1: kinematic map from the four vertical hub accelerations onto Z, phi, theta, alpha.
        self._accel_to_vertical = np.asarray(np.linalg.inv(rig.hub_z[:, _VERTICAL]),
                                             dtype=np.float64)
        # Integration through the band's high-pass H = s^4 / (B1(s) B2(s)) (4th-order
        # Butterworth): x'' = H a gives x, x', x'' = (H / s^2) a, (H / s) a, H a, all proper
        # and consistent. One section shapes, s^2 / B2; the other, 1 / B1, integrates with
        # x and x' as its states (the trapezoidal rule in state space: the same bilinear
        # transfer functions, and x, x' well scaled). The backward pass of H before them
        # makes the band limit zero-phase.
        poles = butterworth_poles(4) * 2 * np.pi * self.settings.highpass_corner
        upper = sorted((p for p in poles if p.imag > 0), key=lambda p: p.real)
        (shaping,) = bilinear_sections([0.0, 0.0], [upper[0], upper[0].conjugate()], 1.0,
                                        fs_core)
        integrating = _integrator_stage(upper[1], step)
        (self._highpass,) = _pairs(bilinear_sections([0.0] * 4, poles, 1.0, fs_core))
        lowpass = butterworth_sections(8, self.settings.lowpass_corner, fs_core)
        self._lowpass, self._lowpass_steady = _cascade_constants(lowpass)
        # The lateral and yaw motion the bars allow, driven through the coupling terms:
        # M_ll q_l'' + D_ll q_l' + K_ll q_l = f_l = -(M_lv q_v'' + D_lv q_v' + K_lv q_v).
        ll, lv = np.ix_(_LATERAL, _LATERAL), np.ix_(_LATERAL, _VERTICAL)
        inverse_mass = np.linalg.inv(rig.mass[ll])
        n_lat = len(_LATERAL)
        lateral_a = np.block([[np.zeros((n_lat, n_lat)), np.eye(n_lat)],
                              [-inverse_mass @ rig.stiffness[ll], -inverse_mass @ rig.damping[ll]]])
        lateral_b = np.vstack([np.zeros((n_lat, n_lat)), inverse_mass])
        lateral_transition, lateral_input = _trapezoidal(lateral_a, lateral_b, step)
        lateral_load = -np.hstack([rig.stiffness[lv], rig.damping[lv], rig.mass[lv]])
        # Step 2 (eq. 2.10 with C = I): u = S^-1 B^T (x' - A x), B = [0; M^-1 Jz^T],
        # i.e. u = P (M q'' + D q' + K q) on the stacked [q; q'; q''].
        b_lower = np.linalg.solve(rig.mass, rig.hub_z.T)
        projection = np.linalg.solve(b_lower.T @ b_lower, b_lower.T) @ np.linalg.inv(rig.mass)
        force_map = projection @ np.hstack([rig.stiffness, rig.damping, rig.mass])
        # With q_l'' = M_ll^-1 (f_l - D_ll q_l' - K_ll q_l) the force is linear in the
        # vertical q, q', q'' and the lateral state [q_l; q_l'].
        # Columns of force_map: q, q', q'' stacked, one block of the coordinates each.
        vertical = [order * _N_COORDINATES + i for order in range(3) for i in _VERTICAL]
        lateral = [order * _N_COORDINATES + i for order in range(2) for i in _LATERAL]
        through_lateral = force_map[:, [2 * _N_COORDINATES + i for i in _LATERAL]] @ inverse_mass
        force_vertical = force_map[:, vertical] + through_lateral @ lateral_load
        force_lateral = force_map[:, lateral] - through_lateral @ np.hstack(
            [rig.stiffness[ll], rig.damping[ll]])
        # A tyre cannot pull: the dynamic force is bounded below by minus the static load.
        loads = np.array([static_wheel_loads(model)[w] for w in WHEELS])
        flight_floor = -(1.0 - self.flight_threshold) * loads
        self._flight_gap = round(self.flight_gap * fs_core)
        # Step 3: tyre deflection e = w - z from u = k e + c e' (eq. 2.12), per wheel.
        k, c = rig.tyre_stiffness, rig.tyre_damping
        # The trapezoidal rule on e' = (u - k e) / c, wheel by wheel.
        tyre_transition = (1 - 0.5 * step * k / c) / (1 + 0.5 * step * k / c)
        tyre_input = 0.5 * step / c / (1 + 0.5 * step * k / c)
        # Step 4: command = w + a w' + b w'' (the position loop inverted).
        actuator = model.rig.actuator
        if actuator is None:
            a_coef, b_coef, advance = 0.0, 0.0, 0.0
        else:
            wn = 2 * np.pi * actuator.natural_frequency
            a_coef, b_coef = 2 * actuator.damping_ratio / wn, 1 / wn**2
            advance = actuator.delay * self.fs
        self._command_weights = (a_coef, b_coef)
        self._chain = _ChainCoefficients(
            shaping=_floats(shaping), integrating=integrating,
            lateral_load=(_floats(lateral_load[0]), _floats(lateral_load[1])),
            lateral_transition=_columns(lateral_transition),
            lateral_input=_columns(lateral_input),
            force_vertical=_columns(force_vertical), force_lateral=_columns(force_lateral),
            tyre_transition=_floats(tyre_transition), tyre_input=_floats(tyre_input),
            tyre_rate=(_floats(1.0 / c), _floats(-k / c)),
            hub=_columns(rig.hub_z[:, _VERTICAL]),
            command_weights=(a_coef, b_coef),
            command_from_rate=_floats(a_coef - b_coef * k / c),
            command_from_force_rate=_floats(b_coef / c),
            flight_floor=_floats(flight_floor),
            sample_rate=fs_core,
        )
        # The delay as an advance by cubic Lagrange taps on x[m-1], x[m], x[m+1], x[m+2]
        # at m + frac (exact to 1e-4 inside the band; ndimage.shift would prefilter the
        # whole signal for a shift of two samples).
        self._advance_whole = int(np.floor(advance))
        frac = advance - self._advance_whole
        self._advance_taps = (
            -frac * (frac - 1) * (frac - 2) / 6, (frac + 1) * (frac - 1) * (frac - 2) / 2,
            -(frac + 1) * frac * (frac - 2) / 2, (frac + 1) * frac * (frac - 1) / 6)
        # Enough for every transient to decay below 1e-7 of its start: the slowest pole of
        # the high-pass (a Butterworth's decays at sin(pi / 8) = 0.38 of its corner) or of
        # the lateral motion; a mode that does not decay at all takes the longest margin.
        decay = -np.concatenate([poles, np.linalg.eigvals(lateral_a)]).real / (2 * np.pi)
        slowest = float(decay.min())
        self.margin = (min(_TRANSIENT_E_FOLDINGS / (2 * np.pi * slowest), _LONGEST_MARGIN)
                       if slowest > 0 else _LONGEST_MARGIN)

    flight_threshold = 0.1
    """A tyre whose total force falls below this fraction of its static load is in flight."""
    flight_gap = 0.015
    """Contact shorter than this (s) between two flights is one flight (no chattering)."""

    # -- blocks -----------------------------------------------------------------------------

    def _blocks(self, n: int) -> tuple[int, list[tuple[int, int]]]:
        """The padding and the ``(start, stop)`` of each block of a signal of ``n`` samples:
        equal blocks, as many as the workers where each stays long against its padding."""
        r = self.decimation
        pad = r * int(np.ceil(self.margin * self.fs / r))
        longest = r * int(self.block_seconds * self.fs / r)
        count = -(-n // longest)
        if count % self.workers and n >= 4 * pad * self.workers:
            count += self.workers - count % self.workers
        length = r * -(-n // (count * r))
        return pad, [(start, min(start + length, n)) for start in range(0, n, length)]

    def _map_blocks(self, task: Callable[[int, int], _Result], n: int) -> list[_Result]:
        """``task(start, stop)`` for every block, on up to :attr:`workers` threads."""
        _pad, blocks = self._blocks(n)
        return _on_workers(lambda block: task(*block), blocks)

    def _core(self, prepared: _Prepared, start: int, stop: int,
              scratch: _Scratch) -> tuple[int, FloatArray]:
        """The padding and one block of the target at the internal rate, time-major
        ``(n, 4)``, mapped onto the vertical coordinates and through the backward pass of the
        high-pass (outside the signal's span the tapered target is at rest)."""
        from rigdrive import _inverse_kernels as kernels

        n = prepared.values.shape[1]
        r = self.decimation
        pad, _blocks = self._blocks(n)
        lo, hi = max(0, start - pad), min(n, stop + pad)
        length = stop - start + 2 * pad
        length += -length % r
        block = scratch.take("block", length)
        kernels.fill_block(prepared.values, lo, hi - lo, pad - (start - lo), prepared.mean,
                           prepared.slope, prepared.fade, self._accel_to_vertical, block,
                           self._highpass, r == 1)
        if r > 1:
            from scipy import signal  # only a decimated core pays scipy.signal's import

            block = np.ascontiguousarray(signal.resample_poly(block, 1, r, axis=0))
            kernels.backward_from_rest(block, self._highpass)
        return pad, block

    def _inverse_block(self, prepared: _Prepared, flights: npt.NDArray[np.bool_] | None,
                       unilateral: bool, out: FloatArray, start: int, stop: int,
                       scratch: _Scratch) -> FloatArray:
        """One block of the faded drive into ``out[:, start:stop]``; its sums for the trend."""
        from rigdrive import _inverse_kernels as kernels

        n = out.shape[1]
        r = self.decimation
        pad, core = self._core(prepared, start, stop, scratch)
        command = core  # the chain writes each sample's command where it read its input
        # Written in full by the chain (found) or below (given).
        airborne = (scratch.take("airborne", core.shape[0], np.bool_) if unilateral
                    else np.zeros((0, 4), dtype=np.bool_))
        mode = kernels.FLIGHTS_NONE
        if unilateral and flights is None:
            mode = kernels.FLIGHTS_FIND
        elif unilateral and flights is not None:
            mode = kernels.FLIGHTS_GIVEN
            full = scratch.take("given", core.shape[0] * r, np.bool_)
            full[:] = False
            lo, hi = max(0, start - pad), min(n, stop + pad)
            offset = pad - (start - lo)
            full[offset:offset + hi - lo] = flights[:, lo:hi].T
            airborne[:] = full[::r]
        # Written (and read) only around flights.
        pan = scratch.take("pan", core.shape[0], sparse=True)
        pan_rate = scratch.take("rate", core.shape[0], sparse=True)
        flying = kernels.causal_chain(core, self._chain, command, mode, airborne, pan, pan_rate,
                                      self._flight_gap)
        if flying:
            if mode == kernels.FLIGHTS_FIND:
                kernels.join_flights(airborne, self._flight_gap)
            kernels.fly_pans(command, pan, pan_rate, airborne, self._command_weights,
                             1.0 / self._fs_core)
        first = pad + self._advance_whole
        if r == 1:
            return kernels.lowpass_advance_and_fade(
                command, self._lowpass, self._lowpass_steady, first, self._advance_taps,
                prepared.fade, out, start, stop - start)
        from scipy import signal  # only a decimated core pays scipy.signal's import

        kernels.zero_phase_four_sections(command, self._lowpass, self._lowpass_steady)
        command = np.ascontiguousarray(signal.resample_poly(command, r, 1, axis=0))
        return kernels.advance_and_fade(command, first, self._advance_taps, prepared.fade,
                                        out, start, stop - start)

    def _band_limited_inverse(self, prepared: _Prepared,
                              flights: npt.NDArray[np.bool_] | None,
                              unilateral: bool) -> FloatArray:
        """Steps 1-4, the zero-phase band limit, the advance and the fades over a whole
        signal, block by block; mean and drift of the faded drive removed."""
        from rigdrive import _inverse_kernels as kernels

        n = prepared.values.shape[1]
        out = np.empty((len(DRIVE_CHANNELS), n))
        scratch = _Scratch()
        sums = sum(self._map_blocks(
            lambda start, stop: self._inverse_block(prepared, flights, unilateral, out,
                                                    start, stop, scratch), n))
        # window * (drive - a - b t) with a, b such that the faded result has zero mean and
        # no linear trend (and, by the window, rests at both ends).
        m0, m1, m2 = kernels.window_moments(prepared.fade, n)
        offset, slope = np.linalg.solve(np.array([[m0, m1], [m1, m2]]), sums)
        self._map_blocks(lambda start, stop: kernels.remove_faded_line(
            out, prepared.fade, offset, slope, start, stop), n)
        return out

    # -- public ---------------------------------------------------------------------------

    def _prepared(self, accelerations: npt.ArrayLike) -> _Prepared:
        """Validated (4, n) accelerations, their straight line and the fade."""
        from rigdrive import _inverse_kernels as kernels

        values = np.ascontiguousarray(accelerations, dtype=np.float64)
        if values.ndim != 2 or values.shape[0] != len(CONTROL_CHANNELS) or values.shape[1] < 2:
            raise InputError(
                f"expected accelerations of shape (4, n >= 2) for {CONTROL_CHANNELS}, got "
                f"{values.shape}"
            )
        # An offset or drift of the sensors must not become a pulse at the fades.
        mean, slope = kernels.linear_trend(values)
        return _Prepared(values, mean, slope,
                         _cosine_rise(values.shape[1], self.fs, self.settings.taper))

    def flights(self, accelerations: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Where the target ``accelerations`` leave each tyre unloaded, (4, n) bool: what
        :meth:`inverse` gives its flight paths.

        Parameters
        ----------
        accelerations
            Target accelerations of the four control channels, (4, n), m/s^2.
        """
        from rigdrive import _inverse_kernels as kernels

        prepared = self._prepared(accelerations)
        n = prepared.values.shape[1]
        out = np.empty((len(CONTROL_CHANNELS), n), dtype=bool)
        scratch = _Scratch()

        def block_flights(start: int, stop: int) -> None:
            pad, core = self._core(prepared, start, stop, scratch)
            rows = core.shape[0]
            airborne = scratch.take("airborne", rows, np.bool_)
            kernels.causal_chain(core, self._chain, core, kernels.FLIGHTS_FIND, airborne,
                                 scratch.take("pan", rows, sparse=True),
                                 scratch.take("rate", rows, sparse=True),
                                 self._flight_gap)
            kernels.join_flights(airborne, self._flight_gap)
            mask = np.repeat(airborne, self.decimation, axis=0)
            out[:, start:stop] = mask[pad:pad + stop - start].T

        self._map_blocks(block_flights, n)
        return out

    def inverse(self, accelerations: npt.ArrayLike, unilateral: bool = True,
                flights: npt.NDArray[np.bool_] | None = None) -> FloatArray:
        """The inverse ``Inv``: (4, n) hub accelerations -> (4, n) drive.

        Band-limited, mean and drift removed, tapered.

        Parameters
        ----------
        accelerations
            Target (or plan) accelerations of the four control channels, m/s^2.
        unilateral
            Treat tyres as unable to pull (the default, and what a target with lift-off
            needs): where a wheel is in flight the pan takes a smooth path below it.
            ``False`` gives the paper's purely linear inverse.
        flights
            Where the wheels are in flight, (4, n) bool (:meth:`flights` of some target);
            by default found from ``accelerations`` themselves.

        Raises
        ------
        InputError
            If ``accelerations`` are not (4, n) with ``n >= 2``, or ``flights`` is not of
            their shape.
        """
        prepared = self._prepared(accelerations)
        if flights is not None and flights.shape != prepared.values.shape:
            raise InputError(f"flights of shape {flights.shape} for accelerations of shape "
                             f"{prepared.values.shape}")
        return self._band_limited_inverse(prepared, flights, unilateral)

    def invert(self, target: TimeHistory,
               control_channels: Sequence[str] = CONTROL_CHANNELS) -> InversionResult:
        """Invert a target into a drive and check the drive against the rig's limits.

        Parameters
        ----------
        target
            Hub accelerations in m/s^2 at the rig's rate; other channels are ignored here
            (monitored, not controlled).
        control_channels
            The four vertical hub channels, in FL, FR, RL, RR order.

        Raises
        ------
        InputError
            If a control channel is missing, its unit is not an acceleration, or the rate
            differs from the rig's.
        """
        drive = self.drive(target, control_channels)
        return InversionResult(drive, check_limits(drive, self.model))

    def drive(self, target: TimeHistory,
              control_channels: Sequence[str] = CONTROL_CHANNELS) -> TimeHistory:
        """The drive of :meth:`invert`, not checked against the limits: for a caller that
        checks it as it writes it (:func:`rigdrive.preprocess.write_drive` with a model).

        Parameters
        ----------
        target, control_channels
            As :meth:`invert`.

        Raises
        ------
        InputError
            As :meth:`invert`.
        """
        drive = self.inverse(self.control_values(target, control_channels))
        return TimeHistory(drive, self.fs, DRIVE_CHANNELS, (LENGTH_UNIT,) * len(DRIVE_CHANNELS),
                           {"model": self.model.name, "kind": "drive"}, copy=False)

    def control_values(self, history: TimeHistory,
                       control_channels: Sequence[str] = CONTROL_CHANNELS) -> FloatArray:
        """The control channels of a target or response as a (4, n) array, validated.

        Parameters
        ----------
        history
            A target or response at the rig's rate.
        control_channels
            The four vertical hub channels, in FL, FR, RL, RR order.

        Raises
        ------
        InputError
            As :meth:`invert`.
        """
        if tuple(control_channels) != CONTROL_CHANNELS:
            raise InputError(
                f"the four actuators control the vertical hub channels {CONTROL_CHANNELS}; "
                f"got {tuple(control_channels)}"
            )
        missing = [c for c in control_channels if c not in history.names]
        if missing:
            raise InputError(
                f"missing control channels {missing}; available: {', '.join(history.names)}"
            )
        if abs(history.fs - self.fs) > 1e-9 * self.fs:
            raise InputError(
                f"signal at {history.fs:g} Hz but the rig runs at {self.fs:g} Hz: resample first"
            )
        for name in control_channels:
            unit = history.unit(name)
            if normalise_unit(unit) not in ("", ACCELERATION_UNIT):
                raise InputError(
                    f"channel {name!r} is in {unit!r}; the inversion needs {ACCELERATION_UNIT}"
                )
        # The history is validated already: its rows without a second check, and without a
        # copy where they follow each other (the usual layout of a target).
        rows = [history.index(name) for name in control_channels]
        if rows == list(range(rows[0], rows[0] + len(rows))):
            return history.values[rows[0]:rows[0] + len(rows)]
        return history.values[rows]


def invert(target: TimeHistory, model: RigModel,
           settings: InversionSettings | None = None) -> InversionResult:
    """Invert ``target`` with ``model``: the one-call form of :class:`Inverter`.

    Parameters
    ----------
    target
        Hub accelerations (m/s^2) at the rig's rate, with the four ``acc_z_*`` channels.
    model
        The rig model.
    settings
        Band, integration high-pass, tapers.
    """
    return Inverter(model, settings).invert(target)
