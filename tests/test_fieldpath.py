"""Field paths: road points and peak elimination by hand, a known road recovered open loop,
the virtual iteration, sessions as a source, road files, and retargeting to another tractor."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy import signal

from drivefiles import TimeHistory
from rig_models import (
    ACCELERATION_CHANNELS,
    CONTROL_CHANNELS,
    PAN_CHANNELS,
    WHEELS,
    ModelFileError,
    RigModel,
    load_model,
    model_from_dict,
    model_to_dict,
)
from rigdrive.errors import InputError, SessionError
from rigdrive.fieldpath import (
    DEFAULT_MAX_GRADIENT,
    LongitudinalForces,
    ProfileSettings,
    RoadGeometry,
    eliminate_peaks,
    profile_from_session,
    profile_from_target,
    read_road,
    road_points,
    session_paths,
    sidecar_path,
    write_road,
)
from rigdrive.iteration import DriveIteration, IterationSettings
from rigdrive.retarget import retarget
from rigdrive.rigs import FieldSimulator, SimulatedRig, WheelPaths
from rigdrive.session import Session
from rigdrive.tracks import Road, disc_envelope, merry_go_round_road

MODEL = load_model("mid_size_tractor")
SPEED = 7.5 / 3.6
FS = MODEL.rig.sample_rate
SECONDS = 40.0  # the ends of a road are faded with its source: long enough to not weigh
N = round(SECONDS * FS)


def quiet(model: RigModel, *, linear: bool = False) -> RigModel:
    """No sensor noise; with ``linear``, linear bilateral tyres (no lift-off)."""
    changes: dict[str, object] = {"sensor_noise": 0.0}
    if linear:
        changes.update(tyre_progression=0.0, lift_off=False)
    return dataclasses.replace(model, simulation=dataclasses.replace(model.simulation, **changes))


def accelerations(history: TimeHistory) -> TimeHistory:
    return history.select(ACCELERATION_CHANNELS)


def longer_smaller(model: RigModel) -> RigModel:
    """Another tractor: wheelbase +0.25 m, tyre radii -0.04 m, 5 % softer tyres."""
    wheels = {}
    for name, wheel in model.wheels.items():
        x, y, z = wheel.position
        wheels[name] = dataclasses.replace(
            wheel, position=(x + (0.15 if name.startswith("F") else -0.10), y, z),
            radius=(wheel.radius or 0.0) - 0.04, stiffness=0.95 * wheel.stiffness)
    px, py, pz = model.front_axle.pivot
    return dataclasses.replace(model, name="longer, smaller tyres", wheels=wheels,
                               front_axle=dataclasses.replace(model.front_axle,
                                                              pivot=(px + 0.15, py, pz)))


def max_error(reference: TimeHistory, response: TimeHistory) -> float:
    """Max control-channel RMS error between the fades, as drive iteration judges it."""
    metrics = DriveIteration(MODEL, reference, IterationSettings()).metrics(response)
    return max(metrics[c].rms_error for c in CONTROL_CHANNELS)


@pytest.fixture(scope="module")
def road() -> Road:
    """A merry-go-round with 6 cm obstacles, 1 m long, for 40 s at 7.5 km/h."""
    return merry_go_round_road(SECONDS * SPEED + 10.0, obstacle_height=0.06,
                               obstacle_length=1.0)


@pytest.fixture(scope="module")
def linear_run(road: Road) -> TimeHistory:
    """The shipped tractor with linear tyres rolling over the road (accelerations and paths)."""
    return FieldSimulator(quiet(MODEL, linear=True)).run(road, SPEED, N)


# -- steps 2-4 by hand ------------------------------------------------------------------------

def test_road_points_under_a_level_path_are_the_path() -> None:
    x = np.linspace(0.0, 5.0, 501)
    points = road_points(np.full(x.size, 0.02), x, 0.6)
    np.testing.assert_allclose(points, np.vstack([x, np.full(x.size, 0.02)]), atol=1e-15)


def test_road_points_of_a_disc_riding_over_a_spike_all_fall_on_its_top() -> None:
    step, radius, height = 0.001, 0.6, 0.05
    elevation = np.zeros(4001)
    elevation[2000] = height  # at x = 2 m
    x = step * np.arange(elevation.size)
    path = disc_envelope(elevation, step, radius)
    on_arc = (np.abs(x - 2.0) < 0.2) & (path > 1e-3)
    points = road_points(path, x, radius)[:, on_arc]
    # eqs. 2.16-2.20: the perpendicular offset by the radius lands on the spike's top.
    np.testing.assert_allclose(points[0], 2.0, atol=2e-3)
    np.testing.assert_allclose(points[1], height, atol=1e-4)


def naive_peak_elimination(x: np.ndarray, z: np.ndarray, gradient: float) -> np.ndarray:
    """The paper's search, point by point."""
    keep = np.zeros(x.size, dtype=bool)
    keep[0] = True
    current = 0
    while True:
        following = next((j for j in range(current + 1, x.size)
                          if abs(z[j] - z[current]) <= gradient * (x[j] - x[current])), None)
        if following is None:
            return keep
        keep[following] = True
        current = following


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(np.float64, st.integers(2, 120), elements=st.floats(-0.2, 0.2)),
       st.floats(0.2, 3.0))
