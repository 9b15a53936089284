"""Model files: the TOML schema of DESIGN.md, validated into frozen dataclasses."""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivefiles import RigdriveError

WHEELS: tuple[str, ...] = ("FL", "FR", "RL", "RR")
FRONT_WHEELS: tuple[str, ...] = ("FL", "FR")
#: Standard acceleration of gravity, m/s^2 (exact by definition, 3rd CGPM 1901): the weight
#: the model carries and the ``g`` of every unit conversion are the same number.
GRAVITY = 9.80665


class ModelFileError(RigdriveError, ValueError):
    """A model file or table is invalid; the message names the file and the key."""


class ImplausibleModelError(ModelFileError):
    """A model file's figures cannot be those of a tractor on a four-poster rig."""


@dataclass(frozen=True)
class Chassis:
    """Sprung body: frame, engine, cab, rear axle and rear wheels."""

    mass: float
    inertia: tuple[float, float, float]


@dataclass(frozen=True)
class FrontAxle:
    """Pendulum front axle, rolling about a longitudinal pivot."""

    mass: float
    roll_inertia: float
    pivot: tuple[float, float, float]
    roll_stop_deg: float


@dataclass(frozen=True)
class Wheel:
    """Hub centre and tyre of one wheel."""

    position: tuple[float, float, float]
    stiffness: float
    damping: float
    lateral_stiffness: float = 0.0
    radius: float | None = None  # loaded rolling radius, m (needed for field paths)


@dataclass(frozen=True)
class Actuator:
    """Position loop of each actuator: second order with a pure delay."""

    natural_frequency: float
    damping_ratio: float
    delay: float


@dataclass(frozen=True)
class LateralBar:
    """A lateral bar restraining one hub's lateral motion."""

    wheel: str
    stiffness: float
    damping: float


@dataclass(frozen=True)
class Rig:
    """Four-poster: controller rate, actuator limits, position loop and lateral bars."""

    sample_rate: float
    stroke: float
    max_velocity: float
    max_acceleration: float
    actuator: Actuator | None = None
    lateral_bars: tuple[LateralBar, ...] = ()


@dataclass(frozen=True)
class Simulation:
    """What only the simulated rig reads: nonlinear tyre, stops, noise, integration."""

    tyre_progression: float = 0.3
    lift_off: bool = True
    axle_stop_stiffness: float = 2.0e6
    sensor_noise: float = 0.0
    seed: int = 0
    substeps: int = 4


@dataclass(frozen=True)
class RigModel:
    """A tractor on the four-poster, as read from a model file."""

    name: str
    chassis: Chassis
    front_axle: FrontAxle
    wheels: Mapping[str, Wheel]
    rig: Rig
    simulation: Simulation = field(default_factory=Simulation)
    source: str = "<memory>"

    @property
    def total_mass(self) -> float:
        """Chassis plus front axle, kg."""
        return self.chassis.mass + self.front_axle.mass


def _number(table: Mapping[str, Any], key: str, where: str, source: str, *,
            positive: bool = False, non_negative: bool = False,
            default: float | None = None) -> float:
    if key not in table:
        if default is not None:
            return default
        raise ModelFileError(f"{source}: missing required key '{where}{key}'")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ModelFileError(f"{source}: '{where}{key}' must be a finite number, got {value!r}")
    value = float(value)
    if positive and value <= 0:
        raise ModelFileError(f"{source}: '{where}{key}' must be positive, got {value:g}")
    if non_negative and value < 0:
        raise ModelFileError(f"{source}: '{where}{key}' must not be negative, got {value:g}")
    return value


def _vector(table: Mapping[str, Any], key: str, where: str, source: str, *,
            positive: bool = False) -> tuple[float, float, float]:
    if key not in table:
        raise ModelFileError(f"{source}: missing required key '{where}{key}'")
    value = table[key]
    if not isinstance(value, list) or len(value) != 3:
        raise ModelFileError(
            f"{source}: '{where}{key}' must be a list of three numbers, got {value!r}")
    numbers = []
    for i, item in enumerate(value):
        name = f"{where}{key}[{i}]"
        if isinstance(item, bool) or not isinstance(item, int | float) or not math.isfinite(item):
            raise ModelFileError(f"{source}: '{name}' must be a finite number, got {item!r}")
        if positive and item <= 0:
            raise ModelFileError(f"{source}: '{name}' must be positive, got {item:g}")
        numbers.append(float(item))
    return (numbers[0], numbers[1], numbers[2])


