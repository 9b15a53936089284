"""Drive iteration on a simulated rig the model gets wrong: convergence, step-back, stop rules,
named errors."""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable

import numpy as np
import pytest

from drivefiles import TimeHistory
from rig_models import CONTROL_CHANNELS, RigModel, scale_parameters
from rigdrive.errors import InputError
from rigdrive.iteration import (
    DriveIteration,
    IterationRecord,
    IterationSettings,
    StepResult,
    run_iteration,
)
from rigdrive.rigs import RigBackend, SimulatedRig

MakeTarget = Callable[..., tuple[TimeHistory, TimeHistory]]
MakeRig = Callable[[RigModel], SimulatedRig]


def errors(iteration: DriveIteration) -> list[float]:
    return [r.max_rms_error for r in iteration.records if r.response is not None]


def assert_accepted(record: IterationRecord, settings: IterationSettings) -> None:
    low, high = settings.damage_band
    for channel in CONTROL_CHANNELS:
        metrics = record.metrics[channel]
        assert metrics.rms_error <= settings.rms_tolerance, (channel, metrics)
        assert low <= metrics.damage_ratio <= high, (channel, metrics)


def assert_converges(model: RigModel, target: TimeHistory, rig: RigBackend) -> None:
    settings = IterationSettings(max_iterations=6)
    seen: list[tuple[int, StepResult]] = []
    iteration, result = run_iteration(
        model, target, rig, settings,
        on_step=lambda record, step: seen.append((record.iteration, step)))
    history = errors(iteration)
    assert result.converged and result.stopped, result.verdict
    assert result.verdict.startswith(f"converged at iteration {result.iteration}")
    assert result.next_drive is None
    final = iteration.records[result.iteration]
    assert final.max_rms_error <= 0.05
    assert_accepted(final, settings)
    # Every run but the last missed the acceptance (else the loop would have stopped there).
    assert len(history) == result.iteration + 1 <= settings.max_iterations
    # The error falls run by run over the first three iterations (or until it converged).
    first_runs = history[:4]
    assert len(first_runs) >= 2
    assert all(b < a for a, b in itertools.pairwise(first_runs)), history
    # Progress is reported once per run, in order.
    assert [k for k, _ in seen] == list(range(len(history)))
    assert seen[-1][1] is result
    assert result.best_iteration == int(np.argmin(history))


def test_lift_off_happens_in_the_target(target: TimeHistory) -> None:
    lift_off = target.meta["lift_off_fraction"]
    assert lift_off["RL"] > 0 or lift_off["RR"] > 0


def test_iteration_converges_on_a_rig_the_model_gets_wrong(
        nominal: RigModel, truth: RigModel, make_rig: MakeRig, target: TimeHistory) -> None:
    assert_converges(nominal, target, make_rig(truth))


def test_iteration_converges_with_actuator_lag(nominal: RigModel,
                                               make_target: MakeTarget, make_rig: MakeRig) -> None:
    lagging = scale_parameters(nominal, mass=1.15, inertia=1.12, tyre_stiffness=0.85,
                               tyre_damping=1.2, actuator_frequency=0.7, actuator_delay=1.5,
                               name="lagging rig")
    assert lagging.rig.actuator is not None and nominal.rig.actuator is not None
    assert lagging.rig.actuator.delay == pytest.approx(1.5 * nominal.rig.actuator.delay)
    target, response = make_target(lagging)
    assert max(response.meta["lift_off_fraction"].values()) > 0
    assert_converges(nominal, target, make_rig(lagging))


def test_a_gain_too_high_for_the_rig_steps_back_instead_of_diverging(
        nominal: RigModel, make_target: MakeTarget, make_rig: MakeRig) -> None:
    """The paper's operator at full gain on a rig 30 % off: the error grows, and the loop
    returns to its best drive with half the gain, again and again, instead of running away."""
    far_off = scale_parameters(nominal, mass=1.3, inertia=1.3, tyre_stiffness=0.7,
                               tyre_damping=1.4, actuator_frequency=0.7, name="far-off rig")
    target, _ = make_target(far_off)
    settings = IterationSettings(method="model", gain=1.0, max_iterations=8)
    iteration, result = run_iteration(nominal, target, make_rig(far_off),
                                      settings)
    history = errors(iteration)
    assert not result.converged and result.stopped
    assert (result.verdict.startswith("iteration limit")
            or result.verdict.startswith("no further progress")), result.verdict
    stepped_back = [r for r in iteration.records[1:] if r.gain_scale < 1]
    assert stepped_back, "the gain was never lowered"
    for record in iteration.records[1:]:
        assert record.base is not None
        earlier = history[:record.iteration]
        best_so_far = int(np.argmin(earlier))
        if record.gain_scale < iteration.records[record.base].gain_scale:
            # A step back: from the best drive so far, with a lower gain.
            assert record.base == best_so_far, (record.iteration, record.base, earlier)
        else:
            assert record.base == record.iteration - 1
    first = history[0]
    assert min(history) <= first
    assert iteration.best.max_rms_error == min(history)
    assert max(history) < 2 * first, f"the error ran away: {history}"