def test_peak_elimination_is_the_papers_search(z: np.ndarray, gradient: float) -> None:
    x = 0.01 * np.arange(z.size)
    np.testing.assert_array_equal(eliminate_peaks(x, z, gradient),
                                  naive_peak_elimination(x, z, gradient))


def test_peak_elimination_takes_out_a_spike_and_keeps_a_slope() -> None:
    x = 0.01 * np.arange(200)
    z = 0.5 * x  # a steady slope of 0.5, below the default gradient
    z[100] += 0.05  # a 5 cm spike over one point
    keep = eliminate_peaks(x, z, DEFAULT_MAX_GRADIENT)
    assert not keep[100] and keep.sum() == 199


# -- identification ---------------------------------------------------------------------------

def test_exact_wheel_paths_give_back_a_road_with_the_same_paths(linear_run: TimeHistory) -> None:
    """Steps 2-5 inverted by the disc: the road made of four exact paths (front and rear
    fused) makes the same paths again, and the same accelerations."""
    model = quiet(MODEL, linear=True)
    paths = linear_run.select(PAN_CHANNELS).values
    made, notes = RoadGeometry(model, SPEED, FS).road(paths)
    assert made.tracks == ("left", "right") and made.track_y == (0.95, -0.95)
    assert any("FL and RL estimates fused" in note for note in notes)
    again = FieldSimulator(model).run(made, SPEED, N)
    inner = slice(round(FS), N - round(FS))
    for name in PAN_CHANNELS:  # the paths are relative to where each started
        realised = again.channel(name)[inner]
        expected = linear_run.channel(name)[inner]
        assert np.std(realised - expected) < 0.005 * np.std(expected)
    assert max_error(accelerations(linear_run), again) < 0.01


