"""``rigdrive demo``: the embedded default writes its session, drives and plots."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import drivefiles
from rig_models import CONTROL_CHANNELS
from rigdrive.session import Session


def test_the_demo_writes_a_session_drives_and_plots(
        tmp_path: Path, run_cli: Callable[[list[str]], tuple[int, str, str]]) -> None:
    out = tmp_path / "demo"
    code, stdout, stderr = run_cli(["demo", "--out", str(out), "--duration", "12",
                                    "--no-compare", "--max-iter", "2"])
    assert code == 0, stderr
    session = Session.open(out / "session")
    assert [e.iteration for e in session.entries if e.metrics] == [0, 1]
    # The second run improves on the gentle first one, and the table shows both.
    errors = [max(e.metrics[c]["rms_error"] for c in CONTROL_CHANNELS)
              for e in session.entries if e.metrics]
    assert errors[1] < errors[0]
    assert "iteration limit" in stdout
    best = drivefiles.read(out / "final_drive.csv")
    exported = drivefiles.read(out / "final_drive.drv")
    assert best.names == exported.names and best.n_samples == exported.n_samples
    for name in ("target_vs_response.png", "convergence.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_demo_refuses_a_folder_it_did_not_write(
        tmp_path: Path, run_cli: Callable[[list[str]], tuple[int, str, str]]) -> None:
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "notes.txt").write_text("keep me")
    code, _, stderr = run_cli(["demo", "--out", str(precious), "--duration", "12"])
    assert code == 2
    assert "was not written by the demo" in stderr
    assert (precious / "notes.txt").read_text() == "keep me"
