"""The session viewer: target against response, drive and limits, convergence, PSD, damage."""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

import drivefiles
from drivefiles import DriveFileError, TimeHistory
from rig_models import CONTROL_CHANNELS
from rigdrive.errors import InputError, SessionError
from rigdrive.iteration import IterationSettings
from rigdrive.metrics import psd
from rigdrive.report import convergence, drive_channel
from rigdrive.session import IterationEntry, Session

#: Iterations whose drive and response are kept in memory (an hour at 1024 Hz is ~0.5 GB each).
_CACHED_ITERATIONS = 3

_TARGET_PEN = pg.mkPen((60, 60, 60), width=1)
_RESPONSE_PEN = pg.mkPen((214, 39, 40), width=1)
_DRIVE_PEN = pg.mkPen((31, 119, 180), width=1)
_LIMIT_PEN = pg.mkPen((214, 39, 40), width=1, style=QtCore.Qt.PenStyle.DashLine)
_MARK_PEN = pg.mkPen((120, 120, 120), width=1, style=QtCore.Qt.PenStyle.DotLine)
_PASS_BRUSH = pg.mkBrush(44, 160, 44)
_FAIL_BRUSH = pg.mkBrush(214, 39, 40)
_INFO_BRUSH = pg.mkBrush(150, 150, 150)


def _channel_colour(row: int) -> QtGui.QColor:
    colour: QtGui.QColor = pg.intColor(row, hues=8, values=1, maxValue=200)
    return colour


@dataclass(frozen=True)
class IterationSnapshot:
    """What a running session hands the window after an iteration (through a Qt signal).

    Attributes
    ----------
    entries
        Every iteration so far (the measured one and the next, awaiting its response).
    state, verdict, best_iteration
        The session's state after the step.
    histories
        ``{iteration: (drive, response or None)}`` already read, so the window need not.
    """

    entries: tuple[IterationEntry, ...]
    state: str
    verdict: str | None
    best_iteration: int | None
    histories: dict[int, tuple[TimeHistory, TimeHistory | None]]


