"""Live runs: the worker iterates, the window follows through signals, the result returns."""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
import pytest
from pytestqt.qtbot import QtBot

from drivefiles import TimeHistory
from rig_models import RigModel
from rigdrive.errors import RigError
from rigdrive.gui import SessionWindow, run_with_viewer
from rigdrive.iteration import StepResult
from rigdrive.rigs import RigBackend, SimulatedRig
from rigdrive.session import IterationEntry, Session

MakeRig = Callable[[RigModel], SimulatedRig]


def test_window_follows_each_iteration_and_the_result_returns(
        qtbot: QtBot, new_session: Callable[[int], Session], truth: RigModel, make_rig: MakeRig,
        ) -> None:
    session = new_session(2)
    window = SessionWindow()
    qtbot.addWidget(window)
    steps: list[tuple[int, str]] = []
    shown: list[int] = []
    window.iteration_list.model().rowsInserted.connect(
        lambda *_: shown.append(window.iteration_list.count()))

    def on_step(entry: IterationEntry, result: StepResult) -> None:
        steps.append((entry.iteration, threading.current_thread().name))

    result = run_with_viewer(session, make_rig(truth), on_step,
                             exit_when_done=True, window=window)
    assert result.stopped and result.iteration == 1
    # on_step ran in the worker, not in the GUI thread.
    assert [i for i, _ in steps] == [0, 1]
    assert all(name != threading.main_thread().name for _, name in steps)
    # The window holds the final state: both iterations, their metrics, the last response.
    reopened = Session.open(session.path)
    assert window.state == reopened.state and window.verdict == reopened.verdict
    assert [e.iteration for e in window.entries] == [0, 1]
    for channel, curve in window.rms_curves.items():
        np.testing.assert_allclose(curve.yData, [100 * (e.metrics or {})[channel]["rms_error"]
                                                 for e in reopened.entries])
    assert window.selected_iteration == 1
    last = reopened.response(1)
    assert last is not None
    np.testing.assert_array_equal(window.response_curve.yData,
                                  last.channel(window.selected_channel or ""))
    assert window.isHidden()


class _FailingRig(RigBackend):
    name = "failing"

    def play(self, drive: TimeHistory) -> TimeHistory:
        raise RigError("the rig's hydraulics are off")


def test_offscreen_returns_without_the_user(
        qtbot: QtBot, new_session: Callable[[int], Session], truth: RigModel, make_rig: MakeRig,
        ) -> None:
    """Nobody can close an offscreen window: by default the call returns when the run ends."""
    window = SessionWindow()
    qtbot.addWidget(window)
    result = run_with_viewer(new_session(1), make_rig(truth), window=window)
    assert result.stopped and window.isHidden()


def test_an_error_in_the_run_is_raised_in_the_caller(
        qtbot: QtBot, new_session: Callable[[int], Session]) -> None:
    session = new_session(2)
    window = SessionWindow()
    qtbot.addWidget(window)
    with pytest.raises(RigError, match="hydraulics"):
        run_with_viewer(session, _FailingRig(), exit_when_done=True, window=window)
    assert Session.open(session.path).state == "awaiting_response"


def test_closing_the_window_returns_once_the_run_ends(
        qtbot: QtBot, new_session: Callable[[int], Session], truth: RigModel, make_rig: MakeRig,
        ) -> None:
    session = new_session(1)
    window = SessionWindow()
    qtbot.addWidget(window)
    # The user closes the window as soon as the first iteration shows: the run still ends.
    window.iteration_list.model().rowsInserted.connect(window.close)
    result = run_with_viewer(session, make_rig(truth), exit_when_done=False,
                             window=window)
    assert result.stopped
    assert Session.open(session.path).state in ("converged", "stopped")
