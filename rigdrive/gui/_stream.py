"""The live view of a CAN stream: setpoints against feedback, and the rig's buffer level.

The view listens on the bus like a bus analyser: a second handle on the stream's bus
(:class:`BusMonitor`) sees the setpoint frames the host sends and the status and feedback
frames the rig sends, decodes them with the DBC's codecs and hands them, batched, to the
window through a Qt signal. The stream itself (:meth:`rigdrive.can.CanRig.play`) runs
unchanged in a worker thread, so what is shown is what went over the wire.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field

import can
import numpy as np
import numpy.typing as npt
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from drivefiles import TimeHistory
from rig_models import WHEELS
from rigdrive.can import CanRig, FrameCodec, open_bus
from rigdrive.gui._app import DEFAULT_SIZE, application, run_in_window

FloatArray = npt.NDArray[np.float64]

#: Smallest wall-time gap between two updates of the window, s (the eye needs no more).
_UPDATE_PERIOD = 0.05


@dataclass
class StreamTrace:
    """Everything decoded from the bus so far (all arrays in stream order).

    Attributes
    ----------
    setpoint_index, setpoint
        Per wheel: the plan's sample index (ramp-in included) and the setpoint in m.
    feedback_index, feedback
        Per wheel: the sample index and the pan position the rig reported, m.
    status_time, buffer_fill
        Time of each status frame since the first, s, and the rig's buffer fill, samples.
    """

    setpoint_index: dict[str, FloatArray] = field(default_factory=dict)
    setpoint: dict[str, FloatArray] = field(default_factory=dict)
    feedback_index: dict[str, FloatArray] = field(default_factory=dict)
    feedback: dict[str, FloatArray] = field(default_factory=dict)
    status_time: FloatArray = field(default_factory=lambda: np.empty(0))
    buffer_fill: FloatArray = field(default_factory=lambda: np.empty(0))


class _Unwrapper:
    """Counts that wrap at ``bits`` bits, made monotonic across batches."""

    def __init__(self, bits: int) -> None:
        self.modulus = 1 << bits
        self.last: int | None = None

    def __call__(self, raw: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        if raw.size == 0:
            return raw
        start = int(raw[0]) if self.last is None else self.last
        steps = np.diff(raw, prepend=start % self.modulus) % self.modulus
        unwrapped: npt.NDArray[np.int64] = start + np.cumsum(steps)
        self.last = int(unwrapped[-1])
        return unwrapped


class StreamDecoder(QtCore.QObject):
    """A python-can listener that decodes the stream's frames and emits them in batches.

    Frames are only queued by :meth:`on_frame` (called from the bus monitor's thread) and
    decoded in bulk with the vectorised codecs at most every 50 ms (:meth:`flush`), so the
    monitor keeps up with a full bus.

    Parameters
    ----------
    setpoint_messages, feedback_messages
        DBC message names of the stream's profile.
    """

    #: A :class:`StreamTrace` with the frames decoded since the last emission.
    decoded = QtCore.Signal(object)

    def __init__(self, setpoint_messages: tuple[str, ...],
                 feedback_messages: tuple[str, ...]) -> None:
        super().__init__()
        self._setpoints = {c.frame_id: c for c in map(FrameCodec, setpoint_messages)}
        self._feedback = {c.frame_id: c for c in map(FrameCodec, feedback_messages)}
        self._status = FrameCodec("Status")
        self._pending: dict[int, list[bytes]] = defaultdict(list)
        self._status_stamps: list[float] = []
        self._unwrap = {fid: _Unwrapper(20 if fid in self._setpoints else 16)
                        for fid in (*self._setpoints, *self._feedback)}
        self._first_status: float | None = None
        self._last_flush = time.monotonic()
        self._lock = threading.Lock()

    def on_frame(self, message: can.Message) -> None:
        """Queue one frame; flush when the update period has passed.

        Parameters
        ----------
        message
            A frame seen on the bus.
        """
        frame_id = message.arbitration_id
        if frame_id in self._setpoints or frame_id in self._feedback or \
                frame_id == self._status.frame_id:
            with self._lock:
                self._pending[frame_id].append(bytes(message.data))
                if frame_id == self._status.frame_id:
                    self._status_stamps.append(message.timestamp)
        if time.monotonic() - self._last_flush >= _UPDATE_PERIOD:
            self.flush()

    def flush(self) -> None:
        """Decode what is queued and emit it (nothing is emitted when nothing is queued)."""
        with self._lock:
            pending, self._pending = self._pending, defaultdict(list)
            stamps, self._status_stamps = self._status_stamps, []
            self._last_flush = time.monotonic()
        if not pending:
            return
        trace = StreamTrace()
        for frame_id, frames in pending.items():
            if frame_id == self._status.frame_id:
                rows = self._rows(self._status, frames)
                if self._first_status is None:
                    self._first_status = stamps[0]
                trace.status_time = np.asarray(stamps) - self._first_status
                trace.buffer_fill = self._status.decode_rows(rows)["BufferFill"].astype(float)
                continue
            setpoint = frame_id in self._setpoints
            codec = self._setpoints[frame_id] if setpoint else self._feedback[frame_id]
            raw = codec.decode_rows(self._rows(codec, frames))
            index = self._unwrap[frame_id](raw["Sequence" if setpoint else "SampleIndex"])
            prefix = "Position" if setpoint else "Pan"
            for wheel in WHEELS:
                name = f"{prefix}_{wheel}"
                if name in raw:
                    target_index = trace.setpoint_index if setpoint else trace.feedback_index
                    target_values = trace.setpoint if setpoint else trace.feedback
                    target_index[wheel] = index.astype(float)
                    target_values[wheel] = codec.physical(name, raw[name])
        self.decoded.emit(trace)

    @staticmethod
    def _rows(codec: FrameCodec, frames: list[bytes]) -> npt.NDArray[np.uint8]:
        return np.frombuffer(b"".join(frames), dtype=np.uint8).reshape(-1, codec.length)


class _Listener(can.Listener):
    def __init__(self, decoder: StreamDecoder) -> None:
        self.decoder = decoder

    def on_message_received(self, msg: can.Message) -> None:
        self.decoder.on_frame(msg)


class StreamWindow(QtWidgets.QMainWindow):
    """Per wheel, the setpoints sent against the pan position fed back; below, the buffer.

    Parameters
    ----------
    rig
        The CAN rig streamed to (stroke, sample rate, buffer marks).
    drive
        The drive being streamed (for the title and the progress line).
    """

    #: Emitted when the user closes the window.
    closed = QtCore.Signal()

    def __init__(self, rig: CanRig, drive: TimeHistory) -> None:
        super().__init__()
        self.setWindowTitle(f"rigdrive stream: {rig.interface}:{rig.channel}")
        self.fs = float(rig.model.rig.sample_rate)
        self.drive_samples = drive.n_samples
        self.trace = StreamTrace(
            {w: np.empty(0) for w in WHEELS}, {w: np.empty(0) for w in WHEELS},
            {w: np.empty(0) for w in WHEELS}, {w: np.empty(0) for w in WHEELS})
        self.status = QtWidgets.QLabel("waiting for the rig")
        self.outcome = QtWidgets.QLabel()
        self.outcome.setStyleSheet("QLabel { font-weight: bold; }")
        self.setpoint_curves: dict[str, pg.PlotDataItem] = {}
        self.feedback_curves: dict[str, pg.PlotDataItem] = {}
        central = QtWidgets.QWidget()
        layout = QtWidgets.QVBoxLayout(central)
        layout.addWidget(self.status)
        layout.addWidget(self.outcome)
        stroke_pen = pg.mkPen((214, 39, 40), style=QtCore.Qt.PenStyle.DashLine)
        first: pg.PlotWidget | None = None
        for wheel in WHEELS:
            plot = pg.PlotWidget()
            plot.setLabel("left", wheel, units="m")
            plot.showGrid(x=True, y=True, alpha=0.25)
            plot.getPlotItem().setDownsampling(auto=True, mode="peak")
            plot.getPlotItem().setClipToView(True)
            plot.addLegend(offset=(-10, 10))
            if first is None:
                first = plot
            else:
                plot.setXLink(first)
            self.setpoint_curves[wheel] = plot.plot(pen=pg.mkPen((60, 60, 60)), name="setpoint")
            self.feedback_curves[wheel] = plot.plot(pen=pg.mkPen((214, 39, 40)),
                                                    name="feedback")
            for level in (-rig.model.rig.stroke, rig.model.rig.stroke):
                plot.addItem(pg.InfiniteLine(level, angle=0, pen=stroke_pen, movable=False))
            layout.addWidget(plot, 2)
        assert first is not None
        first.getPlotItem().setTitle("setpoints sent and pan positions fed back")
        self.setpoint_plot = first
        self.buffer_plot = pg.PlotWidget()
        self.buffer_plot.setLabel("left", "buffer (samples)")
        self.buffer_plot.setLabel("bottom", "time since the first status (s)")
        self.buffer_plot.showGrid(x=True, y=True, alpha=0.25)
        self.buffer_curve = self.buffer_plot.plot(pen=pg.mkPen((31, 119, 180)), stepMode=None)
        mark_pen = pg.mkPen((120, 120, 120), style=QtCore.Qt.PenStyle.DotLine)
        for level in (rig.settings.low_mark, rig.settings.high_mark):
            self.buffer_plot.addItem(pg.InfiniteLine(level, angle=0, pen=mark_pen,
                                                     movable=False))
        layout.addWidget(self.buffer_plot, 2)
        self.setCentralWidget(central)

    def add_frames(self, batch: StreamTrace) -> None:
        """Append a decoded batch and redraw (the slot of :attr:`StreamDecoder.decoded`).

        Parameters
        ----------
        batch
            Setpoints, feedback and buffer levels decoded since the last batch.
        """
        trace = self.trace
        for wheel in batch.setpoint:
            trace.setpoint_index[wheel] = np.concatenate((trace.setpoint_index[wheel],
                                                          batch.setpoint_index[wheel]))
            trace.setpoint[wheel] = np.concatenate((trace.setpoint[wheel],
                                                    batch.setpoint[wheel]))
            self.setpoint_curves[wheel].setData(trace.setpoint_index[wheel] / self.fs,
                                                trace.setpoint[wheel])
        for wheel in batch.feedback:
            trace.feedback_index[wheel] = np.concatenate((trace.feedback_index[wheel],
                                                          batch.feedback_index[wheel]))
            trace.feedback[wheel] = np.concatenate((trace.feedback[wheel],
                                                    batch.feedback[wheel]))
            self.feedback_curves[wheel].setData(trace.feedback_index[wheel] / self.fs,
                                                trace.feedback[wheel])
        if batch.buffer_fill.size:
            trace.status_time = np.concatenate((trace.status_time, batch.status_time))
            trace.buffer_fill = np.concatenate((trace.buffer_fill, batch.buffer_fill))
            self.buffer_curve.setData(trace.status_time, trace.buffer_fill)
            sent = max((int(a[-1]) + 1 for a in trace.setpoint_index.values() if a.size),
                       default=0)
            self.status.setText(
                f"buffer {int(trace.buffer_fill[-1])} samples; setpoints sent {sent}; "
                f"drive {self.drive_samples} samples ({self.drive_samples / self.fs:g} s)")

    def show_outcome(self, text: str) -> None:
        """Show the stream's outcome below the live status line.

        Parameters
        ----------
        text
            What the stream ended with.
        """
        self.outcome.setText(text)

    def closeEvent(self, event: QtGui.QCloseEvent) -> None:
        """Tell the caller that the user closed the window."""
        self.closed.emit()
        super().closeEvent(event)


class _StreamWorker(QtCore.QThread):
    played = QtCore.Signal(object)
    failed = QtCore.Signal(object)

    def __init__(self, rig: CanRig, drive: TimeHistory) -> None:
        super().__init__()
        self.rig = rig
        self.drive = drive

    def run(self) -> None:
        """The thread's body (QThread's entry point)."""
        try:
            response = self.rig.play(self.drive)
        # Anything that ends the run is handed to the GUI thread and re-raised there.
        except BaseException as error:
            self.failed.emit(error)
            return
        self.played.emit(response)


class BusMonitor:
    """A second, listen-only handle on the stream's bus that feeds a :class:`StreamDecoder`.

    Parameters
    ----------
    rig
        Its bus settings (interface, channel, bit rate, FD) are the monitor's.
    decoder
        Receives every frame.
    """

    def __init__(self, rig: CanRig, decoder: StreamDecoder) -> None:
        self.bus = open_bus(rig.interface, rig.channel, bitrate=rig.bitrate, fd=rig.fd)
        self.decoder = decoder
        self._notifier = can.Notifier(self.bus, [_Listener(decoder)], timeout=0.01)

    def close(self) -> None:
        """Stop listening, decode what is still queued on the bus, and shut the handle."""
        self._notifier.stop()
        while (message := self.bus.recv(timeout=0.0)) is not None:
            self.decoder.on_frame(message)
        self.decoder.flush()
        self.bus.shutdown()


def stream_with_viewer(rig: CanRig, drive: TimeHistory, *,
                       exit_when_done: bool | None = None,
                       window: StreamWindow | None = None) -> TimeHistory:
    """Stream ``drive`` with ``rig`` and show setpoints, feedback and buffer level live.

    The stream runs in a worker thread; the frames reach the window through Qt signals.
    When the stream ends the window stays open until the user closes it (closing it earlier
    does not abort the stream: Ctrl-C in the terminal does, with the safe ramp-out).

    Parameters
    ----------
    rig
        The CAN rig; its bus must accept a second handle (``virtual`` and ``socketcan`` do).
    drive
        The drive to stream.
    exit_when_done
        Return as soon as the stream ends, without waiting for the user (tests, scripts;
        the window is closed). None: only where no user can see the window (Qt's
        ``offscreen`` platform), so ``--view`` under ``QT_QPA_PLATFORM=offscreen`` returns.
    window
        Show the stream in this window instead of a new one.

    Returns
    -------
    TimeHistory
        The recorded response, as :meth:`rigdrive.can.CanRig.play` returns it.

    Raises
    ------
    RigError, DriveLimitError, InputError
        As :meth:`rigdrive.can.CanRig.play`, re-raised once the worker has stopped; RigError
        also if the bus cannot be opened a second time for the monitor.
    """
    app = application()
    if exit_when_done is None:
        exit_when_done = app.platformName() == "offscreen"
    view = window if window is not None else StreamWindow(rig, drive)
    if not view.isVisible():
        view.resize(*DEFAULT_SIZE)
        view.show()
    profile = rig.settings.profile
    decoder = StreamDecoder(profile.setpoint_messages, profile.feedback_messages)
    queued = QtCore.Qt.ConnectionType.QueuedConnection
    decoder.decoded.connect(view.add_frames, queued)
    monitor = BusMonitor(rig, decoder)
    worker = _StreamWorker(rig, drive)

    def on_end(kind: str, value: object) -> None:
        monitor.close()
        result = rig.last_result
        if kind == "error":
            view.show_outcome(f"stream failed: {value}")
        elif result is not None:
            view.show_outcome(f"streamed {result.samples_sent} samples in {result.frames_sent} "
                              f"frames; underruns {result.underruns}, smallest buffer fill "
                              f"{result.min_buffer_fill}")

    response = run_in_window(view, worker, worker.played, worker.failed, exit_when_done,
                             on_end)
    assert isinstance(response, TimeHistory)
    return response
