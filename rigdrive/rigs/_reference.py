"""The reference rig: a simulated four-poster richer than any model file.

rigdrive's reduced model (six coordinates, a linear tyre, an ideal second-order position loop)
is what the inverse and the learning operators know. A real rig differs in *structure*, not only in
parameters, so convergence is judged on this rig instead of on a rig made from the model:

- the chassis is three bodies: the rear body (transmission, rear axle), a front frame (engine,
  front ballast) joined to it by a torsionally elastic frame (a torsion mode near 8-12 Hz), and a
  cab on four rubber mounts;
- the front axle is a body of its own on pivot bushings (vertical and lateral compliance), rolling
  freely about its pivot to its end stops;
- tyres follow a power law ``F = W (delta / delta_s)^n`` (not the model's quadratic), lift off,
  and carry lateral forces at the contact patch, a tyre radius below the hub, limited by
  friction (an elasto-plastic contact that slides at ``mu F_z``);
- each corner's actuator is a servo-valve (first-order spool, the square-root pressure-flow law,
  saturation) feeding an oil column that carries the pan mass, under a proportional position
  loop with pressure feedback and a command delay of its own; bandwidths differ per corner;
- the lateral bars act through rubber bushings (a Maxwell element: frequency-dependent stiffness).

Coordinates about the static equilibrium, small angles, origin at the centre of gravity of the
three chassis bodies (where a model file puts its origin), x forward, y left, z up::

    0 Z, 1 Y, 2 phi, 3 theta, 4 psi     rear body heave, lateral, roll, pitch, yaw
    5 beta                              front frame roll relative to the rear body
    6 z_axle, 7 y_axle, 8 alpha_axle    front axle vertical, lateral, roll (absolute)
    9 z_cab, 10 phi_cab, 11 theta_cab   cab vertical, roll, pitch (absolute)

Integration: classic fourth-order Runge-Kutta at ``substeps`` fixed steps per controller sample
in a numba kernel; the command is linearly interpolated between controller samples and read at
``t - delay`` per corner, as in :class:`~rigdrive.rigs.SimulatedRig`. The friction anchors are
updated once per substep (operator splitting).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from drivefiles import TimeHistory
from rig_models import DRIVE_CHANNELS, GRAVITY, RESPONSE_CHANNELS, RESPONSE_UNITS, WHEELS
from rigdrive.errors import InputError
from rigdrive.rigs._base import RigBackend

FloatArray = npt.NDArray[np.float64]
Vector3 = tuple[float, float, float]

COORDINATES: tuple[str, ...] = (
    "Z", "Y", "phi", "theta", "psi", "beta", "z_axle", "y_axle", "alpha_axle", "z_cab",
    "phi_cab", "theta_cab",
)
_Z, _Y, _PHI, _THETA, _PSI, _BETA, _ZA, _YA, _ALPHA, _ZC, _PHIC, _THETAC = range(12)
_N_Q = len(COORDINATES)
_N_W = len(WHEELS)
_N_BARS_MAX = 4
# State vector: q, q', then per corner pan position, pan velocity, load pressure, spool; then
# one bushing node per bar.
_QD = _N_Q
_PAN = 2 * _N_Q
_PAN_V = _PAN + _N_W
_PRESSURE = _PAN_V + _N_W
_SPOOL = _PRESSURE + _N_W
_NODE = _SPOOL + _N_W
_N_STATE = _NODE + _N_BARS_MAX
_NOISE_CHUNK = 2**16


# -- the physical description ---------------------------------------------------------------

@dataclass(frozen=True)
class Body:
    """A rigid body: mass (kg), centre of gravity (m) and inertias about it (kg m^2)."""

    mass: float
    position: Vector3
    inertia: Vector3


@dataclass(frozen=True)
class ReferenceWheel:
    """One wheel: hub position, tyre laws and radius.

    ``stiffness`` is the radial tyre's slope at its static load, ``exponent`` the power of its
    law ``F = W (delta / delta_s)^n``; laterally a spring at the contact patch that slides
    beyond ``friction`` times the vertical force.
    """

    position: Vector3
    radius: float
    stiffness: float
    exponent: float
    damping: float
    lateral_stiffness: float
    lateral_damping: float
    friction: float


@dataclass(frozen=True)
class ServoActuator:
    """A valve-controlled cylinder under a proportional position loop with pressure feedback.

    Attributes
    ----------
    piston_area
        Annulus area (m^2) of the double-rod cylinder.
    oil_volume
        Total oil volume under compression (m^3): chambers and hoses.
    bulk_modulus
        Effective bulk modulus of oil, hoses and entrained air (Pa).
    supply_pressure
        Pa.
    flow_gain
        Valve flow at full opening and no load (m^3/s).
    valve_frequency
        Spool bandwidth (Hz), first order.
    position_gain
        Spool opening per metre of position error (1/m).
    pressure_feedback
        Spool opening per pascal of load pressure (1/Pa): damps the oil column.
    leakage
        Cross-port leakage (m^3/s per Pa).
    pan_mass
        Piston, rod and pan (kg).
    pan_damping
        Seal friction as viscous damping (N s/m).
    delay
        Command delay of this corner's controller and network (s).
    """

    piston_area: float
    oil_volume: float
    bulk_modulus: float
    supply_pressure: float
    flow_gain: float
    valve_frequency: float
    position_gain: float
    pressure_feedback: float
    leakage: float
    pan_mass: float
    pan_damping: float
    delay: float

    @property
    def hydraulic_stiffness(self) -> float:
        """Oil column stiffness ``4 beta A^2 / V`` (N/m)."""
        return 4 * self.bulk_modulus * self.piston_area**2 / self.oil_volume

    @property
    def no_load_velocity(self) -> float:
        """Pan velocity at full opening without load (m/s)."""
        return self.flow_gain / self.piston_area


@dataclass(frozen=True)
class BarWithBushing:
    """A lateral bar on one hub: the bar's spring in series with a rubber bushing (spring and
    damper in parallel)."""

    wheel: str
    stiffness: float
    bushing_stiffness: float
    bushing_damping: float


@dataclass(frozen=True)
class ReferenceTractor:
    """A tractor on a four-poster, as the reference rig simulates it.

    Positions are relative to the centre of gravity of the three chassis bodies (rear body,
    front frame, cab); :func:`chassis_centre_offset` is zero for a consistent description.
    """

    name: str
    rear_body: Body
    front_frame: Body
    torsion_axis_height: float
    torsion_stiffness: float
    torsion_damping: float
    cab: Body
    cab_mount_height: float
    cab_mounts: tuple[tuple[float, float], ...]
    cab_mount_stiffness: float
    cab_mount_damping: float
    front_axle: Body
    pivot: Vector3
    pivot_stiffness: tuple[float, float]  # vertical, lateral (N/m)
    pivot_damping: tuple[float, float]
    roll_stop_deg: float
    stop_stiffness: float
    wheels: Mapping[str, ReferenceWheel]
    actuators: Mapping[str, ServoActuator]
    bars: tuple[BarWithBushing, ...]
    sample_rate: float
    stroke: float
    sensor_noise: float = 0.02
    substeps: int = 4

    def __post_init__(self) -> None:
        if set(self.wheels) != set(WHEELS) or set(self.actuators) != set(WHEELS):
            raise InputError(f"{self.name}: wheels and actuators must be given for {WHEELS}")
        if len(self.bars) > _N_BARS_MAX or any(b.wheel not in WHEELS for b in self.bars):
            raise InputError(f"{self.name}: at most {_N_BARS_MAX} bars, each on a wheel")
        if self.substeps < 1 or self.sample_rate <= 0 or self.stroke <= 0:
            raise InputError(f"{self.name}: substeps, sample rate and stroke must be positive")

    @property
    def chassis_mass(self) -> float:
        """Rear body, front frame and cab (what a model file calls the chassis), kg."""
        return self.rear_body.mass + self.front_frame.mass + self.cab.mass


def chassis_centre_offset(tractor: ReferenceTractor) -> FloatArray:
    """Centre of gravity of the three chassis bodies (m); zero when the origin is placed right."""
    bodies = (tractor.rear_body, tractor.front_frame, tractor.cab)
    moment = sum(np.multiply(b.mass, b.position) for b in bodies)
    return np.asarray(moment, dtype=np.float64) / tractor.chassis_mass


# -- kinematics -----------------------------------------------------------------------------

def _rows(n: int = 3) -> FloatArray:
    return np.zeros((n, _N_Q))


def _rear_point(p: Vector3) -> FloatArray:
    """Rows (x, y, z) of a rear-body point's displacement."""
    px, py, pz = p
    j = _rows()
    j[0, [_THETA, _PSI]] = (pz, -py)
    j[1, [_Y, _PSI, _PHI]] = (1.0, px, -pz)
    j[2, [_Z, _PHI, _THETA]] = (1.0, py, -px)
    return j


