"""The reference rig and its families: equilibrium, small-signal linearisation, lift-off,
stroke, sensor noise, seeded draws with the engineer's (wrong) model file, and targets."""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

import numpy as np
import pytest
from scipy import signal

from drivefiles import TimeHistory
from rig_models import (
    DRIVE_CHANNELS,
    GRAVITY,
    RESPONSE_CHANNELS,
    WHEELS,
    check_plausibility,
    drive_frequency_response,
    model_from_dict,
    model_to_dict,
)
from rigdrive.errors import InputError
from rigdrive.inverse import check_limits
from rigdrive.rigs import (
    ReferenceRig,
    ReferenceTractor,
    RigBackend,
    RigDraw,
    draw_reference_rig,
    reference_target,
)
from rigdrive.rigs._family import DATASHEET_ERRORS, TARGET_KINDS
from rigdrive.rigs._reference import static_state
from rigdrive.tracks import track_drive

FS = 1024.0
ACC_Z = [f"acc_z_{w}" for w in WHEELS]
PANS = [f"pan_{w}" for w in WHEELS]
BAND = (1.0, 40.0)


def _drive(values: np.ndarray) -> TimeHistory:
    return TimeHistory(values, FS, DRIVE_CHANNELS, ("m",) * 4)


def _quiet(draw: RigDraw) -> ReferenceTractor:
    return dataclasses.replace(draw.tractor, sensor_noise=0.0)


def _random_small_drive(seconds: float, rms: float, seed: int) -> np.ndarray:
    """Band-limited random drives, faded in and out, then 3 s of rest to ring out."""
    rng = np.random.default_rng(seed)
    n = round(seconds * FS)
    sos = signal.butter(4, (0.5, 40.0), btype="bandpass", fs=FS, output="sos")
    drive = signal.sosfiltfilt(sos, rng.standard_normal((4, n)), axis=-1)
    fade = round(FS)
    ramp = 0.5 - 0.5 * np.cos(np.pi * np.arange(fade) / fade)
    drive[:, :fade] *= ramp
    drive[:, -fade:] *= ramp[::-1]
    drive *= rms / drive.std(axis=-1, keepdims=True)
    return np.concatenate([drive, np.zeros((4, round(3 * FS)))], axis=1)


def _spectra(values: np.ndarray, n_fft: int) -> np.ndarray:
    return np.fft.rfft(values, n_fft, axis=-1)


@pytest.fixture(scope="module")
def draws() -> dict[int, RigDraw]:
    return {seed: draw_reference_rig(seed) for seed in range(8)}


# -- equilibrium ---------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [0, 3, 7])
def test_zero_drive_leaves_the_rig_at_rest_exactly(draws: dict[int, RigDraw], seed: int) -> None:
    rig = ReferenceRig(_quiet(draws[seed]))
    assert isinstance(rig, RigBackend)
    response = rig.play(_drive(np.zeros((4, round(5 * FS)))))
    assert response.names == RESPONSE_CHANNELS
    assert not response.values.any()  # not one bit off the equilibrium, pans nor hubs
    assert response.meta["lift_off_fraction"] == {w: 0.0 for w in WHEELS}
    assert response.meta["valve_saturated_samples"] == 0
    noisy = ReferenceRig(draws[seed].tractor, seed=1).play(_drive(np.zeros((4, round(FS)))))
    assert not noisy.select(PANS).values.any()  # sensor noise is on the accelerometers only


@pytest.mark.parametrize("seed", range(8))
def test_static_wheel_loads_carry_the_tractors_weight(draws: dict[int, RigDraw],
                                                       seed: int) -> None:
    tractor = draws[seed].tractor
    _, loads, _ = static_state(tractor)
    weight = (tractor.chassis_mass + tractor.front_axle.mass) * GRAVITY
    assert loads.sum() == pytest.approx(weight, rel=1e-9)
    assert np.all(loads > 0)
    front = loads[[WHEELS.index("FL"), WHEELS.index("FR")]].sum() / weight
    assert 0.3 < front < 0.65  # a tractor's axle load split
    # Left and right nearly alike: the drawn bodies sit on the centre line.
    assert loads[WHEELS.index("FL")] == pytest.approx(loads[WHEELS.index("FR")], rel=0.1)
    assert loads[WHEELS.index("RL")] == pytest.approx(loads[WHEELS.index("RR")], rel=0.1)


