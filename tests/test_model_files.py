"""Model files: the shipped models, the schema's named errors, the dict round trip."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from rig_models import (
    WHEELS,
    ImplausibleModelError,
    ModelFileError,
    RigModel,
    check_plausibility,
    load_model,
    model_from_dict,
    model_to_dict,
    shipped_models,
)

SHIPPED_DIR = Path(__file__).resolve().parents[1] / "rig_models"
SHIPPED_TEXT = (SHIPPED_DIR / "mid_size_tractor.toml").read_text()


def edited(text: str, header: str, old: str, new: str, occurrence: int = 0) -> str:
    """``text`` with ``old`` replaced by ``new`` inside one table (``header`` line up to the
    next table header); ``old`` must occur exactly once there."""
    lines = text.splitlines(keepends=True)
    starts = [i for i, line in enumerate(lines) if line.strip() == header]
    start = starts[occurrence]
    stop = next((i for i in range(start + 1, len(lines)) if lines[i].lstrip().startswith("[")),
                len(lines))
    section = "".join(lines[start:stop])
    assert section.count(old) == 1, f"{old!r} is not once in {header}"
    return "".join(lines[:start]) + section.replace(old, new) + "".join(lines[stop:])


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "edited_model.toml"
    path.write_text(text)
    return path


def load_error(tmp_path: Path, text: str) -> str:
    """The message of the ModelFileError that loading ``text`` raises."""
    path = write(tmp_path, text)
    with pytest.raises(ModelFileError) as caught:
        load_model(path)
    message = str(caught.value)
    assert str(path) in message, f"the message does not name the file: {message}"
    return message


# -- the shipped models ---------------------------------------------------------------------

def test_both_shipped_models_load_with_the_documented_figures() -> None:
    assert shipped_models() == ["mid_size_tractor", "mid_size_tractor_front_ballast"]
    plain = load_model("mid_size_tractor")
    ballast = load_model("mid_size_tractor_front_ballast")
    assert plain.name == "mid-size tractor, unballasted"
    assert plain.total_mass == pytest.approx(5650.0)
    assert ballast.total_mass == pytest.approx(plain.total_mass + 900.0)
    for model in (plain, ballast):
        assert tuple(model.wheels) == WHEELS
        assert model.rig.sample_rate == 1024.0
        assert model.rig.stroke == pytest.approx(0.125)
        assert model.rig.actuator is not None
        assert model.rig.actuator.natural_frequency == pytest.approx(35.0)
        assert model.rig.actuator.delay == pytest.approx(0.002)
        assert [bar.wheel for bar in model.rig.lateral_bars] == ["FL", "RL"]
        assert model.source.endswith(".toml")
    assert plain.wheels["RL"].stiffness == pytest.approx(520e3)
    assert plain.simulation.sensor_noise == pytest.approx(0.02)


def test_a_path_and_a_shipped_name_give_the_same_model() -> None:
    by_name = load_model("mid_size_tractor")
    by_path = load_model(SHIPPED_DIR / "mid_size_tractor.toml")
    assert by_name == by_path


def test_the_unedited_text_loads(tmp_path: Path) -> None:
    model = load_model(write(tmp_path, SHIPPED_TEXT))
    assert model.chassis.mass == 5200.0 and model.front_axle.pivot == (1.55, 0.0, -0.30)


# -- named errors ---------------------------------------------------------------------------

UNKNOWN_KEYS = [
    ("top level", ('name = "mid-size tractor, unballasted"',
                   'name = "mid-size tractor, unballasted"\ncolour = "green"'), None,
     "'colour'"),
    ("table", ("mass = 5200.0", "mass = 5200.0\nvolume = 3.0"), "[chassis]", "'chassis.volume'"),
    ("wheel", ("stiffness = 520e3", "stiffness = 520e3\npressure = 1.6"), "[wheels.RL]",
     "'wheels.RL.pressure'"),
    ("bar", ('wheel = "RL"', 'wheel = "RL"\ncolour = "red"'), "[[rig.lateral_bars]]",
     "'rig.lateral_bars[1].colour'"),
    ("actuator", ("delay = 0.002", "delay = 0.002\ngain = 3.0"), "[rig.actuator]",
     "'rig.actuator.gain'"),
    ("simulation", ("seed = 0", "seed = 0\nsolver = \"rk4\""), "[simulation]",
     "'simulation.solver'"),
]


@pytest.mark.parametrize(("where", "change", "header", "key"), UNKNOWN_KEYS,
                         ids=[case[0] for case in UNKNOWN_KEYS])
def test_an_unknown_key_names_the_file_and_the_key(tmp_path: Path, where: str,
                                                   change: tuple[str, str], header: str | None,
                                                   key: str) -> None:
    old, new = change
    if header is None:
        assert SHIPPED_TEXT.count(old) == 1
        text = SHIPPED_TEXT.replace(old, new)
    else:
        occurrence = 1 if header == "[[rig.lateral_bars]]" else 0
        text = edited(SHIPPED_TEXT, header, old, new, occurrence)
    message = load_error(tmp_path, text)
    assert key in message and "unknown" in message


def test_an_unknown_wheel_table_is_named(tmp_path: Path) -> None:
    text = SHIPPED_TEXT.replace("[wheels.RR]", "[wheels.XR]")
    message = load_error(tmp_path, text)
    assert "'wheels.XR'" in message


MISSING_KEYS = [
    ("[front_axle]", "roll_inertia = 180.0\n", "'front_axle.roll_inertia'"),
    ("[rig]", "stroke = 0.125\n", "'rig.stroke'"),
    ("[wheels.RL]", "stiffness = 520e3\n", "'wheels.RL.stiffness'"),
    ("[wheels.FR]", "position = [1.55, -0.95, -0.38]\n", "'wheels.FR.position'"),
    ("[chassis]", "inertia = [2300.0, 8500.0, 8000.0]\n", "'chassis.inertia'"),
    ("[rig.actuator]", "natural_frequency = 35.0\n", "'rig.actuator.natural_frequency'"),
]


@pytest.mark.parametrize(("header", "line", "key"), MISSING_KEYS,
                         ids=[case[2] for case in MISSING_KEYS])
def test_a_missing_required_key_is_named(tmp_path: Path, header: str, line: str,
                                         key: str) -> None:
    message = load_error(tmp_path, edited(SHIPPED_TEXT, header, line, ""))
    assert key in message and "missing" in message


def test_a_missing_name_and_a_missing_table_are_named(tmp_path: Path) -> None:
    no_name = SHIPPED_TEXT.replace('name = "mid-size tractor, unballasted"\n', "")
    assert "'name'" in load_error(tmp_path, no_name)
    start = SHIPPED_TEXT.index("[front_axle]")
    stop = SHIPPED_TEXT.index("[wheels.FL]")
    no_axle = SHIPPED_TEXT[:start] + SHIPPED_TEXT[stop:]
    assert "front_axle" in load_error(tmp_path, no_axle)


WRONG_TYPES = [
    ("[chassis]", "mass = 5200.0", 'mass = "heavy"', "'chassis.mass'"),
    ("[chassis]", "inertia = [2300.0, 8500.0, 8000.0]", "inertia = [2300.0, 8500.0]",
     "'chassis.inertia'"),
    ("[rig]", "sample_rate = 1024.0", "sample_rate = true", "'rig.sample_rate'"),
    ("[simulation]", "lift_off = true", "lift_off = 1", "'simulation.lift_off'"),
    ("[simulation]", "seed = 0", "seed = 1.5", "'simulation.seed'"),
    ("[wheels.FL]", "damping = 3200.0", "damping = [3200.0]", "'wheels.FL.damping'"),
]


@pytest.mark.parametrize(("header", "old", "new", "key"), WRONG_TYPES,
                         ids=[case[2] for case in WRONG_TYPES])
def test_a_wrong_type_is_named(tmp_path: Path, header: str, old: str, new: str,
                               key: str) -> None:
    message = load_error(tmp_path, edited(SHIPPED_TEXT, header, old, new))
    assert key in message


def test_a_wrong_type_of_name_is_named(tmp_path: Path) -> None:
    text = SHIPPED_TEXT.replace('name = "mid-size tractor, unballasted"', "name = 3")
    assert "'name'" in load_error(tmp_path, text)


NON_PHYSICAL = [
    ("negative chassis mass", "[chassis]", "mass = 5200.0", "mass = -5200.0", 0,
     "'chassis.mass'"),
    ("zero axle mass", "[front_axle]", "mass = 450.0", "mass = 0.0", 0, "'front_axle.mass'"),
    ("zero tyre stiffness", "[wheels.FL]", "stiffness = 380e3", "stiffness = 0.0", 0,
     "'wheels.FL.stiffness'"),
    ("negative tyre damping", "[wheels.RR]", "damping = 4500.0", "damping = -4500.0", 0,
     "'wheels.RR.damping'"),
    ("negative lateral stiffness", "[wheels.FR]", "lateral_stiffness = 150e3",
     "lateral_stiffness = -1.0", 0, "'wheels.FR.lateral_stiffness'"),
    ("negative bar damping", "[[rig.lateral_bars]]", "damping = 2e4", "damping = -2e4", 0,
     "'rig.lateral_bars[0].damping'"),
    ("zero bar stiffness", "[[rig.lateral_bars]]", "stiffness = 4e6", "stiffness = 0", 1,
     "'rig.lateral_bars[1].stiffness'"),
    ("bar on wheel XX", "[[rig.lateral_bars]]", 'wheel = "FL"', 'wheel = "XX"', 0,
     "'rig.lateral_bars[0].wheel'"),
    ("two bars on one wheel", "[[rig.lateral_bars]]", 'wheel = "RL"', 'wheel = "FL"', 1,
     "'rig.lateral_bars[1].wheel'"),
    ("FL right of FR", "[wheels.FL]", "position = [1.55, 0.95, -0.38]",
     "position = [1.55, -1.2, -0.38]", 0, "'wheels.FL.position'"),
    ("rear wheel ahead of the CG", "[wheels.RL]", "position = [-1.05, 0.95, -0.15]",
     "position = [0.3, 0.95, -0.15]", 0, "'wheels.RL.position'"),
    ("pivot outside the track", "[front_axle]", "pivot = [1.55, 0.0, -0.30]",
     "pivot = [1.55, 1.2, -0.30]", 0, "'front_axle.pivot'"),
    ("actuator above Nyquist", "[rig.actuator]", "natural_frequency = 35.0",
     "natural_frequency = 600.0", 0, "'rig.actuator.natural_frequency'"),
    ("negative actuator delay", "[rig.actuator]", "delay = 0.002", "delay = -0.002", 0,
     "'rig.actuator.delay'"),
    ("tyre progression 1", "[simulation]", "tyre_progression = 0.3", "tyre_progression = 1.0",
     0, "'simulation.tyre_progression'"),
    ("negative sensor noise", "[simulation]", "sensor_noise = 0.02", "sensor_noise = -0.02", 0,
     "'simulation.sensor_noise'"),
    ("negative stroke", "[rig]", "stroke = 0.125", "stroke = -0.125", 0, "'rig.stroke'"),
    ("infinite velocity", "[rig]", "max_velocity = 1.0", "max_velocity = inf", 0,
     "'rig.max_velocity'"),
    ("roll stop beyond small angles", "[front_axle]", "roll_stop_deg = 8.0",
     "roll_stop_deg = 60.0", 0, "'front_axle.roll_stop_deg'"),
    ("negative pitch inertia", "[chassis]", "inertia = [2300.0, 8500.0, 8000.0]",
     "inertia = [2300.0, -8500.0, 8000.0]", 0, "'chassis.inertia[1]'"),
]


@pytest.mark.parametrize(("what", "header", "old", "new", "occurrence", "key"), NON_PHYSICAL,
                         ids=[case[0] for case in NON_PHYSICAL])
def test_a_non_physical_value_is_named(tmp_path: Path, what: str, header: str, old: str,
                                       new: str, occurrence: int, key: str) -> None:
    message = load_error(tmp_path, edited(SHIPPED_TEXT, header, old, new, occurrence))
    assert key in message, f"{what}: the message does not name {key}: {message}"


IMPLAUSIBLE = [
    # (what, header, old, new, occurrence, fragments the one line must hold)
    ("stroke typed in mm", "[rig]", "stroke = 0.125", "stroke = 125.0", 0,
     ("'rig.stroke'", "125 m", "mm")),
    ("stroke of a toy", "[rig]", "stroke = 0.125", "stroke = 0.001", 0, ("'rig.stroke'",)),
    ("velocity in mm/s", "[rig]", "max_velocity = 1.0", "max_velocity = 1000.0", 0,
     ("'rig.max_velocity'", "mm/s")),
    ("acceleration in g", "[rig]", "max_acceleration = 60.0", "max_acceleration = 0.5", 0,
     ("'rig.max_acceleration'",)),
    ("sample rate of 1 GHz", "[rig]", "sample_rate = 1024.0", "sample_rate = 1e9", 0,
     ("'rig.sample_rate'", "1e+09 Hz")),
    ("sample rate of 80 Hz", "[rig]", "sample_rate = 1024.0", "sample_rate = 80.0", 0,
     ("'rig.sample_rate'",)),
    ("delay in ms", "[rig.actuator]", "delay = 0.002", "delay = 2.0", 0,
     ("'rig.actuator.delay'", "ms")),
    ("delay of 100 s", "[rig.actuator]", "delay = 0.002", "delay = 100.0", 0,
     ("'rig.actuator.delay'",)),
    ("actuator at 1e-6 Hz", "[rig.actuator]", "natural_frequency = 35.0",
     "natural_frequency = 1e-6", 0, ("'rig.actuator.natural_frequency'", "bandwidth")),
    ("actuator damping 50", "[rig.actuator]", "damping_ratio = 0.6", "damping_ratio = 50.0", 0,
     ("'rig.actuator.damping_ratio'",)),
    ("chassis mass in t", "[chassis]", "mass = 5200.0", "mass = 5.2", 0,
     ("'front_axle.mass'", "'chassis.mass'")),
    ("all masses in t", "[chassis]", "mass = 5200.0", "mass = 5.2", 0, ()),
    ("one tyre's stiffness in kN/m", "[wheels.RL]", "stiffness = 520e3", "stiffness = 520.0", 0,
     ("'wheels.RL.stiffness'", "'wheels.RR.stiffness'")),
    ("one tyre's damping in kN s/m", "[wheels.FL]", "damping = 3200.0", "damping = 3.2", 0,
     ("'wheels.FL.damping'",)),
    ("roll inertia in t m^2", "[chassis]", "inertia = [2300.0, 8500.0, 8000.0]",
     "inertia = [2.3, 8500.0, 8000.0]", 0, ("'chassis.inertia[0]'", "gyration")),
    ("impossible inertia", "[chassis]", "inertia = [2300.0, 8500.0, 8000.0]",
     "inertia = [2300.0, 8500.0, 19000.0]", 0, ("'chassis.inertia[2]'", "rigid body")),
    ("axle roll inertia in t m^2", "[front_axle]", "roll_inertia = 180.0",
     "roll_inertia = 0.18", 0, ("'front_axle.roll_inertia'",)),
    ("positions in mm", "[wheels.FL]", "position = [1.55, 0.95, -0.38]",
     "position = [1550.0, 0.95, -0.38]", 0, ("wheelbase",)),
]


def _all_masses_in_tonnes(text: str) -> str:
    text = edited(text, "[chassis]", "mass = 5200.0", "mass = 5.2")
    return edited(text, "[front_axle]", "mass = 450.0", "mass = 0.45")


@pytest.mark.parametrize(("what", "header", "old", "new", "occurrence", "fragments"),
                         IMPLAUSIBLE, ids=[case[0] for case in IMPLAUSIBLE])
def test_an_implausible_model_is_refused_in_one_line_naming_the_key(
        tmp_path: Path, what: str, header: str, old: str, new: str, occurrence: int,
        fragments: tuple[str, ...]) -> None:
    text = (_all_masses_in_tonnes(SHIPPED_TEXT) if what == "all masses in t"
            else edited(SHIPPED_TEXT, header, old, new, occurrence))
    # The schema takes it (every number is positive and finite): plausibility refuses it.
    assert model_from_dict(tomllib.loads(text), "edited") is not None
    path = write(tmp_path, text)
    with pytest.raises(ImplausibleModelError) as caught:
        load_model(path)
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{path}: ")
    assert "implausible" in message or "rigid body" in message or "below" in message
    for fragment in fragments:
        assert fragment in message, f"{what}: {message}"


def test_masses_in_tonnes_are_named_as_such(tmp_path: Path) -> None:
    message = load_error(tmp_path, _all_masses_in_tonnes(SHIPPED_TEXT))
    assert "bounce at" in message and "in t" in message


def test_every_tyre_in_kn_per_m_or_kn_s_per_m_is_named(tmp_path: Path) -> None:
    soft = SHIPPED_TEXT.replace("stiffness = 380e3", "stiffness = 380.0").replace(
        "stiffness = 520e3", "stiffness = 520.0")
    assert "bounce at" in load_error(tmp_path, soft)
    weak = SHIPPED_TEXT.replace("damping = 3200.0", "damping = 3.2").replace(
        "damping = 4500.0", "damping = 4.5")
    assert "critical damping" in load_error(tmp_path, weak)


def test_both_shipped_models_are_plausible() -> None:
    for name in shipped_models():
        check_plausibility(load_model(name))


def test_a_latin1_model_file_and_an_unreadable_one_are_named(tmp_path: Path) -> None:
    latin = tmp_path / "latin.toml"
    latin.write_bytes(SHIPPED_TEXT.replace("unballasted", "ungewichtet, Gr\u00f6\u00dfe")
                      .encode("latin-1"))
    with pytest.raises(ModelFileError, match=r"latin\.toml: not UTF-8 text"):
        load_model(latin)
    with pytest.raises(ModelFileError, match="cannot read the model file"):
        load_model(tmp_path)  # a folder


def test_text_that_is_not_toml_names_the_file(tmp_path: Path) -> None:
    message = load_error(tmp_path, SHIPPED_TEXT.replace("mass = 5200.0", "mass = = 5200"))
    assert "TOML" in message


def test_a_missing_file_names_the_shipped_models(tmp_path: Path) -> None:
    for missing in (tmp_path / "no_such_tractor.toml", "no_such_tractor"):
        with pytest.raises(ModelFileError) as caught:
            load_model(missing)
        message = str(caught.value)
        assert "no_such_tractor" in message
        assert "mid_size_tractor" in message and "mid_size_tractor_front_ballast" in message


# -- round trip -----------------------------------------------------------------------------

def _without_actuator_and_bars(model: RigModel) -> RigModel:
    rig = dataclasses.replace(model.rig, actuator=None, lateral_bars=())
    return dataclasses.replace(model, rig=rig)


@pytest.mark.parametrize("variant", ["plain", "ballast", "bare rig"])
def test_model_to_dict_and_back_is_the_same_model(variant: str) -> None:
    model = load_model("mid_size_tractor_front_ballast" if variant == "ballast"
                       else "mid_size_tractor")
    if variant == "bare rig":
        model = _without_actuator_and_bars(model)
    data = model_to_dict(model)
    back = model_from_dict(data, source=model.source)
    assert back == model
    assert model_to_dict(back) == data
    # The dict is what a TOML file holds: plain types only.
    assert isinstance(data["chassis"]["inertia"], list)
    assert all(isinstance(bar, dict) for bar in data["rig"]["lateral_bars"])


def test_model_from_dict_names_its_source() -> None:
    data = model_to_dict(load_model("mid_size_tractor"))
    data["chassis"]["mass"] = -1.0
    with pytest.raises(ModelFileError, match=r"^session manifest: 'chassis\.mass'"):
        model_from_dict(data, source="session manifest")



# --- scaling parameters ------------------------------------------------------------------------

SCALE_FACTORS = {"mass": 1.15, "inertia": 1.12, "tyre_stiffness": 0.85, "tyre_damping": 1.2,
                 "actuator_frequency": 0.85, "actuator_damping": 1.1, "actuator_delay": 1.5}


def _leaves(data: object, prefix: str = "") -> dict[str, object]:
    """A model dict flattened to ``{"chassis.inertia[2]": 8000.0, ...}``."""
    if isinstance(data, dict):
        return {k: v for key, value in data.items()
                for k, v in _leaves(value, f"{prefix}{key}.").items()}
    if isinstance(data, list):
        return {k: v for i, value in enumerate(data)
                for k, v in _leaves(value, f"{prefix[:-1]}[{i}].").items()}
    return {prefix[:-1]: data}


def test_scaling_multiplies_each_physical_parameter_and_nothing_else() -> None:
    from rig_models import scale_parameters

    nominal = load_model("mid_size_tractor")
    before = _leaves(model_to_dict(nominal))
    after = _leaves(model_to_dict(scale_parameters(nominal, **SCALE_FACTORS)))
    factor_of = {"chassis.mass": "mass", "front_axle.mass": "mass",
                 "chassis.inertia[0]": "inertia", "chassis.inertia[1]": "inertia",
                 "chassis.inertia[2]": "inertia", "front_axle.roll_inertia": "inertia",
                 "rig.actuator.natural_frequency": "actuator_frequency",
                 "rig.actuator.damping_ratio": "actuator_damping",
                 "rig.actuator.delay": "actuator_delay",
                 **{f"wheels.{w}.stiffness": "tyre_stiffness" for w in WHEELS},
                 **{f"wheels.{w}.damping": "tyre_damping" for w in WHEELS}}
    assert set(after) == set(before)
    assert nominal.rig.actuator is not None and nominal.rig.actuator.delay > 0
    for key, value in before.items():
        if key in factor_of:
            assert isinstance(value, float)
            assert after[key] == pytest.approx(value * SCALE_FACTORS[factor_of[key]],
                                               rel=1e-15), key
        else:
            assert after[key] == value, key


def test_mass_and_inertia_by_one_factor_scale_the_whole_mass_matrix() -> None:
    import numpy as np

    from rig_models import linear_rig, scale_parameters, static_wheel_loads

    nominal = load_model("mid_size_tractor")
    heavier = scale_parameters(nominal, mass=1.3, inertia=1.3)
    np.testing.assert_allclose(linear_rig(heavier).mass, 1.3 * linear_rig(nominal).mass,
                               rtol=1e-14)
    # The geometry is kept: every wheel carries 30 % more.
    loads, scaled = static_wheel_loads(nominal), static_wheel_loads(heavier)
    assert all(scaled[w] == pytest.approx(1.3 * loads[w], rel=1e-12) for w in WHEELS)


def test_the_delay_is_multiplied_not_added() -> None:
    from rig_models import Actuator, scale_parameters

    nominal = load_model("mid_size_tractor")
    assert nominal.rig.actuator is not None
    undelayed = dataclasses.replace(nominal, rig=dataclasses.replace(
        nominal.rig, actuator=dataclasses.replace(nominal.rig.actuator, delay=0.0)))
    assert scale_parameters(undelayed, actuator_delay=1.5).rig.actuator == \
        Actuator(nominal.rig.actuator.natural_frequency, nominal.rig.actuator.damping_ratio, 0.0)
    doubled = scale_parameters(nominal, actuator_delay=2.0).rig.actuator
    assert doubled is not None and doubled.delay == 2 * nominal.rig.actuator.delay
    assert scale_parameters(nominal, actuator_delay=0.0).rig.actuator.delay == 0.0  # type: ignore[union-attr]


def test_unit_factors_give_an_equal_model_under_a_new_name() -> None:
    from rig_models import scale_parameters

    nominal = load_model("mid_size_tractor")
    assert scale_parameters(nominal) == nominal
    assert scale_parameters(nominal, name="copy") == dataclasses.replace(nominal, name="copy")


@pytest.mark.parametrize(("key", "factor"), [("mass", 0.0), ("inertia", -1.0),
                                             ("tyre_stiffness", float("nan")),
                                             ("actuator_delay", -0.5),
                                             ("actuator_frequency", float("inf"))])
def test_a_factor_that_is_no_factor_is_refused_by_name(key: str, factor: float) -> None:
    from rig_models import scale_parameters

    with pytest.raises(ModelFileError, match=f"scale factor {key}"):
        scale_parameters(load_model("mid_size_tractor"), **{key: factor})