def _table(data: Mapping[str, Any], key: str, where: str, source: str,
           allowed: set[str], required: bool = True) -> dict[str, Any]:
    if key not in data:
        if required:
            raise ModelFileError(f"{source}: missing required table '[{where}{key}]'")
        return {}
    table = data[key]
    if not isinstance(table, dict):
        raise ModelFileError(f"{source}: '{where}{key}' must be a table, got {table!r}")
    _reject_unknown(table, f"{where}{key}.", source, allowed)
    return table


def _reject_unknown(table: Mapping[str, Any], where: str, source: str, allowed: set[str]) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ModelFileError(
            f"{source}: unknown key '{where}{unknown[0]}'; "
            f"allowed here: {', '.join(sorted(allowed))}"
        )


def model_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> RigModel:
    """Validate a parsed model file and build a :class:`RigModel`.

    Parameters
    ----------
    data
        The parsed TOML document.
    source
        Named in every error message (the file path).

    Raises
    ------
    ModelFileError
        On an unknown or missing key, a wrong type, or a non-physical value.
    """
    _reject_unknown(data, "", source,
                    {"name", "chassis", "front_axle", "wheels", "rig", "simulation"})
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise ModelFileError(f"{source}: missing required key 'name' (a non-empty string)")

    chassis_table = _table(data, "chassis", "", source, {"mass", "inertia"})
    chassis = Chassis(
        _number(chassis_table, "mass", "chassis.", source, positive=True),
        _vector(chassis_table, "inertia", "chassis.", source, positive=True),
    )

    axle_table = _table(data, "front_axle", "", source,
                        {"mass", "roll_inertia", "pivot", "roll_stop_deg"})
    front_axle = FrontAxle(
        _number(axle_table, "mass", "front_axle.", source, positive=True),
        _number(axle_table, "roll_inertia", "front_axle.", source, positive=True),
        _vector(axle_table, "pivot", "front_axle.", source),
        _number(axle_table, "roll_stop_deg", "front_axle.", source, positive=True),
    )
    if front_axle.roll_stop_deg >= 45:
        raise ModelFileError(
            f"{source}: 'front_axle.roll_stop_deg' must be below 45 degrees (small angles), "
            f"got {front_axle.roll_stop_deg:g}"
        )

    wheels_table = _table(data, "wheels", "", source, set(WHEELS))
    wheels: dict[str, Wheel] = {}
    for wheel_name in WHEELS:
        where = f"wheels.{wheel_name}."
        table = _table(wheels_table, wheel_name, "wheels.", source,
                       {"position", "stiffness", "damping", "lateral_stiffness", "radius"})
        wheels[wheel_name] = Wheel(
            _vector(table, "position", where, source),
            _number(table, "stiffness", where, source, positive=True),
            _number(table, "damping", where, source, positive=True),
            _number(table, "lateral_stiffness", where, source, non_negative=True, default=0.0),
            _number(table, "radius", where, source, positive=True) if "radius" in table else None,
        )
    _check_geometry(wheels, front_axle, source)

    rig_table = _table(data, "rig", "", source,
                       {"sample_rate", "stroke", "max_velocity", "max_acceleration", "actuator",
                        "lateral_bars"})
    actuator = None
    if "actuator" in rig_table:
        act = _table(rig_table, "actuator", "rig.", source,
                     {"natural_frequency", "damping_ratio", "delay"})
        actuator = Actuator(
            _number(act, "natural_frequency", "rig.actuator.", source, positive=True),
            _number(act, "damping_ratio", "rig.actuator.", source, positive=True),
            _number(act, "delay", "rig.actuator.", source, non_negative=True, default=0.0),
        )
    bars = _lateral_bars(rig_table.get("lateral_bars", []), source)
    rig = Rig(
        _number(rig_table, "sample_rate", "rig.", source, positive=True),
        _number(rig_table, "stroke", "rig.", source, positive=True),
        _number(rig_table, "max_velocity", "rig.", source, positive=True),
        _number(rig_table, "max_acceleration", "rig.", source, positive=True),
        actuator,
        bars,
    )
    if actuator is not None and actuator.natural_frequency >= rig.sample_rate / 2:
        raise ModelFileError(
            f"{source}: 'rig.actuator.natural_frequency' ({actuator.natural_frequency:g} Hz) must "
            f"be below half of 'rig.sample_rate' ({rig.sample_rate:g} Hz)"
        )

    sim_table = _table(data, "simulation", "", source,
                       {f.name for f in dataclasses.fields(Simulation)}, required=False)
    simulation = _simulation(sim_table, source)
    return RigModel(name.strip(), chassis, front_axle, wheels, rig, simulation, source)


