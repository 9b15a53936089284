"""The session window: the curves hold the session's data, selection changes them, damaged
sessions open with a message, screenshots show something."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from PySide6 import QtGui
from pytestqt.qtbot import QtBot

from rigdrive.gui import SessionWindow, save_screenshot
from rigdrive.metrics import psd
from rigdrive.session import Session


@pytest.fixture
def window(qtbot: QtBot, run_session: Path) -> SessionWindow:
    view = SessionWindow(run_session)
    qtbot.addWidget(view)
    view.resize(1600, 1000)
    view.show()
    return view


def test_opens_on_the_best_iteration_with_its_data(window: SessionWindow,
                                                   run_session: Path) -> None:
    session = Session.open(run_session)
    best = session.best_iteration
    assert best is not None
    assert window.selected_iteration == best
    channel = window.selected_channel
    assert channel == session.target().names[0]
    response = session.response(best)
    assert response is not None
    np.testing.assert_array_equal(window.target_curve.yData, session.target().channel(channel))
    np.testing.assert_array_equal(window.response_curve.yData, response.channel(channel))
    np.testing.assert_array_equal(window.response_curve.xData, response.time)
    drive = session.drive(best)
    np.testing.assert_array_equal(window.drive_curve.yData, drive.channel("drive_FL"))
    stroke = session.model.rig.stroke
    assert sorted(line.value() for line in window.stroke_lines) == [-stroke, stroke]
    assert window.message.isHidden()
    # Zoom and pan with the mouse on both axes.
    assert window.time_plot.getPlotItem().getViewBox().state["mouseEnabled"] == [True, True]


def test_selecting_iteration_and_channel_changes_the_curves(window: SessionWindow,
                                                            run_session: Path) -> None:
    session = Session.open(run_session)
    window.select_iteration(0)
    window.select_channel("acc_z_RR")
    first = session.response(0)
    assert first is not None
    np.testing.assert_array_equal(window.response_curve.yData, first.channel("acc_z_RR"))
    np.testing.assert_array_equal(window.drive_curve.yData, session.drive(0).channel("drive_RR"))
    window.select_iteration(1)
    second = session.response(1)
    assert second is not None
    np.testing.assert_array_equal(window.response_curve.yData, second.channel("acc_z_RR"))
    assert not np.array_equal(first.channel("acc_z_RR"), second.channel("acc_z_RR"))
    # The lateral channel of the same wheel drives from the same actuator.
    window.select_channel("acc_y_RR")
    np.testing.assert_array_equal(window.target_curve.yData,
                                  session.target().channel("acc_y_RR"))
    np.testing.assert_array_equal(window.drive_curve.yData, session.drive(1).channel("drive_RR"))


def test_psd_and_damage_bars_follow_the_selection(window: SessionWindow,
                                                  run_session: Path) -> None:
    session = Session.open(run_session)
    window.select_iteration(1)
    window.select_channel("acc_z_FR")
    response = session.response(1)
    assert response is not None
    frequencies, density = psd(response, ["acc_z_FR"])
    keep = (frequencies > 0) & (frequencies <= 2 * session.settings.band[1])
    np.testing.assert_allclose(window.psd_response_curve.xData, frequencies[keep])
    np.testing.assert_allclose(window.psd_response_curve.yData, density[0, keep])
    assert window.psd_plot.getPlotItem().ctrl.logYCheck.isChecked()
    metrics = session.entries[1].metrics
    assert metrics is not None
    heights = window.damage_bars.opts["height"]
    np.testing.assert_allclose(heights, [metrics[c]["damage_ratio"] for c in metrics])


def test_convergence_curves_hold_every_iteration(window: SessionWindow,
                                                 run_session: Path) -> None:
    session = Session.open(run_session)
    entries = session.entries
    for channel, curve in window.rms_curves.items():
        np.testing.assert_array_equal(curve.xData, [e.iteration for e in entries])
        np.testing.assert_allclose(curve.yData,
                                   [100 * (e.metrics or {})[channel]["rms_error"] for e in entries])
    for channel, curve in window.damage_curves.items():
        np.testing.assert_allclose(curve.yData, [(e.metrics or {})[channel]["damage_ratio"]
                                                 for e in entries])
    assert set(window.rms_curves) == set(entries[0].metrics or {})
    assert window.damage_band.getRegion() == pytest.approx(session.settings.damage_band)
    assert 10 ** window.tolerance_line.value() == pytest.approx(
        100 * session.settings.rms_tolerance)


def test_time_plots_are_linked_and_decimate_long_data(window: SessionWindow) -> None:
    assert window.drive_plot.getViewBox().linkedView(0) is window.time_plot.getViewBox()
    for plot in (window.time_plot, window.drive_plot):
        item = plot.getPlotItem()
        assert item.ctrl.downsampleCheck.isChecked() and item.ctrl.autoDownsampleCheck.isChecked()
        assert item.ctrl.peakRadio.isChecked() and item.ctrl.clipToViewCheck.isChecked()
    window.time_plot.setXRange(2.0, 3.0, padding=0)
    assert window.drive_plot.getViewBox().viewRange()[0] == pytest.approx([2.0, 3.0], abs=1e-6)


def test_unknown_channel_or_iteration_is_a_named_error(window: SessionWindow) -> None:
    from rigdrive.errors import InputError

    with pytest.raises(InputError, match="acc_x_FL"):
        window.select_channel("acc_x_FL")
    with pytest.raises(InputError, match="iteration 17"):
        window.select_iteration(17)


def _colours_and_spread(path: Path) -> tuple[int, float]:
    image = QtGui.QImage(str(path)).convertToFormat(QtGui.QImage.Format.Format_RGB32)
    pixels = np.frombuffer(image.constBits(), dtype=np.uint32,
                           count=image.width() * image.height()).copy()
    return len(np.unique(pixels)), float(np.std(pixels & 0xFF))


def test_screenshot_has_the_size_and_is_not_blank(window: SessionWindow, tmp_path: Path) -> None:
    written = save_screenshot(window, tmp_path / "view.png", (1600, 1000))
    image = QtGui.QImage(str(written))
    assert (image.width(), image.height()) == (1600, 1000)
    colours, spread = _colours_and_spread(written)
    assert colours > 20 and spread > 5.0


def test_screenshot_to_a_missing_folder_is_a_named_error(window: SessionWindow,
                                                         tmp_path: Path) -> None:
    from rigdrive.errors import InputError

    with pytest.raises(InputError, match="missing"):
        save_screenshot(window, tmp_path / "no" / "such" / "view.png")


def _damage_corrupt_manifest(folder: Path) -> str:
    (folder / "manifest.json").write_text("{ not json")
    return "corrupt manifest"


def _damage_missing_file(folder: Path) -> str:
    (folder / "iter_001" / "response.rsp").unlink()
    return "iter_001/response.rsp is missing"


def _damage_checksum(folder: Path) -> str:
    drive = folder / "iter_000" / "drive.drv"
    raw = bytearray(drive.read_bytes())
    raw[-1] ^= 0x01
    drive.write_bytes(bytes(raw))
    return "iter_000/drive.drv differs from its checksum"


def _damage_still_written(folder: Path) -> str:
    (folder / "manifest.json").unlink()
    return "not a session"


def _damage_not_a_manifest(folder: Path) -> str:
    (folder / "manifest.json").write_text(json.dumps({"format": "something else"}))
    return "not a rigdrive session manifest"


@pytest.mark.parametrize("damage", [_damage_corrupt_manifest, _damage_missing_file,
                                    _damage_checksum, _damage_still_written,
                                    _damage_not_a_manifest])
def test_damaged_session_opens_with_a_message(qtbot: QtBot, session_copy: Path,
                                              damage: object) -> None:
    assert callable(damage)
    expected = damage(session_copy)
    view = SessionWindow()
    qtbot.addWidget(view)
    view.show()
    assert view.open_folder(session_copy) is False
    assert not view.message.isHidden()
    assert expected in view.message.text()
    assert view.channel_list.count() == 0 and view.iteration_list.count() == 0
    assert view.response_curve.yData is None or len(view.response_curve.yData) == 0


def test_reload_recovers_once_the_session_is_whole(qtbot: QtBot, session_copy: Path) -> None:
    manifest = (session_copy / "manifest.json").read_text()
    (session_copy / "manifest.json").unlink()
    view = SessionWindow(session_copy)
    qtbot.addWidget(view)
    assert not view.message.isHidden()
    (session_copy / "manifest.json").write_text(manifest)
    view.reload()
    assert view.message.isHidden()
    assert view.iteration_list.count() == len(Session.open(session_copy).entries)


def test_session_module_does_not_import_qt() -> None:
    import subprocess

    code = ("import sys, rigdrive.session, rigdrive.report, rigdrive.cli; "
            "print(any(m.startswith(('PySide6', 'pyqtgraph', 'matplotlib')) for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
