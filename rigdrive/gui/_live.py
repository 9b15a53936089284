"""Live runs: the session iterates in a worker thread, the window follows through signals."""

from __future__ import annotations

from collections.abc import Callable

from PySide6 import QtCore

from rigdrive.gui._app import DEFAULT_SIZE, application, run_in_window
from rigdrive.gui._session_window import IterationSnapshot, SessionWindow
from rigdrive.iteration import StepResult
from rigdrive.rigs import RigBackend
from rigdrive.session import IterationEntry, Session

StepCallback = Callable[[IterationEntry, StepResult], None]


class IterationWorker(QtCore.QThread):
    """Runs :meth:`Session.run` in its own thread and reports each step by a signal.

    The session belongs to this thread while it runs: nothing else may touch it until the
    thread has finished. Each step's data travels to the GUI thread in the signal's
    :class:`IterationSnapshot` (read here, in the worker).

    Parameters
    ----------
    session, rig
        What to run.
    on_step
        Called in the worker thread after each step, before the signal.
    """

    #: An :class:`IterationSnapshot` after each iteration.
    iteration_measured = QtCore.Signal(object)
    #: The final :class:`StepResult`.
    run_finished = QtCore.Signal(object)
    #: The exception that ended the run.
    run_failed = QtCore.Signal(object)

    def __init__(self, session: Session, rig: RigBackend,
                 on_step: StepCallback | None = None) -> None:
        super().__init__()
        self.session = session
        self.rig = rig
        self.on_step = on_step

    def run(self) -> None:
        """The thread's body (QThread's entry point)."""
        try:
            result = self.session.run(self.rig, on_step=self._step)
        # Anything that ends the run is handed to the GUI thread and re-raised there.
        except BaseException as error:
            self.run_failed.emit(error)
            return
        self.run_finished.emit(result)

    def _step(self, entry: IterationEntry, result: StepResult) -> None:
        if self.on_step is not None:
            self.on_step(entry, result)
        session = self.session
        histories = {entry.iteration: (session.drive(entry.iteration),
                                       session.response(entry.iteration))}
        if result.next_drive is not None:
            histories[entry.iteration + 1] = (result.next_drive, None)
        self.iteration_measured.emit(IterationSnapshot(
            tuple(session.entries), session.state, session.verdict, session.best_iteration,
            histories))


def run_with_viewer(session: Session, rig: RigBackend, on_step: StepCallback | None = None,
                    *, exit_when_done: bool | None = None,
                    window: SessionWindow | None = None) -> StepResult:
    """Run ``session`` on ``rig`` with a window that refreshes after every iteration.

    The loop runs in a worker thread (:class:`IterationWorker`); the window is updated in the
    GUI thread from the worker's signals only. When the run ends the window stays open until
    the user closes it, then the function returns; closing the window earlier does not stop
    the run (the session must not be left half-stepped), the function then returns when the
    run ends.

    Parameters
    ----------
    session
        An opened session awaiting a response.
    rig
        The rig backend to play the drives on.
    on_step
        Called after each step with the iteration's entry and the loop's decision, in the
        worker thread (e.g. a progress bar).
    exit_when_done
        Return as soon as the run ends, without waiting for the user (tests, scripts;
        the window is closed). None: only where no user can see the window (Qt's
        ``offscreen`` platform), so ``--view`` under ``QT_QPA_PLATFORM=offscreen`` returns.
    window
        Show the run in this window instead of a new one.

    Returns
    -------
    StepResult
        The decision after the last iteration.

    Raises
    ------
    Exception
        Whatever ended the run (e.g. :class:`~rigdrive.errors.DriveLimitError`), re-raised
        here once the worker has stopped.
    """
    app = application()
    if exit_when_done is None:
        exit_when_done = app.platformName() == "offscreen"
    view = window if window is not None else SessionWindow()
    view.show_session(session)
    if not view.isVisible():
        view.resize(*DEFAULT_SIZE)
        view.show()
    worker = IterationWorker(session, rig, on_step)
    worker.iteration_measured.connect(view.add_iteration,
                                      QtCore.Qt.ConnectionType.QueuedConnection)

    def on_end(kind: str, value: object) -> None:
        if kind == "error":
            view.show_message(f"The run stopped: {value}")

    result = run_in_window(view, worker, worker.run_finished, worker.run_failed,
                           exit_when_done, on_end)
    assert isinstance(result, StepResult)
    return result