def _check_geometry(wheels: Mapping[str, Wheel], axle: FrontAxle, source: str) -> None:
    for left, right in (("FL", "FR"), ("RL", "RR")):
        if not wheels[left].position[1] > wheels[right].position[1]:
            raise ModelFileError(
                f"{source}: 'wheels.{left}.position' must lie left of (greater y than) "
                f"'wheels.{right}.position' (y points left)"
            )
    for name, wheel in wheels.items():
        ahead = name in FRONT_WHEELS
        if (wheel.position[0] > 0) != ahead:
            side = "ahead of" if ahead else "behind"
            raise ModelFileError(
                f"{source}: 'wheels.{name}.position' must lie {side} the centre of gravity "
                f"(x {'>' if ahead else '<'} 0), got x = {wheel.position[0]:g}"
            )
    if not wheels["FR"].position[1] < axle.pivot[1] < wheels["FL"].position[1]:
        raise ModelFileError(
            f"{source}: 'front_axle.pivot' must lie between the front wheels in y"
        )


def _lateral_bars(value: Any, source: str) -> tuple[LateralBar, ...]:
    if not isinstance(value, list):
        raise ModelFileError(f"{source}: 'rig.lateral_bars' must be an array of tables")
    bars: list[LateralBar] = []
    for i, table in enumerate(value):
        where = f"rig.lateral_bars[{i}]."
        if not isinstance(table, dict):
            raise ModelFileError(f"{source}: '{where[:-1]}' must be a table")
        _reject_unknown(table, where, source, {"wheel", "stiffness", "damping"})
        wheel = table.get("wheel")
        if wheel not in WHEELS:
            raise ModelFileError(
                f"{source}: '{where}wheel' must name a wheel ({', '.join(WHEELS)}), got {wheel!r}"
            )
        if any(b.wheel == wheel for b in bars):
            raise ModelFileError(f"{source}: '{where}wheel': wheel {wheel} has two lateral bars")
        bars.append(LateralBar(
            str(wheel),
            _number(table, "stiffness", where, source, positive=True),
            _number(table, "damping", where, source, non_negative=True, default=0.0),
        ))
    return tuple(bars)


def _simulation(table: Mapping[str, Any], source: str) -> Simulation:
    defaults = Simulation()
    where = "simulation."
    lift_off = table.get("lift_off", defaults.lift_off)
    if not isinstance(lift_off, bool):
        raise ModelFileError(f"{source}: '{where}lift_off' must be true or false")
    progression = _number(table, "tyre_progression", where, source, non_negative=True,
                          default=defaults.tyre_progression)
    if progression >= 1:
        raise ModelFileError(
            f"{source}: '{where}tyre_progression' must be in [0, 1), got {progression:g}"
        )
    integers = {}
    for key, low in (("seed", 0), ("substeps", 1)):
        value = table.get(key, getattr(defaults, key))
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ModelFileError(f"{source}: '{where}{key}' must be an integer >= {low}")
        integers[key] = value
    return Simulation(
        tyre_progression=progression,
        lift_off=lift_off,
        axle_stop_stiffness=_number(table, "axle_stop_stiffness", where, source, positive=True,
                                    default=defaults.axle_stop_stiffness),
        sensor_noise=_number(table, "sensor_noise", where, source, non_negative=True,
                             default=defaults.sensor_noise),
        seed=integers["seed"],
        substeps=integers["substeps"],
    )


