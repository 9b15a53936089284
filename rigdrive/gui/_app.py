"""The Qt application the windows share, and the screenshot helper."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from rigdrive.errors import InputError

#: The window size of screenshots and of the viewer when it opens, pixels.
DEFAULT_SIZE: tuple[int, int] = (1600, 1000)


def application() -> QtWidgets.QApplication:
    """The running QApplication, created (with rigdrive's plot style) if there is none.

    Returns
    -------
    PySide6.QtWidgets.QApplication
        The one application of the process (pytest-qt's ``qapp`` in tests).
    """
    existing = QtWidgets.QApplication.instance()
    # White plots with dark axes read like the report and print well.
    pg.setConfigOptions(background="w", foreground="k", antialias=False)
    if isinstance(existing, QtWidgets.QApplication):
        return existing
    return QtWidgets.QApplication(["rigdrive"])


def save_screenshot(widget: QtWidgets.QWidget, path: str | os.PathLike[str],
                    size: tuple[int, int] = DEFAULT_SIZE) -> Path:
    """Render ``widget`` at ``size`` and save it as a PNG (works offscreen).

    Parameters
    ----------
    widget
        The window to render; it is resized and shown if hidden.
    path
        The PNG file.
    size
        Width and height in pixels.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If Qt cannot write the image (folder missing, not writable, unknown extension).
    """
    app = application()
    widget.resize(*size)
    if not widget.isVisible():
        widget.show()
    # Two rounds: layouts settle on the first, plots repaint at their final size on the second.
    for _ in range(2):
        app.processEvents()
    target = Path(path)
    if not widget.grab().save(str(target)):
        raise InputError(f"cannot write the screenshot {target} (folder missing, not "
                         "writable, or not an image extension such as .png)")
    return target


def run_in_window(view: Any, worker: QtCore.QThread, done: Any, failed: Any,
                  exit_when_done: bool, on_end: Callable[[str, object], None]) -> object:
    """Run ``worker`` while ``view`` shows it, and return what its ``done`` signal carried.

    Results reach the GUI thread through the signals ``done`` and ``failed`` (queued).
    ``on_end(kind, value)`` runs in the GUI thread when the worker ends (``kind`` is
    ``"result"`` or ``"error"``). The call returns when the worker has ended and either
    ``exit_when_done`` is set (the window is then closed) or the user closed the window.

    Raises
    ------
    Exception
        What the worker's ``failed`` signal carried, re-raised here.
    """
    loop = QtCore.QEventLoop()
    outcome: dict[str, object] = {}
    user_closed = [False]

    def ended(kind: str, value: object) -> None:
        outcome[kind] = value
        on_end(kind, value)
        if exit_when_done or user_closed[0]:
            loop.quit()

    def closed() -> None:
        user_closed[0] = True
        if outcome:
            loop.quit()

    queued = QtCore.Qt.ConnectionType.QueuedConnection
    done.connect(lambda value: ended("result", value), queued)
    failed.connect(lambda error: ended("error", error), queued)
    view.closed.connect(closed)
    worker.start()
    try:
        loop.exec()
    finally:
        worker.wait()
        view.closed.disconnect(closed)
    # What the worker posted just before the loop stopped: deliver it.
    application().processEvents()
    if exit_when_done:
        view.close()
    if "error" in outcome:
        error = outcome["error"]
        assert isinstance(error, BaseException)
        raise error
    return outcome["result"]
