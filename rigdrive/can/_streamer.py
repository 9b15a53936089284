"""The host side: stream a pre-encoded drive into the rig's buffer, safely."""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import can
import numpy as np
import numpy.typing as npt

from rig_models import DRIVE_CHANNELS, WHEELS
from rigdrive.can._protocol import (
    CLASSIC,
    MAX_POSITION,
    RESPONSE_SIGNALS,
    SAMPLE_INDEX_BITS,
    SEQUENCE_BITS,
    Fault,
    FrameCodec,
    Mode,
    Profile,
    RigState,
    cosine_ramp,
    unwrap,
)
from rigdrive.errors import DriveLimitError, InputError

if TYPE_CHECKING:
    from rig_models import RigModel

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

#: Faults that make the host abort (the rig reports them and ramps out itself where it can).
ABORT_FAULTS = Fault.UNDERRUN | Fault.HEARTBEAT_LOST | Fault.EXTERNAL | Fault.SETPOINT_LIMIT


def check_drive_limits(values: FloatArray, fs: float, model: RigModel,
                       names: tuple[str, ...] = DRIVE_CHANNELS) -> None:
    """Refuse a drive outside the rig's limits or the setpoint frames' range.

    The limits are those of every drive rigdrive makes (:func:`rigdrive.inverse.check_limits`:
    stroke, and velocity and acceleration of the pan motion).

    Parameters
    ----------
    values
        ``(4, n)`` drive in m.
    fs
        Sample rate, Hz.
    model
        Supplies the ``[rig]`` limits.
    names
        Channel names for the message.

    Raises
    ------
    DriveLimitError
        Naming every channel over a limit, the time and the value.
    """
    from drivefiles import TimeHistory
    from rigdrive.inverse import check_limits

    violations = check_limits(TimeHistory(values, fs, names, ("m",) * len(names)), model)
    if violations:
        raise DriveLimitError("drive refused before the first frame: "
                              + "; ".join(str(v) for v in violations))
    peak = float(np.abs(values).max())
    if peak > MAX_POSITION:
        raise DriveLimitError(
            f"drive refused: {peak:.6g} m exceeds the setpoint frames' range "
            f"+-{MAX_POSITION:g} m")


@dataclass(frozen=True)
class StreamSettings:
    """How the host streams.

    Attributes
    ----------
    profile
        Classic CAN or CAN FD frames.
    low_mark, high_mark
        The host refills the rig's buffer to ``high_mark`` samples when it falls below
        ``low_mark`` (the node's buffer holds 512 by default).
    ramp_in, ramp_out
        Minimum cosine ramp durations, s (lengthened to respect velocity and acceleration).
    ramp_tolerance
        No ramp-in when the rig is already this close to the first drive sample, m.
    status_timeout
        Seconds without a valid status after which the host aborts.
    start_timeout
        Seconds to wait for the rig to report idle before the stream starts.
    heartbeat_period
        Seconds between host heartbeats.
    send_retries
        Retries of a send that failed on a full transmit queue before the stream aborts.
    record
        Collect the feedback frames (the recorded response).
    """

    profile: Profile = CLASSIC
    low_mark: int = 128
    high_mark: int = 256
    ramp_in: float = 2.0
    ramp_out: float = 2.0
    ramp_tolerance: float = 5e-5
    status_timeout: float = 0.1
    start_timeout: float = 2.0
    heartbeat_period: float = 0.1
    send_retries: int = 3
    record: bool = True


@dataclass
class StreamResult:
    """What happened during a stream.

    Attributes
    ----------
    frames_sent
        Frames the host sent (setpoints, control, heartbeats).
    samples_sent
        Setpoint samples sent (ramp-in, drive and ramp-out).
    underruns
        Buffer underruns the rig reported.
    retries
        Sends retried after a full transmit queue.
    worst_lateness
        Largest time the buffer had fallen below the low mark when the host refilled it, s.
    min_buffer_fill
        Smallest buffer fill the rig reported while playing, samples.
    aborted
        Whether the stream was aborted.
    abort_reason
        Why, if it was.
    ramp_in_samples, drive_samples, ramp_out_samples
        Lengths of the three parts of the stream.
    rejected_by_rig
        The rig's count of rejected frames (modulo 256), from its last status.
    response
        ``(12, drive_samples)`` recorded response of the drive part (NaN where no feedback
        arrived), or None when not recorded.
    """

    frames_sent: int = 0
    samples_sent: int = 0
    underruns: int = 0
    retries: int = 0
    worst_lateness: float = 0.0
    min_buffer_fill: int | None = None
    aborted: bool = False
    abort_reason: str | None = None
    ramp_in_samples: int = 0
    drive_samples: int = 0
    ramp_out_samples: int = 0
    rejected_by_rig: int = 0
    response: FloatArray | None = field(default=None, repr=False)


