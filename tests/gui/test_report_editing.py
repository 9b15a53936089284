"""The report's editing section: shown when the session's target came from ``rigdrive edit``
(the summary under ``manifest["target"]["editing"]``), absent otherwise."""

from __future__ import annotations

import base64
import json
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import signal

from drivefiles import TimeHistory
from rigdrive.editing import edit_target, load_edit_summary, write_edited
from rigdrive.report import render_report
from rigdrive.session import Session

FS = 1024.0


@pytest.fixture(scope="module")
def edit_summary(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The summary of an edit of 40 s with rough road at 5-15 s and 25-30 s."""
    rng = np.random.default_rng(8)
    n = round(40 * FS)
    road_filter = signal.butter(2, [2.0, 30.0], btype="bandpass", fs=FS, output="sos")
    road = signal.sosfilt(road_filter, rng.standard_normal((2, n)), axis=-1)
    level = np.full(n, 0.05)
    level[round(5 * FS):round(15 * FS)] = level[round(25 * FS):round(30 * FS)] = 1.0
    target = TimeHistory(level * road, FS, ("acc_z_FL", "acc_z_FR"))
    short = tmp_path_factory.mktemp("edit") / "short.csv"
    write_edited(edit_target(target), short)
    summary = load_edit_summary(short)
    assert summary is not None and summary["changed"]
    return summary


def session_with_editing(source: Path, folder: Path, editing: dict[str, Any] | None) -> Session:
    """A copy of a session whose manifest says its target came from an edit (what
    ``session start`` stores for an edited target)."""
    shutil.copytree(source, folder)
    if editing is not None:
        manifest_path = folder / "manifest.json"
        manifest = json.loads(manifest_path.read_text())
        manifest["target"]["editing"] = editing
        manifest_path.write_text(json.dumps(manifest))
    return Session.open(folder)


def embedded_images(document: str) -> list[tuple[str, bytes]]:
    return [(alt, base64.b64decode(data)) for alt, data in re.findall(
        r'<img alt="([^"]*)" src="data:image/png;base64,([A-Za-z0-9+/=]+)"', document)]


def test_report_shows_the_editing_summary_with_its_plots(
        run_session: Path, tmp_path: Path, edit_summary: dict[str, Any]) -> None:
    session = session_with_editing(run_session, tmp_path / "edited", edit_summary)
    document = render_report(session)
    assert "<h2>Target editing</h2>" in document
    assert edit_summary["note"] in document
    time = edit_summary["time"]
    assert f"{time['kept_s']:.6g} s of {time['original_s']:.6g} s" in document
    assert f"({time['kept_fraction']:.1%})" in document
    for name in edit_summary["channels"]:
        row = re.search(rf'<th class="text">{name}</th><td>([0-9.]+)</td><td>([0-9.]+)</td>',
                        document)
        assert row is not None, name
        assert float(row.group(1)) == pytest.approx(edit_summary["damage_kept"][name], abs=1e-4)
        assert float(row.group(2)) == pytest.approx(edit_summary["rms_ratio"][name], abs=1e-4)
    assert "no model given: the rig&#x27;s limits were not checked" in document
    images = embedded_images(document)
    alts = [alt for alt, _ in images]
    assert "original target with the kept stretches marked" in alts
    assert "PSD change of the edited target, inside the band" in alts
    assert len(images) == 7  # the session's five and the editing's two
    assert all(png.startswith(b"\x89PNG\r\n\x1a\n") for _, png in images)


def test_report_of_a_target_not_edited_has_no_editing_section(run_session: Path,
                                                              tmp_path: Path) -> None:
    document = render_report(session_with_editing(run_session, tmp_path / "plain", None))
    assert "Target editing" not in document
    assert len(embedded_images(document)) == 5


def test_report_says_when_the_target_was_left_as_it_is(
        run_session: Path, tmp_path: Path, edit_summary: dict[str, Any]) -> None:
    unchanged = dict(edit_summary, changed=False, joins=[],
                     note="no low-damage stretch of 1 s or more: the target is left as it is")
    document = render_report(session_with_editing(run_session, tmp_path / "same", unchanged))
    assert "the target is left as it is" in document