# -- small signals -------------------------------------------------------------------------

def _band_errors(rig: ReferenceRig, drive: np.ndarray, acc: np.ndarray,
                 response: np.ndarray | None = None) -> np.ndarray:
    """Per channel, ``||A - H D|| / ||H D||`` over ``BAND`` of the spectra (zero-padded: the
    drive starts and ends at rest, so no wrap-around)."""
    n = drive.shape[1]
    n_fft = int(2 ** np.ceil(np.log2(2 * n)))
    f = np.fft.rfftfreq(n_fft, 1.0 / FS)
    h = rig.frequency_response(f) if response is None else response(f)
    predicted = np.einsum("fij,jf->if", h, _spectra(drive, n_fft))
    measured = _spectra(acc, n_fft)
    inside = (f >= BAND[0]) & (f <= BAND[1])
    return np.asarray(np.linalg.norm(measured[:, inside] - predicted[:, inside], axis=1)
                      / np.linalg.norm(predicted[:, inside], axis=1))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_small_drives_follow_the_kernels_own_linearisation(draws: dict[int, RigDraw],
                                                            seed: int) -> None:
    rig = ReferenceRig(_quiet(draws[seed]))
    drive = _random_small_drive(8.0, 2e-4, seed=5)
    acc = rig.play(_drive(drive)).select(ACC_Z).values
    errors = _band_errors(rig, drive, acc)
    # Measured 2-4 % (seeds 0-7): the valve's flow gain depends on the direction of flow under
    # load (sqrt(1 -+ p/p_s)), a kink at zero opening that no linearisation follows.
    assert errors.max() < 0.06, errors
    # The engineer's model file is far further off: the linearisation is the kernel's own.
    model_errors = _band_errors(rig, drive, acc,
                                lambda f: drive_frequency_response(draws[seed].model, f))
    assert model_errors.min() > 3 * errors.max()


@pytest.mark.parametrize("seed", [0, 4])
def test_small_drives_scale_linearly_with_amplitude(draws: dict[int, RigDraw],
                                                    seed: int) -> None:
    rig = ReferenceRig(_quiet(draws[seed]))
    drive = _random_small_drive(8.0, 2e-4, seed=6)
    small = rig.play(_drive(drive)).select(ACC_Z).values
    double = rig.play(_drive(2 * drive)).select(ACC_Z).values
    # Measured 0.4-0.7 %: the valve's kink scales with the drive; what is left is the
    # pressure's share in the flow law and the tyre's power law.
    assert np.linalg.norm(double / 2 - small) < 0.015 * np.linalg.norm(small)


def test_linearisation_is_stable_and_sees_the_delays(draws: dict[int, RigDraw]) -> None:
    rig = ReferenceRig(draws[0].tractor)
    a, b, c = rig.linearised()
    assert np.all(np.linalg.eigvals(a).real < 0)
    assert b.shape == (a.shape[0], 4) and c.shape == (4, a.shape[0])
    expected_delays = [draws[0].tractor.actuators[w].delay for w in WHEELS]
    assert np.array_equal(rig.delays, expected_delays)
    assert np.all((rig.delays >= 1.0e-3) & (rig.delays <= 3.5e-3))
    f = np.array([5.0, 20.0])
    s = 2j * np.pi * f
    without = np.stack([c @ np.linalg.solve(si * np.eye(a.shape[0]) - a, b) for si in s])
    assert np.allclose(rig.frequency_response(f),
                       without * np.exp(-s[:, None, None] * rig.delays[None, None, :]))