def load_model(path: str | os.PathLike[str]) -> RigModel:
    """Read and validate a model file (``rig_models/*.toml``), schema and plausibility.

    A bare name such as ``mid_size_tractor`` finds a model shipped in ``rig_models/``.

    Parameters
    ----------
    path
        The model file, or the name of a shipped one (:func:`shipped_models`).

    Raises
    ------
    ModelFileError
        If the file is missing or unreadable, is not UTF-8 TOML, or breaks the schema;
        the message names it.
    ImplausibleModelError
        If a value is no figure of a tractor on a four-poster (:func:`check_plausibility`).
    """
    path = Path(path)
    if not path.exists() and path.parent == Path("."):
        shipped = Path(__file__).parent / path.with_suffix(".toml").name
        if shipped.exists():
            path = shipped
    try:
        with open(path, "rb") as handle:
            data = tomllib.load(handle)
    except FileNotFoundError:
        raise ModelFileError(
            f"{path}: no such model file; shipped models: {', '.join(shipped_models())}"
        ) from None
    except OSError as exc:  # a folder, no read permission, ...
        raise ModelFileError(f"{path}: cannot read the model file ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ModelFileError(f"{path}: not UTF-8 text (TOML files are UTF-8; byte "
                             f"{exc.start} is {exc.object[exc.start:exc.start + 1]!r})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(f"{path}: not valid TOML ({exc})") from exc
    model = model_from_dict(data, str(path))
    check_plausibility(model)
    return model


#: Plausible ranges of the ``[rig]`` figures of a four-poster: (low, high, unit, hint).
RIG_RANGES: dict[str, tuple[float, float, str, str]] = {
    "sample_rate": (100.0, 20000.0, "Hz", "a rig controller runs at 100 Hz to 20 kHz"),
    "stroke": (0.005, 1.0, "m", "an actuator travels +-5 mm to +-1 m: is it in mm?"),
    "max_velocity": (0.01, 10.0, "m/s", "an actuator moves at 0.01-10 m/s: is it in mm/s?"),
    "max_acceleration": (1.0, 1000.0, "m/s^2",
                         "a pan accelerates at 1-1000 m/s^2: is it in mm/s^2 or in g?"),
}


def check_plausibility(model: RigModel) -> None:
    """Check that a model's figures can be those of a tractor on a four-poster rig.

    The schema accepts any positive number; a unit typed wrongly (a stroke in mm, a mass in
    t, a stiffness in kN/m, a delay in ms) still gives numbers the inversion runs on, and a
    drive that is nonsense (an all-zero drive for ``delay = 100``, a full scale of +-125 m).
    Each check compares a figure, or figures against each other, with wide ranges that every
    real rig and tractor lies well inside.

    Parameters
    ----------
    model
        A model that passed the schema (:func:`model_from_dict`).

    Raises
    ------
    ImplausibleModelError
        On the first implausible figure, naming the key(s), the value and what was expected.
    """
    source = model.source
    rig = model.rig
    for key, (low, high, unit, hint) in RIG_RANGES.items():
        value = getattr(rig, key)
        if not low <= value <= high:
            raise ImplausibleModelError(f"{source}: 'rig.{key}' = {value:g} {unit} is "
                                        f"implausible ({hint})")
    actuator = rig.actuator
    if actuator is not None:
        checks = (
            ("natural_frequency", actuator.natural_frequency, 2.0, math.inf, "Hz",
             "a servo-hydraulic position loop has a bandwidth of 2 Hz or more"),
            ("damping_ratio", actuator.damping_ratio, 0.05, 5.0, "",
             "a position loop's damping ratio lies between 0.05 and 5"),
            ("delay", actuator.delay, 0.0, 0.05, "s",
             "a position loop's delay is milliseconds, at most 0.05 s: is it in ms?"),
        )
        for key, value, low, high, unit, hint in checks:
            if not low <= value <= high:
                raise ImplausibleModelError(
                    f"{source}: 'rig.actuator.{key}' = {value:g}{f' {unit}' if unit else ''} "
                    f"is implausible ({hint})")
    _check_geometry_plausible(model)
    _check_masses_plausible(model)


def _check_geometry_plausible(model: RigModel) -> None:
    wheels = model.wheels
    wheelbase = wheels["FL"].position[0] - wheels["RL"].position[0]
    tracks = {axle: wheels[left].position[1] - wheels[right].position[1]
              for axle, (left, right) in {"front": ("FL", "FR"), "rear": ("RL", "RR")}.items()}
    if not 0.5 <= wheelbase <= 10.0:
        raise ImplausibleModelError(
            f"{model.source}: 'wheels.*.position' give a wheelbase of {wheelbase:g} m, "
            "implausible (0.5-10 m; positions are in m)")
    for axle, track in tracks.items():
        if not 0.3 <= track <= 5.0:
            raise ImplausibleModelError(
                f"{model.source}: 'wheels.*.position' give a {axle} track of {track:g} m, "
                "implausible (0.3-5 m; positions are in m)")


def _check_masses_plausible(model: RigModel) -> None:
    """Masses, inertias, stiffnesses and damping against each other (a unit off by 1000
    moves a frequency by 30x, a radius of gyration by 30x)."""
    source = model.source
    chassis, axle, wheels = model.chassis, model.front_axle, model.wheels
    if axle.mass >= chassis.mass:
        raise ImplausibleModelError(
            f"{source}: 'front_axle.mass' ({axle.mass:g} kg) must be below 'chassis.mass' "
            f"({chassis.mass:g} kg): the chassis carries the engine, cab and rear axle")
    for key in ("stiffness", "damping"):
        values = {name: getattr(wheel, key) for name, wheel in wheels.items()}
        low, high = min(values, key=values.__getitem__), max(values, key=values.__getitem__)
        if values[high] > 10 * values[low]:
            raise ImplausibleModelError(
                f"{source}: 'wheels.{low}.{key}' ({values[low]:g}) is "
                f"{values[high] / values[low]:,.0f} times below 'wheels.{high}.{key}' "
                f"({values[high]:g}); a tractor's tyres differ by less than 10x: is a unit off?")
    stiffness = sum(w.stiffness for w in wheels.values())
    damping = sum(w.damping for w in wheels.values())
    mass = model.total_mass
    heave = math.sqrt(stiffness / mass) / (2 * math.pi)
    if not 0.5 <= heave <= 15.0:
        raise ImplausibleModelError(
            f"{source}: {mass:g} kg ('chassis.mass' + 'front_axle.mass') on tyres of "
            f"{stiffness:g} N/m ('wheels.*.stiffness') bounce at {heave:.3g} Hz, implausible "
            "(a tractor on its tyres: 0.5-15 Hz): is a mass in t or a stiffness in kN/m?")
    front = wheels["FL"].stiffness + wheels["FR"].stiffness
    hop = math.sqrt(front / axle.mass) / (2 * math.pi)
    if not 1.0 <= hop <= 100.0:
        raise ImplausibleModelError(
            f"{source}: 'front_axle.mass' ({axle.mass:g} kg) on the front tyres ({front:g} N/m) "
            f"hops at {hop:.3g} Hz, implausible (1-100 Hz): is a unit off?")
    ratio = damping / (2 * math.sqrt(stiffness * mass))
    if not 0.002 <= ratio <= 2.0:
        raise ImplausibleModelError(
            f"{source}: tyre damping ('wheels.*.damping', {damping:g} N s/m in all) gives "
            f"{ratio:.3g} of critical damping on the tyres, implausible (0.002-2): is it in "
            "kN s/m?")
    gyration = [("chassis.inertia[0]", chassis.inertia[0], chassis.mass),
                ("chassis.inertia[1]", chassis.inertia[1], chassis.mass),
                ("chassis.inertia[2]", chassis.inertia[2], chassis.mass),
                ("front_axle.roll_inertia", axle.roll_inertia, axle.mass)]
    for key, inertia, body_mass in gyration:
        radius = math.sqrt(inertia / body_mass)
        if not 0.1 <= radius <= 5.0:
            raise ImplausibleModelError(
                f"{source}: '{key}' ({inertia:g} kg m^2) on {body_mass:g} kg is a radius of "
                f"gyration of {radius:.3g} m, implausible (0.1-5 m): is a unit off?")
    ixx, iyy, izz = chassis.inertia
    for key, moment, others in (("[0]", ixx, iyy + izz), ("[1]", iyy, ixx + izz),
                                ("[2]", izz, ixx + iyy)):
        if moment > 1.001 * others:
            raise ImplausibleModelError(
                f"{source}: 'chassis.inertia{key}' ({moment:g} kg m^2) exceeds the sum of the "
                f"other two ({others:g}): no rigid body has such moments of inertia")


def shipped_models() -> list[str]:
    """Names of the model files shipped in ``rig_models/``."""
    return sorted(p.stem for p in Path(__file__).parent.glob("*.toml"))


def model_to_dict(model: RigModel) -> dict[str, Any]:
    """Return the model as a TOML-shaped dict that :func:`model_from_dict` reads back.

    Parameters
    ----------
    model
        The model.
    """
    data: dict[str, Any] = {
        "name": model.name,
        "chassis": {"mass": model.chassis.mass, "inertia": list(model.chassis.inertia)},
        "front_axle": {**dataclasses.asdict(model.front_axle),
                       "pivot": list(model.front_axle.pivot)},
        "wheels": {n: {**{k: v for k, v in dataclasses.asdict(w).items() if v is not None},
                       "position": list(w.position)}
                   for n, w in model.wheels.items()},
        "rig": {
            "sample_rate": model.rig.sample_rate,
            "stroke": model.rig.stroke,
            "max_velocity": model.rig.max_velocity,
            "max_acceleration": model.rig.max_acceleration,
            "lateral_bars": [dataclasses.asdict(b) for b in model.rig.lateral_bars],
        },
        "simulation": dataclasses.asdict(model.simulation),
    }
    if model.rig.actuator is not None:
        data["rig"]["actuator"] = dataclasses.asdict(model.rig.actuator)
    return data


def scale_parameters(model: RigModel, *, mass: float = 1.0, inertia: float = 1.0,
                     tyre_stiffness: float = 1.0, tyre_damping: float = 1.0,
                     actuator_frequency: float = 1.0, actuator_damping: float = 1.0,
                     actuator_delay: float = 1.0, name: str | None = None) -> RigModel:
    """Return a copy of ``model`` with its physical parameters multiplied by factors.

    The one meaning of "a parameter off by a factor", for the simulated rigs that the
    inverting model gets wrong and for the engineer's model of a drawn rig alike. Every factor
    multiplies; geometry, lateral tyre stiffness, bars, rig limits and ``[simulation]`` are
    left as they are.

    Parameters
    ----------
    model
        The model to scale.
    mass
        Multiplies the chassis mass and the front axle's mass.
    inertia
        Multiplies every moment of inertia: the chassis' ``Ixx``, ``Iyy``, ``Izz`` and the front
        axle's roll inertia. With ``mass`` the same, the whole mass matrix of the linear model
        scales by it (the radii of gyration stay).
    tyre_stiffness, tyre_damping
        Multiply the vertical stiffness and damping of all four tyres.
    actuator_frequency, actuator_damping
        Multiply the position loop's natural frequency and damping ratio.
    actuator_delay
        Multiplies the position loop's delay (1.5: half as long again; a model without delay
        stays without). May be 0 (no delay).
    name
        Name of the copy; by default the model's own.

    Returns
    -------
    RigModel
        The scaled copy (``model`` is unchanged). Without ``[rig.actuator]`` the actuator
        factors have nothing to scale.

    Raises
    ------
    ModelFileError
        If a factor is not a finite number above 0 (``actuator_delay``: at least 0).
    """
    factors = {"mass": mass, "inertia": inertia, "tyre_stiffness": tyre_stiffness,
               "tyre_damping": tyre_damping, "actuator_frequency": actuator_frequency,
               "actuator_damping": actuator_damping, "actuator_delay": actuator_delay}
    for key, factor in factors.items():
        may_be_zero = key == "actuator_delay"
        if not (math.isfinite(factor) and (factor >= 0 if may_be_zero else factor > 0)):
            raise ModelFileError(
                f"{model.source}: scale factor {key} = {factor!r} must be a finite number "
                f"{'>= 0' if may_be_zero else '> 0'}")
    axle = model.front_axle
    wheels = {
        n: dataclasses.replace(w, stiffness=w.stiffness * tyre_stiffness,
                               damping=w.damping * tyre_damping)
        for n, w in model.wheels.items()
    }
    actuator = model.rig.actuator
    if actuator is not None:
        actuator = Actuator(actuator.natural_frequency * actuator_frequency,
                            actuator.damping_ratio * actuator_damping,
                            actuator.delay * actuator_delay)
    return dataclasses.replace(
        model,
        name=name or model.name,
        chassis=Chassis(model.chassis.mass * mass,
                        (model.chassis.inertia[0] * inertia, model.chassis.inertia[1] * inertia,
                         model.chassis.inertia[2] * inertia)),
        front_axle=dataclasses.replace(axle, mass=axle.mass * mass,
                                       roll_inertia=axle.roll_inertia * inertia),
        wheels=wheels,
        rig=dataclasses.replace(model.rig, actuator=actuator),
    )
