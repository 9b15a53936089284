"""The Qt application the windows share, and the screenshot helper."""

from __future__ import annotations

import os
from pathlib import Path

import pyqtgraph as pg
from PySide6 import QtWidgets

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
