"""The reduced linear rig model: statics, equilibrium, modes, frequency responses."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from scipy import linalg

from rig_models import (
    GRAVITY,
    WHEELS,
    RigModel,
    actuator_response,
    drive_frequency_response,
    force_input_model,
    gravity_load,
    linear_rig,
    load_model,
    model_from_dict,
    model_to_dict,
    pan_input_model,
    rig_modes,
    static_wheel_loads,
)

SHIPPED = ["mid_size_tractor", "mid_size_tractor_front_ballast"]


def _edited(model: RigModel, change: Any) -> RigModel:
    """A model built from an edited copy of ``model``'s dict (``change(data)`` edits it)."""
    data = model_to_dict(model)
    change(data)
    return model_from_dict(data, source="edited")


# -- statics --------------------------------------------------------------------------------

@pytest.mark.parametrize("name", SHIPPED)
def test_static_loads_carry_the_weight_and_balance_the_pitch_moment(name: str) -> None:
    model = load_model(name)
    loads = static_wheel_loads(model)
    assert list(loads) == list(WHEELS)
    assert sum(loads.values()) == pytest.approx(model.total_mass * GRAVITY, rel=1e-9)
    # Moments about the CG's lateral axis: the chassis weight acts at the origin, the axle's
    # at its pivot, the tyre forces (up) at the hubs: sum F_i x_i = m_axle g x_pivot.
    pitch = sum(loads[w] * model.wheels[w].position[0] for w in WHEELS)
    axle_weight = model.front_axle.mass * GRAVITY
    assert pitch == pytest.approx(axle_weight * model.front_axle.pivot[0], rel=1e-9,
                                  abs=1e-6 * axle_weight)
    # Roll: symmetric tractor, symmetric loads.
    assert loads["FL"] == pytest.approx(loads["FR"], rel=1e-12)
    assert loads["RL"] == pytest.approx(loads["RR"], rel=1e-12)


def test_the_front_ballast_moves_load_to_the_front_axle() -> None:
    plain = static_wheel_loads(load_model("mid_size_tractor"))
    ballast = static_wheel_loads(load_model("mid_size_tractor_front_ballast"))
    front_share = (plain["FL"] + plain["FR"]) / sum(plain.values())
    assert 0.40 < front_share < 0.50  # about 45/55 unballasted (model file comment)
    # 900 kg added ahead of the front axle: the front axle takes more than all of it, the
    # rear is unloaded (the lever).
    added_front = (ballast["FL"] + ballast["FR"]) - (plain["FL"] + plain["FR"])
    added_rear = (ballast["RL"] + ballast["RR"]) - (plain["RL"] + plain["RR"])
    assert added_front + added_rear == pytest.approx(900.0 * GRAVITY, rel=1e-9)
    assert added_front > 900.0 * GRAVITY  # ballast ahead of the front axle unloads the rear
    assert added_rear < 0


def test_an_offset_centre_of_gravity_loads_the_near_side_and_the_axle_pivots_freely() -> None:
    """CG 0.15 m right of the track centre, no lateral restraint: vertical forces alone
    balance the weights, and the pendulum axle shares its load equally (it can carry no
    roll moment about its pivot)."""
    def offset(data: dict[str, Any]) -> None:
        for wheel in data["wheels"].values():
            wheel["position"][1] += 0.15
            wheel["lateral_stiffness"] = 0.0
        data["front_axle"]["pivot"][1] += 0.15
        data["rig"]["lateral_bars"] = []

    model = _edited(load_model("mid_size_tractor"), offset)
    loads = static_wheel_loads(model)
    axle_weight = model.front_axle.mass * GRAVITY
    pivot = model.front_axle.pivot
    assert sum(loads.values()) == pytest.approx(model.total_mass * GRAVITY, rel=1e-9)
    roll = sum(loads[w] * model.wheels[w].position[1] for w in WHEELS)
    pitch = sum(loads[w] * model.wheels[w].position[0] for w in WHEELS)
    assert roll == pytest.approx(axle_weight * pivot[1], rel=1e-6)
    assert pitch == pytest.approx(axle_weight * pivot[0], rel=1e-6)
    # The axle's own roll equilibrium about its pivot.
    front_roll = sum(loads[w] * (model.wheels[w].position[1] - pivot[1]) for w in ("FL", "FR"))
    assert front_roll == pytest.approx(0.0, abs=1e-6 * loads["FL"])
    assert loads["FL"] == pytest.approx(loads["FR"], rel=1e-6)
    # The rear wheels are on the chassis: the right one (now nearer the CG) carries more.
    assert loads["RR"] > 1.5 * loads["RL"]


