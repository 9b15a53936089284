"""The nonlinear simulated four-poster: the tractor of a model file on four servo actuators.

The body is the reduced linear model of :func:`rig_models.linear_rig` (six coordinates
``q = [Z, Y, phi, theta, psi, alpha]`` about the static equilibrium, bars and pan lateral
stiffness), driven by what the linear model leaves out:

- unilateral progressive tyres: ``F = k0 delta + k2 delta^2 + c delta'`` in contact, clipped at
  zero (a tyre never pulls), with ``k0``, ``k2`` chosen so that the slope at the static
  deflection is the model's stiffness ``k``; a tyre off its pan carries no lateral force either;
- end stops on the front axle's roll ``alpha``;
- a second-order position loop per actuator with a pure delay, velocity and stroke saturation;
- Gaussian sensor noise on the accelerations.

At small amplitude it reproduces :func:`rig_models.drive_frequency_response`, so the linear
inverse that makes drives and this rig describe the same tractor.

Integration: classic fourth-order Runge-Kutta at ``simulation.substeps`` fixed steps per
controller sample, in a numba kernel (imported with the first :class:`SimulatedRig`, compiled on
its first ``advance`` and cached on disk). The setpoint is **linearly interpolated** between
controller samples (a controller ramps from one setpoint to the next; a zero-order hold would
add half a sample of lag), and the delay line reads that same piecewise-linear command at
``t - delay``, which is the delay line's linear interpolation at a fractional delay. Output
sample ``j`` is the state at ``t_j = j / fs`` after the command ramped from setpoint ``j - 1``
to setpoint ``j``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from drivefiles import TimeHistory
from rig_models import (
    ACCELERATION_CHANNELS,
    COORDINATES,
    DRIVE_CHANNELS,
    RESPONSE_CHANNELS,
    RESPONSE_UNITS,
    WHEELS,
    RigModel,
    gravity_load,
    linear_rig,
    static_wheel_loads,
)
from rigdrive.errors import InputError
from rigdrive.rigs._base import RigBackend

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_N_COORDINATES = len(COORDINATES)  # six: the kernel's derivative is written out for six
_N_WHEELS = len(WHEELS)
# The response's rows: the accelerations (which carry sensor noise) first, then the pans.
_N_ACCELERATIONS = len(ACCELERATION_CHANNELS)
# Kernel state vector: q (6), q' (6), pan position w (4), pan velocity w' (4).
_PAN = 2 * _N_COORDINATES
_PAN_VELOCITY = _PAN + _N_WHEELS
_N_STATE = _PAN_VELOCITY + _N_WHEELS
_NOISE_CHUNK = 2**16  # controller samples of noise drawn at once


class RigStep(NamedTuple):
    """What one :meth:`SimulatedRig.advance_detailed` call recorded, per controller sample;
    the kernel writes into these arrays.

    Attributes
    ----------
    response
        ``(12, n)`` in :data:`~rig_models.RESPONSE_CHANNELS` order: hub accelerations (m/s^2,
        with sensor noise) and pan positions (m).
    tyre_force
        ``(4, n)`` vertical tyre force per wheel (N, compression positive, the static load
        included); exactly 0 while a tyre is off its pan.
    airborne
        ``(4, n)``: the tyre carries no compressive force (``tyre_force <= 0``).
    stroke_saturated
        ``(n,)``: some actuator sat on its stroke limit during the sample.
    velocity_saturated
        ``(n,)``: some actuator ran at its velocity limit during the sample.
    axle_stop
        ``(n,)``: the front axle rested on an end stop at the sample instant.
    """

    response: FloatArray
    tyre_force: FloatArray
    airborne: BoolArray
    stroke_saturated: BoolArray
    velocity_saturated: BoolArray
    axle_stop: BoolArray


def _simulate_samples(commands: FloatArray, state: FloatArray, p: _RigParameters,
                      recording: RigStep) -> None:  # pragma: no cover - compiled by numba
    """Integrate the rig over ``commands[:, p.history_length:]``; the kernel numba compiles.

    ``commands`` holds ``p.history_length`` past setpoints and then the new ones. The command
    at RK4 stage ``c`` (0: start, 1: middle, 2: end) of substep ``m`` of output sample ``j`` is
    ``(1 - f) commands[i - 1] + f commands[i]`` with ``i = history_length + j - 1 +
    stage_shift[m, c]`` and ``f = stage_fraction[m, c]``: the piecewise-linear command, delayed.
    Integer shift and fraction are precomputed once, so block boundaries do not change a bit;
    the last stage of a sample is the first of the next, so its derivative is taken once.
    ``state`` is updated in place; the outputs are written into ``recording`` in place. Every
    parameter is read from ``p`` by name.
    """
    history_length, stage_shift, stage_fraction = (p.history_length, p.stage_shift,
                                                   p.stage_fraction)
    step = p.step
    stiffness_acceleration, damping_acceleration = p.stiffness_acceleration, p.damping_acceleration
    vertical_acceleration, lateral_acceleration = p.vertical_acceleration, p.lateral_acceleration
    stop_acceleration = p.stop_acceleration
    hub_z, hub_y, static_deflection = p.hub_z, p.hub_y, p.static_deflection
    linear_coefficient, quadratic_coefficient = p.linear_coefficient, p.quadratic_coefficient
    tyre_damping, static_load = p.tyre_damping, p.static_load
    lateral_stiffness, static_lateral = p.lateral_stiffness, p.static_lateral
    lift_off, has_actuator = p.lift_off, p.has_actuator
    natural_frequency, damping_ratio = p.natural_frequency, p.damping_ratio
    stroke, max_velocity = p.stroke, p.max_velocity
    stop_angle, stop_stiffness = p.stop_angle, p.stop_stiffness
    response, tyre_force, airborne = recording.response, recording.tyre_force, recording.airborne
    stroke_saturated = recording.stroke_saturated
    velocity_saturated = recording.velocity_saturated
    axle_stop = recording.axle_stop
    n_substeps = stage_shift.shape[0]
    n_samples = commands.shape[1] - history_length
    omega2 = natural_frequency * natural_frequency
    two_zeta_omega = 2.0 * damping_ratio * natural_frequency
    stage_command = np.empty((3, _N_WHEELS))
    start = np.empty(_N_STATE)
    stage_state = np.empty(_N_STATE)
    k1 = np.empty(_N_STATE)
    k2 = np.empty(_N_STATE)
    k3 = np.empty(_N_STATE)
    k4 = np.empty(_N_STATE)
    out = np.empty(_N_STATE)
    force = np.empty(_N_WHEELS)

    def pan_velocity(x: FloatArray, w: int) -> float:
        # The valve limits the flow inside a step too, not only at its end; otherwise the
        # RK4 stages carry the pan past the velocity limit by a few per cent.
        return float(min(max(x[_PAN_VELOCITY + w], -max_velocity), max_velocity))

    def derivative(x: FloatArray, command: FloatArray, dx: FloatArray,
                   wheel_force: FloatArray) -> None:
        # The six accelerations (q'' = M^-1 (forces), M^-1 taken into the matrices once) are
        # summed in locals a0 .. a5, not in an array: stores into an array the compiler cannot
        # prove apart from the matrices serialise the sums. Both made the kernel ~1.4x faster.
        a0 = a1 = a2 = a3 = a4 = a5 = 0.0
        # Tyres: vertical force from the deflection, lateral force gated by contact.
        for w in range(_N_WHEELS):
            z_hub = 0.0
            z_hub_velocity = 0.0
            y_hub = 0.0
            for c in range(_N_COORDINATES):
                z_hub += hub_z[w, c] * x[c]
                z_hub_velocity += hub_z[w, c] * x[_N_COORDINATES + c]
                y_hub += hub_y[w, c] * x[c]
            deflection = static_deflection[w] + x[_PAN + w] - z_hub
            deflection_rate = pan_velocity(x, w) - z_hub_velocity
            if deflection > 0.0:
                f = (linear_coefficient[w] + quadratic_coefficient[w] * deflection) * deflection
                f += tyre_damping[w] * deflection_rate
            elif lift_off:
                f = 0.0
            else:
                f = linear_coefficient[w] * deflection + tyre_damping[w] * deflection_rate
            if lift_off and f < 0.0:
                f = 0.0
            wheel_force[w] = f
            # Lateral tyre force about the static equilibrium: the spring on the pan acts only
            # in contact, and the static lateral load (zero on a symmetric tractor) leaves with it.
            lateral = lateral_stiffness[w] * static_lateral[w]
            if f > 0.0 or not lift_off:
                lateral -= lateral_stiffness[w] * (y_hub + static_lateral[w])
            vertical = f - static_load[w]
            a0 += vertical_acceleration[0, w] * vertical + lateral_acceleration[0, w] * lateral
            a1 += vertical_acceleration[1, w] * vertical + lateral_acceleration[1, w] * lateral
            a2 += vertical_acceleration[2, w] * vertical + lateral_acceleration[2, w] * lateral
            a3 += vertical_acceleration[3, w] * vertical + lateral_acceleration[3, w] * lateral
            a4 += vertical_acceleration[4, w] * vertical + lateral_acceleration[4, w] * lateral
            a5 += vertical_acceleration[5, w] * vertical + lateral_acceleration[5, w] * lateral
        for c in range(_N_COORDINATES):
            q, v = x[c], x[_N_COORDINATES + c]
            a0 -= stiffness_acceleration[0, c] * q + damping_acceleration[0, c] * v
            a1 -= stiffness_acceleration[1, c] * q + damping_acceleration[1, c] * v
            a2 -= stiffness_acceleration[2, c] * q + damping_acceleration[2, c] * v
            a3 -= stiffness_acceleration[3, c] * q + damping_acceleration[3, c] * v
            a4 -= stiffness_acceleration[4, c] * q + damping_acceleration[4, c] * v
            a5 -= stiffness_acceleration[5, c] * q + damping_acceleration[5, c] * v
        # Front axle end stops: a moment between axle and chassis, i.e. on the alpha row.
        alpha = x[_N_COORDINATES - 1]
        moment = 0.0
        if alpha > stop_angle:
            moment = stop_stiffness * (alpha - stop_angle)
        elif alpha < -stop_angle:
            moment = stop_stiffness * (alpha + stop_angle)
        if moment != 0.0:
            a0 -= stop_acceleration[0] * moment
            a1 -= stop_acceleration[1] * moment
            a2 -= stop_acceleration[2] * moment
            a3 -= stop_acceleration[3] * moment
            a4 -= stop_acceleration[4] * moment
            a5 -= stop_acceleration[5] * moment
        for r in range(_N_COORDINATES):
            dx[r] = x[_N_COORDINATES + r]
        dx[_N_COORDINATES], dx[_N_COORDINATES + 1], dx[_N_COORDINATES + 2] = a0, a1, a2
        dx[_N_COORDINATES + 3], dx[_N_COORDINATES + 4], dx[_N_COORDINATES + 5] = a3, a4, a5
        for w in range(_N_WHEELS):
            dx[_PAN + w] = pan_velocity(x, w)
            if has_actuator:
                dx[_PAN_VELOCITY + w] = (omega2 * (command[w] - x[_PAN + w])
                                         - two_zeta_omega * x[_PAN_VELOCITY + w])
            else:
                dx[_PAN_VELOCITY + w] = 0.0

    for j in range(n_samples):
        any_stroke = False
        any_velocity = False
        for m in range(n_substeps):
            for s in range(3):
                i = history_length + j - 1 + stage_shift[m, s]
                fraction = stage_fraction[m, s]
                for w in range(_N_WHEELS):
                    stage_command[s, w] = ((1.0 - fraction) * commands[w, i - 1]
                                           + fraction * commands[w, i])
            if not has_actuator:
                # The pan follows the command directly: a ramp to the end-of-step command,
                # clipped to the stroke and the velocity limit, held through the step.
                for w in range(_N_WHEELS):
                    target = stage_command[2, w]
                    if target > stroke:
                        target = stroke
                        any_stroke = True
                    elif target < -stroke:
                        target = -stroke
                        any_stroke = True
                    velocity = (target - state[_PAN + w]) / step
                    if velocity > max_velocity:
                        velocity = max_velocity
                        any_velocity = True
                    elif velocity < -max_velocity:
                        velocity = -max_velocity
                        any_velocity = True
                    state[_PAN_VELOCITY + w] = velocity
            for e in range(_N_STATE):
                start[e] = state[e]
            if has_actuator and m == 0 and j > 0:
                # The previous sample's output was evaluated at this very state and command
                # (the stages are laid out so, see _RigParameters.from_model).
                for e in range(_N_STATE):
                    k1[e] = out[e]
            else:
                derivative(start, stage_command[0], k1, force)
            for e in range(_N_STATE):
                stage_state[e] = start[e] + 0.5 * step * k1[e]
            derivative(stage_state, stage_command[1], k2, force)
            for e in range(_N_STATE):
                stage_state[e] = start[e] + 0.5 * step * k2[e]
            derivative(stage_state, stage_command[1], k3, force)
            for e in range(_N_STATE):
                stage_state[e] = start[e] + step * k3[e]
            derivative(stage_state, stage_command[2], k4, force)
            for e in range(_N_STATE):
                state[e] = start[e] + step / 6.0 * (k1[e] + 2.0 * k2[e] + 2.0 * k3[e] + k4[e])
            if has_actuator:
                for w in range(_N_WHEELS):
                    velocity = state[_PAN_VELOCITY + w]
                    if velocity > max_velocity:
                        state[_PAN_VELOCITY + w] = max_velocity
                        any_velocity = True
                    elif velocity < -max_velocity:
                        state[_PAN_VELOCITY + w] = -max_velocity
                        any_velocity = True
            for w in range(_N_WHEELS):
                # Into the stop the pan halts; away from it, it may leave at once.
                if state[_PAN + w] >= stroke:
                    state[_PAN + w] = stroke
                    if state[_PAN_VELOCITY + w] > 0.0:
                        state[_PAN_VELOCITY + w] = 0.0
                    any_stroke = True
                elif state[_PAN + w] <= -stroke:
                    state[_PAN + w] = -stroke
                    if state[_PAN_VELOCITY + w] < 0.0:
                        state[_PAN_VELOCITY + w] = 0.0
                    any_stroke = True
        # Outputs at t_j from the equations of motion at that instant, not by differencing.
        derivative(state, stage_command[2], out, force)
        for w in range(_N_WHEELS):
            z_acceleration = 0.0
            y_acceleration = 0.0
            for c in range(_N_COORDINATES):
                z_acceleration += hub_z[w, c] * out[_N_COORDINATES + c]
                y_acceleration += hub_y[w, c] * out[_N_COORDINATES + c]
            response[w, j] = z_acceleration
            response[_N_WHEELS + w, j] = y_acceleration
            response[_N_ACCELERATIONS + w, j] = state[_PAN + w]
            tyre_force[w, j] = force[w]
            airborne[w, j] = not force[w] > 0.0
        stroke_saturated[j] = any_stroke
        velocity_saturated[j] = any_velocity
        axle_stop[j] = abs(state[_N_COORDINATES - 1]) > stop_angle


@functools.cache
def _compiled_kernel() -> Callable[..., None]:
    """Compile :func:`_simulate_samples` once per process (numba's disk cache across them),
    with FMA contraction (10-20 % faster, results within round-off; no reassociation) and
    numpy's float semantics instead of Python's zero-division checks."""
    import numba

    kernel: Callable[..., None] = numba.njit(cache=True, error_model="numpy",
                                             fastmath={"contract"})(_simulate_samples)
    return kernel


class _RigParameters(NamedTuple):
    """Everything the kernel reads, by name: the plant of a model, the rig's limits and the
    integration's layout (computed once per rig)."""

    stiffness_acceleration: FloatArray
    """``M^-1 K`` (6, 6) of the body, the pans' lateral springs left out (the kernel has them)."""
    damping_acceleration: FloatArray
    """``M^-1 C`` (6, 6)."""
    vertical_acceleration: FloatArray
    """``M^-1 H_z^T`` (6, 4): the coordinates' accelerations per newton of vertical tyre force."""
    lateral_acceleration: FloatArray
    """``M^-1 H_y^T`` (6, 4), the same per newton of lateral tyre force."""
    stop_acceleration: FloatArray
    """``M^-1 e_alpha`` (6,): the accelerations per newton metre of axle end-stop moment."""
    hub_z: FloatArray
    hub_y: FloatArray
    static_deflection: FloatArray
    linear_coefficient: FloatArray
    quadratic_coefficient: FloatArray
    tyre_damping: FloatArray
    static_load: FloatArray
    lateral_stiffness: FloatArray
    static_lateral: FloatArray
    lift_off: bool
    has_actuator: bool
    natural_frequency: float
    """rad/s of the position loop (0 without one)."""
    damping_ratio: float
    stroke: float
    max_velocity: float
    stop_angle: float
    """rad, the front axle's travel to its end stops."""
    stop_stiffness: float
    step: float
    """s, one RK4 substep."""
    stage_shift: npt.NDArray[np.int64]
    stage_fraction: FloatArray
    history_length: int

    @classmethod
    def from_model(cls, model: RigModel) -> _RigParameters:
        rig = linear_rig(model)
        progression = model.simulation.tyre_progression
        stiffness = rig.tyre_stiffness
        loads = static_wheel_loads(model)
        static_load = np.array([loads[w] for w in WHEELS])
        # F(d) = k0 d + k2 d^2 with F(d_s) = W and F'(d_s) = k.
        static_deflection = static_load / (stiffness * (1.0 - progression / 2.0))
        lateral_stiffness = np.array([model.wheels[w].lateral_stiffness for w in WHEELS])
        # The pans' lateral springs move into the kernel (gated by contact); the rest of K stays.
        body_stiffness = rig.stiffness - np.einsum(
            "w,wi,wj->ij", lateral_stiffness, rig.hub_y, rig.hub_y)
        q_static = np.linalg.lstsq(rig.stiffness + rig.tyre_stiffness_matrix,
                                   gravity_load(model), rcond=None)[0]
        inverse_mass = np.asarray(np.linalg.inv(rig.mass), dtype=np.float64)
        actuator = model.rig.actuator
        fs = model.rig.sample_rate
        substeps = model.simulation.substeps
        delay_samples = actuator.delay * fs if actuator is not None else 0.0
        # Stage c of substep m sits (m + c/2)/substeps samples after the interval's start, minus
        # the delay; split once into an integer shift and a fraction in (0, 1].
        offsets = (np.arange(substeps)[:, None] + np.array([0.0, 0.5, 1.0])) / substeps
        offsets = offsets - delay_samples
        shift = np.ceil(offsets)
        fraction = offsets - shift + 1.0
        # The end of a sample's last substep is the start of the next sample's first, one
        # sample on: made so to the bit, so that the kernel may reuse the output derivative.
        shift[-1, 2], fraction[-1, 2] = shift[0, 0] + 1.0, fraction[0, 0]
        return cls(
            stiffness_acceleration=inverse_mass @ body_stiffness,
            damping_acceleration=inverse_mass @ rig.damping,
            vertical_acceleration=inverse_mass @ rig.hub_z.T,
            lateral_acceleration=inverse_mass @ rig.hub_y.T,
            stop_acceleration=np.ascontiguousarray(inverse_mass[:, _N_COORDINATES - 1]),
            hub_z=rig.hub_z.copy(),
            hub_y=rig.hub_y.copy(),
            static_deflection=static_deflection,
            linear_coefficient=stiffness * (1.0 - progression),
            quadratic_coefficient=progression * stiffness / (2.0 * static_deflection),
            tyre_damping=rig.tyre_damping.copy(),
            static_load=static_load,
            lateral_stiffness=lateral_stiffness,
            static_lateral=rig.hub_y @ q_static,
            lift_off=bool(model.simulation.lift_off),
            has_actuator=actuator is not None,
            natural_frequency=(2.0 * np.pi * actuator.natural_frequency
                               if actuator is not None else 0.0),
            damping_ratio=actuator.damping_ratio if actuator is not None else 0.0,
            stroke=float(model.rig.stroke),
            max_velocity=float(model.rig.max_velocity),
            stop_angle=float(np.deg2rad(model.front_axle.roll_stop_deg)),
            stop_stiffness=float(model.simulation.axle_stop_stiffness),
            step=1.0 / (fs * substeps),
            stage_shift=shift.astype(np.int64),
            stage_fraction=fraction,
            history_length=2 + math.floor(delay_samples),
        )


class SimulatedRig(RigBackend):
    """The tractor of a model file on a simulated four-poster, far faster than real time.

    Parameters
    ----------
    model
        Physical parameters (body, tyres, bars, actuators, limits) and, from
        ``model.simulation``, the nonlinear settings: tyre progression, lift-off, axle stop
        stiffness, sensor noise, substeps and seed.
    seed
        Seed of the sensor noise; overrides ``model.simulation.seed``.

    Notes
    -----
    With ``simulation.lift_off = false`` the tyre is bilateral: below zero deflection it
    continues linearly with the slope ``k0`` it has there, damping always acts and the force may
    pull. ``tyre_force <= 0`` then still counts as airborne in the statistics.

    The pan's lateral spring of an airborne tyre is released and acts again, anchored where it
    was at the static equilibrium, when the tyre lands.

    Without ``[rig.actuator]`` the pan follows the command's ramps exactly (within stroke and
    velocity), so the tyre damper sees a pan velocity that is constant over each controller
    sample: against the band-limited linear prediction that costs about 5 % RMS at 0.5-40 Hz
    (half a sample of lag on the damper force), where a rig with a position loop agrees
    to under 1 %.
    """

    name = "sim"

    def __init__(self, model: RigModel, *, seed: int | None = None) -> None:
        self._model = model
        self._seed = model.simulation.seed if seed is None else int(seed)
        self._parameters = _RigParameters.from_model(model)
        self._kernel = _compiled_kernel()
        self.reset()

    @property
    def model(self) -> RigModel:
        """The model the rig simulates."""
        return self._model

    @property
    def fs(self) -> float:
        """Controller sample rate in Hz, ``model.rig.sample_rate``."""
        return self._model.rig.sample_rate

    @property
    def seed(self) -> int:
        """Seed of the sensor noise generator."""
        return self._seed

    @property
    def pan_position(self) -> FloatArray:
        """Current pan positions (4,), m relative to neutral."""
        return self._state[_PAN:_PAN_VELOCITY].copy()

    def reset(self) -> None:
        """Return to the static equilibrium: body at rest, pans at neutral, actuators at rest.

        The delay line is emptied (neutral commands) and the noise generator re-seeded.
        """
        self._state = np.zeros(_N_STATE)
        self._history = np.zeros((_N_WHEELS, self._parameters.history_length))
        self._rng = np.random.Generator(np.random.PCG64(self._seed))

    def advance(self, setpoints: npt.ArrayLike) -> FloatArray:
        """Play setpoints from the current state and return the response.

        Parameters
        ----------
        setpoints
            ``(4, n)`` drive commands in m relative to neutral, one column per controller
            sample, in :data:`~rig_models.DRIVE_CHANNELS` order.

        Returns
        -------
        numpy.ndarray
            ``(12, n)`` in :data:`~rig_models.RESPONSE_CHANNELS` order. ``advance(a)`` then
            ``advance(b)`` equals ``advance(concat(a, b))`` exactly, noise included.

        Raises
        ------
        InputError
            If ``setpoints`` is not a finite ``(4, n)`` array.
        RigError
            If the rig is closed.
        """
        return self.advance_detailed(setpoints).response

    def advance_detailed(self, setpoints: npt.ArrayLike) -> RigStep:
        """Like :meth:`advance`, and also return tyre forces and saturation flags.

        Parameters
        ----------
        setpoints
            ``(4, n)`` drive commands in m relative to neutral.

        Returns
        -------
        RigStep
            Response, tyre forces, airborne and saturation flags per sample.

        Raises
        ------
        InputError
            If ``setpoints`` is not a finite ``(4, n)`` array.
        RigError
            If the rig is closed.
        """
        self.require_open()
        commands = np.asarray(setpoints, dtype=np.float64)
        if commands.ndim != 2 or commands.shape[0] != _N_WHEELS:
            raise InputError(
                f"setpoints must have shape (4, n_samples) in the order {DRIVE_CHANNELS}, "
                f"got shape {commands.shape}"
            )
        if not np.all(np.isfinite(commands)):
            raise InputError("setpoints contain non-finite values")
        n = commands.shape[1]
        extended = np.concatenate([self._history, commands], axis=1)
        recording = RigStep(
            response=np.empty((len(RESPONSE_CHANNELS), n)),
            tyre_force=np.empty((_N_WHEELS, n)),
            airborne=np.empty((_N_WHEELS, n), dtype=np.bool_),
            stroke_saturated=np.empty(n, dtype=np.bool_),
            velocity_saturated=np.empty(n, dtype=np.bool_),
            axle_stop=np.empty(n, dtype=np.bool_),
        )
        self._kernel(extended, self._state, self._parameters, recording)
        self._history = extended[:, -self._parameters.history_length:].copy()
        response = recording.response
        simulation = self._model.simulation
        # Drawn as rows of (n, 12), so consecutive blocks take consecutive rows of one stream;
        # in chunks, which draw the same numbers as one call, to keep long plays lean.
        for first in range(0, n, _NOISE_CHUNK):
            rows = min(_NOISE_CHUNK, n - first)
            noise = self._rng.standard_normal((rows, len(RESPONSE_CHANNELS)))
            response[:_N_ACCELERATIONS, first:first + rows] += (
                simulation.sensor_noise * noise[:, :_N_ACCELERATIONS].T)
        return recording

    def play(self, drive: TimeHistory) -> TimeHistory:
        """Reset the rig, play a whole drive and return the response.

        Parameters
        ----------
        drive
            Channels :data:`~rig_models.DRIVE_CHANNELS` (m; others are ignored) at ``fs``.

        Returns
        -------
        TimeHistory
            :data:`~rig_models.RESPONSE_CHANNELS` on the drive's time base. ``meta``: ``rig``,
            ``seed``, ``lift_off_fraction`` (per wheel, fraction of samples airborne),
            ``stroke_saturated_samples``, ``velocity_saturated_samples``, ``axle_stop_samples``.

        Raises
        ------
        InputError
            If drive channels are missing (all are named) or the rate is not ``fs``.
        RigError
            If the rig is closed.
        """
        missing = [name for name in DRIVE_CHANNELS if name not in drive.names]
        if missing:
            raise InputError(
                f"drive lacks channels {missing}; the simulated rig needs "
                f"{', '.join(DRIVE_CHANNELS)} (has {', '.join(drive.names)})"
            )
        if not math.isclose(drive.fs, self.fs, rel_tol=1e-9):
            raise InputError(
                f"drive sample rate {drive.fs:g} Hz differs from the rig's controller rate "
                f"{self.fs:g} Hz (rig.sample_rate of {self._model.source}); resample the drive"
            )
        self.reset()
        step = self.advance_detailed(drive.select(DRIVE_CHANNELS).values)
        meta: dict[str, Any] = {
            "rig": self.name,
            "seed": self._seed,
            "lift_off_fraction": {
                wheel: float(fraction)
                for wheel, fraction in zip(WHEELS, step.airborne.mean(axis=1), strict=True)
            },
            "stroke_saturated_samples": int(step.stroke_saturated.sum()),
            "velocity_saturated_samples": int(step.velocity_saturated.sum()),
            "axle_stop_samples": int(step.axle_stop.sum()),
        }
        return TimeHistory(step.response, drive.fs, RESPONSE_CHANNELS, RESPONSE_UNITS, meta)
