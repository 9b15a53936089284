"""``rigdrive view`` and ``rigdrive report`` from the command line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from PySide6 import QtGui

from drivefiles import TimeHistory, read_csv, write_csv
from rig_models import RigModel
from rigdrive.cli import main
from rigdrive.session import Session
from rigdrive.tracks import track_drive


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rigdrive", *args], capture_output=True,
                          text=True, check=False)


def test_view_screenshot_writes_a_png_of_the_size(run_session: Path, tmp_path: Path) -> None:
    png = tmp_path / "shot.png"
    done = _run(["view", str(run_session), "--screenshot", str(png), "--size", "1200", "800"])
    assert done.returncode == 0, done.stderr
    image = QtGui.QImage(str(png))
    assert (image.width(), image.height()) == (1200, 800)


def test_view_and_report_of_a_session_awaiting_its_identification_run(
        nominal: RigModel, target: TimeHistory, tmp_path: Path) -> None:
    from rigdrive.iteration import IterationSettings
    from rigdrive.report import write_report

    folder = tmp_path / "session"
    session = Session.create(folder, nominal, target, IterationSettings())
    assert session.state == "awaiting_identification"
    png = tmp_path / "shot.png"
    done = _run(["view", str(folder), "--screenshot", str(png), "--size", "800", "600"])
    assert done.returncode == 0, done.stderr
    assert QtGui.QImage(str(png)).width() == 800
    document = write_report(session, tmp_path / "r.html").read_text()
    assert "the identification run awaits its response" in document


def test_view_of_a_damaged_session_exits_2_with_one_line(session_copy: Path) -> None:
    (session_copy / "iter_000" / "drive.drv").write_bytes(b"not a drive any more")
    done = _run(["view", str(session_copy)])
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"rigdrive: error: {session_copy}: iter_000/drive.drv differs from its checksum "
        "(changed or damaged since it was written)"]


def test_report_writes_html(run_session: Path, tmp_path: Path,
                            capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "report.html"
    main(["report", str(run_session), "-o", str(out)])
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    assert out.read_text().startswith("<!DOCTYPE html>")
    assert not list(tmp_path.glob(".report.html.*"))


def test_report_of_a_folder_being_written_exits_2(tmp_path: Path) -> None:
    (tmp_path / "iter_000").mkdir()
    with pytest.raises(SystemExit) as stopped:
        main(["report", str(tmp_path), "-o", str(tmp_path / "r.html")])
    assert stopped.value.code == 2
    assert not (tmp_path / "r.html").exists()


def test_session_run_view_returns_offscreen(new_session: object) -> None:
    assert callable(new_session)
    session: Session = new_session(1)
    done = _run(["session", "run", str(session.path), "--seed", "3", "--view"])
    assert done.returncode == 0, done.stderr
    reopened = Session.open(session.path)
    assert reopened.state in ("converged", "stopped")
    assert reopened.verdict is not None and reopened.verdict in done.stdout


def test_stream_view_records_the_response(nominal: RigModel, tmp_path: Path) -> None:
    drive: TimeHistory = track_drive(nominal, 2.0, obstacle_height=0.05)
    write_csv(drive, tmp_path / "drive.csv")
    record = tmp_path / "response.csv"
    done = _run(["stream", str(tmp_path / "drive.csv"), "--model", "mid_size_tractor",
                 "--interface", "virtual", "--channel", "rigdrive-gui-cli", "--seed", "1",
                 "--view", "--record", str(record)])
    assert done.returncode == 0, done.stderr
    assert "underruns 0" in done.stderr
    assert read_csv(record).n_samples == drive.n_samples