def test_the_iteration_limit_stops_the_loop_with_its_verdict(
        nominal: RigModel, truth: RigModel, make_rig: MakeRig, target: TimeHistory) -> None:
    settings = IterationSettings(max_iterations=2)
    iteration, result = run_iteration(nominal, target, make_rig(truth),
                                      settings)
    assert result.stopped and not result.converged
    assert result.verdict.startswith("iteration limit (2 runs) reached")
    assert f"best is iteration {result.best_iteration}" in result.verdict
    assert len(iteration.records) == 2 and result.next_drive is None
    assert all(r.response is not None for r in iteration.records)
    assert errors(iteration)[1] < errors(iteration)[0]


# -- settings and responses that do not fit -------------------------------------------------

@pytest.mark.parametrize(("changes", "match"), [
    ({"method": "newton"}, "method"),
    ({"gain": 0.0}, "gain"),
    ({"gain": 1.5}, "gain"),
    ({"gain": -0.5}, "gain"),
    ({"max_iterations": 0}, "max_iterations"),
    ({"rms_tolerance": 0.0}, "rms_tolerance"),
    ({"rms_tolerance": 1.0}, "rms_tolerance"),
    ({"damage_band": (1.1, 1.3)}, "damage_band"),
    ({"damage_band": (0.0, 1.25)}, "damage_band"),
    ({"band": (50.0, 0.5)}, "band"),
    ({"taper": -1.0}, "taper"),
])
def test_iteration_settings_refuse_what_cannot_work(changes: dict[str, object],
                                                    match: str) -> None:
    with pytest.raises(InputError, match=match):
        IterationSettings(**changes)  # type: ignore[arg-type]


def test_settings_survive_their_json_form() -> None:
    settings = IterationSettings(method="model", gain=0.5, max_iterations=4,
                                 rms_tolerance=0.03, damage_band=(0.9, 1.1), basquin_slope=4.0,
                                 band=(1.0, 40.0), taper=0.5)
    assert IterationSettings.from_dict(settings.as_dict()) == settings
    assert settings.effective_gain == 0.5
    assert IterationSettings().effective_gain == 1.0
    assert IterationSettings(method="model").effective_gain == 0.7


def test_method_frf_needs_a_measured_response(nominal: RigModel, target: TimeHistory) -> None:
    with pytest.raises(InputError, match="frf"):
        DriveIteration(nominal, target, IterationSettings(method="frf"))


@pytest.fixture
def awaiting(nominal: RigModel, target: TimeHistory) -> tuple[DriveIteration, TimeHistory]:
    """A loop with its first drive awaiting a response, and a response that fits it."""
    iteration = DriveIteration(nominal, target, IterationSettings(method="model"))
    drive, _ = iteration.first_drive()
    response = TimeHistory(target.values * 0.9, target.fs, target.names, target.units, {})
    assert drive.n_samples == response.n_samples
    return iteration, response


def _refused(iteration: DriveIteration, response: TimeHistory, match: str) -> None:
    with pytest.raises(InputError, match=match):
        iteration.record_response(response)
    assert len(iteration.records) == 1 and iteration.records[0].response is None


def test_a_response_of_the_wrong_length_is_refused(
        awaiting: tuple[DriveIteration, TimeHistory]) -> None:
    iteration, response = awaiting
    short = response.with_values(response.values[:, :-100])
    _refused(iteration, short, f"{short.n_samples} samples")


def test_a_response_at_the_wrong_rate_is_refused(
        awaiting: tuple[DriveIteration, TimeHistory]) -> None:
    iteration, response = awaiting
    slow = TimeHistory(response.values, 512.0, response.names, response.units, {})
    _refused(iteration, slow, "512 Hz")