def test_gravity_load_is_the_weight_in_generalised_coordinates() -> None:
    model = load_model("mid_size_tractor")
    load = gravity_load(model)
    assert load[0] == pytest.approx(-model.total_mass * GRAVITY)
    # Pitch (theta, nose down for positive: dz = -theta x): the axle's weight ahead of the CG
    # pushes the nose down.
    assert load[3] == pytest.approx(model.front_axle.mass * GRAVITY * model.front_axle.pivot[0])
    np.testing.assert_allclose(load[[1, 2, 4, 5]], 0.0, atol=1e-9)


# -- state-space equilibrium ----------------------------------------------------------------

def test_on_held_pans_the_equilibrium_is_unique_and_stable() -> None:
    """Zero pan input: the origin is the only rest state (A is regular) and every mode of
    the body on its tyres and bars decays."""
    model = load_model("mid_size_tractor")
    system = pan_input_model(model)
    rest = np.linalg.solve(system.A, -system.B @ np.zeros(4))
    np.testing.assert_array_equal(rest, 0.0)
    eigenvalues = np.linalg.eigvals(system.A)
    assert np.all(eigenvalues.real < 0)


@pytest.mark.parametrize("pattern", ["heave", "pitch"])
def test_held_pans_in_a_rigid_body_pattern_carry_the_body_along(pattern: str) -> None:
    """Static pan positions that move the body rigidly (heave, pitch: no lateral spring is
    stretched) must be followed exactly: A x + B u = 0 gives hubs = pans."""
    model = load_model("mid_size_tractor")
    system = pan_input_model(model)
    x = np.array([model.wheels[w].position[0] for w in WHEELS])
    pans = 0.01 * np.ones(4) if pattern == "heave" else -0.004 * x  # theta = 4 mrad
    state = np.linalg.solve(system.A, -system.B @ pans)
    hubs = system.C @ state
    np.testing.assert_allclose(hubs[:4], pans, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(hubs[4:], 0.0, atol=1e-12)


def test_force_input_model_accelerates_the_body_by_newton() -> None:
    """One newton on each tyre, the body at rest: heave acceleration 4 N / total mass."""
    model = load_model("mid_size_tractor")
    system = force_input_model(model)
    derivative = system.B @ np.ones(4)
    heave_acc = derivative[6]
    rig = linear_rig(model)
    # The axle mass moves with the chassis in heave: the heave row of M^-1 Jz^T 1.
    expected = np.linalg.solve(rig.mass, rig.hub_z.T @ np.ones(4))[0]
    assert heave_acc == pytest.approx(expected)
    assert heave_acc == pytest.approx(4.0 / model.total_mass, rel=0.05)
    assert rig.mass[0, 0] == pytest.approx(model.total_mass)


# -- modes ----------------------------------------------------------------------------------

def _heave_pitch_case() -> RigModel:
    """Symmetric wheels, a tiny axle, nearly undamped tyres, no actuator: heave and pitch of
    the body on four springs are a two-degree-of-freedom problem of their own."""
    def reduce(data: dict[str, Any]) -> None:
        data["front_axle"]["mass"] = 0.5
        data["front_axle"]["roll_inertia"] = 0.05
        for wheel in data["wheels"].values():
            wheel["damping"] = 1.0
        data["rig"].pop("actuator", None)

    return _edited(load_model("mid_size_tractor"), reduce)


def test_heave_and_pitch_frequencies_match_the_two_degree_of_freedom_hand_calculation() -> None:
    model = _heave_pitch_case()
    assert model.rig.lateral_bars and model.wheels["FL"].lateral_stiffness > 0
    mass = model.chassis.mass
    pitch_inertia = model.chassis.inertia[1]
    a = model.wheels["FL"].position[0]
    b = -model.wheels["RL"].position[0]
    kf, kr = model.wheels["FL"].stiffness, model.wheels["RL"].stiffness
    stiffness = np.array([[2 * kf + 2 * kr, -2 * kf * a + 2 * kr * b],
                          [-2 * kf * a + 2 * kr * b, 2 * kf * a**2 + 2 * kr * b**2]])
    inertia = np.diag([mass, pitch_inertia])
    expected = np.sqrt(np.sort(linalg.eigh(stiffness, inertia, eigvals_only=True))) / (2 * np.pi)
    vertical = sorted(m.frequency for m in rig_modes(model)
                      if "heave" in m.name or "pitch" in m.name)
    assert len(vertical) == 2
    np.testing.assert_allclose(vertical, expected, rtol=0.01)
    # The numbers themselves, for the record: about 2.9 and 3.1 Hz.
    assert 2.5 < expected[0] < expected[1] < 3.5


def test_heave_frequency_of_the_shipped_model_is_near_the_single_spring_estimate() -> None:
    model = load_model("mid_size_tractor")
    total_k = sum(w.stiffness for w in model.wheels.values())
    estimate = np.sqrt(total_k / model.total_mass) / (2 * np.pi)
    vertical = [m for m in rig_modes(model) if "heave" in m.name or "pitch" in m.name]
    assert min(abs(m.frequency - estimate) for m in vertical) < 0.1 * estimate
    for mode in rig_modes(model):
        assert 0 < mode.damping_ratio < 0.5
        assert max(abs(x) for x in mode.shape) == pytest.approx(1.0)


def test_the_lateral_bars_raise_the_lateral_and_yaw_frequencies() -> None:
    model = load_model("mid_size_tractor")
    unbarred = dataclasses.replace(model, rig=dataclasses.replace(model.rig, lateral_bars=()))

    def lateral_yaw(m: RigModel) -> list[float]:
        return sorted(mode.frequency for mode in rig_modes(m)
                      if mode.name.split(" + ")[0] in ("lateral", "yaw"))

    barred, free = lateral_yaw(model), lateral_yaw(unbarred)
    assert len(barred) == len(free) == 2
    assert barred[0] > 2 * free[1]
    # The vertical modes do not see the bars (heave and pitch stretch no lateral spring).
    def vertical(m: RigModel) -> list[float]:
        return sorted(mode.frequency for mode in rig_modes(m)
                      if "heave" in mode.name or "pitch" in mode.name)

    np.testing.assert_allclose(vertical(model), vertical(unbarred), rtol=1e-9)


# -- frequency responses --------------------------------------------------------------------

@pytest.mark.parametrize("name", SHIPPED)
def test_quasi_static_heave_drive_is_followed_by_the_hubs(name: str) -> None:
    """At 0.01 Hz a drive moving all four pans in phase lifts the whole tractor:
    hub acceleration = -w^2 x drive."""
    model = load_model(name)
    f = 0.01
    response = drive_frequency_response(model, [f])[0]
    hubs = response @ np.ones(4)
    omega = 2 * np.pi * f
    np.testing.assert_allclose(hubs, -omega**2 * np.ones(4), rtol=1e-3)
    # Lateral hubs do not move in heave.
    lateral = drive_frequency_response(model, [f], outputs="zy")[0, 4:] @ np.ones(4)
    np.testing.assert_allclose(np.abs(lateral), 0.0, atol=1e-6 * omega**2)


def test_drive_frequency_response_is_the_pan_model_times_s_squared_times_the_actuator() -> None:
    model = load_model("mid_size_tractor")
    frequencies = np.array([0.3, 1.0, 2.8, 7.5, 20.0, 45.0])
    system = pan_input_model(model)
    expected = []
    for f in frequencies:
        s = 2j * np.pi * f
        pans_to_hubs = np.asarray(system(s))  # (8, 4): z_*, y_* per pan_*
        expected.append(s**2 * pans_to_hubs * actuator_response(model, [f])[0])
    expected_array = np.array(expected)
    got = drive_frequency_response(model, frequencies, outputs="zy")
    np.testing.assert_allclose(got, expected_array, rtol=1e-8,
                               atol=1e-10 * np.abs(expected_array).max())
    np.testing.assert_allclose(drive_frequency_response(model, frequencies), got[:, :4],
                               rtol=1e-12)


def test_actuator_response_is_a_second_order_loop_with_its_delay() -> None:
    model = load_model("mid_size_tractor")
    actuator = model.rig.actuator
    assert actuator is not None
    at_corner = actuator_response(model, [actuator.natural_frequency])[0]
    assert abs(at_corner) == pytest.approx(1 / (2 * actuator.damping_ratio), rel=1e-9)
    low = actuator_response(model, [0.01])[0]
    assert abs(low) == pytest.approx(1.0, abs=1e-6)
    without = dataclasses.replace(model, rig=dataclasses.replace(model.rig, actuator=None))
    np.testing.assert_array_equal(actuator_response(without, [1.0, 50.0]), 1.0)




@pytest.mark.parametrize("name", SHIPPED)
def test_the_drive_response_is_reciprocal(name: str) -> None:
    """Maxwell-Betti: hub force per hub motion is symmetric, so H diag(k + c s)^-1 / W is
    a symmetric matrix at every frequency (a pan's tyre force on hub i per motion at j)."""
    model = load_model(name)
    frequencies = np.array([1.0, 2.9, 6.0, 10.0, 30.0])
    response = drive_frequency_response(model, frequencies)
    rig = linear_rig(model)
    for f, h in zip(frequencies, response, strict=True):
        s = 2j * np.pi * f
        tyre = rig.tyre_stiffness + s * rig.tyre_damping
        transfer = h / tyre[None, :] / actuator_response(model, [f])[0]
        np.testing.assert_allclose(transfer, transfer.T, rtol=1e-9,
                                   atol=1e-12 * np.abs(transfer).max())
