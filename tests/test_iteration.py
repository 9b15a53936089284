"""Drive iteration: the loop's policy rule by rule; the three methods on a simulated rig and on
reference rigs the model does not describe, counted in rig runs; identification; limits;
restore; named errors."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from drivefiles import TimeHistory
from rig_models import CONTROL_CHANNELS, DRIVE_CHANNELS, RigModel, scale_parameters
from rigdrive import learning
from rigdrive.errors import InputError
from rigdrive.inverse import check_limits
from rigdrive.iteration import (
    DriveIteration,
    IterationPolicy,
    IterationRecord,
    IterationSettings,
    StepResult,
    run_iteration,
)
from rigdrive.metrics import ChannelMetrics
from rigdrive.rigs import ReferenceRig, RigDraw, SimulatedRig, draw_reference_rig, reference_target

MakeTarget = Callable[..., tuple[TimeHistory, TimeHistory]]
MakeRig = Callable[[RigModel], SimulatedRig]
#: A drawn reference rig kept out of the method's development (draws 0-3 were used).
HELD_OUT_DRAW = 5


def errors(iteration: DriveIteration) -> list[float]:
    return [r.max_rms_error for r in iteration.records if r.response is not None]


def runs_to(iteration: DriveIteration, level: float) -> int | None:
    """Rig runs (an identification run included) until the error is at most ``level``."""
    offset = int(iteration.identification is not None)
    for k, error in enumerate(errors(iteration)):
        if error <= level:
            return offset + k + 1
    return None


# -- the policy, rule by rule ---------------------------------------------------------------

_DRIVE = TimeHistory(np.zeros((4, 8)), 1024.0, DRIVE_CHANNELS, ("m",) * 4)


def run_record(k: int, error: float, *, damage: float = 1.0, gain_scale: float = 1.0,
               base: int | None = None) -> IterationRecord:
    metrics = {c: ChannelMetrics(error * (1.0 if c == "acc_z_FL" else 0.5), damage)
               for c in CONTROL_CHANNELS}
    return IterationRecord(k, _DRIVE, gain_scale, base if base is not None or k == 0 else k - 1,
                           _DRIVE, metrics)


def history(*errors_: float) -> list[IterationRecord]:
    return [run_record(k, e) for k, e in enumerate(errors_)]


SETTINGS = IterationSettings(max_iterations=10, rms_tolerance=0.05, damage_band=(0.8, 1.25))
POLICY = IterationPolicy()


def test_policy_accepts_a_run_inside_tolerance_and_damage_band() -> None:
    decision = POLICY.decide(history(0.3, 0.04), SETTINGS)
    assert decision.stop and decision.converged
    assert decision.verdict.startswith("converged at iteration 1")


@pytest.mark.parametrize("damage", [0.79, 1.26])
def test_policy_does_not_accept_a_damage_ratio_outside_the_band(damage: float) -> None:
    records = [run_record(0, 0.3), run_record(1, 0.04, damage=damage)]
    decision = POLICY.decide(records, SETTINGS)
    assert not decision.converged and not decision.stop
    assert decision.base == 1


def test_policy_stops_at_the_iteration_limit() -> None:
    decision = POLICY.decide(history(0.5, 0.4), dataclasses.replace(SETTINGS, max_iterations=2))
    assert decision.stop and not decision.converged
    assert decision.verdict.startswith("iteration limit (2 runs) reached; best is iteration 1")


def test_policy_steps_back_from_the_best_run_when_the_error_grew() -> None:
    records = history(0.5, 0.2, 0.3)
    decision = POLICY.decide(records, SETTINGS)
    assert not decision.stop
    assert decision.base == 1 and decision.gain_scale == pytest.approx(0.5)


def test_policy_steps_on_from_a_run_within_the_growth_tolerance() -> None:
    records = history(0.5, 0.2, 0.2 * (1 + POLICY.growth_tolerance / 2))
    decision = POLICY.decide(records, SETTINGS)
    assert not decision.stop and decision.base == 2 and decision.gain_scale == 1.0


def test_policy_stops_below_the_gain_floor() -> None:
    records = [run_record(0, 0.5), run_record(1, 0.2),
               run_record(2, 0.3, gain_scale=1.5 * POLICY.gain_floor, base=1)]
    decision = POLICY.decide(records, SETTINGS)
    assert decision.stop and not decision.converged
    assert decision.verdict.startswith("no further progress: the error grows even at")


def test_policy_stops_when_the_best_error_stalls() -> None:
    stalled = history(0.5, 0.2, 0.1995, 0.1992, 0.1991)
    decision = POLICY.decide(stalled, SETTINGS)
    assert decision.stop and "no further progress over 3 iterations" in decision.verdict
    improving = history(0.5, 0.2, 0.19, 0.18, 0.17)
    assert not POLICY.decide(improving, SETTINGS).stop


# -- convergence, counted in rig runs -------------------------------------------------------

def test_lift_off_happens_in_the_target(target: TimeHistory) -> None:
    lift_off = target.meta["lift_off_fraction"]
    assert lift_off["RL"] > 0 or lift_off["RR"] > 0


def test_the_default_converges_on_a_rig_the_model_gets_wrong_in_three_rig_runs(
        nominal: RigModel, truth: RigModel, target: TimeHistory, make_rig: MakeRig) -> None:
    """A 20 s target is too short to measure the rig in its own run: an identification run
    first, then the measured inverse; 5 % at the third rig run."""
    seen: list[tuple[int, StepResult]] = []
    loop, result = run_iteration(nominal, target, make_rig(truth),
                                 IterationSettings(max_iterations=6),
                                 on_step=lambda record, step: seen.append((record.iteration,
                                                                          step)))
    assert result.converged and result.stopped, result.verdict
    assert loop.identification is not None and loop.identification.response is not None
    assert loop.rig_runs == 3, errors(loop)
    assert result.next_drive is None
    assert [k for k, _ in seen] == list(range(len(errors(loop))))
    assert result.best_iteration == int(np.argmin(errors(loop)))


@pytest.fixture(scope="module")
def held_out() -> RigDraw:
    return draw_reference_rig(HELD_OUT_DRAW)


@pytest.mark.parametrize(("kind", "level"), [("smooth", 0.02), ("merry_go_round", 0.05)])
def test_on_a_reference_rig_the_default_needs_fewer_rig_runs_than_the_textbook_method(
        held_out: RigDraw, kind: str, level: float) -> None:
    """The rig differs from its model file in structure (cab, frame, axle bushings, servo
    valves, tyre law): the default reaches the level in fewer rig runs than textbook RPC, the
    identification runs counted, and ends no higher."""
    target = reference_target(held_out, kind, 30.0, seed=HELD_OUT_DRAW)
    settings = IterationSettings(max_iterations=5, rms_tolerance=0.005, damage_band=(0.99, 1.01))
    loops = {}
    for method in ("adaptive", "frf"):
        loops[method], _ = run_iteration(
            held_out.model, target, ReferenceRig(held_out.tractor, seed=9),
            dataclasses.replace(settings, method=method))
    default, textbook = runs_to(loops["adaptive"], level), runs_to(loops["frf"], level)
    assert default is not None, errors(loops["adaptive"])
    assert textbook is None or default < textbook, (errors(loops["adaptive"]),
                                                    errors(loops["frf"]))
    assert loops["adaptive"].best.max_rms_error <= loops["frf"].best.max_rms_error


def test_the_coherence_weighted_gain_matters(held_out: RigDraw,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """Without its gain by frequency and confidence (the fit's coherence per output), the
    default's second measured drive is clearly worse."""
    target = reference_target(held_out, "smooth", 30.0, seed=HELD_OUT_DRAW)
    settings = IterationSettings(max_iterations=2, rms_tolerance=0.001,
                                 damage_band=(0.999, 1.001))

    def second_drive_error() -> float:
        loop, _ = run_iteration(held_out.model, target, ReferenceRig(held_out.tractor, seed=9),
                                settings)
        return errors(loop)[-1]

    weighted = second_drive_error()
    solve = learning.LocalFrf.solve

    def without_coherence(self: learning.LocalFrf) -> tuple[np.ndarray, np.ndarray]:
        response, coherence = solve(self)
        return response, np.ones_like(coherence)

    monkeypatch.setattr(learning.LocalFrf, "solve", without_coherence)
    flat = second_drive_error()
    assert weighted < 0.8 * flat, (weighted, flat)


def test_the_papers_loop_at_full_gain_steps_back_instead_of_diverging(
        nominal: RigModel, make_target: MakeTarget, make_rig: MakeRig) -> None:
    far_off = scale_parameters(nominal, mass=1.3, inertia=1.3, tyre_stiffness=0.7,
                               tyre_damping=1.4, actuator_frequency=0.7, name="far-off rig")
    target, _ = make_target(far_off)
    settings = IterationSettings(method="model", gain=1.0, max_iterations=8)
    iteration, result = run_iteration(nominal, target, make_rig(far_off),
                                      settings)
    history_ = errors(iteration)
    assert not result.converged and result.stopped
    assert any(r.gain_scale < 1 for r in iteration.records[1:]), "the gain was never lowered"
    for record in iteration.records[1:]:
        assert record.base is not None
        if record.gain_scale < iteration.records[record.base].gain_scale:  # a step back
            assert record.base == int(np.argmin(history_[:record.iteration]))
    assert iteration.best.max_rms_error == min(history_)
    assert max(history_) < 2 * history_[0], f"the error ran away: {history_}"


def test_every_drive_of_every_method_stays_inside_the_rig_limits(
        nominal: RigModel, truth: RigModel, target: TimeHistory, make_rig: MakeRig) -> None:
    for method in ("adaptive", "frf", "model"):
        loop, _ = run_iteration(nominal, target, make_rig(truth),
                                IterationSettings(method=method, max_iterations=3))
        drives = [r.drive for r in loop.records]
        if loop.identification is not None:
            drives.append(loop.identification.drive)
        for drive in drives:
            assert check_limits(drive, nominal) == (), method


# -- identification -------------------------------------------------------------------------

def test_the_textbook_method_identifies_first(nominal: RigModel, truth: RigModel,
                                              target: TimeHistory, make_rig: MakeRig) -> None:
    loop = DriveIteration(nominal, target, IterationSettings(method="frf"))
    assert loop.needs_identification and loop.rig_runs == 0
    with pytest.raises(InputError, match="identification run comes first"):
        loop.first_drive()
    drive = loop.identification_drive()
    assert drive.duration == pytest.approx(learning.TEXTBOOK_IDENTIFICATION_SECONDS)
    assert check_limits(drive, nominal) == ()
    correlation = np.corrcoef(drive.values)
    assert np.max(np.abs(correlation - np.eye(4))) < 0.1  # uncorrelated actuators
    with pytest.raises(InputError, match="samples"):
        loop.record_identification(target)  # 20 s, not the identification's 120 s
    loop.record_identification(make_rig(truth).play(drive))
    assert not loop.needs_identification and loop.rig_runs == 1
    with pytest.raises(InputError, match="no identification run is awaiting"):
        loop.record_identification(make_rig(truth).play(drive))
    first, _ = loop.first_drive()
    assert check_limits(first, nominal) == ()


def test_the_default_identifies_first_inside_the_limits(nominal: RigModel, truth: RigModel,
                                                      target: TimeHistory,
                                                      make_rig: MakeRig) -> None:
    """Two minutes of noise, uncorrelated across the actuators, inside half the pans' velocity
    and acceleration limits; the first drive is the measured inverse of the target."""
    loop = DriveIteration(nominal, target, IterationSettings())
    assert loop.needs_identification
    drive = loop.identification_drive()
    assert drive.duration == pytest.approx(learning.IDENTIFICATION_SECONDS)
    assert check_limits(drive, nominal) == ()
    assert np.max(np.abs(np.corrcoef(drive.values) - np.eye(4))) < 0.1
    loop.record_identification(make_rig(truth).play(drive))
    first, _ = loop.first_drive()
    assert check_limits(first, nominal) == ()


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
    assert IterationSettings(method="frf").effective_gain == 0.7


def test_a_retired_method_continues_as_its_successor() -> None:
    stored = dict(IterationSettings().as_dict(), method="calibrated", first_drive_scale=0.5)
    assert IterationSettings.from_dict(stored) == IterationSettings(method="adaptive")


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
    single = DriveIteration(iteration.model, iteration.target,
                            IterationSettings(method="model", max_iterations=1))
    single.first_drive()
    result = single.record_response(response)
    assert result.stopped and result.verdict.startswith("iteration limit")
    with pytest.raises(InputError, match="awaiting"):
        single.record_response(response)
    with pytest.raises(InputError, match="first drive exists"):
        single.first_drive()


@pytest.mark.parametrize("with_state", [True, False])
def test_a_loop_restored_from_its_runs_decides_the_same_next_drive(
        nominal: RigModel, truth: RigModel, target: TimeHistory, with_state: bool,
        make_rig: MakeRig) -> None:
    """What a resumed session does: rebuild the loop from the stored runs (and what the
    operator learnt, or learning it again) and hand in the last response: the next drive is
    the one the uninterrupted loop made, bit for bit."""
    settings = IterationSettings(max_iterations=3, rms_tolerance=0.001)
    states = []
    uninterrupted = DriveIteration(nominal, target, settings)
    rig = make_rig(truth)
    uninterrupted.record_identification(rig.play(uninterrupted.identification_drive()))
    drive, _ = uninterrupted.first_drive()
    result = uninterrupted.record_response(rig.play(drive))
    states.append(uninterrupted.operator.state())
    assert result.next_drive is not None
    last_response = rig.play(result.next_drive)
    expected = uninterrupted.record_response(last_response).next_drive
    assert expected is not None
    stored = [uninterrupted.records[0],
              dataclasses.replace(uninterrupted.records[1], measurement=None, metrics={})]
    resumed = DriveIteration(nominal, target, settings)
    resumed.restore(stored, uninterrupted.identification, states[0] if with_state else None)
    again = resumed.record_response(last_response)
    assert again.next_drive is not None
    np.testing.assert_array_equal(again.next_drive.values, expected.values)


def test_a_given_first_drive_is_played_as_it_is(nominal: RigModel,
                                                target: TimeHistory) -> None:
    first = TimeHistory(np.zeros((4, target.n_samples)), target.fs, DRIVE_CHANNELS, ("m",) * 4)
    loop = DriveIteration(nominal, target, IterationSettings())
    drive, note = loop.first_drive(first)
    np.testing.assert_array_equal(drive.values, first.values)
    assert note.startswith("first drive given")
