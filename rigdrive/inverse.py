"""Time-domain inversion of the reduced rig model (Fuchs et al. 2025, eqs. 2.6-2.12).

Target hub accelerations in, actuator drives out, in one linear time-invariant pass of
vectorised filtering (DESIGN.md "Inversion"):

1. hub accelerations -> generalised accelerations by the kinematic least-squares map; drift-free
   integration to velocities and displacements; the lateral and yaw motion that the bars allow
   (no sensor sees it on the rig) from the model's own dynamics;
2. tyre forces ``u = S^-1 B^T C^T (x' - A x)`` (eq. 2.10, Moore-Penrose with more states than
   inputs; ``S^-1`` computed once);
3. pan displacement from force per wheel, the tyre ODE of eq. 2.12;
4. the actuator's position loop inverted inside the band, its delay compensated by an advance;
5. band limit, mean and drift removed, cosine tapers, limits checked.

Integration, steps 2-4 and the zero-phase completion are LTI, so the long signal is cut into
blocks with margins that hold every filter's transient (overlap-save): memory stays bounded
for hours of data and each block stays in cache.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy import signal

from drivefiles import TimeHistory
from rig_models import WHEELS, RigModel, linear_rig
from rigdrive.errors import DriveLimitError, InputError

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
        if self.taper < 0:
            raise InputError(f"taper must not be negative, got {self.taper:g} s")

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
            f"{self.channel}: {self.quantity} {self.value:+.4g} {unit} at t = {self.time:.3f} s "
            f"exceeds the limit {self.limit:.4g} {unit} ({self.samples} samples over)"
        )


@dataclass(frozen=True)
class InversionResult:
    """A drive and its check against the rig's limits."""

    drive: TimeHistory
    violations: tuple[LimitViolation, ...] = ()
    notes: tuple[str, ...] = field(default=())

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


def check_limits(drive: TimeHistory, model: RigModel) -> tuple[LimitViolation, ...]:
    """Check a drive against ``[rig]`` stroke, velocity and acceleration.

    Velocity and acceleration are central differences of the drive.
    """
    values = drive.values
    velocity = np.gradient(values, 1.0 / drive.fs, axis=-1)
    acceleration = np.gradient(velocity, 1.0 / drive.fs, axis=-1)
    rig = model.rig
    violations = []
    for quantity, data, limit in (("stroke", values, rig.stroke),
                                  ("velocity", velocity, rig.max_velocity),
                                  ("acceleration", acceleration, rig.max_acceleration)):
        over = np.abs(data) > limit
        for row in np.nonzero(over.any(axis=-1))[0]:
            worst = int(np.argmax(np.abs(data[row])))
            violations.append(LimitViolation(
                drive.names[row], quantity, worst / drive.fs, float(data[row, worst]), limit,
                int(over[row].sum()),
            ))
    return tuple(violations)


