"""The live CAN stream view: what it shows is what went over the bus."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np
import pytest
from can.interfaces import virtual
from pytestqt.qtbot import QtBot

from drivefiles import TimeHistory
from rig_models import WHEELS, RigModel
from rigdrive.can import POSITION_SCALE, CanRig
from rigdrive.gui import StreamWindow, stream_with_viewer
from rigdrive.tracks import track_drive

_channels = itertools.count()


@pytest.fixture(autouse=True)
def no_leaked_buses() -> Iterator[None]:
    """The monitor's second handle on the bus must be shut like the stream's own."""
    before = set(virtual.channels)
    yield
    assert set(virtual.channels) == before


@pytest.fixture(scope="module")
def drive(nominal: RigModel) -> TimeHistory:
    return track_drive(nominal, 3.0, obstacle_height=0.05)


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_view_shows_setpoints_feedback_and_buffer(qtbot: QtBot, nominal: RigModel,
                                                  drive: TimeHistory, fd: bool) -> None:
    rig = CanRig(nominal, interface="virtual", channel=f"rigdrive-gui-{next(_channels)}",
                 fd=fd, seed=2)
    window = StreamWindow(rig, drive)
    qtbot.addWidget(window)
    response = stream_with_viewer(rig, drive, exit_when_done=True, window=window)
    result = rig.last_result
    assert result is not None and not result.aborted
    start = result.ramp_in_samples
    plan_length = start + drive.n_samples + result.ramp_out_samples
    trace = window.trace
    for row, wheel in enumerate(WHEELS):
        # Every setpoint of the plan was seen once, in order, and carries the drive.
        np.testing.assert_array_equal(trace.setpoint_index[wheel], np.arange(plan_length))
        np.testing.assert_allclose(trace.setpoint[wheel][start:start + drive.n_samples],
                                   drive.values[row], atol=POSITION_SCALE)
        np.testing.assert_array_equal(window.setpoint_curves[wheel].yData, trace.setpoint[wheel])
        # The pan feedback of the drive part is the response the stream recorded.
        index = trace.feedback_index[wheel]
        inside = (index >= start) & (index < start + drive.n_samples)
        np.testing.assert_array_equal(index[inside] - start, np.arange(drive.n_samples))
        np.testing.assert_allclose(trace.feedback[wheel][inside],
                                   response.channel(f"pan_{wheel}"), atol=1e-12)
    fill = trace.buffer_fill
    assert fill.size > plan_length / (2 * 8)  # a status every 8 samples while it plays
    assert fill.max() <= rig.settings.high_mark and fill.max() >= rig.settings.low_mark
    assert result.min_buffer_fill is not None and fill.min() <= result.min_buffer_fill
    assert np.all(np.diff(trace.status_time) >= 0)
    np.testing.assert_array_equal(window.buffer_curve.yData, fill)
    assert "underruns 0" in window.outcome.text()
