"""``rigdrive profile`` and ``rigdrive retarget`` through the real entry point."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import drivefiles
from drivefiles import TimeHistory
from rig_models import ACCELERATION_CHANNELS, load_model
from rigdrive.cli import COMMANDS
from rigdrive.fieldpath import ProfileSettings, profile_from_target, read_road, write_road
from rigdrive.retarget import retarget
from rigdrive.rigs import FieldSimulator
from rigdrive.tracks import Road, merry_go_round_road

from .test_session_cli import assert_one_error_line

RunCli = Callable[[list[str]], tuple[int, str, str]]
SHIPPED = Path(__file__).resolve().parents[2] / "rig_models" / "mid_size_tractor.toml"
SPEED_KMH = 7.5
SECONDS = 12.0


@pytest.fixture(scope="module")
def field_target(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """12 s of the shipped tractor rolling over a merry-go-round, as a CSV target."""
    model = load_model("mid_size_tractor")
    road = merry_go_round_road(SECONDS * SPEED_KMH / 3.6 + 10, obstacle_height=0.06,
                               obstacle_length=1.0)
    run = FieldSimulator(model, seed=1).run(road, SPEED_KMH / 3.6, round(SECONDS * 1024))
    target = run.select(ACCELERATION_CHANNELS)
    return drivefiles.write_csv(target, tmp_path_factory.mktemp("field") / "field.csv")


@pytest.fixture(scope="module")
def road_csv(tmp_path_factory: pytest.TempPathFactory, field_target: Path) -> Path:
    """The road identified from the target (library call), written as road.csv."""
    target = drivefiles.read(field_target)
    result = profile_from_target(target, load_model("mid_size_tractor"), SPEED_KMH / 3.6)
    return write_road(result.road, tmp_path_factory.mktemp("road") / "road.csv")[0]


def edited_model(tmp_path: Path, old: str, new: str, name: str) -> Path:
    text = SHIPPED.read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path


def test_both_verbs_are_listed(run_cli: RunCli) -> None:
    assert {"profile", "retarget"} <= set(COMMANDS)
    code, out, _ = run_cli(["--help"])
    assert code == 0 and "profile" in out and "retarget" in out


def test_profile_writes_the_road_of_the_library_and_says_how_close_it_came(
        run_cli: RunCli, field_target: Path, tmp_path: Path) -> None:
    output = tmp_path / "road.csv"
    code, out, err = run_cli(["profile", str(field_target), "--model", "mid_size_tractor",
                              "--speed", str(SPEED_KMH), "--max-iter", "2", "-o", str(output)])
    assert code == 0, err
    assert "virtual iteration 0: max RMS error" in out and "virtual iteration 1" in out
    assert "reproduces the source's accelerations within" in out and "not unique" in out
    assert f"wrote {output} and {tmp_path / 'road.json'}" in out
    expected = profile_from_target(drivefiles.read(field_target), load_model("mid_size_tractor"),
                                   SPEED_KMH / 3.6, ProfileSettings(max_iterations=2)).road
    written = read_road(output)
    assert written.tracks == expected.tracks and written.start == pytest.approx(expected.start)
    np.testing.assert_array_equal(written.elevation, expected.elevation)
    sidecar = json.loads((tmp_path / "road.json").read_text())
    assert sidecar["speed_kmh"] == SPEED_KMH and sidecar["radius"]["RL"] == 0.82
    assert sidecar["source"] == str(field_target) and sidecar["evaluation"]["verdict"]


def test_profile_of_a_session_takes_its_best_pans(run_cli: RunCli,
                                                  converged_session_folder: Path,
                                                  tmp_path: Path) -> None:
    output = tmp_path / "road.rsp"
    code, out, err = run_cli(["profile", str(converged_session_folder), "--model",
                              "mid_size_tractor", "--speed", "7.5", "-o", str(output)])
    assert code == 0, err
    assert "the pan positions of session run" in out
    assert "virtual iteration 1" not in out  # a session's pans are only evaluated
    road = read_road(output)
    assert road.tracks == ("left", "right") and road.meta["source"] == str(
        converged_session_folder)


def test_retarget_writes_the_drive_of_the_library_and_the_predicted_target(
        run_cli: RunCli, road_csv: Path, tmp_path: Path) -> None:
    other = load_model("mid_size_tractor_front_ballast")
    drive_file, target_file = tmp_path / "drive.csv", tmp_path / "acc.csv"
    code, out, err = run_cli(["retarget", str(road_csv), "--model",
                              "mid_size_tractor_front_ballast", "--speed", str(SPEED_KMH),
                              "-o", str(drive_file), "--target-out", str(target_file)])
    assert code == 0, err
    assert f"wrote {drive_file}" in out and f"wrote {target_file}" in out
    expected = retarget(read_road(road_csv), other, SPEED_KMH / 3.6)
    written = drivefiles.read(drive_file)
    assert written.names == expected.drive.names
    np.testing.assert_allclose(written.values, expected.drive.values, rtol=0, atol=1e-12)
    predicted = drivefiles.read(target_file)
    assert predicted.names == expected.predicted.names and predicted.fs == 1024.0
    np.testing.assert_allclose(predicted.values, expected.predicted.values, rtol=0, atol=1e-9)


def test_retarget_exports_an_rpc_drive_scaled_to_the_stroke(run_cli: RunCli, road_csv: Path,
                                                             tmp_path: Path) -> None:
    drive_file = tmp_path / "drive.drv"
    code, _, err = run_cli(["retarget", str(road_csv), "--model", "mid_size_tractor",
                            "--speed", str(SPEED_KMH), "-o", str(drive_file)])
    assert code == 0, err
    header = drivefiles.read_rpc3_header(drive_file)
    assert header["TIME_TYPE"] == "DRIVE" and float(header["UPPER_LIMIT.CHAN_1"]) == 0.125
    # Written by the one drive writer: in mm and resampled on request, limits as written.
    code, _, err = run_cli(["retarget", str(road_csv), "--model", "mid_size_tractor",
                            "--speed", str(SPEED_KMH), "-o", str(tmp_path / "mm.drv"),
                            "--drive-unit", "mm", "--rate", "512"])
    assert code == 0, err
    in_mm = drivefiles.read(tmp_path / "mm.drv")
    assert in_mm.units == ("mm",) * 4 and in_mm.fs == 512.0
    assert float(in_mm.meta["header"]["UPPER_LIMIT.CHAN_1"]) == 125.0


# -- refusals: one line, exit 2, nothing written ---------------------------------------------

def test_a_model_without_radii_is_refused_in_one_line(run_cli: RunCli, road_csv: Path,
                                                      field_target: Path,
                                                      tmp_path: Path) -> None:
    bare = edited_model(tmp_path, "radius = 0.82\n", "", "bare.toml")
    for args in (["retarget", str(road_csv), "-o", str(tmp_path / "d.csv")],
                 ["profile", str(field_target), "-o", str(tmp_path / "r.csv")]):
        code, _, err = run_cli([*args, "--model", str(bare), "--speed", "7.5"])
        assert_one_error_line(code, err, "bare.toml", "'wheels.RL.radius'", "missing")
    assert not list(tmp_path.glob("*.csv"))


def test_retarget_refuses_a_tractor_whose_tracks_lie_elsewhere(run_cli: RunCli, road_csv: Path,
                                                               tmp_path: Path) -> None:
    wide = edited_model(tmp_path, "position = [-1.05, -0.95, -0.15]",
                        "position = [-1.05, -1.07, -0.15]", "wide.toml")
    output = tmp_path / "drive.csv"
    code, _, err = run_cli(["retarget", str(road_csv), "--model", str(wide), "--speed", "7.5",
                            "-o", str(output)])
    assert_one_error_line(code, err, "wheel RR at y = -1.070 m", "no track within 0.1 m")
    assert not output.exists()


def test_retarget_writes_nothing_for_a_drive_beyond_the_rigs_limits(run_cli: RunCli,
                                                                   tmp_path: Path) -> None:
    x = 0.005 * np.arange(8000)
    step = np.where(x > 15.0, 0.2, 0.0)  # a 20 cm step: far beyond the 125 mm stroke
    road = Road(-5.0, 0.005, np.vstack([step, step]), ("left", "right"), (0.95, -0.95))
    road_file, _ = write_road(road, tmp_path / "step.csv")
    drive_file, target_file = tmp_path / "drive.csv", tmp_path / "acc.csv"
    code, _, err = run_cli(["retarget", str(road_file), "--model", "mid_size_tractor",
                            "--speed", "7.5", "-o", str(drive_file), "--target-out",
                            str(target_file)])
    assert_one_error_line(code, err, "exceeds the rig's limits", "drive_FL")
    assert not drive_file.exists() and not target_file.exists()


@pytest.mark.parametrize("victim", ["road.csv", "road.json"])
def test_retarget_never_overwrites_its_road(run_cli: RunCli, road_csv: Path, tmp_path: Path,
                                            victim: str) -> None:
    road_file = tmp_path / "road.csv"
    road_file.write_bytes(road_csv.read_bytes())
    (tmp_path / "road.json").write_bytes(road_csv.with_suffix(".json").read_bytes())
    before = (tmp_path / victim).read_bytes()
    code, _, err = run_cli(["retarget", str(road_file), "--model", "mid_size_tractor",
                            "--speed", "7.5", "-o", str(tmp_path / victim)])
    assert_one_error_line(code, err, victim, "would overwrite the input")
    assert (tmp_path / victim).read_bytes() == before


@pytest.mark.parametrize(("extra", "fragments"), [
    (["-o", "road.txt"], ("road.txt", "a road is written as .csv or RPC III")),
    (["-o", "road.csv", "--longitudinal-stiffness", "3e5"],
     ("force_x_FL", "missing force_x_FL, force_x_FR, force_x_RL, force_x_RR")),
    (["-o", "road.csv", "--speed", "0"], ("speed must be positive",)),
])
def test_profile_refuses_bad_requests_in_one_line(run_cli: RunCli, field_target: Path,
                                                  tmp_path: Path, extra: list[str],
                                                  fragments: tuple[str, ...]) -> None:
    args = ["profile", str(field_target), "--model", "mid_size_tractor", "--speed", "7.5"]
    extra = [str(tmp_path / e) if e.startswith("road.") else e for e in extra]
    code, _, err = run_cli(args + extra)
    assert_one_error_line(code, err, *fragments)
    assert not list(tmp_path.iterdir())


def test_profile_takes_the_units_a_target_file_does_not_give(
        run_cli: RunCli, field_target: Path, tmp_path: Path) -> None:
    """A target without units is refused, naming --units, and read with them: the road is
    the one of the same target with its units in the file."""
    target = drivefiles.read(field_target)
    bare = drivefiles.write_csv(TimeHistory(target.values, target.fs, target.names,
                                            ("",) * target.n_channels), tmp_path / "bare.csv")
    args = ["profile", str(bare), "--model", "mid_size_tractor", "--speed", str(SPEED_KMH),
            "--max-iter", "1", "-o", str(tmp_path / "road.csv")]
    code, _, err = run_cli(args)
    assert_one_error_line(code, err, "has no unit", "--units acc_z_FL=UNIT")
    units = ",".join(f"{name}={unit}" for name, unit in zip(target.names, target.units,
                                                             strict=True))
    code, _, err = run_cli([*args, "--units", units])
    assert code == 0, err
    expected = profile_from_target(target, load_model("mid_size_tractor"), SPEED_KMH / 3.6,
                                   ProfileSettings(max_iterations=1)).road
    np.testing.assert_array_equal(read_road(tmp_path / "road.csv").elevation,
                                  expected.elevation)


@pytest.mark.parametrize("extra", [["--map", "a=acc_z_FL"], ["--units", "acc_z_FL=g"],
                                   ["--longitudinal-stiffness", "2e5"]])
def test_profile_of_a_session_refuses_what_is_for_a_target_file(
        run_cli: RunCli, converged_session_folder: Path, tmp_path: Path,
        extra: list[str]) -> None:
    code, _, err = run_cli(["profile", str(converged_session_folder), "--model",
                            "mid_size_tractor", "--speed", "7.5", "-o", str(tmp_path / "r.csv"),
                            *extra])
    assert code == 2 and extra[0] in err and "is a session folder" in err
    assert not list(tmp_path.iterdir())


def test_profile_never_overwrites_its_source(run_cli: RunCli, field_target: Path,
                                             tmp_path: Path) -> None:
    source = tmp_path / "field.csv"
    source.write_bytes(field_target.read_bytes())
    code, _, err = run_cli(["profile", str(source), "--model", "mid_size_tractor", "--speed",
                            "7.5", "-o", str(source)])
    assert_one_error_line(code, err, "field.csv", "would overwrite the input")
    assert source.read_bytes() == field_target.read_bytes()


def test_longitudinal_forces_in_the_target_are_used(run_cli: RunCli, field_target: Path,
                                                   tmp_path: Path) -> None:
    target = drivefiles.read(field_target)
    forces = np.full((4, target.n_samples), 2.0)  # kN
    with_forces = TimeHistory(np.vstack([target.values, forces]), target.fs,
                              (*target.names, "Fx_FL", "Fx_FR", "Fx_RL", "Fx_RR"),
                              (*target.units, "kN", "kN", "kN", "kN"))
    source = drivefiles.write_csv(with_forces, tmp_path / "with_forces.csv")
    mapping = ",".join(f"Fx_{w}=force_x_{w}" for w in ("FL", "FR", "RL", "RR"))
    code, out, err = run_cli(["profile", str(source), "--model", "mid_size_tractor", "--speed",
                              "7.5", "--max-iter", "1", "--map", mapping,
                              "--longitudinal-stiffness", "2e5", "-o", str(tmp_path / "r.csv")])
    assert code == 0, err
    assert "skipped" not in out
    plain = profile_from_target(target, load_model("mid_size_tractor"), 7.5 / 3.6).road
    shifted = read_road(tmp_path / "r.csv")
    # 2 kN on 200 kN/m: every contact point 10 mm further along.
    assert shifted.start - plain.start == pytest.approx(0.010, abs=0.0025)


def test_a_speed_in_kmh_is_what_the_road_records(run_cli: RunCli, field_target: Path,
                                                 tmp_path: Path) -> None:
    code, _, err = run_cli(["profile", str(field_target), "--model", str(SHIPPED),
                            "--speed", "7.5", "--max-iter", "1", "-o", str(tmp_path / "r.csv")])
    assert code == 0, err
    road = read_road(tmp_path / "r.csv")
    assert road.meta["speed"] == pytest.approx(7.5 / 3.6)
    # The front wheels travel 12 s at 2.083 m/s; the rear ones start 2.6 m behind.
    assert road.start == pytest.approx(-2.6, abs=0.01)
    assert road.end == pytest.approx(SECONDS * 7.5 / 3.6, abs=0.05)
    assert dataclasses.asdict(load_model(str(SHIPPED)).wheels["FL"])["radius"] == 0.59


def test_a_session_source_refuses_target_options(run_cli: RunCli,
                                                 converged_session_folder: Path,
                                                 tmp_path: Path) -> None:
    code, _, err = run_cli(["profile", str(converged_session_folder), "--model",
                            "mid_size_tractor", "--speed", "7.5", "--map", "a=acc_z_FL",
                            "-o", str(tmp_path / "road.csv")])
    assert code == 2 and "is a session folder" in err
    assert not list(tmp_path.iterdir())


def _retargeted(run_cli: RunCli, road_csv: Path, model: str,
                folder: Path) -> tuple[Path, Path]:
    """``rigdrive retarget`` of the road for ``model``: (drive file, target file) in ``folder``."""
    drive_file, target_file = folder / "drive.drv", folder / "acc.csv"
    code, _, err = run_cli(["retarget", str(road_csv), "--model", model, "--speed",
                            str(SPEED_KMH), "-o", str(drive_file), "--target-out",
                            str(target_file)])
    assert code == 0, err
    return drive_file, target_file


def test_a_session_starts_from_the_retargeted_drive(run_cli: RunCli, road_csv: Path,
                                                    tmp_path: Path,
                                                    make_rig: Callable[..., object]) -> None:
    from rigdrive.preprocess import load_drive
    from rigdrive.session import Session

    drive_file, target_file = _retargeted(run_cli, road_csv, "mid_size_tractor_front_ballast",
                                          tmp_path)
    folder = tmp_path / "session"
    start = ["session", "start", str(folder), "--model", "mid_size_tractor_front_ballast",
             "--target", str(target_file)]
    code, out, err = run_cli([*start, "--first-drive", str(drive_file)])
    assert code == 0, err
    # The default method measures the rig first; the given drive is iteration 0 after that.
    assert "the given first drive follows it" in out
    session = Session.open(folder)
    assert session.state == "awaiting_identification"
    rig: Any = make_rig(session.model)
    _, next_drive = session.step(rig.play(session.identification_drive()))
    assert next_drive == "iter_000/drive.drv"
    session = Session.open(folder)
    given, _ = load_drive(drive_file)
    stored = session.drive(0)
    assert stored.names == given.names and stored.fs == session.target().fs
    np.testing.assert_array_equal(stored.values, given.values.astype(np.float32))
    result, _ = session.step(rig.play(stored))  # the operator learnt enough to step from it
    assert result.iteration == 0 and result.metrics


def test_a_session_of_the_papers_method_plays_the_retargeted_drive_first(
        run_cli: RunCli, road_csv: Path, tmp_path: Path) -> None:
    from rigdrive.preprocess import load_drive
    from rigdrive.session import Session

    drive_file, target_file = _retargeted(run_cli, road_csv, "mid_size_tractor", tmp_path)
    folder = tmp_path / "session"
    code, out, err = run_cli(["session", "start", str(folder), "--model", "mid_size_tractor",
                              "--target", str(target_file), "--method", "model",
                              "--first-drive", str(drive_file)])
    assert code == 0, err
    assert f"first drive given: {drive_file}" in out
    given, _ = load_drive(drive_file)
    np.testing.assert_array_equal(Session.open(folder).drive(0).values,
                                  given.values.astype(np.float32))


def test_session_start_refuses_a_first_drive_that_does_not_fit(
        run_cli: RunCli, road_csv: Path, tmp_path: Path) -> None:
    drive_file, target_file = _retargeted(run_cli, road_csv, "mid_size_tractor", tmp_path)
    target = drivefiles.read(target_file)
    shorter = drivefiles.write_csv(target.with_values(target.values[:, :-1024]),
                                   tmp_path / "shorter.csv")
    drive = drivefiles.read(drive_file)
    over = drivefiles.write_csv(drive.with_values(drive.values * 3.0), tmp_path / "loud.csv")
    fast = drivefiles.write_csv(TimeHistory(drive.values, 2048.0, drive.names, drive.units),
                                tmp_path / "fast.csv")
    unitless = drivefiles.write_csv(drive.with_values(drive.values, units=("",) * 4),
                                    tmp_path / "unitless.csv")
    before = sorted(tmp_path.iterdir())
    for target_path, first, extra, fragments in (
            (shorter, drive_file, [], ("drive.drv", "samples", "sample by sample")),
            (target_file, over, [], ("loud.csv", "exceeds the rig's limits")),
            (target_file, fast, [], ("fast.csv", "2048 Hz", "the rig plays 1024 Hz")),
            (target_file, unitless, [], ("unitless.csv", "has no unit",
                                         "rigdrive convert", "--units drive_FL=UNIT"))):
        code, _, err = run_cli(["session", "start", str(tmp_path / "session"), "--model",
                                "mid_size_tractor", "--target", str(target_path),
                                "--first-drive", str(first), *extra])
        assert_one_error_line(code, err, *fragments)
    assert sorted(tmp_path.iterdir()) == before