class _Phase(enum.Enum):
    WAIT_IDLE = "wait for the rig to be idle"
    ACKNOWLEDGE = "wait for the rig to clear its faults"
    PLAYING = "playing"
    DRAINING = "wait for the rig to play out"
    COLLECTING = "wait for the feedback backlog"
    ABORTING = "wait for the rig's ramp to neutral"
    DONE = "done"


class Streamer:
    """Streams one drive to a rig node with flow control and safety ramps.

    Drive it by calling :meth:`step` until :attr:`done` (see :func:`run_wall_clock` and
    :func:`rigdrive.can.run_lockstep`); read :attr:`result` afterwards.

    Parameters
    ----------
    bus
        The host's bus.
    model
        The rig model: sample rate, stroke, velocity and acceleration limits.
    drive
        ``(4, n)`` drive in m at ``model.rig.sample_rate``, checked against the limits here,
        before any frame is sent.
    settings
        Streaming settings.
    clock
        Seconds; ``time.time`` on a real bus, the node's sample clock in lock-step runs.
    log
        A python-can listener (e.g. ``can.Logger(path)``) that sees every frame sent and
        received.
    progress
        Called with the number of samples the rig has played.

    Raises
    ------
    DriveLimitError
        If the drive leaves the rig's stroke or velocity limits.
    InputError
        If the drive is not ``(4, n)``.
    """

    def __init__(self, bus: can.BusABC, model: RigModel, drive: FloatArray, *,
                 settings: StreamSettings | None = None,
                 clock: Callable[[], float] = time.time,
                 log: can.Listener | None = None,
                 progress: Callable[[int], None] | None = None) -> None:
        values = np.asarray(drive, dtype=np.float64)
        if values.ndim != 2 or values.shape[0] != 4 or values.shape[1] < 1:
            raise InputError(f"a drive must be (4, n_samples) in m, got shape {values.shape}")
        self.fs = float(model.rig.sample_rate)
        check_drive_limits(values, self.fs, model)
        self.bus = bus
        self.model = model
        self.drive = values
        self.settings = settings or StreamSettings()
        self.clock = clock
        self.log = log
        self.progress = progress
        self.result = StreamResult(drive_samples=values.shape[1])
        profile = self.settings.profile
        self._setpoint_codecs = [FrameCodec(name) for name in profile.setpoint_messages]
        self._feedback_codecs = {c.frame_id: c for c in map(FrameCodec,
                                                             profile.feedback_messages)}
        self._control = FrameCodec("Control")
        self._status_codec = FrameCodec("Status")
        self._position = FrameCodec("RigPosition")
        self._heartbeat = FrameCodec("Heartbeat")
        self._phase = _Phase.WAIT_IDLE
        self._started = self.clock()
        self._last_status_time: float | None = None
        self._status: dict[str, int] | None = None
        self._rig_position: FloatArray | None = None
        self._last_played = -1
        self._next_seq = 0
        self._rows: list[npt.NDArray[np.uint8]] = []
        self._plan_length = 0
        self._control_counter = 0
        self._heartbeat_counter = 0
        self._last_heartbeat = -math.inf
        self._abort_requested: str | None = None
        self._phase_since = self._started
        self._feedback: dict[int, list[bytes]] = {fid: [] for fid in self._feedback_codecs}
        self._seen_underrun = False

    # -- public ---------------------------------------------------------------------------------

    @property
    def done(self) -> bool:
        """Whether the stream is over (finished or aborted)."""
        return self._phase == _Phase.DONE

    def request_abort(self, reason: str) -> None:
        """Abort at the next :meth:`step`: the rig is told to ramp to neutral.

        Parameters
        ----------
        reason
            Why, for the result and the log (``"SIGINT"``).
        """
        if self._abort_requested is None:
            self._abort_requested = reason

    def step(self, wait: float = 0.0) -> None:
        """Receive what arrived (waiting up to ``wait`` s for the first frame), then act.

        Parameters
        ----------
        wait
            Seconds to wait for the first frame.
        """
        try:
            self._receive(wait)
            self._act()
        except can.CanError as error:
            self._fail(f"bus error: {error}")

    # -- receiving ------------------------------------------------------------------------------

    def _receive(self, wait: float) -> None:
        timeout = wait
        while (message := self.bus.recv(timeout=timeout)) is not None:
            timeout = 0.0
            if self.log is not None:
                self.log(message)
            frame_id = message.arbitration_id
            data = bytes(message.data)
            if frame_id == self._status_codec.frame_id:
                if self._status_codec.crc_ok(data):
                    self._on_status(self._status_codec.decode(data))
                else:
                    logger.warning("status frame with a bad CRC ignored")
            elif frame_id == self._position.frame_id:
                raw = self._position.decode(data)
                self._rig_position = np.array([raw[f"Pan_{w}"] for w in WHEELS]) * \
                    self._position.signals["Pan_FL"].scale
            elif frame_id in self._feedback:
                self._feedback[frame_id].append(data)

    def _on_status(self, fields: dict[str, int]) -> None:
        self._status = fields
        self._last_status_time = self.clock()
        if self._phase not in (_Phase.WAIT_IDLE, _Phase.ACKNOWLEDGE):
            self._last_played = unwrap(fields["LastSequence"], max(self._last_played, 0),
                                       SEQUENCE_BITS)
        self.result.rejected_by_rig = fields["RejectedFrames"]
        if self._phase == _Phase.PLAYING and fields["State"] in (RigState.RAMP_IN, RigState.RUN):
            fill = fields["BufferFill"]
            if self.result.min_buffer_fill is None or fill < self.result.min_buffer_fill:
                self.result.min_buffer_fill = fill
        underrun = bool(fields["Faults"] & Fault.UNDERRUN)
        if underrun and not self._seen_underrun and self._phase not in (
                _Phase.WAIT_IDLE, _Phase.ACKNOWLEDGE):
            self.result.underruns += 1
        self._seen_underrun = underrun
        if self.progress is not None and self._last_played >= 0:
            self.progress(min(self._last_played + 1, self._plan_length))

    # -- acting ---------------------------------------------------------------------------------

    def _act(self) -> None:
        now = self.clock()
        if self._phase == _Phase.DONE:
            return
        if self._phase == _Phase.ABORTING:
            self._heartbeat_if_due(now)
            status = self._status
            idle = status is not None and status["State"] == RigState.IDLE
            if idle or now - self._phase_since > self._abort_wait() or self._stale(now):
                self._finish()
            return
        if self._abort_requested is not None:
            self._abort(self._abort_requested)
            return
        if self._phase in (_Phase.WAIT_IDLE, _Phase.ACKNOWLEDGE):
            self._start(now)
            return
        if self._stale(now):
            self._abort(f"no rig status for more than {self.settings.status_timeout:g} s")
            return
        status = self._status
        assert status is not None
        faults = Fault(status["Faults"]) & ABORT_FAULTS
        if faults:
            self._abort(f"rig fault {faults!r} at sample {self._last_played + 1}")
            return
        self._heartbeat_if_due(now)
        if self._phase == _Phase.PLAYING:
            self._refill()
        elif self._phase == _Phase.DRAINING:
            if status["State"] == RigState.IDLE and self._last_played >= self._plan_length - 1:
                if self.settings.record:
                    self._enter(_Phase.COLLECTING, now)
                else:
                    self._finish()
            elif now - self._phase_since > self._play_out_wait():
                self._abort("the rig did not play out its buffer")
        elif self._phase == _Phase.COLLECTING:
            if self._feedback_complete():
                self._finish()
            elif now - self._phase_since > self._collect_wait():
                self._abort("the rig's feedback did not arrive completely")

    def _start(self, now: float) -> None:
        status = self._status
        if now - self._started > self.settings.start_timeout:
            why = "no status from the rig" if status is None else (
                f"the rig stays in state {RigState(status['State']).name} with faults "
                f"{Fault(status['Faults'])!r}")
            self._fail(f"{why} within {self.settings.start_timeout:g} s")
            return
        if status is None or self._rig_position is None or status["State"] != RigState.IDLE:
            return
        if self._phase == _Phase.WAIT_IDLE:
            self._send_control(False, Mode.IDLE)
            self._enter(_Phase.ACKNOWLEDGE, now)
            self._status = None
            return
        if status["Faults"]:
            return
        self._plan(self._rig_position)
        self._send_control(True, Mode.IDLE)
        self._heartbeat_if_due(now)
        self._refill()
        first_mode = Mode.RAMP_IN if self.result.ramp_in_samples else Mode.RUN
        self._send_control(True, first_mode)
        self._enter(_Phase.PLAYING, now)

    def _plan(self, position: FloatArray) -> None:
        """Ramp-in from the rig's position, the drive, ramp-out to neutral; pre-encode all."""
        rig = self.model.rig
        first = self.drive[:, 0]
        if np.max(np.abs(position - first)) <= self.settings.ramp_tolerance:
            ramp_in = np.empty((4, 0))
        else:
            ramp_in = cosine_ramp(position, first, self.fs, duration=self.settings.ramp_in,
                                  max_velocity=rig.max_velocity,
                                  max_acceleration=rig.max_acceleration)
        last = self.drive[:, -1]
        ramp_out = np.empty((4, 0)) if np.max(np.abs(last)) <= self.settings.ramp_tolerance \
            else cosine_ramp(last, np.zeros(4), self.fs, duration=self.settings.ramp_out,
                             max_velocity=rig.max_velocity, max_acceleration=rig.max_acceleration)
        plan = np.concatenate([ramp_in, self.drive, ramp_out], axis=1)
        self.result.ramp_in_samples = ramp_in.shape[1]
        self.result.ramp_out_samples = ramp_out.shape[1]
        self._plan_length = plan.shape[1]
        self._rows = [encode_setpoints(codec, plan) for codec in self._setpoint_codecs]

    def _refill(self) -> None:
        settings = self.settings
        fill = self._next_seq - (self._last_played + 1)
        if self._next_seq > 0 and fill >= settings.low_mark:
            return
        if self._next_seq > 0 and self._next_seq < self._plan_length:
            self.result.worst_lateness = max(self.result.worst_lateness,
                                             (settings.low_mark - fill) / self.fs)
        stop = min(self._plan_length, self._last_played + 1 + settings.high_mark)
        fd = settings.profile.fd
        stamp = self.clock()
        for seq in range(self._next_seq, stop):
            for codec, rows in zip(self._setpoint_codecs, self._rows, strict=True):
                self._send(can.Message(arbitration_id=codec.frame_id, data=rows[seq].tobytes(),
                                       is_extended_id=False, is_fd=fd, bitrate_switch=fd,
                                       timestamp=stamp))
        self.result.samples_sent += max(0, stop - self._next_seq)
        self._next_seq = max(self._next_seq, stop)
        if self._next_seq >= self._plan_length:
            self._send_control(True, Mode.RAMP_OUT)
            self._enter(_Phase.DRAINING, self.clock())

    def _abort(self, reason: str) -> None:
        logger.warning("stream aborted: %s", reason)
        self.result.aborted = True
        self.result.abort_reason = reason
        self._enter(_Phase.ABORTING, self.clock())
        try:
            self._send_control(True, Mode.STOP)
        except can.CanError as error:
            self.result.abort_reason = f"{reason}; could not send stop: {error}"
            self._finish()

    def _fail(self, reason: str) -> None:
        if self._phase in (_Phase.ABORTING, _Phase.DONE):
            self.result.aborted = True
            self._finish()
            return
        self._abort(reason)

    def _finish(self) -> None:
        self._phase = _Phase.DONE
        if self.settings.record:
            self.result.response = self._decode_feedback()

    def _enter(self, phase: _Phase, now: float) -> None:
        self._phase = phase
        self._phase_since = now

    def _stale(self, now: float) -> bool:
        last = self._last_status_time
        return last is None or now - last > self.settings.status_timeout

    def _abort_wait(self) -> float:
        rig = self.model.rig
        return 2 * (self.settings.ramp_out + math.pi * 2 * rig.stroke / rig.max_velocity) + 1.0

    def _play_out_wait(self) -> float:
        return 2 * self.settings.high_mark / self.fs + 1.0

    def _collect_wait(self) -> float:
        profile = self.settings.profile
        frames = self._plan_length * len(profile.feedback_messages)
        return 2 * frames / (profile.feedback_rate_idle * self.fs) + 1.0

    # -- feedback -------------------------------------------------------------------------------

    def _feedback_complete(self) -> bool:
        return all(len(frames) >= self._plan_length for frames in self._feedback.values())

    def _decode_feedback(self) -> FloatArray:
        """The response of the drive part, ``(12, n_drive)``, NaN where feedback is missing."""
        n = self.result.drive_samples
        offset = self.result.ramp_in_samples
        response = np.full((len(RESPONSE_SIGNALS), n), np.nan)
        for frame_id, frames in self._feedback.items():
            if not frames:
                continue
            codec = self._feedback_codecs[frame_id]
            rows = np.frombuffer(b"".join(frames), dtype=np.uint8).reshape(-1, codec.length)
            raw = codec.decode_rows(rows)
            # Frames of one ID arrive in order: unwrap the 16-bit index cumulatively.
            steps = np.diff(raw["SampleIndex"], prepend=0) % (1 << SAMPLE_INDEX_BITS)
            sample = np.cumsum(steps) - offset
            keep = (sample >= 0) & (sample < n)
            for row, signal_name in enumerate(RESPONSE_SIGNALS):
                if signal_name in raw:
                    response[row, sample[keep]] = codec.physical(signal_name,
                                                                 raw[signal_name][keep])
        return response

    # -- sending --------------------------------------------------------------------------------

    def _send_control(self, enable: bool, mode: Mode) -> None:
        data = self._control.encode_one({"Enable": int(enable), "Mode": int(mode)},
                                        self._control_counter)
        self._control_counter = (self._control_counter + 1) % 16
        self._send(can.Message(arbitration_id=self._control.frame_id, data=data,
                               is_extended_id=False, timestamp=self.clock()))

    def _heartbeat_if_due(self, now: float) -> None:
        if now - self._last_heartbeat < self.settings.heartbeat_period:
            return
        self._last_heartbeat = now
        self._heartbeat_counter = (self._heartbeat_counter + 1) % 256
        self._send(can.Message(arbitration_id=self._heartbeat.frame_id,
                               data=bytes([self._heartbeat_counter]), is_extended_id=False,
                               timestamp=now))

    def _send(self, message: can.Message) -> None:
        for attempt in range(self.settings.send_retries + 1):
            try:
                self.bus.send(message, timeout=0.01)
                break
            except can.CanOperationError:
                if attempt == self.settings.send_retries:
                    raise
                self.result.retries += 1
        self.result.frames_sent += 1
        if self.log is not None:
            self.log(message)


