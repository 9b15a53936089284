"""Time-domain inversion of the reduced rig model (Fuchs et al. 2025, eqs. 2.6-2.12).

Target hub accelerations in, actuator drives out, in one pass of vectorised filtering
(DESIGN.md "Inversion"):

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
that hold every filter's transient (overlap-save): memory stays bounded for hours of data.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import signal

from drivefiles import TimeHistory
from rig_models import WHEELS, RigModel, linear_rig, static_wheel_loads
from rigdrive.errors import DriveLimitError, InputError
from rigdrive.metrics import remove_linear_trend

FloatArray = npt.NDArray[np.float64]

CONTROL_CHANNELS: tuple[str, ...] = tuple(f"acc_z_{w}" for w in WHEELS)
DRIVE_CHANNELS: tuple[str, ...] = tuple(f"drive_{w}" for w in WHEELS)
ACCELERATION_UNIT = "m/s^2"

_VERTICAL = [0, 2, 3, 5]  # Z, phi, theta, alpha: what the four vertical hub channels see
_LATERAL = [1, 4]  # Y, psi: restrained by the bars, seen by no vertical channel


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
        return 0.52 * self.band[0]

    @property
    def lowpass_corner(self) -> float:
        """Corner (Hz) of the 8th-order Butterworth low-pass, applied forward and backward."""
        return 1.33 * self.band[1]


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


def predicted_pan(drive: TimeHistory, model: RigModel) -> FloatArray:
    """Pan motion (4, n) the model's position loop makes of a drive (delay left out: it only
    shifts the motion in time)."""
    actuator = model.rig.actuator
    if actuator is None:
        return drive.values
    wn = 2 * np.pi * actuator.natural_frequency
    poles = [complex(p) for p in np.roots([1.0, 2 * actuator.damping_ratio * wn, wn**2])]
    sos = _bilinear_sos([], poles, wn**2, drive.fs)
    # The pans start at rest where the drive starts (a drive need not start at neutral).
    initial = signal.sosfilt_zi(sos)[:, None, :] * drive.values[:, 0][None, :, None]
    pan, _ = signal.sosfilt(sos, drive.values, axis=-1, zi=initial)
    return np.asarray(pan, dtype=np.float64)


def limit_usage(drive: TimeHistory, model: RigModel) -> dict[str, FloatArray]:
    """Per sample and channel, ``|x| / limit`` for stroke, velocity and acceleration.

    Stroke is taken on the command itself; velocity and acceleration on the pan motion the
    position loop makes of it (:func:`predicted_pan`, central differences), as those limits
    are the actuator's.
    """
    pan = predicted_pan(drive, model)
    velocity = np.gradient(pan, 1.0 / drive.fs, axis=-1)
    acceleration = np.gradient(velocity, 1.0 / drive.fs, axis=-1)
    rig = model.rig
    return {
        "stroke": np.abs(drive.values) / rig.stroke,
        "velocity": np.abs(velocity) / rig.max_velocity,
        "acceleration": np.abs(acceleration) / rig.max_acceleration,
    }


def check_limits(drive: TimeHistory, model: RigModel) -> tuple[LimitViolation, ...]:
    """Check a drive against ``[rig]`` stroke, velocity and acceleration (see
    :func:`limit_usage`); one violation per channel and quantity, at its worst sample."""
    limits = {"stroke": model.rig.stroke, "velocity": model.rig.max_velocity,
              "acceleration": model.rig.max_acceleration}
    violations = []
    for quantity, usage in limit_usage(drive, model).items():
        over = usage > 1.0
        for row in np.nonzero(over.any(axis=-1))[0]:
            worst = int(np.argmax(usage[row]))
            violations.append(LimitViolation(
                drive.names[row], quantity, worst / drive.fs,
                float(usage[row, worst] * limits[quantity]), limits[quantity],
                int(over[row].sum()),
            ))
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
    """
    alpha = np.ones_like(step)
    half = max(1, round(window * base.fs / 2))
    bump = np.hanning(2 * half + 1)
    drive = base.with_values(base.values + step)
    for attempt in range(passes):
        over = np.zeros(step.shape, dtype=bool)
        for usage in limit_usage(drive, model).values():
            over |= usage > margin
        if not over.any():
            break
        cut = np.clip(np.vstack([np.convolve(row, bump, mode="same") for row in over]), 0, 1)
        alpha *= 1.0 - (1.0 if attempt == passes - 1 else 0.5) * cut
        drive = base.with_values(base.values + alpha * step)
    return LimitedStep(drive, float(np.mean(alpha < 0.999)), check_limits(drive, model))