def test_a_known_road_is_recovered_open_loop_from_a_linear_field_run(
        road: Road, linear_run: TimeHistory) -> None:
    model = quiet(MODEL, linear=True)
    result = profile_from_target(accelerations(linear_run), model, SPEED)
    identified = result.road
    assert identified.start == pytest.approx(-2.6, abs=0.01)  # the rear wheels' first point
    assert identified.end == pytest.approx(SECONDS * SPEED, abs=0.05)
    # What each tyre saw: the disc envelope of the identified road against the true one,
    # band-limited in space to what the band reaches at the speed (0.5-50 Hz).
    grid = np.arange(1.0, SECONDS * SPEED - 3.0, identified.step)
    sos = signal.butter(4, (0.5 / SPEED, 50.0 / SPEED), btype="bandpass",
                        fs=1 / identified.step, output="sos")
    for track, radius in ((0, 0.59), (0, 0.82), (1, 0.59), (1, 0.82)):
        true = signal.sosfiltfilt(sos, road.wheel_path(track, radius)(grid))
        found = signal.sosfiltfilt(sos, identified.wheel_path(track, radius)(grid))
        assert np.std(found - true) < 0.03 * np.std(true)
    # The obstacles' tops, where the discs touch them, within 1.5 mm of the true ones in the
    # band (waves longer than the band's 4 m are not identified).
    for track in (0, 1):
        true_road = signal.sosfiltfilt(sos, np.interp(grid, road.x, road.elevation[track]))
        found_road = signal.sosfiltfilt(sos, np.interp(grid, identified.x,
                                                       identified.elevation[track]))
        tops = signal.find_peaks(true_road, height=0.03, distance=round(2 / identified.step))[0]
        assert tops.size >= 3
        np.testing.assert_allclose(found_road[tops], true_road[tops], atol=1.5e-3)
    # And how close the accelerations came is what the result reports (most of it at the
    # record's ends, where the road is faded with its source).
    assert result.max_rms_error < 0.08
    assert result.verdict.startswith("iteration limit (1 runs) reached; best is iteration 0")
    assert "longitudinal correction (eqs. 2.21-2.22) skipped" in " ".join(result.notes)


def test_the_virtual_iteration_brings_the_accelerations_closer(road: Road) -> None:
    """Progressive tyres with lift-off: the linear open-loop road misses them; the paper's
    iteration on the field model corrects the road, with drive iteration's verdict."""
    model = quiet(MODEL)
    target = accelerations(FieldSimulator(model).run(road, SPEED, N))
    open_loop = profile_from_target(target, model, SPEED)
    assert open_loop.errors == (open_loop.max_rms_error,) and open_loop.max_rms_error > 0.08
    result = profile_from_target(target, model, SPEED, ProfileSettings(max_iterations=6))
    assert result.errors[0] == open_loop.max_rms_error
    assert list(result.errors) == sorted(result.errors, reverse=True)
    assert result.max_rms_error == result.errors[-1] <= 0.05
    assert result.verdict.startswith(f"converged at iteration {len(result.errors) - 1}")
    evaluation = result.road.meta["evaluation"]
    assert evaluation["best_iteration"] == result.best_iteration
    assert evaluation["errors"] == pytest.approx(list(result.errors))


def test_longitudinal_forces_shift_the_contact_points(linear_run: TimeHistory) -> None:
    model = quiet(MODEL, linear=True)
    paths = linear_run.select(PAN_CHANNELS).values
    plain, _ = RoadGeometry(model, SPEED, FS).road(paths)
    # A steady traction force of 3 kN on 300 kN/m tyres moves every contact 10 mm ahead.
    forces = LongitudinalForces(np.full((4, N), 3000.0), dict.fromkeys(WHEELS, 3e5))
    shifted, notes = RoadGeometry(model, SPEED, FS, longitudinal=forces).road(paths)
    assert not any("skipped" in note for note in notes)
    lag = np.argmax(signal.correlate(shifted.elevation[0] - shifted.elevation[0].mean(),
                                     plain.elevation[0] - plain.elevation[0].mean(), "full"))
    lag -= plain.elevation.shape[1] - 1
    assert (lag * plain.step + shifted.start - plain.start) == pytest.approx(0.010, abs=0.002)


def test_front_and_rear_wheels_far_apart_laterally_make_tracks_of_their_own() -> None:
    wheels = dict(MODEL.wheels)
    for name, y in (("RL", 1.10), ("RR", -1.10)):
        x, _, z = wheels[name].position
        wheels[name] = dataclasses.replace(wheels[name], position=(x, y, z))
    wide = dataclasses.replace(MODEL, wheels=wheels)
    tracks = RoadGeometry(wide, SPEED, FS).tracks()
    assert [(name, y) for name, y, _ in tracks] == [
        ("front_left", 0.95), ("rear_left", 1.10), ("front_right", -0.95),
        ("rear_right", -1.10)]


