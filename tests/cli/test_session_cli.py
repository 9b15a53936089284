"""``rigdrive invert`` and ``rigdrive session start|step|status|export`` end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import drivefiles
from drivefiles import TimeHistory
from rig_models import CONTROL_CHANNELS, RigModel
from rigdrive.cli import COMMANDS
from rigdrive.inverse import invert
from rigdrive.rigs import RigBackend, SimulatedRig

RunCli = Callable[[list[str]], tuple[int, str, str]]
MakeRig = Callable[[RigModel], SimulatedRig]
STEP_KEYS = {"iteration", "identification", "converged", "verdict", "channels", "next_drive"}


def assert_one_error_line(code: int, err: str, *fragments: str) -> None:
    """Exit 2, no traceback, and exactly one line besides the indented loading notes: the
    last, ``rigdrive: error: ...``, holding every fragment (the CLI tests' one check)."""
    assert "Traceback" not in err, err
    assert code == 2, err
    lines = [line for line in err.splitlines() if line and not line.startswith("  ")]
    assert len(lines) == 1, err
    assert err.rstrip().splitlines()[-1] == lines[0], "the error line must end the output"
    assert lines[0].startswith("rigdrive: error: "), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.fixture(scope="module")
def target_csv(tmp_path_factory: pytest.TempPathFactory, target: TimeHistory) -> Path:
    return drivefiles.write_csv(target, tmp_path_factory.mktemp("target") / "target.csv")


def play_to_file(rig: RigBackend, drive_path: Path, response_path: Path) -> Path:
    response = rig.play(drivefiles.read(drive_path))
    return drivefiles.write_csv(response, response_path)


# -- invert ---------------------------------------------------------------------------------

def test_invert_writes_the_drive_of_the_library(run_cli: RunCli, target_csv: Path,
                                                target: TimeHistory, nominal: RigModel,
                                                tmp_path: Path) -> None:
    output = tmp_path / "drive.csv"
    code, out, err = run_cli(["invert", str(target_csv), "--model", "mid_size_tractor",
                              "-o", str(output)])
    assert code == 0, err
    assert f"wrote {output}" in out
    written = drivefiles.read(output)
    expected = invert(target, nominal).drive
    assert written.names == expected.names and written.fs == expected.fs
    np.testing.assert_allclose(written.values, expected.values, rtol=0, atol=1e-12)


def test_invert_reads_only_the_control_channels(run_cli: RunCli, target: TimeHistory,
                                                tmp_path: Path) -> None:
    """A channel the drive is not made of is not read: a clipped one draws no warning, and
    the drive is the one of the control channels alone."""
    clipped = np.clip(target.values[0], -1.0, 1.0)
    extra = TimeHistory(np.vstack([target.values, clipped]), target.fs,
                        (*target.names, "acc_x_FL"), (*target.units, "m/s^2"))
    drives, errors = [], []
    for name, history in (("extra", extra), ("control", target.select(CONTROL_CHANNELS))):
        source = drivefiles.write_csv(history, tmp_path / f"{name}.csv")
        output = tmp_path / f"{name}_drive.csv"
        code, _, err = run_cli(["invert", str(source), "--model", "mid_size_tractor",
                                "-o", str(output)])
        assert code == 0, err
        drives.append(drivefiles.read(output).values)
        errors.append(err)
    assert "not used by this command, not read:" in errors[0]
    assert "acc_x_FL" in errors[0] and "clipped" not in errors[0]
    np.testing.assert_array_equal(drives[0], drives[1])


def test_invert_of_an_over_limit_target_exits_2_and_writes_nothing(
        run_cli: RunCli, target: TimeHistory, tmp_path: Path) -> None:
    loud = target.with_values(target.values * 6.0)
    source = drivefiles.write_csv(loud, tmp_path / "loud.csv")
    output = tmp_path / "drive.rsp"
    code, out, err = run_cli(["invert", str(source), "--model", "mid_size_tractor",
                              "-o", str(output)])
    assert out == ""
    assert_one_error_line(code, err, "exceeds", "drive_")
    assert any(q in err for q in ("|stroke|", "|velocity|", "|acceleration|"))
    assert ".part" not in err  # the file asked for, not the temporary
    assert not output.exists()
    assert list(tmp_path.iterdir()) == [source]  # no temporary left behind either


def test_invert_of_a_missing_file_exits_2(run_cli: RunCli, tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.csv"
    code, _, err = run_cli(["invert", str(missing), "--model", "mid_size_tractor",
                            "-o", str(tmp_path / "d.csv")])
    assert_one_error_line(code, err, "nowhere.csv")


# -- sessions -------------------------------------------------------------------------------

def test_session_start_step_status_export_end_to_end(
        run_cli: RunCli, target_csv: Path, truth: RigModel, make_rig: MakeRig,
        tmp_path: Path) -> None:
    """The default method on a 20 s target: an identification run first (start and every step
    print the drive to play next), then the iterations."""
    folder = tmp_path / "session"
    code, out, err = run_cli(["session", "start", str(folder), "--model", "mid_size_tractor",
                              "--target", str(target_csv), "--max-iter", "3", "--json"])
    assert code == 0, err
    started = json.loads(out)
    identify = folder / "identify" / "drive.drv"
    assert started == {"next_drive": str(identify), "identification": True}
    response = play_to_file(make_rig(truth), identify, tmp_path / "identification.csv")
    code, out, err = run_cli(["session", "step", str(folder), "--response", str(response),
                              "--json"])
    assert code == 0, err
    identified = json.loads(out)
    assert set(identified) == STEP_KEYS and identified["identification"] is True
    assert identified["iteration"] is None and identified["channels"] == {}
    drive = folder / "iter_000" / "drive.drv"
    assert identified["next_drive"] == str(drive) and drive.is_file()

    steps = []
    for k in range(3):
        response = play_to_file(make_rig(truth), drive, tmp_path / f"response_{k}.csv")
        code, out, err = run_cli(["session", "step", str(folder), "--response", str(response),
                                  "--iteration", str(k), "--json"])
        assert code == 0, err
        step = json.loads(out)
        assert set(step) == STEP_KEYS and step["identification"] is False
        assert step["iteration"] == k
        assert set(step["channels"]) >= set(CONTROL_CHANNELS)
        for metrics in step["channels"].values():
            assert set(metrics) == {"rms_error", "damage_ratio"}
        steps.append(step)
        if step["next_drive"] is None:
            break
        drive = Path(step["next_drive"])
        assert drive == folder / f"iter_{k + 1:03d}" / "drive.drv" and drive.is_file()
    final = steps[-1]
    assert final["next_drive"] is None
    assert final["converged"] or final["verdict"].startswith("iteration limit")
    errors = [max(m["rms_error"] for c, m in s["channels"].items() if c in CONTROL_CHANNELS)
              for s in steps]
    assert errors[-1] < errors[0]

    code, out, err = run_cli(["session", "status", str(folder), "--json"])
    assert code == 0, err
    assert json.loads(out) == [identified, *steps]

    code, out, err = run_cli(["session", "status", str(folder)])
    assert code == 0, err
    best = int(np.argmin(errors))
    assert f"best: iteration {best}" in out

    exported = tmp_path / "best.drv"
    code, out, err = run_cli(["session", "export", str(folder), "-o", str(exported)])
    assert code == 0, err
    assert f"iteration {best}" in out
    best_drive = drivefiles.read(folder / f"iter_{best:03d}" / "drive.drv")
    np.testing.assert_allclose(drivefiles.read(exported).values, best_drive.values, rtol=0,
                               atol=0.125 / 32767)


@pytest.fixture
def started(run_cli: RunCli, target_csv: Path, tmp_path: Path) -> Path:
    """A session awaiting its first drive's response (the paper's operator: no
    identification run)."""
    folder = tmp_path / "session"
    code, _, err = run_cli(["session", "start", str(folder), "--model", "mid_size_tractor",
                            "--target", str(target_csv), "--max-iter", "2", "--method",
                            "model"])
    assert code == 0, err
    return folder


def test_session_step_with_a_missing_response_exits_2(run_cli: RunCli, started: Path,
                                                       tmp_path: Path) -> None:
    manifest = (started / "manifest.json").read_bytes()
    code, _, err = run_cli(["session", "step", str(started), "--response",
                            str(tmp_path / "no_response.csv")])
    assert_one_error_line(code, err, "no_response.csv")
    assert (started / "manifest.json").read_bytes() == manifest


def test_session_step_with_a_short_response_exits_2(run_cli: RunCli, started: Path,
                                                     truth: RigModel, make_rig: MakeRig,
                                                     tmp_path: Path) -> None:
    manifest = (started / "manifest.json").read_bytes()
    response = make_rig(truth).play(
        drivefiles.read(started / "iter_000" / "drive.drv"))
    short = drivefiles.write_csv(response.with_values(response.values[:, :-2048]),
                                 tmp_path / "short.csv")
    code, out, err = run_cli(["session", "step", str(started), "--response", str(short),
                              "--json"])
    assert_one_error_line(code, err, "samples")
    assert out == ""
    assert (started / "manifest.json").read_bytes() == manifest


def test_session_step_for_the_wrong_iteration_exits_2(run_cli: RunCli, started: Path,
                                                       truth: RigModel, make_rig: MakeRig,
                                                       tmp_path: Path) -> None:
    response = play_to_file(make_rig(truth), started / "iter_000" / "drive.drv", tmp_path / "r.csv")
    code, _, err = run_cli(["session", "step", str(started), "--response", str(response),
                            "--iteration", "4"])
    assert_one_error_line(code, err, "iteration 4", "iteration 0")


def test_session_start_with_an_unknown_model_key_exits_2_and_creates_nothing(
        run_cli: RunCli, target_csv: Path, tmp_path: Path) -> None:
    model = tmp_path / "tractor.toml"
    shipped = Path(__file__).resolve().parents[2] / "rig_models" / "mid_size_tractor.toml"
    model.write_text(shipped.read_text().replace("[rig]\n", "[rig]\nspeed = 3.0\n"))
    folder = tmp_path / "session"
    code, _, err = run_cli(["session", "start", str(folder), "--model", str(model),
                            "--target", str(target_csv)])
    assert_one_error_line(code, err, "'rig.speed'", str(model))
    assert not folder.exists()


def test_session_open_of_a_damaged_session_exits_2(run_cli: RunCli, started: Path) -> None:
    (started / "manifest.json").write_text("{")
    code, _, err = run_cli(["session", "status", str(started)])
    assert_one_error_line(code, err, "corrupt manifest")


def test_rigdrive_help_lists_every_command() -> None:
    completed = subprocess.run([sys.executable, "-m", "rigdrive", "--help"],
                               capture_output=True, text=True, check=False, timeout=60)
    assert completed.returncode == 0, completed.stderr
    listed = {line.split()[0] for line in completed.stdout.splitlines()
              if line.startswith("  ") and line.split()}
    assert set(COMMANDS) <= listed


def test_rigdrive_version_is_the_installed_package_version(run_cli: RunCli) -> None:
    from importlib.metadata import version

    code, out, err = run_cli(["--version"])
    assert code == 0, err
    assert out.split()[-1] == version("rigdrive")


def test_a_run_interrupted_after_the_rig_keeps_the_response_and_the_next_run_steps_it(
        run_cli: RunCli, started: Path, monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    from rigdrive.iteration import DriveIteration

    def interrupted(self: DriveIteration, response: TimeHistory) -> None:
        raise KeyboardInterrupt

    manifest = (started / "manifest.json").read_bytes()
    monkeypatch.setattr(DriveIteration, "record_response", interrupted)
    code, _, err = run_cli(["session", "run", str(started), "--seed", "3"])
    monkeypatch.undo()
    assert code == 130 and err.rstrip().endswith("Aborted."), err
    assert (started / "manifest.json").read_bytes() == manifest
    kept = started / "iter_000" / "response.rsp"
    assert f"is kept in {kept}" in caplog.text
    code, out, err = run_cli(["session", "status", str(started)])
    assert code == 0, err
    assert f"a response measured but not stepped: {kept}" in out
    code, out, err = run_cli(["session", "run", str(started), "--seed", "3"])
    assert code == 0, err
    assert "measured before an interruption" in caplog.text
    status = json.loads(run_cli(["session", "status", str(started), "--json"])[1])
    assert [s["iteration"] for s in status] == [0, 1]
    manifest_now = json.loads((started / "manifest.json").read_text())
    assert "kept from an interrupted run" in manifest_now["iterations"][0]["response_source"]


def test_two_writers_at_once_the_second_names_the_first(run_cli: RunCli, started: Path,
                                                        truth: RigModel, make_rig: MakeRig,
                                                        tmp_path: Path) -> None:
    from rigdrive.session import Session

    response = play_to_file(make_rig(truth), started / "iter_000" / "drive.drv", tmp_path / "r.csv")
    with Session.open_for_writing(started):
        code, _, err = run_cli(["session", "step", str(started), "--response", str(response)])
        assert_one_error_line(code, err, "being written by pid", "wait until it has finished")
    code, _, err = run_cli(["session", "step", str(started), "--response", str(response)])
    assert code == 0, err
