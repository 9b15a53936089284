"""The simulated four-poster: linear limit, equilibrium, lift-off, limits, determinism, errors."""

from __future__ import annotations

import copy
import dataclasses
import itertools
import subprocess
import sys

import numpy as np
import pytest
from scipy import signal

from drivefiles import TimeHistory
from rig_models import (
    DRIVE_CHANNELS,
    GRAVITY,
    RESPONSE_CHANNELS,
    WHEELS,
    RigModel,
    drive_frequency_response,
    load_model,
    model_from_dict,
    model_to_dict,
    scale_parameters,
    static_wheel_loads,
)
from rigdrive.errors import InputError
from rigdrive.rigs import RigBackend, SimulatedRig

MODEL = load_model("mid_size_tractor")
FS = MODEL.rig.sample_rate
BAND = (0.5, 40.0)


def _with_simulation(model: RigModel, **changes: object) -> RigModel:
    return dataclasses.replace(model, simulation=dataclasses.replace(model.simulation, **changes))


QUIET = _with_simulation(MODEL, sensor_noise=0.0)


def _band_pass(values: np.ndarray) -> np.ndarray:
    sos = signal.butter(4, BAND, btype="bandpass", fs=FS, output="sos")
    return signal.sosfiltfilt(sos, values, axis=-1)


@pytest.fixture(scope="module")
def small_drive() -> np.ndarray:
    """24 s of band-limited random drive, 1 mm rms, tapered, then 6 s of rest to ring out.

    The rest lets the body modes decay, so the circular frequency-domain prediction and the
    simulation that starts from rest see the same signal.
    """
    n_active, n_rest, n_taper = int(24 * FS), int(6 * FS), int(FS)
    rng = np.random.default_rng(2024)
    drive = _band_pass(rng.standard_normal((4, n_active)))
    ramp = 0.5 - 0.5 * np.cos(np.pi * np.arange(n_taper) / n_taper)
    drive[:, :n_taper] *= ramp
    drive[:, -n_taper:] *= ramp[::-1]
    drive *= 1e-3 / np.sqrt(np.mean(drive**2))
    return np.concatenate([drive, np.zeros((4, n_rest))], axis=1)


def _linear_prediction(model: RigModel, drive: np.ndarray) -> np.ndarray:
    """Hub accelerations (8, n) of the linear model, in the frequency domain."""
    n = drive.shape[1]
    frequencies = np.fft.rfftfreq(n, 1.0 / FS)
    response = drive_frequency_response(model, frequencies, "zy")
    spectrum = np.einsum("fij,jf->if", response, np.fft.rfft(drive, axis=-1))
    return np.fft.irfft(spectrum, n, axis=-1)