class SessionWindow(QtWidgets.QMainWindow):
    """A window on one session.

    Left: the channel and iteration lists and what the session is. Right: target against
    response of the selected channel and iteration with the drive below it (stroke limits as
    horizontal lines, x axes linked; zoom and pan with the mouse), then the PSD overlay, the
    RMS error and damage ratio of every channel against iteration (acceptance band drawn) and
    the damage-ratio bars of the selected iteration.

    Parameters
    ----------
    folder
        Open this session folder at once (see :meth:`open_folder`).
    """

    #: Emitted when the user closes the window.
    closed = QtCore.Signal()

    def __init__(self, folder: str | os.PathLike[str] | None = None) -> None:
        super().__init__()
        self.setWindowTitle("rigdrive viewer")
        self.folder: Path | None = None
        self.entries: list[IterationEntry] = []
        self.settings: IterationSettings | None = None
        self.stroke = 0.0
        self.state = ""
        self.verdict: str | None = None
        self.best_iteration: int | None = None
        self.target: TimeHistory | None = None
        self._histories: OrderedDict[int, tuple[TimeHistory, TimeHistory | None]] = \
            OrderedDict()
        self._target_psd: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._build()
        if folder is not None:
            self.open_folder(folder)

    # -- layout ---------------------------------------------------------------------------------

    def _build(self) -> None:
        self.message = QtWidgets.QLabel()
        self.message.setWordWrap(True)
        self.message.setStyleSheet("QLabel { background: #f6d0d0; color: #600; padding: 8px;"
                                   " font-weight: bold; }")
        self.message.hide()
        self.info = QtWidgets.QLabel()
        self.info.setWordWrap(True)
        self.info.setTextFormat(QtCore.Qt.TextFormat.RichText)
        self.info.setAlignment(QtCore.Qt.AlignmentFlag.AlignTop)
        self.channel_list = QtWidgets.QListWidget()
        self.iteration_list = QtWidgets.QListWidget()
        self.channel_list.currentRowChanged.connect(self._selection_changed)
        self.iteration_list.currentRowChanged.connect(self._selection_changed)

        side = QtWidgets.QWidget()
        side_layout = QtWidgets.QVBoxLayout(side)
        side_layout.addWidget(QtWidgets.QLabel("<b>Channels</b>"))
        side_layout.addWidget(self.channel_list, 3)
        side_layout.addWidget(QtWidgets.QLabel("<b>Iterations</b>"))
        side_layout.addWidget(self.iteration_list, 2)
        side_layout.addWidget(self.info, 2)
        side.setMinimumWidth(240)
        side.setMaximumWidth(340)

        self.time_plot = self._plot("time (s)", "acceleration (m/s²)")
        self.drive_plot = self._plot("time (s)", "drive")
        self.drive_plot.setXLink(self.time_plot)
        for plot in (self.time_plot, self.drive_plot):
            item = plot.getPlotItem()
            item.setDownsampling(auto=True, mode="peak")
            item.setClipToView(True)
        self.time_plot.addLegend(offset=(-10, 10))
        self.target_curve = self.time_plot.plot(pen=_TARGET_PEN, name="target")
        self.response_curve = self.time_plot.plot(pen=_RESPONSE_PEN, name="response")
        self.drive_plot.addLegend(offset=(-10, 10))
        self.drive_curve = self.drive_plot.plot(pen=_DRIVE_PEN, name="drive")
        self.stroke_lines = [pg.InfiniteLine(angle=0, pen=_LIMIT_PEN, movable=False)
                             for _ in range(2)]
        for line in self.stroke_lines:
            self.drive_plot.addItem(line)

        self.psd_plot = self._plot("frequency (Hz)", "PSD ((m/s²)²/Hz)")
        self.psd_plot.setLogMode(x=True, y=True)
        self.psd_plot.addLegend(offset=(-10, 10))
        self.psd_target_curve = self.psd_plot.plot(pen=_TARGET_PEN, name="target")
        self.psd_response_curve = self.psd_plot.plot(pen=_RESPONSE_PEN, name="response")

        self.rms_plot = self._plot("iteration", "RMS error (%)")
        self.rms_plot.setLogMode(y=True)
        self.rms_plot.setTitle("RMS error per channel")
        self.rms_plot.addLegend(offset=(-5, 5), labelTextSize="7pt", verSpacing=-8)
        self.tolerance_line = pg.InfiniteLine(angle=0, pen=_LIMIT_PEN, movable=False)
        self.rms_plot.addItem(self.tolerance_line)
        self.damage_plot = self._plot("iteration", "damage ratio")
        self.damage_plot.setTitle("damage ratio per channel")
        self.damage_band = pg.LinearRegionItem(orientation="horizontal", movable=False,
                                               brush=pg.mkBrush(44, 160, 44, 40))
        self.damage_plot.addItem(self.damage_band)
        self.rms_curves: dict[str, pg.PlotDataItem] = {}
        self.damage_curves: dict[str, pg.PlotDataItem] = {}
        self.iteration_marks = [pg.InfiniteLine(angle=90, pen=_MARK_PEN, movable=False)
                                for _ in range(2)]
        self.rms_plot.addItem(self.iteration_marks[0])
        self.damage_plot.addItem(self.iteration_marks[1])

        self.bars_plot = self._plot("", "damage ratio")
        self.damage_bars = pg.BarGraphItem(x=[], height=[], width=0.6)
        self.bars_plot.addItem(self.damage_bars)
        self.bar_band_lines = [pg.InfiniteLine(angle=0, pen=_LIMIT_PEN, movable=False)
                               for _ in range(2)]
        for line in self.bar_band_lines:
            self.bars_plot.addItem(line)
        self.bars_plot.getPlotItem().setMouseEnabled(x=False, y=True)

        time_split = QtWidgets.QSplitter(QtCore.Qt.Orientation.Vertical)
        time_split.addWidget(self.time_plot)
        time_split.addWidget(self.drive_plot)
        time_split.setSizes([600, 400])
        lower = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        for plot in (self.psd_plot, self.rms_plot, self.damage_plot, self.bars_plot):
            lower.addWidget(plot)
        right = QtWidgets.QSplitter(QtCore.Qt.Orientation.Vertical)
        right.addWidget(time_split)
        right.addWidget(lower)
        right.setSizes([620, 380])
        main = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        main.addWidget(side)
        main.addWidget(right)
        main.setSizes([280, 1320])
        central = QtWidgets.QWidget()
        layout = QtWidgets.QVBoxLayout(central)
        layout.setContentsMargins(4, 4, 4, 4)
        layout.addWidget(self.message)
        layout.addWidget(main, 1)
        self.setCentralWidget(central)
        reload_action = QtGui.QAction("Reload", self)
        reload_action.setShortcut(QtGui.QKeySequence.StandardKey.Refresh)
        reload_action.triggered.connect(self.reload)
        self.addAction(reload_action)

    @staticmethod
    def _plot(x_label: str, y_label: str) -> pg.PlotWidget:
        plot = pg.PlotWidget()
        plot.setLabel("bottom", x_label)
        plot.setLabel("left", y_label)
        plot.showGrid(x=True, y=True, alpha=0.25)
        return plot

    # -- opening --------------------------------------------------------------------------------

    def open_folder(self, folder: str | os.PathLike[str]) -> bool:
        """Open a session folder; a damaged or unfinished one shows why in the window.

        Parameters
        ----------
        folder
            The session folder.

        Returns
        -------
        bool
            Whether the session opened (False: :attr:`message` says why).
        """
        self.folder = Path(folder)
        self.setWindowTitle(f"rigdrive viewer: {self.folder}")
        try:
            session = Session.open(self.folder)
            self.show_session(session)
        except (SessionError, DriveFileError, OSError) as error:
            self._clear()
            self.show_message(f"Cannot show the session: {error}")
            return False
        return True

    def reload(self) -> None:
        """Open the current folder again (picks up iterations another process wrote)."""
        if self.folder is not None:
            self.open_folder(self.folder)

    def show_message(self, text: str) -> None:
        """Show ``text`` in the banner above the plots.

        Parameters
        ----------
        text
            The message.
        """
        self.message.setText(text)
        self.message.show()

    def show_session(self, session: Session) -> None:
        """Show an opened session (reads its target; drives and responses on demand).

        Parameters
        ----------
        session
            The session; it is not kept (a running session belongs to its worker thread).
        """
        self.folder = session.path
        self.setWindowTitle(f"rigdrive viewer: {session.path}")
        self.message.hide()
        self.settings = session.settings
        self.stroke = session.model.rig.stroke
        self.target = session.target()
        self._histories.clear()
        self._target_psd.clear()
        self._set_state(session.entries, session.state, session.verdict,
                        session.best_iteration)
        self._fill_channels(self.target.names)
        self._configure_limits()
        self._fill_iterations(select=self.default_iteration())

    def add_iteration(self, snapshot: IterationSnapshot) -> None:
        """Take in a step of a running session (the slot of the live worker's signal).

        The selection follows the newest measured iteration if it was on the newest before.

        Parameters
        ----------
        snapshot
            The session after the step: its iterations, state and the histories already read.
        """
        follow = self.selected_iteration is None or \
            self.selected_iteration >= self._latest_measured()
        self._set_state(list(snapshot.entries), snapshot.state, snapshot.verdict,
                        snapshot.best_iteration)
        for iteration, pair in snapshot.histories.items():
            self._remember(iteration, pair)
        self._fill_iterations(select=self._latest_measured() if follow else
                              self.selected_iteration)

    def _set_state(self, entries: Sequence[IterationEntry], state: str, verdict: str | None,
                   best: int | None) -> None:
        self.entries = list(entries)
        self.state = state
        self.verdict = verdict
        self.best_iteration = best
        settings = self.settings
        assert settings is not None
        if verdict:
            verdict_text = verdict
        elif state == "awaiting_identification" or not self.entries:
            verdict_text = "awaiting the identification run's response"
        else:
            verdict_text = f"awaiting the response of iteration {self.entries[-1].iteration}"
        self.info.setText(
            f"<b>{state.replace('_', ' ')}</b><br>{verdict_text}<br><br>"
            f"best iteration: {best if best is not None else '-'}<br>"
            f"method: {settings.method}<br>"
            f"RMS tolerance: {100 * settings.rms_tolerance:g} %<br>"
            f"damage band: {settings.damage_band[0]:g} to {settings.damage_band[1]:g}<br>"
            f"control band: {settings.band[0]:g} to {settings.band[1]:g} Hz<br>"
            f"stroke: ± {1e3 * self.stroke:g} mm")
        self._update_convergence()

    def _clear(self) -> None:
        self.entries = []
        self.target = None
        self._histories.clear()
        self._target_psd.clear()
        self.channel_list.clear()
        self.iteration_list.clear()
        self.info.clear()
        for curve in (self.target_curve, self.response_curve, self.drive_curve,
                      self.psd_target_curve, self.psd_response_curve):
            curve.setData([], [])
        for curve in (*self.rms_curves.values(), *self.damage_curves.values()):
            self.rms_plot.removeItem(curve)
            self.damage_plot.removeItem(curve)
        self.rms_curves.clear()
        self.damage_curves.clear()
        self.damage_bars.setOpts(x=[], height=[])

    def _fill_channels(self, names: Sequence[str]) -> None:
        previous = self.selected_channel
        self.channel_list.blockSignals(True)
        self.channel_list.clear()
        self.channel_list.addItems(list(names))
        row = list(names).index(previous) if previous is not None and previous in names else 0
        self.channel_list.setCurrentRow(row)
        self.channel_list.blockSignals(False)

    def _fill_iterations(self, select: int | None) -> None:
        self.iteration_list.blockSignals(True)
        self.iteration_list.clear()
        for entry in self.entries:
            if entry.metrics:
                worst = max(entry.metrics[c]["rms_error"] for c in CONTROL_CHANNELS
                            if c in entry.metrics)
                text = f"{entry.iteration}: max RMS error {100 * worst:.2f} %"
            else:
                text = f"{entry.iteration}: awaiting response"
            if entry.iteration == self.best_iteration:
                text += "  (best)"
            self.iteration_list.addItem(text)
        if select is not None and self.entries:
            self.iteration_list.setCurrentRow(min(select, len(self.entries) - 1))
        self.iteration_list.blockSignals(False)
        self._selection_changed()

    def _configure_limits(self) -> None:
        settings = self.settings
        assert settings is not None
        for line, level in zip(self.stroke_lines, (-self.stroke, self.stroke), strict=True):
            line.setValue(level)
        # The RMS plot is in log mode: items there take log10 coordinates.
        self.tolerance_line.setValue(np.log10(100 * settings.rms_tolerance))
        low, high = settings.damage_band
        self.damage_band.setRegion((low, high))
        for line, level in zip(self.bar_band_lines, (low, high), strict=True):
            line.setValue(level)

    # -- selection ------------------------------------------------------------------------------

    @property
    def selected_channel(self) -> str | None:
        """The channel shown in the time and PSD plots."""
        item = self.channel_list.currentItem()
        return item.text() if item is not None else None

    @property
    def selected_iteration(self) -> int | None:
        """The iteration shown in the time, PSD and damage-bar plots."""
        row = self.iteration_list.currentRow()
        return self.entries[row].iteration if 0 <= row < len(self.entries) else None

    def select_channel(self, name: str) -> None:
        """Show channel ``name``.

        Parameters
        ----------
        name
            A channel of the session's target.

        Raises
        ------
        InputError
            If the session has no such channel.
        """
        names = [self.channel_list.item(i).text() for i in range(self.channel_list.count())]
        if name not in names:
            raise InputError(f"no channel {name!r} in the session; it has {', '.join(names)}")
        self.channel_list.setCurrentRow(names.index(name))

    def select_iteration(self, iteration: int) -> None:
        """Show iteration ``iteration``.

        Parameters
        ----------
        iteration
            Number of the iteration.

        Raises
        ------
        InputError
            If the session has no such iteration.
        """
        numbers = [e.iteration for e in self.entries]
        if iteration not in numbers:
            held = f"{numbers[0]} to {numbers[-1]}" if numbers else "none"
            raise InputError(f"no iteration {iteration} in the session; it has {held}")
        self.iteration_list.setCurrentRow(numbers.index(iteration))

    def default_iteration(self) -> int | None:
        """The best iteration if there is one, else the newest."""
        if self.best_iteration is not None:
            return self.best_iteration
        return self.entries[-1].iteration if self.entries else None

    def _latest_measured(self) -> int:
        measured = [e.iteration for e in self.entries if e.response]
        return measured[-1] if measured else 0

    def _selection_changed(self) -> None:
        channel = self.selected_channel
        iteration = self.selected_iteration
        if self.target is None or channel is None or iteration is None:
            return
        try:
            drive, response = self.histories(iteration)
        except (DriveFileError, OSError) as error:
            self.show_message(f"Cannot read iteration {iteration}: {error}")
            return
        self._show_time(channel, drive, response)
        self._show_psd(channel, response)
        self._show_bars(iteration)
        for curve_set in (self.rms_curves, self.damage_curves):
            for name, curve in curve_set.items():
                curve.setPen(pg.mkPen(curve.opts["pen"].color(),
                                      width=3 if name == channel else 1))
        for mark in self.iteration_marks:
            mark.setValue(iteration)

    def histories(self, iteration: int) -> tuple[TimeHistory, TimeHistory | None]:
        """The drive and the response (None if not measured) of an iteration.

        Parameters
        ----------
        iteration
            Number of the iteration.
        """
        if iteration in self._histories:
            self._histories.move_to_end(iteration)
            return self._histories[iteration]
        assert self.folder is not None
        entry = self.entries[iteration]
        drive = drivefiles.read(self.folder / entry.drive)
        response = drivefiles.read(self.folder / entry.response) if entry.response else None
        pair = (drive, response)
        self._remember(iteration, pair)
        return pair

    def _remember(self, iteration: int,
                  pair: tuple[TimeHistory, TimeHistory | None]) -> None:
        self._histories[iteration] = pair
        self._histories.move_to_end(iteration)
        while len(self._histories) > _CACHED_ITERATIONS:
            self._histories.popitem(last=False)

    # -- drawing --------------------------------------------------------------------------------

    def _show_time(self, channel: str, drive: TimeHistory, response: TimeHistory | None) -> None:
        target = self.target
        assert target is not None
        self.target_curve.setData(target.time, target.channel(channel))
        if response is not None and channel in response.names:
            self.response_curve.setData(response.time, response.channel(channel))
        else:
            self.response_curve.setData([], [])
        self.time_plot.setLabel("left", f"{channel} ({target.units[target.index(channel)]})")
        name = drive_channel(channel)
        self.drive_curve.setData(drive.time, drive.channel(name))
        self.drive_plot.setLabel("left", name, units="m")
        self.time_plot.setTitle(f"{channel}, iteration {self.selected_iteration}")

    def _show_psd(self, channel: str, response: TimeHistory | None) -> None:
        target = self.target
        assert target is not None and self.settings is not None
        if channel not in self._target_psd:
            self._target_psd[channel] = self._spectrum(target, channel)
        self.psd_target_curve.setData(*self._target_psd[channel])
        self.psd_plot.setTitle(f"PSD, {channel}")
        if response is not None and channel in response.names:
            self.psd_response_curve.setData(*self._spectrum(response, channel))
        else:
            self.psd_response_curve.setData([], [])

    def _spectrum(self, history: TimeHistory, channel: str) -> tuple[np.ndarray, np.ndarray]:
        """PSD up to twice the band's top; zero frequency and zero density dropped (log axes)."""
        assert self.settings is not None
        frequencies, density = psd(history, [channel])
        keep = (frequencies > 0) & (frequencies <= 2 * self.settings.band[1]) & (density[0] > 0)
        return frequencies[keep], density[0, keep]

    def _show_bars(self, iteration: int) -> None:
        entry = self.entries[iteration]
        metrics = entry.metrics or {}
        names = list(metrics)
        ratios = np.array([metrics[n]["damage_ratio"] for n in names])
        assert self.settings is not None
        low, high = self.settings.damage_band
        brushes = [(_PASS_BRUSH if low <= r <= high else _FAIL_BRUSH)
                   if n in CONTROL_CHANNELS else _INFO_BRUSH for n, r in zip(names, ratios,
                                                                             strict=True)]
        self.damage_bars.setOpts(x=np.arange(len(names)), height=ratios, width=0.6,
                                 brushes=brushes)
        self.bars_plot.getAxis("bottom").setTicks(
            [[(i, n.replace("acc_", "")) for i, n in enumerate(names)]])
        self.bars_plot.setTitle(f"damage ratios, iteration {iteration}"
                                if names else f"iteration {iteration}: no response yet")

    def _update_convergence(self) -> None:
        series = convergence(self.entries)
        for row, channel in enumerate(series.channels):
            if channel not in self.rms_curves:
                style = QtCore.Qt.PenStyle.SolidLine if channel in CONTROL_CHANNELS else \
                    QtCore.Qt.PenStyle.DashLine
                pen = pg.mkPen(_channel_colour(row), width=1, style=style)
                self.rms_curves[channel] = self.rms_plot.plot(
                    pen=pen, symbol="o", symbolSize=5, symbolBrush=pen.color(),
                    name=channel.replace("acc_", ""))
                self.damage_curves[channel] = self.damage_plot.plot(
                    pen=pen, symbol="o", symbolSize=5, symbolBrush=pen.color())
            iterations = series.iterations.astype(np.float64)
            self.rms_curves[channel].setData(iterations, 100 * series.rms_error[row])
            self.damage_curves[channel].setData(iterations, series.damage_ratio[row])

    # -- Qt -------------------------------------------------------------------------------------

    def closeEvent(self, event: QtGui.QCloseEvent) -> None:
        """Tell listeners (a live run) that the user closed the window."""
        self.closed.emit()
        super().closeEvent(event)