# -- large signals -------------------------------------------------------------------------

def _recording_kernel(rig: ReferenceRig) -> dict[str, Any]:
    """Keep the arrays the kernel fills on the next plays (the tyre forces among them)."""
    kernel = rig._kernel
    parameters = inspect.signature(kernel.py_func)
    captured: dict[str, Any] = {}

    def recording(*args: Any) -> None:
        kernel(*args)
        captured.update(parameters.bind(*args).arguments)

    rig._kernel = recording
    return captured


def test_obstacles_lift_wheels_off_and_tyres_never_pull(draws: dict[int, RigDraw]) -> None:
    draw = draws[1]
    rig = ReferenceRig(draw.tractor)
    captured = _recording_kernel(rig)
    road = track_drive(draw.model, 10.0, speed=7.5 / 3.6, obstacle_height=0.10,
                       roughness=16e-6, seed=0)
    response = rig.play(road)
    force = captured["tyre_force"]
    assert force.shape == (4, road.values.shape[1])
    assert force.min() >= 0.0  # unilateral: a tyre pushes or is off its pan
    lift_off = response.meta["lift_off_fraction"]
    assert max(lift_off.values()) > 0.0
    assert [lift_off[w] for w in WHEELS] == pytest.approx((force == 0.0).mean(axis=1))
    pans = response.select(PANS).values
    assert np.abs(pans).max() <= draw.tractor.stroke
    assert np.all(np.isfinite(response.values))


def test_pans_never_leave_the_stroke(draws: dict[int, RigDraw]) -> None:
    tractor = draws[2].tractor
    t = np.arange(round(8 * FS)) / FS
    command = 1.6 * tractor.stroke * np.sin(2 * np.pi * 0.25 * t) * np.minimum(1.0, t)
    response = ReferenceRig(tractor).play(_drive(np.vstack([command, -command, command,
                                                            np.zeros_like(t)])))
    pans = response.select(PANS).values
    assert np.abs(pans).max() <= tractor.stroke
    assert np.abs(pans[:3]).max(axis=1) == pytest.approx(tractor.stroke, rel=1e-3)  # at the stop
    assert np.all(np.isfinite(response.values))


# -- sensor noise --------------------------------------------------------------------------

def test_every_play_draws_new_noise_the_kth_play_is_reproducible(
        draws: dict[int, RigDraw]) -> None:
    tractor = draws[0].tractor
    zero = _drive(np.zeros((4, round(10 * FS))))
    first = ReferenceRig(tractor, seed=5)
    again = ReferenceRig(tractor, seed=5)
    plays = [first.play(zero).values for _ in range(2)]
    replays = [again.play(zero).values for _ in range(2)]
    other = ReferenceRig(tractor, seed=6).play(zero).values
    assert np.array_equal(plays[0], replays[0]) and np.array_equal(plays[1], replays[1])
    noise = plays[0][:8]  # acc_z_*, acc_y_*
    assert not np.allclose(plays[0][:8], plays[1][:8])
    assert not np.allclose(plays[0][:8], other[:8])
    assert noise.std(axis=1) == pytest.approx(np.full(8, tractor.sensor_noise), rel=0.03)
    assert np.abs(noise.mean(axis=1)).max() < 0.05 * tractor.sensor_noise
    correlations = np.corrcoef(noise)[np.triu_indices(8, 1)]
    assert np.abs(correlations).max() < 0.05


def test_play_refuses_missing_channels_and_other_rates(draws: dict[int, RigDraw]) -> None:
    rig = ReferenceRig(draws[0].tractor)
    values = np.zeros((4, 100))
    with pytest.raises(InputError, match="drive_RR"):
        rig.play(TimeHistory(values[:3], FS, DRIVE_CHANNELS[:3], ("m",) * 3))
    with pytest.raises(InputError, match="512"):
        rig.play(TimeHistory(values, 512.0, DRIVE_CHANNELS, ("m",) * 4))
    with pytest.raises(InputError, match="wheels and actuators"):
        dataclasses.replace(draws[0].tractor, wheels={})