def _relative_rms_error(simulated: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    a, b = _band_pass(simulated), _band_pass(predicted)
    return np.sqrt(np.mean((a - b) ** 2, axis=-1) / np.mean(b**2, axis=-1))


def _drive_history(values: np.ndarray, fs: float = FS) -> TimeHistory:
    return TimeHistory(values, fs, DRIVE_CHANNELS, ("m",) * 4)


def _pothole(n: int, depth: float, fall: float, hold: float, start: float = 0.2) -> np.ndarray:
    """A pan that drops by ``depth`` in a half cosine of ``fall`` s, holds, and comes back."""
    t = np.arange(n) / FS
    path = np.zeros(n)
    down = (t >= start) & (t < start + fall)
    path[down] = -depth * (0.5 - 0.5 * np.cos(np.pi * (t[down] - start) / fall))
    path[(t >= start + fall) & (t < start + fall + hold)] = -depth
    back = start + fall + hold
    up = (t >= back) & (t < back + fall)
    path[up] = -depth * (0.5 + 0.5 * np.cos(np.pi * (t[up] - back) / fall))
    return path


# 1. the small-amplitude limit is the linear model that inverts the drive ------------------------

def test_small_amplitude_agrees_with_linear_model(small_drive: np.ndarray) -> None:
    simulated = SimulatedRig(QUIET).advance(small_drive)
    error = _relative_rms_error(simulated[:8], _linear_prediction(QUIET, small_drive))
    # Measured: acc_z 0.6-0.8 %, acc_y 0.6-1.2 % (the tyre progression's harmonics at 1 mm).
    assert np.all(error[:4] < 0.02), error
    assert np.all(error[4:] < 0.03), error


def test_linear_tyre_leaves_only_discretisation_error(small_drive: np.ndarray) -> None:
    """Without progression the rest (interpolation, delay line, RK4) is well under 1 %."""
    model = _with_simulation(QUIET, tyre_progression=0.0)
    simulated = SimulatedRig(model).advance(small_drive)
    error = _relative_rms_error(simulated[:8], _linear_prediction(model, small_drive))
    assert np.all(error < 0.005), error


def test_perturbed_model_changes_the_response(small_drive: np.ndarray) -> None:
    perturbed = scale_parameters(QUIET, mass=1.15, tyre_stiffness=0.85)
    simulated = SimulatedRig(perturbed).advance(small_drive)[:4]
    own = _relative_rms_error(simulated, _linear_prediction(perturbed, small_drive)[:4])
    nominal = _relative_rms_error(simulated, _linear_prediction(QUIET, small_drive)[:4])
    assert np.all(own < 0.02), own
    assert np.all(nominal > 0.10), nominal


# 2. static equilibrium -------------------------------------------------------------------------

def test_zero_drive_keeps_static_equilibrium() -> None:
    step = SimulatedRig(QUIET).advance_detailed(np.zeros((4, int(10 * FS))))
    assert np.max(np.abs(step.response[:8])) < 1e-9
    assert np.all(step.response[8:] == 0.0)
    loads = np.array([static_wheel_loads(QUIET)[w] for w in WHEELS])
    np.testing.assert_allclose(step.tyre_force, np.repeat(loads[:, None], step.tyre_force.shape[1],
                                                          axis=1), rtol=1e-12)
    np.testing.assert_allclose(step.tyre_force.sum(axis=0), QUIET.total_mass * GRAVITY,
                               rtol=1e-12)


# 3. lift-off -----------------------------------------------------------------------------------

def test_pothole_lifts_off_that_wheel_only() -> None:
    n = int(3 * FS)
    drive = np.zeros((4, n))
    drive[WHEELS.index("RL")] = _pothole(n, depth=0.08, fall=0.1, hold=0.3)
    rig = SimulatedRig(QUIET)
    step = rig.advance_detailed(drive)
    force = step.tyre_force[WHEELS.index("RL")]
    assert np.all(step.tyre_force >= 0.0)
    assert np.any(force == 0.0)
    np.testing.assert_array_equal(step.airborne, step.tyre_force == 0.0)

    response = rig.play(_drive_history(drive))
    fractions = response.meta["lift_off_fraction"]
    assert fractions["RL"] > 0.01
    assert all(fractions[w] == 0.0 for w in WHEELS if w != "RL"), fractions
    assert fractions["RL"] == pytest.approx(np.mean(force == 0.0))


def test_bilateral_tyre_pulls_where_the_unilateral_one_lifts_off() -> None:
    n = int(3 * FS)
    drive = np.zeros((4, n))
    drive[WHEELS.index("RL")] = _pothole(n, depth=0.08, fall=0.1, hold=0.3)
    unilateral = SimulatedRig(QUIET).advance_detailed(drive)
    bilateral = SimulatedRig(_with_simulation(QUIET, lift_off=False)).advance_detailed(drive)
    rear_left = WHEELS.index("RL")
    assert bilateral.tyre_force[rear_left].min() < -1e3
    airborne = unilateral.airborne[rear_left]
    # A pulling tyre holds the hub down: the body answers differently once the wheel is free.
    difference = np.abs(unilateral.response[rear_left] - bilateral.response[rear_left])
    assert difference[airborne].max() > 1.0


# 4. determinism --------------------------------------------------------------------------------

def test_same_seed_same_response_and_other_seed_other_noise(small_drive: np.ndarray) -> None:
    drive = _drive_history(small_drive[:, :4096])
    first = SimulatedRig(MODEL, seed=7).play(drive)
    again = SimulatedRig(MODEL, seed=7).play(drive)
    other = SimulatedRig(MODEL, seed=8).play(drive)
    np.testing.assert_array_equal(first.values, again.values)
    assert first.meta["seed"] == 7
    noise = first.values[:8] - other.values[:8]
    assert np.std(noise) == pytest.approx(np.sqrt(2) * MODEL.simulation.sensor_noise, rel=0.05)
    np.testing.assert_array_equal(first.values[8:], other.values[8:])


def test_noise_is_white_independent_and_of_its_level_on_the_accelerations_only() -> None:
    """Over more than one of the generator's chunks: zero mean, the model's RMS, no
    correlation between channels or samples, no value drawn twice; the pans carry none."""
    n = 150_000  # more than two chunks of drawn noise
    drive = 1e-3 * np.sin(2 * np.pi * 3.0 * np.arange(n) / FS) * np.ones((4, 1))
    noisy = SimulatedRig(MODEL, seed=3).advance(drive)
    quiet = SimulatedRig(_with_simulation(MODEL, sensor_noise=0.0), seed=3).advance(drive)
    np.testing.assert_array_equal(noisy[8:], quiet[8:])
    noise = (noisy[:8] - quiet[:8]) / MODEL.simulation.sensor_noise
    bound = 5 / np.sqrt(n)  # five standard errors of a mean or a correlation
    assert np.abs(noise.mean(axis=1)).max() < bound
    np.testing.assert_allclose(noise.std(axis=1), 1.0, rtol=0.02)
    between_channels = np.corrcoef(noise) - np.eye(8)
    assert np.abs(between_channels).max() < bound
    lag_one = [np.corrcoef(row[:-1], row[1:])[0, 1] for row in noise]
    assert np.abs(lag_one).max() < bound
    # A stream that restarted for a later block of samples would repeat its values (at
    # 1e-12, 150 000 normal draws collide with a chance of 0.5 %).
    assert all(np.unique(np.round(row, 12)).size == n for row in noise)


def test_play_twice_resets_the_rig(small_drive: np.ndarray) -> None:
    rig = SimulatedRig(MODEL)
    drive = _drive_history(small_drive[:, :4096])
    np.testing.assert_array_equal(rig.play(drive).values, rig.play(drive).values)
    assert rig.play(drive).meta["seed"] == MODEL.simulation.seed


def test_blocks_chain_exactly(small_drive: np.ndarray) -> None:
    setpoints = 20.0 * small_drive[:, :6000]  # 20 mm rms: lift-off and saturation included
    whole_rig = SimulatedRig(MODEL)
    whole = whole_rig.advance(setpoints)
    rig = SimulatedRig(MODEL)
    edges = [0, 1, 2, 700, 701, 3333, 6000]
    blocks = [rig.advance(setpoints[:, a:b]) for a, b in itertools.pairwise(edges)]
    np.testing.assert_array_equal(np.concatenate(blocks, axis=1), whole)
    np.testing.assert_array_equal(rig.pan_position, whole_rig.pan_position)
    np.testing.assert_array_equal(rig.pan_position, whole[8:, -1])


# 5. saturation ---------------------------------------------------------------------------------

def test_drive_beyond_stroke_is_clipped_and_counted() -> None:
    t = np.arange(int(4 * FS)) / FS
    drive = np.tile(0.2 * np.sin(2 * np.pi * 0.25 * t), (4, 1))  # 0.31 m/s: velocity is fine
    response = SimulatedRig(QUIET).play(_drive_history(drive))
    pans = response.values[8:]
    stroke = QUIET.rig.stroke
    assert np.max(np.abs(pans)) == stroke
    assert np.sum(np.abs(pans[0]) == stroke) > 0.2 * t.size
    assert response.meta["stroke_saturated_samples"] > 0.2 * t.size
    assert response.meta["velocity_saturated_samples"] == 0


def test_drive_beyond_velocity_limit_is_clipped_and_counted() -> None:
    t = np.arange(int(2 * FS)) / FS
    drive = np.zeros((4, t.size))
    drive[WHEELS.index("RR")] = 0.02 * np.sin(2 * np.pi * 12.0 * t)  # 1.5 m/s peak
    response = SimulatedRig(QUIET).play(_drive_history(drive))
    pan_velocity = np.diff(response.values[8:], axis=-1) * FS
    assert np.max(np.abs(pan_velocity)) <= 1.001 * QUIET.rig.max_velocity
    assert np.max(np.abs(pan_velocity)) > 0.99 * QUIET.rig.max_velocity
    assert response.meta["velocity_saturated_samples"] > 0
    assert response.meta["stroke_saturated_samples"] == 0


def test_without_actuator_the_pan_is_the_saturated_command() -> None:
    model = dataclasses.replace(QUIET, rig=dataclasses.replace(QUIET.rig, actuator=None))
    t = np.arange(int(2 * FS)) / FS
    drive = np.zeros((4, t.size))
    drive[0] = 0.05 * np.sin(2 * np.pi * 1.0 * t)  # within both limits
    drive[1] = 0.2 * np.sin(2 * np.pi * 0.5 * t)  # beyond the stroke
    response = SimulatedRig(model).play(_drive_history(drive))
    np.testing.assert_allclose(response.values[8], drive[0], atol=1e-15)
    np.testing.assert_allclose(response.values[9], np.clip(drive[1], -0.125, 0.125), atol=1e-15)
    assert response.meta["stroke_saturated_samples"] > 0


# 6. bad input ----------------------------------------------------------------------------------

def test_drive_missing_channels_is_named() -> None:
    drive = TimeHistory(np.zeros((2, 100)), FS, ("drive_FL", "drive_RR"))
    with pytest.raises(InputError, match=r"drive_FR.*drive_RL"):
        SimulatedRig(QUIET).play(drive)


def test_drive_at_the_wrong_rate_is_refused() -> None:
    with pytest.raises(InputError, match="512 Hz"):
        SimulatedRig(QUIET).play(_drive_history(np.zeros((4, 100)), fs=512.0))


@pytest.mark.parametrize("setpoints", [np.zeros((3, 10)), np.zeros(10),
                                       np.full((4, 10), np.nan)])
def test_bad_setpoints_are_refused(setpoints: np.ndarray) -> None:
    with pytest.raises(InputError, match="setpoints"):
        SimulatedRig(QUIET).advance(setpoints)


# the rest of the contract ----------------------------------------------------------------------

def test_importing_the_package_does_not_load_numba() -> None:
    code = "import sys, rigdrive.rigs; assert 'numba' not in sys.modules, 'numba imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_play_returns_the_response_channels_on_the_drive_time_base() -> None:
    rig = SimulatedRig(QUIET)
    extra = TimeHistory(np.zeros((5, 300)), FS, (*DRIVE_CHANNELS, "speed"))
    response = rig.play(extra)
    assert isinstance(rig, RigBackend)
    assert response.names == RESPONSE_CHANNELS
    assert response.units == ("m/s^2",) * 8 + ("m",) * 4
    assert (response.fs, response.n_samples) == (FS, 300)
    assert response.meta["rig"] == "sim"
    assert set(response.meta) == {"rig", "seed", "lift_off_fraction", "stroke_saturated_samples",
                                  "velocity_saturated_samples", "axle_stop_samples"}


def test_axle_stop_limits_the_axle_and_rolls_the_chassis() -> None:
    t = np.arange(int(4 * FS)) / FS
    drive = np.zeros((4, t.size))
    drive[0] = 0.04 * np.sin(2 * np.pi * 0.5 * t)  # front axle roll up to 2.4 degrees
    drive[1] = -drive[0]
    free = SimulatedRig(QUIET).play(_drive_history(drive))
    stopped_model = dataclasses.replace(
        QUIET, front_axle=dataclasses.replace(QUIET.front_axle, roll_stop_deg=2.0))
    stopped = SimulatedRig(stopped_model).play(_drive_history(drive))
    assert free.meta["axle_stop_samples"] == 0
    assert stopped.meta["axle_stop_samples"] > 0.1 * t.size
    # On the stop the axle carries its roll into the chassis: the rear hubs feel it.
    rear = [RESPONSE_CHANNELS.index("acc_z_RL"), RESPONSE_CHANNELS.index("acc_z_RR")]
    free_rms = np.sqrt(np.mean(free.values[rear] ** 2))
    assert np.sqrt(np.mean(stopped.values[rear] ** 2)) > 3 * free_rms


# the kernel's parameter record ------------------------------------------------------------------

def _rough_drive() -> np.ndarray:
    """Three seconds that lift wheels, hit the axle stops and both actuator limits."""
    t = np.arange(int(3 * FS)) / FS
    drive = np.zeros((4, t.size))
    drive[0] = 0.04 * np.sin(2 * np.pi * 0.7 * t)
    drive[1] = -drive[0]
    drive[2] = 0.2 * np.sin(2 * np.pi * 0.5 * t)  # beyond the stroke
    drive[3] = 0.02 * np.sin(2 * np.pi * 9.0 * t)  # beyond the velocity limit
    return drive


STOPPED = dataclasses.replace(QUIET, front_axle=dataclasses.replace(QUIET.front_axle,
                                                                   roll_stop_deg=1.0))


def _leaves(data: object, path: tuple[object, ...] = ()) -> list[tuple[object, ...]]:
    """Paths of the numbers and flags in a model dict (``("wheels", "FL", "position", 2)``)."""
    if isinstance(data, dict):
        return [p for key, value in data.items() for p in _leaves(value, (*path, key))]
    if isinstance(data, list):
        return [p for i, value in enumerate(data) for p in _leaves(value, (*path, i))]
    return [path] if isinstance(data, bool | int | float) else []


#: Figures the simulated rig does not read: the rolling radius is for field paths; the
#: acceleration limit is checked on drives (the servo saturates stroke and velocity, as
#: DESIGN.md's rig does); the noise seed does nothing on a rig without noise; the rate sets
#: the time base itself.
NOT_FOR_THE_RIG = {"radius", "max_acceleration", "seed", "sample_rate"}


def test_every_figure_of_the_model_file_reaches_the_rig() -> None:
    """Changing any one figure of the model changes the response to a drive that lifts
    wheels, hits the axle stops and both actuator limits: none is ignored."""
    reference = SimulatedRig(STOPPED).advance(_rough_drive())
    step = SimulatedRig(STOPPED).advance_detailed(_rough_drive())
    assert step.airborne.any() and step.axle_stop.any()
    assert step.stroke_saturated.any() and step.velocity_saturated.any()
    data = model_to_dict(STOPPED)
    leaves = [p for p in _leaves(data) if not NOT_FOR_THE_RIG & set(map(str, p))]
    assert len(leaves) > 40
    for path in leaves:
        changed = copy.deepcopy(data)
        table = changed
        for key in path[:-1]:
            table = table[key]
        value = table[path[-1]]
        table[path[-1]] = (not value if isinstance(value, bool)
                           else value + 1 if isinstance(value, int)
                           else value * 1.05 if value else 1e-3)
        response = SimulatedRig(model_from_dict(changed)).advance(_rough_drive())
        assert not np.array_equal(response, reference), f"{path} does not reach the rig"


@pytest.mark.parametrize("rig_field", ["stroke", "max_velocity"])
def test_named_limits_act_as_what_they_are_named(rig_field: str) -> None:
    """The stroke limit bounds the pans, the velocity limit their speed."""
    value = {"stroke": 0.05, "max_velocity": 0.3}[rig_field]
    other = dataclasses.replace(STOPPED, rig=dataclasses.replace(STOPPED.rig,
                                                                 **{rig_field: value}))
    from_model = SimulatedRig(other).advance(_rough_drive())
    pans = from_model[8:]
    speed = np.abs(np.diff(pans, axis=-1)) * FS
    if rig_field == "stroke":
        assert np.abs(pans).max() == value
    else:
        assert value * 0.99 < speed.max() <= value * 1.001
