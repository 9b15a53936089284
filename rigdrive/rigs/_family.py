"""Families of reference rigs drawn from a seed, each with the model file an engineer would
write for it.

A draw fixes a tractor's structure and parameters (masses and their split between rear body,
front frame and cab, geometry, tyre laws, frame torsion, cab mounts, pivot bushings, bar
bushings, each corner's servo-valve, oil column and delay) inside ranges typical of 4-8 t
tractors on a hydraulic four-poster. The engineer's model file sees that tractor the way a test
engineer does: one rigid chassis of the total mass with a datasheet error, inertias and CG
location estimated, tyre stiffness and damping from a datasheet, and the actuator as the
servo-controller's datasheet describes it (an optimistic bandwidth and delay).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from drivefiles import TimeHistory
from rig_models import (
    WHEELS,
    Actuator,
    Chassis,
    FrontAxle,
    LateralBar,
    Rig,
    RigModel,
    Simulation,
    Wheel,
    model_from_dict,
    model_to_dict,
)
from rigdrive.errors import InputError
from rigdrive.rigs._reference import (
    BarWithBushing,
    Body,
    ReferenceTractor,
    ReferenceWheel,
    ServoActuator,
)

FloatArray = npt.NDArray[np.float64]

#: How far the engineer's model file is off the drawn tractor (uniform ranges).
DATASHEET_ERRORS: dict[str, tuple[float, float]] = {
    "mass": (1.03, 1.12),  # the chassis mass from a specification sheet, fuel and options in
    "inertia": (0.90, 1.10),
    "axle_mass": (0.90, 1.15),
    "tyre_stiffness": (0.88, 1.12),
    "tyre_damping": (0.80, 1.20),
    "lateral_stiffness": (0.70, 1.30),
    "bandwidth": (1.15, 1.45),  # the datasheet's bandwidth over the loop's actual -3 dB point
    "delay": (0.0, 0.001),  # s: the datasheet's delay (the real one is 1.2-3 ms)
    "cg_x": (-0.03, 0.03),  # m: centre of gravity from axle loads
    "cg_z": (-0.06, 0.06),  # m: its height from a tilt test or a guess
}


@dataclass(frozen=True)
class RigDraw:
    """One member of a reference rig family.

    Attributes
    ----------
    seed
        The seed it was drawn from.
    tractor
        What the reference rig simulates.
    model
        The model file an engineer would write for it.
    """

    seed: int
    tractor: ReferenceTractor
    model: RigModel


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(*bounds))


def _actuator_poles(actuator: ServoActuator, tyre_stiffness: float,
                    static_pressure: float) -> npt.NDArray[np.complex128]:
    """Closed-loop poles of one corner, linearised, the tyre as a spring to ground."""
    a = actuator
    flow = a.flow_gain * np.sqrt(1.0 - static_pressure / a.supply_pressure)
    gain = 4 * a.bulk_modulus / a.oil_volume
    omega_v = 2 * np.pi * a.valve_frequency
    # states w, v, p, spool
    matrix = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-tyre_stiffness / a.pan_mass, -a.pan_damping / a.pan_mass, a.piston_area / a.pan_mass,
         0.0],
        [0.0, -gain * a.piston_area, -gain * a.leakage, gain * flow],
        [-omega_v * a.position_gain, 0.0, -omega_v * a.pressure_feedback, -omega_v],
    ])
    return np.linalg.eigvals(matrix)


def _bandwidth(actuator: ServoActuator, tyre_stiffness: float, static_pressure: float) -> float:
    """-3 dB frequency (Hz) of pan over command of one corner, linearised, without delay."""
    a = actuator
    flow = a.flow_gain * np.sqrt(1.0 - static_pressure / a.supply_pressure)
    gain = 4 * a.bulk_modulus / a.oil_volume
    omega_v = 2 * np.pi * a.valve_frequency
    f = np.linspace(0.5, 200.0, 4000)
    s = 2j * np.pi * f
    # Laplace domain, per unit pan motion w: the pan's load gives the pressure
    # p = (m s^2 + c s + k) w / A; the oil column, p = gain (flow spool - A s w) / (s + gain
    # leak), the spool; the valve, spool = omega_v (Kp (c - w) - Kf p) / (s + omega_v), the
    # command c.
    valve = omega_v / (s + omega_v)
    column = gain / (s + gain * a.leakage)
    pressure_per_w = (a.pan_mass * s**2 + a.pan_damping * s + tyre_stiffness) / a.piston_area
    spool_per_w = (pressure_per_w / column + a.piston_area * s) / flow
    command_per_w = 1 + (spool_per_w / valve
                         + a.pressure_feedback * pressure_per_w) / a.position_gain
    magnitude = np.abs(1.0 / command_per_w)
    below = np.nonzero(magnitude < 1 / np.sqrt(2))[0]
    return float(f[below[0]]) if below.size else float(f[-1])


def _design_actuator(rng: np.random.Generator, bandwidth: float, tyre_stiffness: float,
                     static_load: float, delay: float) -> ServoActuator:
    """A servo corner whose position loop has about ``bandwidth`` Hz, its oil column damped by
    pressure feedback chosen for the best damped closed loop."""
    area = _uniform(rng, (2.8e-3, 4.0e-3))
    pan_mass = _uniform(rng, (90.0, 160.0))
    supply = 21e6
    static_pressure = (static_load + pan_mass * 9.81) / area
    flow = _uniform(rng, (1.40, 1.80)) * area
    flow_at_load = flow * np.sqrt(1.0 - static_pressure / supply)
    base = ServoActuator(
        piston_area=area, oil_volume=_uniform(rng, (0.6e-3, 1.2e-3)),
        bulk_modulus=_uniform(rng, (0.8e9, 1.3e9)), supply_pressure=supply, flow_gain=flow,
        valve_frequency=_uniform(rng, (110.0, 200.0)),
        position_gain=2 * np.pi * bandwidth * area / flow_at_load, pressure_feedback=0.0,
        leakage=_uniform(rng, (0.5e-12, 2e-12)), pan_mass=pan_mass,
        pan_damping=_uniform(rng, (2e3, 6e3)), delay=delay,
    )
    best, best_damping = base, -np.inf
    for feedback in np.geomspace(1e-9, 3e-7, 40):
        candidate = dataclasses.replace(base, pressure_feedback=float(feedback))
        poles = _actuator_poles(candidate, tyre_stiffness, static_pressure)
        damping = float(np.min(-poles.real / np.abs(poles)))
        if damping > best_damping:
            best, best_damping = candidate, damping
    if best_damping < 0.15:
        raise RuntimeError("no pressure feedback damps this servo corner")  # pragma: no cover
    return best


def draw_reference_rig(seed: int, *, sample_rate: float = 1024.0) -> RigDraw:
    """Draw a reference tractor and the model file an engineer would write for it.

    Parameters
    ----------
    seed
        Seed of the draw (structure, parameters, datasheet errors).
    sample_rate
        The rig controller's rate (Hz).

    Returns
    -------
    RigDraw
        The tractor the reference rig simulates and the engineer's model.
    """
    rng = np.random.default_rng([7919, seed])

    def u(low: float, high: float) -> float:
        return _uniform(rng, (low, high))

    chassis_mass = u(4300.0, 7200.0)
    wheelbase, track = u(2.35, 2.85), u(1.75, 2.05)
    front_share = u(0.38, 0.50)  # static load share of the front axle
    rear_x, front_x = -front_share * wheelbase, (1 - front_share) * wheelbase
    front_hub_z, rear_hub_z = -u(0.30, 0.45), -u(0.10, 0.20)
    front_radius, rear_radius = u(0.55, 0.68), u(0.75, 0.90)

    frame_mass, cab_mass = chassis_mass * u(0.18, 0.28), chassis_mass * u(0.13, 0.19)
    rear_mass = chassis_mass - frame_mass - cab_mass
    frame_position = (front_x * u(0.45, 0.75), 0.0, u(-0.05, 0.20))
    cab_position = (rear_x * u(0.15, 0.55), 0.0, u(0.90, 1.30))
    rear_position = tuple(
        -(frame_mass * f + cab_mass * c) / rear_mass
        for f, c in zip(frame_position, cab_position, strict=True))

    def body(mass: float, position: tuple[float, ...], radii: tuple[tuple[float, float], ...]
             ) -> Body:
        inertia = tuple(mass * u(*r) ** 2 for r in radii)
        return Body(mass, (position[0], position[1], position[2]),
                    (inertia[0], inertia[1], inertia[2]))

    rear = body(rear_mass, rear_position, ((0.45, 0.60), (0.70, 0.95), (0.70, 0.95)))
    frame = body(frame_mass, frame_position, ((0.30, 0.42), (0.45, 0.65), (0.45, 0.65)))
    cab = body(cab_mass, cab_position, ((0.55, 0.70), (0.55, 0.70), (0.60, 0.75)))
    mount_height = cab_position[2] - u(0.75, 1.0)
    cab_bounce = u(5.0, 12.0)
    mount_k = cab_mass * (2 * np.pi * cab_bounce) ** 2 / 4
    mount_c = 2 * u(0.08, 0.20) * np.sqrt(mount_k * cab_mass / 4)
    mx, my = u(0.45, 0.60), u(0.42, 0.55)
    mounts = tuple((cab_position[0] + sx * mx, sy * my) for sx in (1, -1) for sy in (1, -1))

    torsion_frequency = u(8.0, 12.0)
    torsion_k = frame.inertia[0] * (2 * np.pi * torsion_frequency) ** 2
    torsion_c = 2 * u(0.03, 0.07) * np.sqrt(torsion_k * frame.inertia[0])

    axle_mass = u(350.0, 600.0)
    axle = Body(axle_mass, (front_x, 0.0, front_hub_z + u(0.0, 0.05)),
                (axle_mass * (u(0.50, 0.62) * track / 2) ** 2, 40.0, 40.0))
    pivot = (front_x, 0.0, front_hub_z + u(0.05, 0.15))

    wheels: dict[str, ReferenceWheel] = {}
    for name in WHEELS:
        front = name.startswith("F")
        x, z = (front_x, front_hub_z) if front else (rear_x, rear_hub_z)
        y = track / 2 if name.endswith("L") else -track / 2
        wheels[name] = ReferenceWheel(
            position=(x, y, z), radius=front_radius if front else rear_radius,
            stiffness=u(330e3, 450e3) if front else u(450e3, 620e3),
            exponent=u(1.05, 1.40), damping=u(2500.0, 4000.0) if front else u(3500.0, 5500.0),
            lateral_stiffness=u(120e3, 250e3), lateral_damping=u(500.0, 2000.0),
            friction=u(0.50, 0.90),
        )
    bars = tuple(BarWithBushing(w, u(3e6, 6e6), u(2e6, 8e6), u(1e4, 4e4)) for w in ("FL", "RL"))

    # Static loads of the rigid tractor, for the actuators' operating points (good to a few %).
    total = chassis_mass + axle_mass
    front_load = (total * 9.81 * (-rear_x) / wheelbase) / 2
    rear_load = total * 9.81 / 2 - front_load
    bandwidth = {"F": u(24.0, 36.0), "R": u(20.0, 34.0)}
    delay = {"F": u(1.2e-3, 3.0e-3), "R": u(1.2e-3, 3.0e-3)}
    loads = {name: front_load if name.startswith("F") else rear_load for name in WHEELS}
    actuators = {
        name: _design_actuator(rng, bandwidth[name[0]] * u(0.95, 1.05), wheels[name].stiffness,
                               loads[name], delay[name[0]] * u(0.9, 1.1))
        for name in WHEELS
    }
    tractor = ReferenceTractor(
        name=f"reference rig {seed}", rear_body=rear, front_frame=frame,
        torsion_axis_height=u(-0.1, 0.2), torsion_stiffness=torsion_k,
        torsion_damping=torsion_c, cab=cab, cab_mount_height=mount_height, cab_mounts=mounts,
        cab_mount_stiffness=mount_k, cab_mount_damping=mount_c, front_axle=axle, pivot=pivot,
        pivot_stiffness=(u(1.5e7, 4e7), u(1e7, 3e7)), pivot_damping=(u(1e4, 3e4), u(1e4, 3e4)),
        roll_stop_deg=8.0, stop_stiffness=2e6, wheels=wheels, actuators=actuators, bars=bars,
        sample_rate=sample_rate, stroke=0.125,
    )
    bandwidths = {name: _bandwidth(actuators[name], wheels[name].stiffness,
                                   loads[name] / actuators[name].piston_area)
                  for name in WHEELS}
    return RigDraw(seed, tractor, engineer_model(tractor, bandwidths, rng))


def composite_inertia(tractor: ReferenceTractor) -> tuple[float, float, float]:
    """Inertias (kg m^2) of rear body, front frame and cab together about their common CG."""
    ixx = iyy = izz = 0.0
    for b in (tractor.rear_body, tractor.front_frame, tractor.cab):
        x, y, z = b.position
        ixx += b.inertia[0] + b.mass * (y**2 + z**2)
        iyy += b.inertia[1] + b.mass * (x**2 + z**2)
        izz += b.inertia[2] + b.mass * (x**2 + y**2)
    return ixx, iyy, izz


def engineer_model(tractor: ReferenceTractor, bandwidths: dict[str, float],
                   rng: np.random.Generator) -> RigModel:
    """The model file a test engineer writes for ``tractor`` (see :data:`DATASHEET_ERRORS`).

    Parameters
    ----------
    tractor
        The tractor as it is.
    bandwidths
        Each corner's actual -3 dB bandwidth (Hz); the datasheet promises more.
    rng
        Draws the errors.
    """
    e = {k: _uniform(rng, v) for k, v in DATASHEET_ERRORS.items()}
    shift = np.array([e["cg_x"], 0.0, e["cg_z"]])

    def moved(p: tuple[float, float, float]) -> tuple[float, float, float]:
        q = np.asarray(p) - shift
        return (float(q[0]), float(q[1]), float(q[2]))

    ixx, iyy, izz = composite_inertia(tractor)
    axle = tractor.front_axle
    pivot_height = tractor.pivot[2] - axle.position[2]
    wheels = {}
    for name in WHEELS:
        w = tractor.wheels[name]
        wheels[name] = Wheel(
            moved(w.position),
            w.stiffness * e["tyre_stiffness"] * _uniform(rng, (0.97, 1.03)),
            w.damping * e["tyre_damping"] * _uniform(rng, (0.95, 1.05)),
            w.lateral_stiffness * e["lateral_stiffness"],
        )
    bandwidth = float(np.mean(list(bandwidths.values()))) * e["bandwidth"]
    model = RigModel(
        name=f"{tractor.name}, as the engineer's model file has it",
        chassis=Chassis(tractor.chassis_mass * e["mass"],
                        (ixx * e["inertia"], iyy * _uniform(rng, (0.9, 1.1)),
                         izz * _uniform(rng, (0.9, 1.1)))),
        front_axle=FrontAxle(axle.mass * e["axle_mass"],
                             (axle.inertia[0] + axle.mass * pivot_height**2)
                             * _uniform(rng, (0.85, 1.15)),
                             moved(tractor.pivot), tractor.roll_stop_deg),
        wheels=wheels,
        rig=Rig(tractor.sample_rate, tractor.stroke, 1.0, 60.0,
                Actuator(bandwidth, 0.7, e["delay"]),
                tuple(LateralBar(b.wheel, b.stiffness, 2e4) for b in tractor.bars)),
        simulation=Simulation(),
        source=f"<engineer's model of {tractor.name}>",
    )
    # Through the schema, so the draw is a model file like any other.
    return model_from_dict(model_to_dict(model), model.source)


#: Target kinds of :func:`reference_target`: road, speed (km/h) and amplitude.
#: ``roughness`` is ISO 8608's ``Gd(n0)`` (m^3).
TARGET_KINDS: dict[str, dict[str, float]] = {
    # ISO 8608 class C (Gd(n0) = 256e-6 m^3), no obstacles: the wheels stay on their pans.
    "smooth": {"speed": 12.0, "obstacle_height": 0.0, "roughness": 256e-6, "scale": 1.0},
    # The merry-go-round of Fuchs et al. 2025 with 80 mm obstacles: lift-off at the obstacles.
    "merry_go_round": {"speed": 7.5, "obstacle_height": 0.08, "roughness": 16e-6, "scale": 1.0},
    # ISO 8608 class E at 1.5 times its amplitude: lift-off spread over the whole record.
    "rough": {"speed": 10.0, "obstacle_height": 0.0, "roughness": 4096e-6, "scale": 1.5},
}


def reference_target(draw: RigDraw, kind: str, duration: float = 120.0, *,
                     seed: int = 0) -> TimeHistory:
    """A field-like target made on a drawn reference rig: a road's wheel paths played on it.

    The road (:func:`rigdrive.tracks.track_drive` at the kind's speed, roughness and
    obstacles, scaled) is played on the reference rig with its own sensor noise; the hub
    accelerations are the target. The drive that made it lies inside the engineer's model's
    limits, so the target is reachable.

    Parameters
    ----------
    draw
        The rig (the tractor, and the engineer's model for the wheel positions).
    kind
        One of :data:`TARGET_KINDS`.
    duration
        Seconds.
    seed
        Road and sensor-noise seed.

    Raises
    ------
    InputError
        If ``kind`` is unknown.
    """
    from rigdrive.rigs._reference import ReferenceRig
    from rigdrive.tracks import track_drive

    if kind not in TARGET_KINDS:
        raise InputError(f"target kind must be one of {sorted(TARGET_KINDS)}, got {kind!r}")
    options = dict(TARGET_KINDS[kind])
    scale = options.pop("scale")
    speed = options.pop("speed") / 3.6
    road = track_drive(draw.model, duration, speed=speed, seed=seed,
                       obstacle_height=options["obstacle_height"],
                       roughness=options["roughness"])
    response = ReferenceRig(draw.tractor, seed=1000 + seed).play(
        road.with_values(road.values * scale))
    target = response.select([n for n in response.names if n.startswith("acc_")])
    meta = {"source": f"{kind} road on {draw.tractor.name}",
            "lift_off_fraction": response.meta["lift_off_fraction"]}
    return TimeHistory(target.values, target.fs, target.names, target.units, meta)
