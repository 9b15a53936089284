"""The field simulator and the rigid disc: hand-calculated envelopes, the linear limit,
wheel timing along the track, and the refusals."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy import signal

from rig_models import (
    ACCELERATION_CHANNELS,
    CONTROL_CHANNELS,
    DRIVE_CHANNELS,
    ModelFileError,
    RigModel,
    load_model,
    model_from_dict,
    model_to_dict,
)
from rigdrive.errors import InputError
from rigdrive.rigs import FieldSimulator, WheelPaths, field_model, wheel_offsets
from rigdrive.tracks import Road, disc_envelope, disc_erosion, merry_go_round_road

MODEL = load_model("mid_size_tractor")
SPEED = 7.5 / 3.6
FS = MODEL.rig.sample_rate


def linear_tyres(model: RigModel) -> RigModel:
    """The tractor with linear, bilateral tyres and no sensor noise."""
    return dataclasses.replace(model, simulation=dataclasses.replace(
        model.simulation, tyre_progression=0.0, lift_off=False, sensor_noise=0.0))


def level_road(length: float = 60.0, step: float = 0.005) -> Road:
    n = round(length / step)
    return Road(-5.0, step, np.zeros((2, n)), ("left", "right"), (0.95, -0.95))


def band(values: np.ndarray, low: float = 0.5, high: float = 40.0) -> np.ndarray:
    sos = signal.butter(4, (low, high), btype="bandpass", fs=FS, output="sos")
    return signal.sosfiltfilt(sos, values, axis=-1)


# -- the rigid disc ---------------------------------------------------------------------------

def test_a_disc_over_a_narrow_spike_rides_the_arc_around_its_top() -> None:
    step, radius, height = 0.002, 0.6, 0.05
    elevation = np.zeros(2001)
    elevation[1000] = height  # a spike at x = 2 m
    x = step * np.arange(elevation.size)
    envelope = disc_envelope(elevation, step, radius)
    # By hand: the disc rests on the spike's top while it is within reach.
    arc = height + np.sqrt(np.clip(radius**2 - (x - 2.0) ** 2, 0, None)) - radius
    np.testing.assert_allclose(envelope, np.maximum(arc, 0.0), atol=1e-12)
    assert envelope.max() == pytest.approx(height)


def test_a_disc_on_a_level_or_gently_curved_road_follows_it() -> None:
    step = 0.005
    x = step * np.arange(4000)
    level = np.full(x.size, 0.03)
    np.testing.assert_allclose(disc_envelope(level, step, 0.8), level, atol=1e-15)
    # A 10 m long wave of 2 cm curves at most 7.9e-3 /m: the disc follows it within the
    # sag of its contact, r (1 - cos) with the slope angle, far below 0.1 mm.
    wave = 0.02 * np.sin(2 * np.pi * x / 10.0)
    assert np.max(np.abs(disc_envelope(wave, step, 0.8) - wave)) < 1e-4


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.float64, st.integers(50, 400),
                  elements=st.floats(-0.05, 0.05, allow_nan=False)),
       st.floats(0.05, 0.9))
def test_erosion_is_the_highest_road_under_an_envelope(profile: np.ndarray,
                                                       radius: float) -> None:
    step = 0.01
    envelope = disc_envelope(profile, step, radius)
    highest = disc_erosion(envelope, step, radius)
    # Every road with this envelope lies below the erosion, and the erosion has the same
    # envelope (the morphological opening is idempotent).
    assert np.all(profile <= highest + 1e-12)
    np.testing.assert_allclose(disc_envelope(highest, step, radius), envelope, atol=1e-12)


# -- the field simulator ----------------------------------------------------------------------

def test_on_a_level_road_the_tractor_stays_in_equilibrium() -> None:
    run = FieldSimulator(linear_tyres(MODEL)).run(level_road(), SPEED, round(5 * FS))
    accelerations = run.select(ACCELERATION_CHANNELS).values
    assert np.max(np.abs(accelerations)) < 1e-9
    assert run.meta["rig"] == "field" and run.meta["off_road"] == {}


def test_at_small_amplitude_the_field_is_the_linear_field_model(
        play_linear: Callable[[RigModel, np.ndarray], np.ndarray]) -> None:
    """The nonlinear field run with linear tyres equals the linear model without bars and
    actuators driven by the same wheel paths (the oversampling keeps the damper in phase).

    The road is level before 1 m and after 24 s of travel, so that every path starts and
    ends at rest, as the frequency-domain prediction assumes."""
    model = linear_tyres(MODEL)
    rough = merry_go_round_road(30 * SPEED + 10, obstacle_height=0.01, obstacle_length=1.0)
    fade = np.clip(np.minimum(rough.x - 1.0, 24 * SPEED - rough.x), 0.0, 1.0)
    road = Road(rough.start, rough.step, rough.elevation * fade, rough.tracks, rough.track_y)
    run = FieldSimulator(model).run(road, SPEED, round(30 * FS))
    paths = run.select([f"pan_{w}" for w in ("FL", "FR", "RL", "RR")]).values
    expected = play_linear(field_model(model), paths)
    measured = run.select(CONTROL_CHANNELS).values
    inner = slice(round(2 * FS), round(28 * FS))
    error = band(measured - expected)[:, inner]
    reference = band(expected)[:, inner]
    relative = np.sqrt(np.mean(error**2, axis=1) / np.mean(reference**2, axis=1))
    assert np.all(relative < 0.01), relative


def test_the_rear_wheels_meet_a_bump_one_wheelbase_after_the_front() -> None:
    step = 0.005
    road = level_road(40.0, step)
    x = road.x
    bump = 0.03 * np.exp(-(((x - 6.0) / 0.3) ** 2))  # on the left track only
    road = Road(road.start, step, np.vstack([bump, np.zeros_like(bump)]), road.tracks,
                road.track_y)
    run = FieldSimulator(linear_tyres(MODEL)).run(road, SPEED, round(8 * FS))
    path_front, path_rear = run.channel("pan_FL"), run.channel("pan_RL")
    wheelbase = -wheel_offsets(MODEL)["RL"]
    lag = (np.argmax(path_rear) - np.argmax(path_front)) / FS
    assert lag == pytest.approx(wheelbase / SPEED, abs=1.5 / FS)
    assert np.max(np.abs(run.channel("pan_FR"))) == 0.0  # the right track is level
    # The front wheel's peak is the bump's height, as the disc rides over its top.
    assert np.max(path_front) == pytest.approx(0.03, rel=1e-3)


def test_wheel_paths_hold_the_end_values_beyond_the_road_and_say_so() -> None:
    road = merry_go_round_road(20.0, start=-1.0)  # the rear wheels start 1.6 m before it
    paths = WheelPaths(road, MODEL)
    beyond = paths.off_road(SPEED, 5.0)
    assert set(beyond) == {"RL", "RR"}
    assert beyond["RL"] == pytest.approx(1.6)
    np.testing.assert_allclose(paths.at(SPEED, [0.0, 0.1])[2], paths.at(SPEED, [0.0])[2, 0])
    assert np.all(paths.at(SPEED, [0.0, 0.1], derivative=1)[2] == 0.0)


# -- refusals ---------------------------------------------------------------------------------

def without_radius(model: RigModel, *wheels: str) -> RigModel:
    data = model_to_dict(model)
    for wheel in wheels:
        del data["wheels"][wheel]["radius"]
    return model_from_dict(data, "no_radius.toml")


def test_a_model_without_radii_is_refused_naming_the_file_and_wheels() -> None:
    with pytest.raises(ModelFileError, match=r"no_radius\.toml: 'wheels\.RL\.radius', "
                                             r"'wheels\.RR\.radius' missing"):
        FieldSimulator(without_radius(MODEL, "RL", "RR"))


def test_a_wheel_without_a_track_is_refused_naming_it() -> None:
    road = Road(-5.0, 0.01, np.zeros((2, 3000)), ("left", "right"), (0.80, -0.95))
    with pytest.raises(InputError, match=r"wheel FL at y = \+0\.950 m has no track within "
                                         r"0\.1 m: the nearest, 'left', lies at y = \+0\.800"):
        FieldSimulator(MODEL).run(road, SPEED, 100)


@pytest.mark.parametrize("speed", [0.0, -1.0, float("nan")])
def test_a_speed_that_is_not_positive_is_refused(speed: float) -> None:
    with pytest.raises(InputError, match="speed must be positive"):
        FieldSimulator(MODEL).run(level_road(), speed, 100)


def test_with_the_rigs_bars_the_field_is_the_rig_playing_the_paths() -> None:
    """``rig_bars`` tells the bars' effect: the field run then is the rig without actuators
    (pans on the wheel paths), up to the rig's half-sample ramp lag; without them it is not."""
    from drivefiles import TimeHistory
    from rigdrive.rigs import SimulatedRig

    model = linear_tyres(MODEL)
    road = merry_go_round_road(20 * SPEED + 10, obstacle_height=0.02, obstacle_length=1.0)
    n = round(20 * FS)
    barred = FieldSimulator(model, rig_bars=True).run(road, SPEED, n)
    free = FieldSimulator(model).run(road, SPEED, n)
    paths = TimeHistory(barred.select([f"pan_{w}" for w in ("FL", "FR", "RL", "RR")]).values,
                        FS, DRIVE_CHANNELS)
    no_actuator = dataclasses.replace(model, rig=dataclasses.replace(model.rig, actuator=None))
    rig = SimulatedRig(no_actuator).play(paths)
    channels = CONTROL_CHANNELS
    inner = slice(round(2 * FS), n - round(2 * FS))

    def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.sqrt(np.mean(band(a - b)[:, inner] ** 2, axis=1)
                       / np.mean(band(b)[:, inner] ** 2, axis=1))

    reference = rig.select(channels).values
    assert np.all(relative(barred.select(channels).values, reference) < 0.03)
    assert np.all(relative(free.select(channels).values, reference)[2:] > 0.2)