def _frame_point(p: Vector3, axis_height: float) -> FloatArray:
    """A front-frame point: the rear body's motion plus the frame's torsion roll ``beta``."""
    j = _rear_point(p)
    j[1, _BETA] = -(p[2] - axis_height)
    j[2, _BETA] = p[1]
    return j


def _axle_point(p: Vector3, axle: Body) -> FloatArray:
    """A front-axle point; the axle pitches and yaws with the chassis (its pivot bearings)."""
    px, py, pz = p
    ax, ay, az = axle.position
    j = _rows()
    j[0, [_THETA, _PSI]] = (pz, -py)
    j[1, [_YA, _ALPHA, _PSI]] = (1.0, -(pz - az), px - ax)
    j[2, [_ZA, _ALPHA, _THETA]] = (1.0, py - ay, -(px - ax))
    return j


def _cab_point(p: Vector3, cab: Body, mount_height: float) -> FloatArray:
    """A cab point; the cab follows the chassis laterally and in yaw, rolling and pitching
    about its mount plane."""
    px, py, pz = p
    cx, cy, _ = cab.position
    j = _rows()
    j[0, [_THETA, _THETAC, _PSI]] = (mount_height, pz - mount_height, -py)
    j[1, [_Y, _PSI, _PHI, _PHIC]] = (1.0, px, -mount_height, -(pz - mount_height))
    j[2, [_ZC, _PHIC, _THETAC]] = (1.0, py - cy, -(px - cx))
    return j