def encode_setpoints(codec: FrameCodec, plan: FloatArray) -> npt.NDArray[np.uint8]:
    """Pre-encode every sample of ``plan`` ((4, n), m) into protected rows of ``codec``."""
    n = plan.shape[1]
    raw: dict[str, npt.ArrayLike] = {"Sequence": np.arange(n) % (1 << SEQUENCE_BITS)}
    for row, wheel in enumerate(WHEELS):
        name = f"Position_{wheel}"
        if name in codec.signals:
            raw[name] = codec.to_raw(name, plan[row])
    return codec.protect(codec.encode_raw(raw, n), 0)


@contextlib.contextmanager
def abort_on_signals(streamer: Streamer) -> Iterator[None]:
    """Turn SIGINT and SIGTERM into an abort of ``streamer`` (main thread only; restored).

    Parameters
    ----------
    streamer
        The stream to abort.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        streamer.request_abort(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def run_wall_clock(streamer: Streamer, poll: float = 0.002) -> StreamResult:
    """Run ``streamer`` against a rig on a real bus until it is done; Ctrl-C aborts safely.

    Parameters
    ----------
    streamer
        The stream, on a real bus.
    poll
        Seconds to wait for frames between steps.
    """
    with abort_on_signals(streamer):
        while not streamer.done:
            streamer.step(wait=poll)
    return streamer.result
