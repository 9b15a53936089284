"""The rigdrive GUI (pyqtgraph on PySide6): a viewer of sessions, live runs and CAN streams.

Importing this package imports Qt; nothing outside it (and the ``view``/``report`` commands'
bodies) does, so ``rigdrive --help`` and ``import rigdrive.session`` stay Qt-free.

* :class:`SessionWindow` -- a window on a session folder; :func:`open_viewer` opens one from
  the command line, or renders it to a PNG.
* :func:`run_with_viewer` -- :meth:`rigdrive.session.Session.run` in a worker thread with a
  window that follows each iteration through Qt signals.
* :func:`stream_with_viewer` -- a CAN stream with setpoints, feedback and buffer level live.
"""

from __future__ import annotations

import os
from pathlib import Path

from rigdrive.gui._app import DEFAULT_SIZE, application, save_screenshot
from rigdrive.gui._live import IterationWorker, run_with_viewer
from rigdrive.gui._session_window import IterationSnapshot, SessionWindow
from rigdrive.gui._stream import (
    BusMonitor,
    StreamDecoder,
    StreamTrace,
    StreamWindow,
    stream_with_viewer,
)
from rigdrive.session import Session


def open_viewer(session: Session, *, screenshot: str | os.PathLike[str] | None = None,
                size: tuple[int, int] = DEFAULT_SIZE) -> Path | None:
    """Show ``session`` in a window until the user closes it, or render it to a PNG.

    Parameters
    ----------
    session
        An opened session.
    screenshot
        Write the window to this PNG instead of showing it, and return at once.
    size
        Window size in pixels.

    Returns
    -------
    Path or None
        The screenshot written, if one was asked for.
    """
    app = application()
    window = SessionWindow()
    window.show_session(session)
    window.resize(*size)
    if screenshot is not None:
        written = save_screenshot(window, screenshot, size)
        window.close()
        return written
    window.show()
    app.exec()
    return None


__all__ = [
    "DEFAULT_SIZE", "BusMonitor", "IterationSnapshot", "IterationWorker", "SessionWindow",
    "StreamDecoder", "StreamTrace", "StreamWindow", "application", "open_viewer",
    "run_with_viewer", "save_screenshot", "stream_with_viewer",
]