def test_a_response_without_a_control_channel_is_refused(
        awaiting: tuple[DriveIteration, TimeHistory]) -> None:
    iteration, response = awaiting
    partial = response.select([n for n in response.names if n != "acc_z_RL"])
    _refused(iteration, partial, "acc_z_RL")


def test_a_response_in_g_is_refused(awaiting: tuple[DriveIteration, TimeHistory]) -> None:
    iteration, response = awaiting
    in_g = TimeHistory(response.values, response.fs, response.names,
                       ("g",) * response.n_channels, {})
    _refused(iteration, in_g, "m/s\\^2")


def test_a_second_response_to_the_same_drive_is_refused(
        awaiting: tuple[DriveIteration, TimeHistory]) -> None:
    iteration, response = awaiting
    settings = iteration.settings
    single = DriveIteration(iteration.model, iteration.target,
                            IterationSettings(method=settings.method, max_iterations=1))
    single.first_drive()
    result = single.record_response(response)
    assert result.stopped and result.verdict.startswith("iteration limit")
    with pytest.raises(InputError, match="awaiting"):
        single.record_response(response)
    with pytest.raises(InputError, match="first drive exists"):
        single.first_drive()


def test_a_loop_restored_from_its_runs_decides_the_same_next_drive(
        nominal: RigModel, truth: RigModel, make_rig: MakeRig, target: TimeHistory) -> None:
    """What a resumed session does: rebuild the loop from the stored runs and hand in the
    last response. The next drive must be the one the uninterrupted loop made (restore()
    promises the state "exactly what it was")."""
    settings = IterationSettings(max_iterations=3, rms_tolerance=0.01)
    decisions = []
    uninterrupted, _ = run_iteration(nominal, target, make_rig(truth),
                                     settings, lambda _, result: decisions.append(result))
    assert len(uninterrupted.records) == 3
    last_response = uninterrupted.records[1].response
    assert last_response is not None
    stored = [uninterrupted.records[0],
              dataclasses.replace(uninterrupted.records[1], response=None, metrics={})]
    resumed = DriveIteration(nominal, target, settings)
    resumed.restore(stored, decisions[0].operator)
    result = resumed.record_response(last_response)
    assert result.next_drive is not None
    expected = uninterrupted.records[2].drive.values
    np.testing.assert_allclose(result.next_drive.values, expected, rtol=0,
                               atol=1e-9 * np.abs(expected).max())
    assert result.next_base == uninterrupted.records[2].base
    assert result.next_gain_scale == uninterrupted.records[2].gain_scale


def test_the_first_drive_is_the_inverse_at_the_first_drive_scale(
        nominal: RigModel, target: TimeHistory) -> None:
    full = DriveIteration(nominal, target, IterationSettings(first_drive_scale=1.0))
    gentle = DriveIteration(nominal, target, IterationSettings(first_drive_scale=0.5))
    full_drive, _ = full.first_drive()
    gentle_drive, _ = gentle.first_drive()
    # Where neither was cut back for the rig's limits, the gentle one is exactly half.
    inside = np.abs(full_drive.values) < 0.5 * nominal.rig.stroke
    np.testing.assert_allclose(gentle_drive.values[inside], 0.5 * full_drive.values[inside],
                               rtol=0, atol=1e-9)
    with pytest.raises(InputError, match="first_drive_scale"):
        IterationSettings(first_drive_scale=0.0)


def test_a_small_gain_makes_a_small_step_where_wheels_fly(
        nominal: RigModel, truth: RigModel, make_rig: MakeRig, target: TimeHistory,
        target_run: tuple[TimeHistory, TimeHistory]) -> None:
    """The secant step through the flight-aware inverse is continuous in the gain: the
    flight paths are judged on the target, not on each term, so a hundredth of the gain
    gives about a hundredth of the step even where the target has its wheels in flight."""
    _, truth_response = target_run
    assert max(truth_response.meta["lift_off_fraction"].values()) > 0
    loop = DriveIteration(nominal, target, IterationSettings())
    drive, _ = loop.first_drive()
    response = make_rig(truth).play(drive)
    operator = loop.operator
    control = loop._inverter.control_values
    pairs = [(drive.values, control(response))]
    operator.learn(pairs)
    error = control(target) - control(response)
    full = operator.increment(error, control(response), 1.0)
    small = operator.increment(error, control(response), 0.01)
    ratio = np.sqrt(np.mean(small**2)) / np.sqrt(np.mean(full**2))
    assert 0.005 < ratio < 0.02, ratio