def _unit(index: int) -> FloatArray:
    row = np.zeros(_N_Q)
    row[index] = 1.0
    return row


@dataclass(frozen=True, eq=False)
class ReferenceMatrices:
    """Mass matrix, linear elements and kinematic rows of a :class:`ReferenceTractor`."""

    mass: FloatArray  # (12, 12)
    stiffness: FloatArray  # linear elements: cab mounts, pivot bushings, frame torsion
    damping: FloatArray
    hub_z: FloatArray  # (4, 12) hub vertical displacement
    hub_y: FloatArray  # (4, 12) hub lateral displacement
    contact_y: FloatArray  # (4, 12) lateral displacement of each contact patch
    bar_rows: FloatArray  # (n_bars, 12) lateral displacement of each barred hub
    stop_row: FloatArray  # (12,) relative roll of the front axle
    gravity: FloatArray  # (12,) generalised gravity force


def reference_matrices(tractor: ReferenceTractor) -> ReferenceMatrices:
    """Build the mass matrix, linear elements and kinematic rows of the reference tractor."""
    t = tractor
    mass = np.zeros((_N_Q, _N_Q))
    gravity = np.zeros(_N_Q)
    roll_axle = _unit(_ALPHA)
    bodies = (
        (t.rear_body, _rear_point(t.rear_body.position), (_unit(_PHI), _unit(_THETA),
                                                          _unit(_PSI))),
        (t.front_frame, _frame_point(t.front_frame.position, t.torsion_axis_height),
         (_unit(_PHI) + _unit(_BETA), _unit(_THETA), _unit(_PSI))),
        (t.front_axle, _axle_point(t.front_axle.position, t.front_axle),
         (roll_axle, _unit(_THETA), _unit(_PSI))),
        (t.cab, _cab_point(t.cab.position, t.cab, t.cab_mount_height),
         (_unit(_PHIC), _unit(_THETAC), _unit(_PSI))),
    )
    for body, translation, rotation in bodies:
        mass += body.mass * translation.T @ translation
        for inertia, row in zip(body.inertia, rotation, strict=True):
            mass += inertia * np.outer(row, row)
        gravity -= body.mass * GRAVITY * translation[2]

    stiffness = np.zeros((_N_Q, _N_Q))
    damping = np.zeros((_N_Q, _N_Q))

    def element(row: FloatArray, k: float, c: float) -> None:
        nonlocal stiffness, damping
        stiffness += k * np.outer(row, row)
        damping += c * np.outer(row, row)

    for mx, my in t.cab_mounts:
        mount = (mx, my, t.cab_mount_height)
        relative = (_cab_point(mount, t.cab, t.cab_mount_height)[2] - _rear_point(mount)[2])
        element(relative, t.cab_mount_stiffness, t.cab_mount_damping)
    pivot_axle = _axle_point(t.pivot, t.front_axle)
    pivot_frame = _frame_point(t.pivot, t.torsion_axis_height)
    element(pivot_axle[2] - pivot_frame[2], t.pivot_stiffness[0], t.pivot_damping[0])
    element(pivot_axle[1] - pivot_frame[1], t.pivot_stiffness[1], t.pivot_damping[1])
    element(_unit(_BETA), t.torsion_stiffness, t.torsion_damping)

    hub_z, hub_y, contact_y = (np.zeros((_N_W, _N_Q)) for _ in range(3))
    for index, name in enumerate(WHEELS):
        wheel = t.wheels[name]
        hub = wheel.position
        contact = (hub[0], hub[1], hub[2] - wheel.radius)
        if name.startswith("F"):
            hub_rows = _axle_point(hub, t.front_axle)
            contact_rows = _axle_point(contact, t.front_axle)
        else:
            hub_rows, contact_rows = _rear_point(hub), _rear_point(contact)
        hub_z[index], hub_y[index], contact_y[index] = hub_rows[2], hub_rows[1], contact_rows[1]
    bar_rows = np.array([hub_y[WHEELS.index(b.wheel)] for b in t.bars]).reshape(-1, _N_Q)
    stop_row = _unit(_ALPHA) - _unit(_PHI) - _unit(_BETA)
    return ReferenceMatrices(mass, stiffness, damping, hub_z, hub_y, contact_y, bar_rows,
                             stop_row, gravity)