def cosine_taper(n_samples: int, fs: float, duration: float) -> FloatArray:
    """A window that rises from 0 to 1 over ``duration`` seconds and falls back at the end."""
    window = np.ones(n_samples)
    n_fade = min(int(round(duration * fs)), n_samples // 2)
    if n_fade > 0:
        ramp = 0.5 * (1.0 - np.cos(np.pi * np.arange(n_fade) / n_fade))
        window[:n_fade] = ramp
        window[n_samples - n_fade:] = ramp[::-1]
    return window


def _bilinear_sos(zeros: Sequence[complex], poles: Sequence[complex], gain: float,
                  fs: float) -> FloatArray:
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
    ``fs / decimation`` (still ten times the band's upper edge or more): the band ends far below
    the controller's Nyquist frequency, and halving the samples halves the work. Decimation and
    interpolation use ``resample_poly``'s linear-phase filters, flat over the band.
    """

    block_seconds = 256.0
    """Length of one processing block; each is padded by :attr:`margin` on either side."""

    def __init__(self, model: RigModel, settings: InversionSettings | None = None) -> None:
        self.model = model
        self.settings = settings or InversionSettings()
        self.fs = float(model.rig.sample_rate)
        low, high = self.settings.band
        if self.settings.lowpass_corner >= 0.45 * self.fs:
            raise InputError(
                f"band upper edge {high:g} Hz leaves no room for a roll-off below the Nyquist "
                f"frequency of the rig's {self.fs:g} Hz; lower it to at most "
                f"{0.45 * self.fs / 1.33:.4g} Hz"
            )
        self.decimation = max(1, int(self.fs // (10 * high)))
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
        self._lowpass_sos = signal.butter(8, self.settings.lowpass_corner, fs=fs_core,
                                          output="sos")
        self._backward_sos = np.vstack([self._integrate_sos[2], self._lowpass_sos])
        self._lateral = _LateralDynamics(rig.mass, rig.damping, rig.stiffness, fs_core)
        # Step 2 (eq. 2.10 with C = I): u = S^-1 B^T (x' - A x), B = [0; M^-1 Jz^T],
        # i.e. u = P (M q'' + D q' + K q) on the stacked [q; q'; q''].
        b_lower = np.linalg.solve(rig.mass, rig.hub_z.T)
        projection = np.linalg.solve(b_lower.T @ b_lower, b_lower.T) @ np.linalg.inv(rig.mass)
        self._force_map = projection @ np.hstack([rig.stiffness, rig.damping, rig.mass])
        # Step 3: tyre deflection e = w - z from u = k e + c e' (eq. 2.12), per wheel.
        self._tyre_sos = [
            _bilinear_sos([], [-k / c], 1.0 / c, fs_core)
            for k, c in zip(rig.tyre_stiffness, rig.tyre_damping, strict=True)
        ]
        # Step 4: command = w + a w' + b w'' (the position loop inverted), with w = z + e,
        # w' = z' + (u - k e)/c, w'' = z'' + u'/c - (k/c)(u - k e)/c. Collected per term:
        actuator = model.rig.actuator
        k, c = rig.tyre_stiffness, rig.tyre_damping
        if actuator is None:
            a_coef, b_coef, self._advance = 0.0, 0.0, 0.0
        else:
            wn = 2 * np.pi * actuator.natural_frequency
            a_coef, b_coef = 2 * actuator.damping_ratio / wn, 1 / wn**2
            self._advance = actuator.delay * self.fs
        self._hub_map = np.hstack([rig.hub_z, a_coef * rig.hub_z, b_coef * rig.hub_z])
        self._gain_deflection = (1 - a_coef * k / c + b_coef * k**2 / c**2)[:, None]
        self._gain_force = (a_coef / c - b_coef * k / c**2)[:, None]
        self._gain_force_rate = (b_coef / c)[:, None]
        # Enough for every transient to decay below 1e-7 of its start (the slowest pole);
        # an undamped lateral mode (no bars, no damping) would ring forever: capped.
        slowest = min(self.settings.highpass_corner * 0.38, *self._lateral.decay_rates_hz)
        self.margin = min(16.0 / (2 * np.pi * max(slowest, 1e-3)), 60.0)

    # -- the LTI core ---------------------------------------------------------------------

    def _command_from_block(self, accelerations: FloatArray) -> FloatArray:
        """Steps 1-4 at the internal rate: (4, n) accelerations -> (4, n) command."""
        vertical = signal.sosfilt(self._lowpass_sos, self._accel_to_vertical @ accelerations)
        n = vertical.shape[1]
        states = np.empty((18, n))  # [q; q'; q''], six coordinates each
        for order, sos in enumerate(self._integrate_sos):
            states[[6 * order + i for i in _VERTICAL]] = signal.sosfilt(sos, vertical)
        q, qd, qdd = states[:6], states[6:12], states[12:]
        q[_LATERAL], qd[_LATERAL], qdd[_LATERAL] = self._lateral.respond(q, qd, qdd)
        force = self._force_map @ states
        deflection = np.vstack([
            signal.sosfilt(sos, force[i]) for i, sos in enumerate(self._tyre_sos)
        ])
        # The one derivative no filter output provides: u' by a fourth-order central
        # difference (error (w T)^4 / 30, under 1e-3 at the band's edge).
        command = (self._hub_map @ states + self._gain_deflection * deflection
                   + self._gain_force * force
                   + self._gain_force_rate * _derivative(force, self._fs_core))
        return command

    def _band_limited_inverse(self, accelerations: FloatArray) -> FloatArray:
        """Steps 1-4 and the zero-phase band limit over a whole signal, block by block."""
        n = accelerations.shape[1]
        r = self.decimation
        pad = r * int(np.ceil(self.margin * self.fs / r))
        block = r * int(self.block_seconds * self.fs / r)
        out = np.empty((len(DRIVE_CHANNELS), n))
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
            command = self._command_from_block(core)
            command = signal.sosfilt(self._backward_sos, command[:, ::-1])[:, ::-1]
            if r > 1:
                command = signal.resample_poly(command, r, 1, axis=-1)
            out[:, start:stop] = _advanced(command, self._advance)[:, pad:pad + stop - start]
        return out

    # -- public ---------------------------------------------------------------------------

    def inverse(self, accelerations: npt.ArrayLike) -> FloatArray:
        """The linear inverse ``Inv``: (4, n) hub accelerations -> (4, n) drive.

        Band-limited, mean and drift removed, tapered. Used for targets and iteration errors.
        """
        values = np.asarray(accelerations, dtype=np.float64)
        if values.ndim != 2 or values.shape[0] != len(CONTROL_CHANNELS):
            raise InputError(
                f"expected accelerations of shape (4, n) for {CONTROL_CHANNELS}, got {values.shape}"
            )
        window = cosine_taper(values.shape[1], self.fs, self.settings.taper)
        drive = self._band_limited_inverse(values * window)
        _remove_linear_trend(drive)
        drive *= window
        return drive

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


def _remove_linear_trend(values: FloatArray) -> None:
    """Subtract each row's least-squares line, in place (closed form: ``detrend`` solves a
    full least-squares problem, twenty times slower on hours of data)."""
    n = values.shape[-1]
    t = np.arange(n, dtype=np.float64) - (n - 1) / 2
    mean = values.mean(axis=-1, keepdims=True)
    slope = (values @ t)[:, None] / max(float(t @ t), 1.0)
    values -= mean
    values -= slope * t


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