def cosine_taper(n_samples: int, fs: float, duration: float) -> FloatArray:
    """A window that rises from 0 to 1 over ``duration`` seconds and falls back at the end."""
    window = np.ones(n_samples)
    n_fade = min(round(duration * fs), n_samples // 2)
    if n_fade > 0:
        ramp = 0.5 * (1.0 - np.cos(np.pi * np.arange(n_fade) / n_fade))
        window[:n_fade] = ramp
        window[n_samples - n_fade:] = ramp[::-1]
    return window


def _bilinear_sos(zeros: Sequence[complex], poles: Sequence[complex], gain: float,
                  fs: float) -> FloatArray:
    """Bilinear transform of an analog zpk to second-order sections."""
    z, p, k = signal.bilinear_zpk(np.asarray(zeros), np.asarray(poles), gain, fs)
    return np.asarray(signal.zpk2sos(z, p, k), dtype=np.float64)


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
    which divides the work.
    """

    block_seconds = 256.0
    """Length of one processing block; each is padded by :attr:`margin` on either side."""

    def __init__(self, model: RigModel, settings: InversionSettings | None = None) -> None:
        self.model = model
        self.settings = settings or InversionSettings()
        self.fs = float(model.rig.sample_rate)
        _low, high = self.settings.band
        if self.settings.lowpass_corner >= 0.45 * self.fs:
            raise InputError(
                f"band upper edge {high:g} Hz leaves no room for a roll-off below the Nyquist "
                f"frequency of the rig's {self.fs:g} Hz; lower it to at most "
                f"{0.45 * self.fs / 1.33:.4g} Hz"
            )
        # Bilinear filters warp frequency by (w T)^2 / 12: at twenty times the band's top
        # that keeps the round trip inside 1 %; only faster controllers are decimated.
        self.decimation = max(1, int(self.fs // (20 * high)))
        fs_core = self.fs / self.decimation
        self._fs_core = fs_core
        rig = linear_rig(model)
        self._rig = rig
        # Step 1: kinematic map from the four vertical hub accelerations onto Z, phi, theta, alpha.
        self._accel_to_vertical = np.linalg.inv(rig.hub_z[:, _VERTICAL])
        # Integration through the band's high-pass H (4th-order Butterworth): x'' = H a gives
        # x, x', x'' = (H / s^2) a, (H / s) a, H a, all proper and consistent; the backward pass
        # of H at the end makes the band limit zero-phase.
        poles = signal.buttap(4)[1] * 2 * np.pi * self.settings.highpass_corner
        self._integrate_sos = tuple(
            _bilinear_sos([0.0] * order, poles, 1.0, fs_core) for order in (2, 3, 4)
        )
        self._highpass_sos = self._integrate_sos[2]
        self._lowpass_sos = signal.butter(8, self.settings.lowpass_corner, fs=fs_core,
                                          output="sos")
        self._lateral = _LateralDynamics(rig.mass, rig.damping, rig.stiffness, fs_core)
        # Step 2 (eq. 2.10 with C = I): u = S^-1 B^T (x' - A x), B = [0; M^-1 Jz^T],
        # i.e. u = P (M q'' + D q' + K q) on the stacked [q; q'; q''].
        b_lower = np.linalg.solve(rig.mass, rig.hub_z.T)
        projection = np.linalg.solve(b_lower.T @ b_lower, b_lower.T) @ np.linalg.inv(rig.mass)
        self._force_map = projection @ np.hstack([rig.stiffness, rig.damping, rig.mass])
        # A tyre cannot pull: the dynamic force is bounded below by minus the static load.
        loads = np.array([static_wheel_loads(model)[w] for w in WHEELS])
        self._force_floor = -loads[:, None]
        # Step 3: tyre deflection e = w - z from u = k e + c e' (eq. 2.12), per wheel.
        self._tyre_sos = [
            _bilinear_sos([], [-k / c], 1.0 / c, fs_core)
            for k, c in zip(rig.tyre_stiffness, rig.tyre_damping, strict=True)
        ]
        # Step 4: command = w + a w' + b w'' (the position loop inverted).
        actuator = model.rig.actuator
        if actuator is None:
            a_coef, b_coef, self._advance = 0.0, 0.0, 0.0
        else:
            wn = 2 * np.pi * actuator.natural_frequency
            a_coef, b_coef = 2 * actuator.damping_ratio / wn, 1 / wn**2
            self._advance = actuator.delay * self.fs
        self._actuator_terms = (a_coef, b_coef)
        # Enough for every transient to decay below 1e-7 of its start (the slowest pole);
        # an undamped lateral mode (no bars, no damping) would ring forever: capped.
        slowest = min(self.settings.highpass_corner * 0.38, *self._lateral.decay_rates_hz)
        self.margin = min(16.0 / (2 * np.pi * max(slowest, 1e-3)), 60.0)

    # -- the LTI core ---------------------------------------------------------------------

    def _states_and_force(self, accelerations: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Steps 1-2 at the internal rate: ``[q; q'; q'']`` (18, n) and tyre forces (4, n).

        ``accelerations`` have been through the backward pass of the band's high-pass already,
        so the forward integration completes a zero-phase band limit and the forces are in
        phase with the target where flights are judged.
        """
        vertical = self._accel_to_vertical @ accelerations
        n = vertical.shape[1]
        states = np.empty((18, n))  # [q; q'; q''], six coordinates each
        for order, sos in enumerate(self._integrate_sos):
            states[[6 * order + i for i in _VERTICAL]] = signal.sosfilt(sos, vertical)
        q, qd, qdd = states[:6], states[6:12], states[12:]
        q[_LATERAL], qd[_LATERAL], qdd[_LATERAL] = self._lateral.respond(q, qd, qdd)
        force: FloatArray = self._force_map @ states
        return states, force

    def _command_from_block(self, accelerations: FloatArray,
                            airborne: npt.NDArray[np.bool_] | None,
                            find_flights: bool = False) -> FloatArray:
        """Steps 1-4 at the internal rate: (4, n) accelerations -> (4, n) command, the pans
        taking their flight paths where ``airborne`` (or, with ``find_flights``, where these
        accelerations' own forces say; neither: the linear inverse throughout)."""
        states, force = self._states_and_force(accelerations)
        if find_flights:
            airborne = self._flights(force)
        q, qd, qdd = states[:6], states[6:12], states[12:]
        rig = self._rig
        k, c = rig.tyre_stiffness[:, None], rig.tyre_damping[:, None]
        deflection = np.vstack([
            signal.sosfilt(sos, force[i]) for i, sos in enumerate(self._tyre_sos)
        ])
        deflection_rate = (force - k * deflection) / c
        # The one derivative no filter output provides: u' by a fourth-order central
        # difference (error (w T)^4 / 30: 3e-4 at 50 Hz and 1024 Hz).
        deflection_accel = (_derivative(force, self._fs_core) - k * deflection_rate) / c
        pan = rig.hub_z @ q + deflection
        pan_rate = rig.hub_z @ qd + deflection_rate
        pan_accel = rig.hub_z @ qdd + deflection_accel
        if airborne is not None and airborne.any():
            self._pan_in_flight(pan, pan_rate, pan_accel, airborne)
        a_coef, b_coef = self._actuator_terms
        command: FloatArray = pan + a_coef * pan_rate + b_coef * pan_accel
        return command

    flight_threshold = 0.1
    """A tyre whose total force falls below this fraction of its static load is in flight."""
    flight_gap = 0.015
    """Contact shorter than this (s) between two flights is one flight (no chattering)."""

    def _flights(self, force: FloatArray) -> npt.NDArray[np.bool_]:
        """Where each wheel is off its pan, (4, n) bool, from the dynamic tyre forces."""
        flying = force < (1.0 - self.flight_threshold) * self._force_floor
        gap = round(self.flight_gap * self._fs_core)
        for row in np.nonzero(flying.any(axis=1))[0]:
            starts, stops = _intervals(flying[row])
            for stop, start in zip(stops[:-1], starts[1:], strict=True):
                if start - stop <= gap:
                    flying[row, stop:start] = True
        return flying

    def _pan_in_flight(self, pan: FloatArray, pan_rate: FloatArray, pan_accel: FloatArray,
                       airborne: npt.NDArray[np.bool_]) -> None:
        """Choose the pans' paths while their wheels are off (in place).

        Where the target leaves a tyre unloaded, the linear inverse keeps the pan just under
        it, chasing the flying wheel up and back, which costs stroke and velocity and gains
        nothing: any pan below the tyre gives the same flight. The pan takes instead the
        smooth cubic from take-off to landing (position and velocity matched at both), kept
        below the linear path so it never pushes the tyre.
        """
        step = 1.0 / self._fs_core
        n = pan.shape[1]
        for row in np.nonzero(airborne.any(axis=1))[0]:
            for start, stop in zip(*_intervals(airborne[row]), strict=True):
                before, after = max(start - 1, 0), min(stop, n - 1)
                duration = (after - before) * step
                if duration <= 0:
                    continue
                t = (np.arange(before, after + 1) - before) * step / duration
                p0, p1 = pan[row, before], pan[row, after]
                m0, m1 = pan_rate[row, before] * duration, pan_rate[row, after] * duration
                cubic = ((2 * t**3 - 3 * t**2 + 1) * p0 + (t**3 - 2 * t**2 + t) * m0
                         + (-2 * t**3 + 3 * t**2) * p1 + (t**3 - t**2) * m1)
                path = np.minimum(cubic, pan[row, before:after + 1])
                pan[row, before:after + 1] = path
                rate = np.gradient(path, step)
                pan_rate[row, before:after + 1] = rate
                pan_accel[row, before:after + 1] = np.gradient(rate, step)

    def _core_blocks(self, accelerations: FloatArray
                     ) -> Iterator[tuple[int, int, int, FloatArray]]:
        """Blocks of the signal at the internal rate, each padded by the margin and through
        the backward pass of the high-pass: ``(start, stop, pad, core)``."""
        n = accelerations.shape[1]
        r = self.decimation
        pad = r * int(np.ceil(self.margin * self.fs / r))
        block = r * int(self.block_seconds * self.fs / r)
        padded = np.zeros((accelerations.shape[0], block + 2 * pad))
        for start in range(0, n, block):
            stop = min(start + block, n)
            lo, hi = max(0, start - pad), min(n, stop + pad)
            length = stop - start + 2 * pad
            length += -length % r
            buffer = padded[:, :length]
            buffer[:] = 0.0  # the tapered target is at rest outside its span
            offset = pad - (start - lo)
            buffer[:, offset:offset + hi - lo] = accelerations[:, lo:hi]
            core = buffer if r == 1 else signal.resample_poly(buffer, 1, r, axis=-1)
            yield start, stop, pad, signal.sosfilt(self._highpass_sos, core[:, ::-1])[:, ::-1]

    def _band_limited_inverse(self, accelerations: FloatArray,
                              flights: npt.NDArray[np.bool_] | None,
                              unilateral: bool) -> FloatArray:
        """Steps 1-4 and the zero-phase band limit over a whole signal, block by block."""
        n = accelerations.shape[1]
        r = self.decimation
        out = np.empty((len(DRIVE_CHANNELS), n))
        for start, stop, pad, core in self._core_blocks(accelerations):
            airborne = None
            if unilateral and flights is not None:
                full = np.zeros((flights.shape[0], core.shape[1] * r), dtype=bool)
                lo, hi = max(0, start - pad), min(n, stop + pad)
                offset = pad - (start - lo)
                full[:, offset:offset + hi - lo] = flights[:, lo:hi]
                airborne = full[:, ::r]
            command = self._command_from_block(core, airborne,
                                               find_flights=unilateral and flights is None)
            command = signal.sosfiltfilt(self._lowpass_sos, command, padtype=None)
            if r > 1:
                command = signal.resample_poly(command, r, 1, axis=-1)
            out[:, start:stop] = _advanced(command, self._advance)[:, pad:pad + stop - start]
        return out

    # -- public ---------------------------------------------------------------------------

    def _prepared(self, accelerations: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Validated (4, n) accelerations without offset and drift, faded; and the fade."""
        values = np.asarray(accelerations, dtype=np.float64)
        if values.ndim != 2 or values.shape[0] != len(CONTROL_CHANNELS):
            raise InputError(
                f"expected accelerations of shape (4, n) for {CONTROL_CHANNELS}, got {values.shape}"
            )
        window = cosine_taper(values.shape[1], self.fs, self.settings.taper)
        # An offset or drift of the sensors must not become a pulse at the fades.
        return remove_linear_trend(values) * window, window

    def flights(self, accelerations: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Where the target ``accelerations`` leave each tyre unloaded, (4, n) bool: what
        :meth:`inverse` gives its flight paths."""
        prepared, _ = self._prepared(accelerations)
        n = prepared.shape[1]
        out = np.zeros((len(CONTROL_CHANNELS), n), dtype=bool)
        for start, stop, pad, core in self._core_blocks(prepared):
            mask = np.repeat(self._flights(self._states_and_force(core)[1]), self.decimation,
                             axis=1)
            out[:, start:stop] = mask[:, pad:pad + stop - start]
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
        """
        prepared, window = self._prepared(accelerations)
        if flights is not None and flights.shape != prepared.shape:
            raise InputError(f"flights of shape {flights.shape} for accelerations of shape "
                             f"{prepared.shape}")
        drive = self._band_limited_inverse(prepared, flights, unilateral)
        return _faded_without_trend(drive, window)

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
        drive = self.inverse(self.control_values(target, control_channels))
        history = TimeHistory(drive, self.fs, DRIVE_CHANNELS, ("m",) * len(DRIVE_CHANNELS),
                              {"model": self.model.name, "kind": "drive"})
        return InversionResult(history, check_limits(history, self.model))

    def control_values(self, history: TimeHistory,
                       control_channels: Sequence[str] = CONTROL_CHANNELS) -> FloatArray:
        """The control channels of a target or response as a (4, n) array, validated.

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
            if unit not in ("", ACCELERATION_UNIT, "m/s²", "m/s2"):
                raise InputError(
                    f"channel {name!r} is in {unit!r}; the inversion needs {ACCELERATION_UNIT}"
                )
        return history.select(control_channels).values


def _intervals(mask: npt.NDArray[np.bool_]) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Starts and stops (exclusive) of the runs of True in a 1-D mask."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]


def _faded_without_trend(values: FloatArray, window: FloatArray) -> FloatArray:
    """``window * (values - a - b t)`` per row, with ``a, b`` chosen so that the faded result
    has zero mean and no linear trend (and, by the window, rests at both ends)."""
    n = values.shape[-1]
    t = np.arange(n, dtype=np.float64) - (n - 1) / 2
    faded = values * window
    basis = np.vstack([window, window * t])  # what a and b add to the faded signal
    gram = np.array([[basis[0].sum(), basis[1].sum()], [basis[0] @ t, basis[1] @ t]])
    moments = np.vstack([faded.sum(axis=-1), faded @ t])  # (2, rows)
    coefficients = np.linalg.solve(gram, moments)  # (2, rows)
    result: FloatArray = faded - coefficients.T @ basis
    return result


def _advanced(values: FloatArray, samples: float) -> FloatArray:
    """``values`` advanced in time by a fractional number of samples (cubic Lagrange).

    Hand-written because ``ndimage.shift`` costs a spline prefilter over the whole signal
    for a shift of two samples; four taps are exact to 1e-4 inside the band.
    """
    if samples == 0:
        return values
    whole = int(np.floor(samples))
    frac = samples - whole
    # Lagrange weights for points x[m-1], x[m], x[m+1], x[m+2] evaluated at m + frac.
    taps = (-frac * (frac - 1) * (frac - 2) / 6, (frac + 1) * (frac - 1) * (frac - 2) / 2,
            -(frac + 1) * frac * (frac - 2) / 2, (frac + 1) * frac * (frac - 1) / 6)
    padded = np.pad(values, ((0, 0), (1, whole + 2)), mode="edge")
    n = values.shape[1]
    out = np.zeros_like(values)
    for i, tap in enumerate(taps):
        out += tap * padded[:, whole + i:whole + i + n]
    return out


def _derivative(values: FloatArray, fs: float) -> FloatArray:
    """Fourth-order central difference along the last axis (second order at the two ends)."""
    out = np.gradient(values, 1.0 / fs, axis=-1)
    if values.shape[-1] >= 5:
        out[..., 2:-2] = (values[..., :-4] - 8 * values[..., 1:-3] + 8 * values[..., 3:-1]
                          - values[..., 4:]) * (fs / 12.0)
    return out


class _LateralDynamics:
    """Lateral and yaw motion driven by the vertical coordinates through the rig's bars.

    ``M_ll q_l'' + D_ll q_l' + K_ll q_l = -(M_lv q_v'' + D_lv q_v' + K_lv q_v)``, simulated in
    modal coordinates: one complex first-order recursion per mode pair (bilinear, like the
    integrators), so the cost is a handful of ``lfilter`` passes however stiff the bars are.
    """

    def __init__(self, mass: FloatArray, damping: FloatArray, stiffness: FloatArray,
                 fs: float) -> None:
        ll = np.ix_(_LATERAL, _LATERAL)
        lv = np.ix_(_LATERAL, _VERTICAL)
        self._coupling = (mass[lv], damping[lv], stiffness[lv])
        self._mass, self._damping, self._stiffness = mass[ll], damping[ll], stiffness[ll]
        n = len(_LATERAL)
        inverse_mass = np.linalg.inv(self._mass)
        a = np.block([[np.zeros((n, n)), np.eye(n)],
                      [-inverse_mass @ self._stiffness, -inverse_mass @ self._damping]])
        b = np.vstack([np.zeros((n, n)), inverse_mass])
        eigenvalues, vectors = np.linalg.eig(a)
        keep = eigenvalues.imag >= 0  # one of each conjugate pair (real ones kept once)
        self._weights = np.where(eigenvalues[keep].imag > 0, 2.0, 1.0)
        self._modes = vectors[:, keep]
        self._modal_input = np.linalg.solve(vectors, b)[keep]
        step = 1.0 / fs
        lam = eigenvalues[keep]
        self._pole = (1 + lam * step / 2) / (1 - lam * step / 2)
        self._gain = (step / 2) / (1 - lam * step / 2)
        self.decay_rates_hz = tuple(float(-x.real / (2 * np.pi)) for x in lam)

    def respond(self, q: FloatArray, qd: FloatArray, qdd: FloatArray
                ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Lateral coordinates (q_l, q_l', q_l'') for the vertical ones in ``q, qd, qdd``."""
        m_lv, d_lv, k_lv = self._coupling
        force = -(m_lv @ qdd[_VERTICAL] + d_lv @ qd[_VERTICAL] + k_lv @ q[_VERTICAL])
        drive = self._modal_input @ force
        modal = np.vstack([
            signal.lfilter([gain, gain], [1.0, -pole], drive[i])
            for i, (pole, gain) in enumerate(zip(self._pole, self._gain, strict=True))
        ])
        state = np.real((self._modes * self._weights) @ modal)
        n = len(_LATERAL)
        q_l, qd_l = state[:n], state[n:]
        qdd_l = np.linalg.solve(self._mass, force - self._damping @ qd_l - self._stiffness @ q_l)
        return q_l, qd_l, qdd_l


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