def static_state(tractor: ReferenceTractor) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Static equilibrium on the level rig, linearised: ``(q_s, wheel loads, lateral loads)``.

    Every element is taken at its slope about the equilibrium (the tyres at their stiffness at
    the static load, the bars in series with their bushings); the nonlinear laws are then set
    up so that these forces are exactly their static values.

    Raises
    ------
    InputError
        If a wheel carries no static load (the tractor would tip).
    """
    m = reference_matrices(tractor)
    k_tyre = np.array([tractor.wheels[w].stiffness for w in WHEELS])
    k_lat = np.array([tractor.wheels[w].lateral_stiffness for w in WHEELS])
    total = (m.stiffness + m.hub_z.T @ np.diag(k_tyre) @ m.hub_z
             + m.contact_y.T @ np.diag(k_lat) @ m.contact_y)
    for bar, row in zip(tractor.bars, m.bar_rows, strict=True):
        series = 1.0 / (1.0 / bar.stiffness + 1.0 / bar.bushing_stiffness)
        total += series * np.outer(row, row)
    q_static = np.linalg.solve(total, m.gravity)
    loads = -k_tyre * (m.hub_z @ q_static)
    if np.any(loads <= 0):
        raise InputError(f"{tractor.name}: a wheel carries no static load: {loads}")
    lateral = -k_lat * (m.contact_y @ q_static)
    return (np.asarray(q_static, dtype=np.float64), np.asarray(loads, dtype=np.float64),
            np.asarray(lateral, dtype=np.float64))


# -- the kernel -----------------------------------------------------------------------------

class _Plant(NamedTuple):
    """Everything the kernel reads, by name (numba compiles a named tuple of arrays)."""

    inverse_mass_t: FloatArray
    """``M^-1`` transposed (``[column, row]``), as are ``stiffness_t`` and ``damping_t``: the
    kernel reads them a column at a time."""
    stiffness_t: FloatArray
    damping_t: FloatArray
    hub_z: FloatArray
    hub_y: FloatArray
    contact_y: FloatArray
    static_load: FloatArray
    static_deflection: FloatArray
    tyre_exponent: FloatArray
    tyre_damping: FloatArray
    lateral_stiffness: FloatArray
    lateral_damping: FloatArray
    static_lateral: FloatArray
    friction: FloatArray
    bar_rows: FloatArray
    bar_stiffness: FloatArray
    bushing_stiffness: FloatArray
    bushing_damping: FloatArray
    n_bars: int
    stop_row: FloatArray
    stop_angle: float
    stop_stiffness: float
    piston_area: FloatArray
    hydraulic_gain: FloatArray  # 4 beta / V
    supply_pressure: FloatArray
    static_pressure: FloatArray
    flow_gain: FloatArray
    valve_rate: FloatArray  # 2 pi f_valve
    position_gain: FloatArray
    pressure_feedback: FloatArray
    leakage: FloatArray
    pan_mass: FloatArray
    pan_damping: FloatArray
    stroke: float


def _plant(tractor: ReferenceTractor) -> _Plant:
    m = reference_matrices(tractor)
    _, loads, lateral = static_state(tractor)
    wheels = [tractor.wheels[w] for w in WHEELS]
    actuators = [tractor.actuators[w] for w in WHEELS]
    exponent = np.array([w.exponent for w in wheels])
    stiffness = np.array([w.stiffness for w in wheels])
    bars = tractor.bars
    padded_rows = np.zeros((_N_BARS_MAX, _N_Q))
    padded_rows[:len(bars)] = m.bar_rows

    def bar_values(attribute: str) -> FloatArray:
        values = np.ones(_N_BARS_MAX)
        values[:len(bars)] = [getattr(b, attribute) for b in bars]
        return values

    area = np.array([a.piston_area for a in actuators])
    return _Plant(
        inverse_mass_t=np.ascontiguousarray(np.linalg.inv(m.mass).T, dtype=np.float64),
        stiffness_t=np.ascontiguousarray(m.stiffness.T),
        damping_t=np.ascontiguousarray(m.damping.T),
        hub_z=m.hub_z, hub_y=m.hub_y, contact_y=m.contact_y, static_load=loads,
        # F = W (d / d_s)^n has the slope n W / d_s at d_s: the tyre's stiffness there.
        static_deflection=exponent * loads / stiffness, tyre_exponent=exponent,
        tyre_damping=np.array([w.damping for w in wheels]),
        lateral_stiffness=np.array([w.lateral_stiffness for w in wheels]),
        lateral_damping=np.array([w.lateral_damping for w in wheels]),
        static_lateral=lateral, friction=np.array([w.friction for w in wheels]),
        bar_rows=padded_rows, bar_stiffness=bar_values("stiffness"),
        bushing_stiffness=bar_values("bushing_stiffness"),
        bushing_damping=bar_values("bushing_damping"), n_bars=len(bars),
        stop_row=m.stop_row, stop_angle=math.radians(tractor.roll_stop_deg),
        stop_stiffness=tractor.stop_stiffness, piston_area=area,
        hydraulic_gain=np.array([4 * a.bulk_modulus / a.oil_volume for a in actuators]),
        supply_pressure=np.array([a.supply_pressure for a in actuators]),
        static_pressure=(loads + np.array([a.pan_mass for a in actuators]) * GRAVITY) / area,
        flow_gain=np.array([a.flow_gain for a in actuators]),
        valve_rate=np.array([2 * np.pi * a.valve_frequency for a in actuators]),
        position_gain=np.array([a.position_gain for a in actuators]),
        pressure_feedback=np.array([a.pressure_feedback for a in actuators]),
        leakage=np.array([a.leakage for a in actuators]),
        pan_mass=np.array([a.pan_mass for a in actuators]),
        pan_damping=np.array([a.pan_damping for a in actuators]),
        stroke=tractor.stroke,
    )


def _derivative(x: FloatArray, command: FloatArray, anchors: FloatArray, plant: _Plant,
                dx: FloatArray, force: FloatArray,
                generalised: FloatArray) -> None:  # pragma: no cover - numba
    """``dx = f(x, command)`` of the reference rig; vertical tyre forces into ``force``.

    ``anchors`` are the lateral friction anchors of the contact patches (relative to their
    static positions); the kernel moves them between substeps. ``generalised`` is scratch
    space of length 12 (no allocation in the inner loop).
    """
    # The matrix products run column by column into every row at once: each row sums in the
    # order of a row-by-row dot product (the same bits), but the rows no longer wait for one
    # another's stores (the compiler cannot prove them apart from the matrices): 1.1x faster.
    for r in range(_N_Q):
        generalised[r] = 0.0
    for c in range(_N_Q):
        q, v = x[c], x[_QD + c]
        for r in range(_N_Q):
            generalised[r] -= plant.stiffness_t[c, r] * q + plant.damping_t[c, r] * v
    for w in range(_N_W):
        z_hub = 0.0
        z_rate = 0.0
        y_contact = 0.0
        y_rate = 0.0
        for c in range(_N_Q):
            z_hub += plant.hub_z[w, c] * x[c]
            z_rate += plant.hub_z[w, c] * x[_QD + c]
            y_contact += plant.contact_y[w, c] * x[c]
            y_rate += plant.contact_y[w, c] * x[_QD + c]
        deflection = plant.static_deflection[w] + x[_PAN + w] - z_hub
        rate = x[_PAN_V + w] - z_rate
        vertical = 0.0
        if deflection > 0.0:
            ratio = deflection / plant.static_deflection[w]
            # The damper builds up over the first fifth of the static deflection, so that a
            # landing does not start with a step of damping force.
            engaged = min(1.0, 5.0 * ratio)
            vertical = (plant.static_load[w] * ratio ** plant.tyre_exponent[w]
                        + engaged * plant.tyre_damping[w] * rate)
            if vertical < 0.0:
                vertical = 0.0
        force[w] = vertical
        lateral = 0.0
        if vertical > 0.0:
            lateral = (plant.static_lateral[w]
                       - plant.lateral_stiffness[w] * (y_contact - anchors[w])
                       - plant.lateral_damping[w] * y_rate)
            limit = plant.friction[w] * vertical
            if lateral > limit:
                lateral = limit
            elif lateral < -limit:
                lateral = -limit
        lateral -= plant.static_lateral[w]
        vertical -= plant.static_load[w]
        for c in range(_N_Q):
            generalised[c] += plant.hub_z[w, c] * vertical + plant.contact_y[w, c] * lateral
    for b in range(plant.n_bars):
        y_hub = 0.0
        y_rate = 0.0
        for c in range(_N_Q):
            y_hub += plant.bar_rows[b, c] * x[c]
            y_rate += plant.bar_rows[b, c] * x[_QD + c]
        node = x[_NODE + b]
        bar_force = plant.bar_stiffness[b] * node
        # Massless node between bushing and bar: the bushing's force equals the bar's.
        dx[_NODE + b] = (plant.bushing_stiffness[b] * (y_hub - node)
                         + plant.bushing_damping[b] * y_rate - bar_force) / plant.bushing_damping[b]
        for c in range(_N_Q):
            generalised[c] -= plant.bar_rows[b, c] * bar_force
    for b in range(plant.n_bars, _N_BARS_MAX):
        dx[_NODE + b] = 0.0
    relative_roll = 0.0
    for c in range(_N_Q):
        relative_roll += plant.stop_row[c] * x[c]
    stop = 0.0
    if relative_roll > plant.stop_angle:
        stop = -plant.stop_stiffness * (relative_roll - plant.stop_angle)
    elif relative_roll < -plant.stop_angle:
        stop = -plant.stop_stiffness * (relative_roll + plant.stop_angle)
    for c in range(_N_Q):
        generalised[c] += plant.stop_row[c] * stop
    for r in range(_N_Q):
        dx[r] = x[_QD + r]
        dx[_QD + r] = 0.0
    for c in range(_N_Q):
        g = generalised[c]
        for r in range(_N_Q):
            dx[_QD + r] += plant.inverse_mass_t[c, r] * g
    for w in range(_N_W):
        pressure = x[_PRESSURE + w]
        spool = x[_SPOOL + w]
        opening = (plant.position_gain[w] * (command[w] - x[_PAN + w])
                   - plant.pressure_feedback[w] * pressure)
        opening = min(1.0, max(-1.0, opening))
        dx[_SPOOL + w] = plant.valve_rate[w] * (opening - spool)
        load = (plant.static_pressure[w] + pressure) / plant.supply_pressure[w]
        drop = 1.0 - load if spool > 0.0 else 1.0 + load
        flow = plant.flow_gain[w] * spool * math.sqrt(max(drop, 0.0))
        velocity = x[_PAN_V + w]
        dx[_PRESSURE + w] = plant.hydraulic_gain[w] * (
            flow - plant.piston_area[w] * velocity - plant.leakage[w] * pressure)
        dx[_PAN + w] = velocity
        tyre = force[w] - plant.static_load[w]
        dx[_PAN_V + w] = (plant.piston_area[w] * pressure - tyre
                          - plant.pan_damping[w] * velocity) / plant.pan_mass[w]


def _simulate(commands: FloatArray, history_length: int, stage_shift: npt.NDArray[np.int64],
              stage_fraction: FloatArray, state: FloatArray, anchors: FloatArray,
              step: float, plant: _Plant, response: FloatArray, tyre_force: FloatArray,
              saturated: npt.NDArray[np.bool_]) -> None:  # pragma: no cover - numba
    """Integrate over ``commands[:, history_length:]`` (past setpoints first); outputs in place.

    ``stage_shift[m, s, w]``/``stage_fraction[m, s, w]`` place RK4 stage ``s`` of substep ``m``
    on the delayed, linearly interpolated command of corner ``w``.
    """
    derivative = _derivative_kernel
    n_substeps = stage_shift.shape[0]
    n_samples = commands.shape[1] - history_length
    stage_command = np.empty((3, _N_W))
    start = np.empty(_N_STATE)
    stage = np.empty(_N_STATE)
    k1 = np.empty(_N_STATE)
    k2 = np.empty(_N_STATE)
    k3 = np.empty(_N_STATE)
    k4 = np.empty(_N_STATE)
    force = np.empty(_N_W)
    scratch = np.empty(_N_Q)
    for j in range(n_samples):
        any_saturated = False
        for m in range(n_substeps):
            for s in range(3):
                for w in range(_N_W):
                    i = history_length + j - 1 + stage_shift[m, s, w]
                    f = stage_fraction[m, s, w]
                    stage_command[s, w] = (1.0 - f) * commands[w, i - 1] + f * commands[w, i]
            for e in range(_N_STATE):
                start[e] = state[e]
            derivative(start, stage_command[0], anchors, plant, k1, force, scratch)
            for e in range(_N_STATE):
                stage[e] = start[e] + 0.5 * step * k1[e]
            derivative(stage, stage_command[1], anchors, plant, k2, force, scratch)
            for e in range(_N_STATE):
                stage[e] = start[e] + 0.5 * step * k2[e]
            derivative(stage, stage_command[1], anchors, plant, k3, force, scratch)
            for e in range(_N_STATE):
                stage[e] = start[e] + step * k3[e]
            derivative(stage, stage_command[2], anchors, plant, k4, force, scratch)
            for e in range(_N_STATE):
                state[e] = start[e] + step / 6.0 * (k1[e] + 2.0 * k2[e] + 2.0 * k3[e] + k4[e])
            for w in range(_N_W):
                if state[_PAN + w] >= plant.stroke and state[_PAN_V + w] > 0.0:
                    state[_PAN + w] = plant.stroke
                    state[_PAN_V + w] = 0.0
                elif state[_PAN + w] <= -plant.stroke and state[_PAN_V + w] < 0.0:
                    state[_PAN + w] = -plant.stroke
                    state[_PAN_V + w] = 0.0
                if abs(state[_SPOOL + w]) > 0.98:
                    any_saturated = True
            # Friction anchors: slide where the contact force would exceed mu F_z; a flying
            # tyre lands wherever its contact patch then is.
            derivative(state, stage_command[2], anchors, plant, k1, force, scratch)
            for w in range(_N_W):
                y_contact = 0.0
                for c in range(_N_Q):
                    y_contact += plant.contact_y[w, c] * state[c]
                k = plant.lateral_stiffness[w]
                if force[w] <= 0.0 or k <= 0.0:
                    anchors[w] = y_contact
                    continue
                spring = plant.static_lateral[w] - k * (y_contact - anchors[w])
                limit = plant.friction[w] * force[w]
                if spring > limit:
                    anchors[w] = y_contact - (plant.static_lateral[w] - limit) / k
                elif spring < -limit:
                    anchors[w] = y_contact - (plant.static_lateral[w] + limit) / k
        derivative(state, stage_command[2], anchors, plant, k1, force, scratch)
        for w in range(_N_W):
            z_acc = 0.0
            y_acc = 0.0
            for c in range(_N_Q):
                z_acc += plant.hub_z[w, c] * k1[_QD + c]
                y_acc += plant.hub_y[w, c] * k1[_QD + c]
            response[w, j] = z_acc
            response[_N_W + w, j] = y_acc
            response[2 * _N_W + w, j] = state[_PAN + w]
            tyre_force[w, j] = force[w]
        saturated[j] = any_saturated


_derivative_kernel: Callable[..., None]


@functools.cache
def _compiled() -> tuple[Callable[..., None], Callable[..., None]]:
    """Compile the derivative and the integrator once per process (numba's disk cache)."""
    import numba

    global _derivative_kernel
    # numpy's float semantics: no zero-division check before each division (1.35x faster;
    # no divisor is ever zero, so the same bits).
    _derivative_kernel = numba.njit(cache=True, error_model="numpy")(_derivative)
    simulate: Callable[..., None] = numba.njit(cache=True, error_model="numpy")(_simulate)
    return _derivative_kernel, simulate


# -- the backend ----------------------------------------------------------------------------

class ReferenceRig(RigBackend):
    """The reference tractor on a simulated four-poster (see the module).

    Parameters
    ----------
    tractor
        The reference description (e.g. from :func:`rigdrive.rigs.draw_reference_rig`).
    seed
        Seed of the sensor noise.

    Notes
    -----
    ``play`` returns the channels of :class:`~rigdrive.rigs.SimulatedRig`: hub accelerations
    (with noise) and pan positions; ``meta`` holds ``lift_off_fraction`` per wheel and
    ``valve_saturated_samples``. Every play starts at rest and draws new sensor noise, as a
    real rig's runs do (the ``k``-th play of a rig is the same for a given seed).
    """

    name = "reference"

    def __init__(self, tractor: ReferenceTractor, *, seed: int = 0) -> None:
        self.tractor = tractor
        self.seed = int(seed)
        self._plant = _plant(tractor)
        self._derivative, self._kernel = _compiled()
        fs = tractor.sample_rate
        delays = np.array([tractor.actuators[w].delay * fs for w in WHEELS])
        offsets = ((np.arange(tractor.substeps)[:, None, None]
                    + np.array([0.0, 0.5, 1.0])[None, :, None]) / tractor.substeps
                   - delays[None, None, :])
        shift = np.ceil(offsets)
        self._stage_shift = shift.astype(np.int64)
        self._stage_fraction = offsets - shift + 1.0
        self._history_length = 2 + math.floor(float(delays.max()))
        self._step = 1.0 / (fs * tractor.substeps)
        self._plays = 0

    @property
    def fs(self) -> float:
        """Controller sample rate in Hz."""
        return self.tractor.sample_rate

    def play(self, drive: TimeHistory) -> TimeHistory:
        """Start at rest, play a whole drive and return the response.

        Parameters
        ----------
        drive
            Channels ``drive_FL`` ... ``drive_RR`` (m) at the rig's rate.

        Returns
        -------
        TimeHistory
            Hub accelerations ``acc_z_*``, ``acc_y_*`` (m/s^2, with sensor noise) and pan
            positions ``pan_*`` (m).

        Raises
        ------
        InputError
            If drive channels are missing, the rate differs or values are not finite.
        """
        self.require_open()
        missing = [n for n in DRIVE_CHANNELS if n not in drive.names]
        if missing:
            raise InputError(f"drive lacks channels {missing}; the reference rig needs "
                             f"{', '.join(DRIVE_CHANNELS)}")
        if not math.isclose(drive.fs, self.fs, rel_tol=1e-9):
            raise InputError(f"drive at {drive.fs:g} Hz, the reference rig runs at {self.fs:g} Hz")
        commands = drive.select(DRIVE_CHANNELS).values
        n = commands.shape[1]
        extended = np.concatenate([np.zeros((_N_W, self._history_length)), commands], axis=1)
        state = np.zeros(_N_STATE)
        anchors = np.zeros(_N_W)
        response = np.empty((len(RESPONSE_CHANNELS), n))
        tyre_force = np.empty((_N_W, n))
        saturated = np.empty(n, dtype=np.bool_)
        self._kernel(extended, self._history_length, self._stage_shift, self._stage_fraction,
                     state, anchors, self._step, self._plant, response, tyre_force, saturated)
        if not np.all(np.isfinite(response)):
            raise InputError(f"{self.tractor.name}: the simulation diverged (unstable loop)")
        rng = np.random.Generator(np.random.PCG64([self.seed, self._plays]))
        self._plays += 1
        for first in range(0, n, _NOISE_CHUNK):
            rows = min(_NOISE_CHUNK, n - first)
            response[:2 * _N_W, first:first + rows] += (
                self.tractor.sensor_noise * rng.standard_normal((2 * _N_W, rows)))
        meta: dict[str, Any] = {
            "rig": self.name, "seed": self.seed, "tractor": self.tractor.name,
            "lift_off_fraction": {w: float(f) for w, f in
                                  zip(WHEELS, (tyre_force <= 0).mean(axis=1), strict=True)},
            "valve_saturated_samples": int(saturated.sum()),
        }
        return TimeHistory(response, drive.fs, RESPONSE_CHANNELS, RESPONSE_UNITS, meta)

    def linearised(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Small-signal state-space ``(A, B, C)`` about the equilibrium, from the kernel itself
        (central differences): drive (before the delays) in, ``acc_z_*`` out.

        The delays are left out (``delays`` gives them); friction anchors stick. Used to check
        the kernel against hand calculations and to give the best any linear model could be.
        """
        eps_x, eps_u = 1e-7, 1e-7
        anchors = np.zeros(_N_W)
        force = np.empty(_N_W)

        def f(x: FloatArray, u: FloatArray) -> FloatArray:
            dx = np.zeros(_N_STATE)
            self._derivative(x, u, anchors, self._plant, dx, force, np.empty(_N_Q))
            return dx

        x0, u0 = np.zeros(_N_STATE), np.zeros(_N_W)
        a = np.empty((_N_STATE, _N_STATE))
        b = np.empty((_N_STATE, _N_W))
        for i in range(_N_STATE):
            e = np.zeros(_N_STATE)
            e[i] = eps_x
            a[:, i] = (f(x0 + e, u0) - f(x0 - e, u0)) / (2 * eps_x)
        for i in range(_N_W):
            e = np.zeros(_N_W)
            e[i] = eps_u
            b[:, i] = (f(x0, u0 + e) - f(x0, u0 - e)) / (2 * eps_u)
        c = self._plant.hub_z @ a[_QD:_QD + _N_Q]
        keep = np.r_[0:_NODE, _NODE:_NODE + len(self.tractor.bars)]
        return a[np.ix_(keep, keep)], b[keep], c[:, keep]

    @property
    def delays(self) -> FloatArray:
        """Command delay per corner (s)."""
        return np.array([self.tractor.actuators[w].delay for w in WHEELS])

    def frequency_response(self, frequencies: npt.ArrayLike) -> npt.NDArray[np.complex128]:
        """Small-signal drive-to-``acc_z`` frequency response ``(n_f, 4, 4)``, delays included.

        Parameters
        ----------
        frequencies
            Hz.
        """
        a, b, c = self.linearised()
        f = np.asarray(frequencies, dtype=np.float64)
        s = 2j * np.pi * f
        identity = np.eye(a.shape[0])
        out = np.empty((f.size, _N_W, _N_W), dtype=np.complex128)
        for i, si in enumerate(s):
            out[i] = c @ np.linalg.solve(si * identity - a, b)
        delayed: npt.NDArray[np.complex128] = out * np.exp(-s[:, None, None]
                                                          * self.delays[None, None, :])
        return delayed