def test_a_model_without_radii_is_refused() -> None:
    data = model_to_dict(MODEL)
    del data["wheels"]["FL"]["radius"]
    with pytest.raises(ModelFileError, match=r"'wheels\.FL\.radius' missing"):
        RoadGeometry(model_from_dict(data, "bare.toml"), SPEED, FS)


# -- a session as the source --------------------------------------------------------------------

def test_a_session_gives_its_best_runs_pans_and_is_left_as_it_was(
        converged_session_folder: Path, tmp_path: Path, nominal: RigModel) -> None:
    folder = tmp_path / "session"
    shutil.copytree(converged_session_folder, folder)
    before = {p.name: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    session = Session.open(folder)
    best = session.best_iteration
    assert best is not None
    paths, measured, note = session_paths(session, nominal)
    response = session.response(best)
    assert response is not None
    np.testing.assert_array_equal(paths.values, response.select(PAN_CHANNELS).values)
    assert measured.names == tuple(n for n in response.names if n.startswith("acc_"))
    assert f"session run {best}" in note
    result = profile_from_session(folder, nominal, SPEED)
    assert result.road.meta["source"] == str(folder)
    assert result.errors and result.verdict
    after = {p.name: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    assert after == before


def test_a_session_without_a_measured_run_or_of_another_tractor_is_refused(
        tmp_path: Path, nominal: RigModel, target: TimeHistory) -> None:
    fresh = Session.create(tmp_path / "fresh", nominal, target, IterationSettings(method="model"))
    with pytest.raises(SessionError, match="no measured run yet"):
        session_paths(fresh, nominal)
    other = load_model("mid_size_tractor_front_ballast")
    with pytest.raises(SessionError, match="wheel FL at"):
        profile_from_session(tmp_path / "fresh", other, SPEED)


# -- road files ---------------------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".csv", ".rsp"])
def test_a_road_file_reads_back_with_its_tracks(tmp_path: Path, road: Road,
                                                suffix: str) -> None:
    shorter = Road(road.start, road.step, road.elevation[:, :4000], road.tracks, road.track_y,
                   {"speed": SPEED})
    written, sidecar = write_road(shorter, tmp_path / f"road{suffix}")
    assert sidecar == tmp_path / "road.json" and json.loads(sidecar.read_text())["speed"] == SPEED
    back = read_road(written)
    assert back.tracks == road.tracks and back.track_y == road.track_y
    assert back.start == pytest.approx(road.start) and back.step == pytest.approx(road.step)
    tolerance = 0.0 if suffix == ".csv" else 1e-7 * np.abs(road.elevation).max()  # float32
    np.testing.assert_allclose(back.elevation, shorter.elevation, rtol=0, atol=tolerance)


def test_a_road_in_millimetres_is_read_in_metres(tmp_path: Path) -> None:
    path = tmp_path / "mm.csv"
    path.write_text("x [m],z_left [mm],z_right [mm]\n0,1,2\n0.5,3,4\n1.0,5,6\n")
    sidecar_path(path).write_text(json.dumps({"tracks": {"left": {"y": 0.9},
                                                         "right": {"y": -0.9}}}))
    np.testing.assert_allclose(read_road(path).elevation, [[1e-3, 3e-3, 5e-3],
                                                           [2e-3, 4e-3, 6e-3]])


@pytest.mark.parametrize(("csv", "sidecar", "message"), [
    ("x [m],z_left [m]\n0,0\n1,0\n", None, r"its sidecar mm\.json is missing"),
    ("x [m],z_left [m]\n0,0\n1,0\n", {"tracks": {"left": {}}}, "every track's lateral"),
    ("x [m],z_left [m]\n0,0\n1,0\n", {"tracks": {"right": {"y": -1}}}, "do not match"),
    ("x [m],z_left [m]\n0,0\n1,0\n3,0\n", {"tracks": {"left": {"y": 1}}}, "equal steps"),
    ("x [m],z_left [s]\n0,0\n1,0\n", {"tracks": {"left": {"y": 1}}}, "unit"),
    ("x [m],z_left\n0,0\n1,0\n", {"tracks": {"left": {"y": 1}}}, "has no unit"),
    ("t [s],z_left [m]\n0,0\n1,0\n", {"tracks": {"left": {"y": 1}}}, "'x \\[m\\]' first"),
])
def test_a_bad_road_file_is_refused_naming_what_is_wrong(
        tmp_path: Path, csv: str, sidecar: dict[str, object] | None, message: str) -> None:
    path = tmp_path / "mm.csv"
    path.write_text(csv)
    if sidecar is not None:
        sidecar_path(path).write_text(json.dumps(sidecar))
    with pytest.raises(InputError, match=message):
        read_road(path)


# -- retargeting --------------------------------------------------------------------------------

def test_the_retargeted_drive_moves_the_other_pans_along_their_own_wheel_paths(
        road: Road) -> None:
    """Each wheel of the other tractor: its own radius, its own wheelbase behind; the rig's
    position loop made to follow the paths by the actuator inverse."""
    other = quiet(longer_smaller(MODEL))
    result = retarget(road, other, SPEED, n_samples=N)
    assert result.inversion.within_limits
    pans = SimulatedRig(other).play(result.drive).select(PAN_CHANNELS).values
    expected = WheelPaths(road, other).at(SPEED, np.arange(N) / FS)
    sos = signal.butter(4, (0.6, 40.0), btype="bandpass", fs=FS, output="sos")
    inner = slice(round(4 * FS), N - round(4 * FS))  # clear of the fades and the band's edge
    error = signal.sosfiltfilt(sos, pans - expected)[:, inner]
    reference = signal.sosfiltfilt(sos, expected)[:, inner]
    tracking = np.std(error, axis=1) / np.std(reference, axis=1)
    assert np.all(tracking < 0.005), tracking
    # The measured tractor's paths differ by more: its rear wheels a wheelbase 0.25 m
    # shorter behind, its larger front discs rounding the obstacles' feet less.
    own = WheelPaths(road, MODEL).at(SPEED, np.arange(N) / FS)
    other_paths = (np.std(signal.sosfiltfilt(sos, own - expected)[:, inner], axis=1)
                   / np.std(reference, axis=1))
    assert np.all(other_paths[:2] > 2 * tracking[:2]) and np.all(other_paths[2:] > 0.5)


def test_a_road_identified_from_one_tractor_drives_another_on_its_rig(
        linear_run: TimeHistory) -> None:
    """Identify open loop from tractor A's field run, retarget to B, play on B's rig: B's
    field accelerations come back within 10 %, where replaying A's paths is far off. The
    rig's bars are corrected for on B's model (virtual rig runs)."""
    identified = profile_from_target(accelerations(linear_run), quiet(MODEL, linear=True),
                                     SPEED).road
    other = quiet(longer_smaller(MODEL))
    b_road = merry_go_round_road(SECONDS * SPEED + 10.0, obstacle_height=0.06,
                                 obstacle_length=1.0)
    b_field = accelerations(FieldSimulator(other).run(b_road, SPEED, N))
    result = retarget(identified, other, SPEED, n_samples=N, rig_runs=3)
    assert result.inversion.within_limits
    assert result.predicted.names == b_field.names
    assert max_error(b_field, result.predicted) < 0.10
    assert max_error(b_field, SimulatedRig(other).play(result.drive)) < 0.10
    replay = retarget(identified, quiet(MODEL), SPEED, n_samples=N, rig_runs=3).drive
    assert max_error(b_field, SimulatedRig(other).play(replay)) > 0.5
    assert any("corrected for the rig" in note for note in result.notes)


def test_retargeting_refuses_a_tractor_off_the_tracks(road: Road) -> None:
    wheels = dict(MODEL.wheels)
    x, _, z = wheels["RR"].position
    wheels["RR"] = dataclasses.replace(wheels["RR"], position=(x, -1.10, z))
    with pytest.raises(InputError, match=r"wheel RR at y = -1\.100 m has no track within 0\.1 m"):
        retarget(road, dataclasses.replace(MODEL, wheels=wheels), SPEED, n_samples=N)