# -- families ------------------------------------------------------------------------------

def test_draws_are_deterministic_for_a_seed_and_differ_between_seeds(
        draws: dict[int, RigDraw]) -> None:
    again = draw_reference_rig(3)
    assert again == draws[3]
    assert again.seed == 3
    assert again.tractor != draws[4].tractor and again.model != draws[4].model
    masses = {round(d.tractor.chassis_mass, 6) for d in draws.values()}
    assert len(masses) == len(draws)


@pytest.mark.parametrize("seed", range(20))
def test_every_draw_comes_with_a_plausible_model_file(seed: int) -> None:
    draw = draw_reference_rig(seed)
    model = draw.model
    assert model_from_dict(model_to_dict(model), model.source) == model
    check_plausibility(model)
    assert model.rig.sample_rate == draw.tractor.sample_rate
    assert model.rig.stroke == draw.tractor.stroke
    # The datasheet's chassis mass has fuel and options in: above the three bodies'.
    low, high = DATASHEET_ERRORS["mass"]
    ratio = model.chassis.mass / draw.tractor.chassis_mass
    assert low <= ratio <= high
    assert ratio > 1.0


@pytest.mark.parametrize("seed", range(8))
def test_the_model_file_is_really_wrong_about_the_rig(draws: dict[int, RigDraw],
                                                      seed: int) -> None:
    draw = draws[seed]
    f = np.linspace(1.0, 40.0, 391)
    rig = ReferenceRig(draw.tractor).frequency_response(f)
    model = drive_frequency_response(draw.model, f)
    difference = np.linalg.norm(model - rig, axis=(1, 2)) / np.linalg.norm(rig, axis=(1, 2))
    assert difference.max() > 0.2


# -- targets -------------------------------------------------------------------------------

def test_reference_target_refuses_an_unknown_kind(draws: dict[int, RigDraw]) -> None:
    with pytest.raises(InputError, match="'bumpy'"):
        reference_target(draws[0], "bumpy", 10.0)


def test_merry_go_round_target_has_lift_off_the_smooth_one_none(
        draws: dict[int, RigDraw]) -> None:
    draw = draws[0]
    merry = reference_target(draw, "merry_go_round", 10.0, seed=2)
    smooth = reference_target(draw, "smooth", 10.0, seed=2)
    for target in (merry, smooth):
        assert list(target.names) == [n for n in RESPONSE_CHANNELS if n.startswith("acc_")]
        assert target.fs == FS and target.values.shape[1] == round(10 * FS)
        assert set(target.meta["lift_off_fraction"]) == set(WHEELS)
    assert max(merry.meta["lift_off_fraction"].values()) > 0.0
    assert max(smooth.meta["lift_off_fraction"].values()) == 0.0
    assert merry.values.std() > smooth.values.std()
    again = reference_target(draw, "merry_go_round", 10.0, seed=2)
    assert np.array_equal(again.values, merry.values)
    other = reference_target(draw, "merry_go_round", 10.0, seed=3)
    assert not np.allclose(other.values, merry.values)


@pytest.mark.parametrize("kind", sorted(TARGET_KINDS))
def test_the_drives_that_make_targets_lie_inside_the_models_limits(
        draws: dict[int, RigDraw], kind: str) -> None:
    """The docstring's promise: every target is reachable on the engineer's rig."""
    options = dict(TARGET_KINDS[kind])
    scale, speed = options.pop("scale"), options.pop("speed") / 3.6
    for seed in (0, 1, 2):
        draw = draws[seed]
        road = track_drive(draw.model, 20.0, speed=speed, seed=seed, **options)
        assert check_limits(road.with_values(road.values * scale), draw.model) == ()
