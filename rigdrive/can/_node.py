"""The simulated rig as a CAN node: buffered setpoints played at the rig's own clock."""

from __future__ import annotations

import collections
import logging
from typing import TYPE_CHECKING, Protocol

import can
import numpy as np
import numpy.typing as npt

from rig_models import WHEELS
from rigdrive.can._protocol import (
    CLASSIC,
    RESPONSE_SIGNALS,
    SAMPLE_INDEX_BITS,
    SEQUENCE_BITS,
    AliveCounterCheck,
    Fault,
    FrameCodec,
    Mode,
    Profile,
    RigState,
    cosine_ramp,
    unwrap,
)

if TYPE_CHECKING:
    from rig_models import RigModel

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

_PLAYING = (RigState.RAMP_IN, RigState.RUN, RigState.RAMP_OUT)


class Plant(Protocol):
    """What the node needs of a rig simulation (``SimulatedRig`` provides it)."""

    @property
    def fs(self) -> float:
        """Controller sample rate, Hz."""

    def advance(self, setpoints: FloatArray) -> FloatArray:
        """(4, n) drive in m -> (12, n) response; state carried between calls."""

    @property
    def pan_position(self) -> FloatArray:
        """Current pan positions, (4,), m."""


class RigNode:
    """A rig controller on the bus, playing a :class:`Plant` from a setpoint buffer.

    The node is clocked by sample index: :meth:`step` advances it by whole controller samples,
    so runs are reproducible whatever the wall clock does. Per sample it plays one buffered
    setpoint (or its own ramp to neutral), every ``profile.status_divider`` samples it sends
    ``Status`` and ``RigPosition``, and it sends the recorded response as feedback frames at the
    profile's rate. In idle the hydraulics hold: the plant is not advanced.

    Parameters
    ----------
    bus
        The node's bus.
    plant
        The simulation it plays (already at its initial state).
    model
        The rig model: stroke, velocity and acceleration limits for the node's own ramps.
    profile
        Classic CAN or CAN FD frames.
    buffer_capacity
        Setpoint samples the buffer holds; more are rejected (counted in ``overflows``).
    heartbeat_timeout
        Seconds without a host heartbeat after which a moving rig ramps to neutral.
    ramp_duration
        Minimum duration of the node's own ramps to neutral, s.
    record_played
        Keep the sequence numbers and setpoints of every played sample (for tests).
    """

    def __init__(self, bus: can.BusABC, plant: Plant, model: RigModel, *,
                 profile: Profile = CLASSIC, buffer_capacity: int = 512,
                 heartbeat_timeout: float = 0.5, ramp_duration: float = 1.0,
                 record_played: bool = False) -> None:
        self.bus = bus
        self.plant = plant
        self.model = model
        self.profile = profile
        self.fs = float(plant.fs)
        self.buffer_capacity = buffer_capacity
        self.heartbeat_timeout = heartbeat_timeout
        self.ramp_duration = ramp_duration
        self.record_played = record_played

        self.tick = 0
        self.state = RigState.IDLE
        self.faults = Fault.NONE
        self.enabled = False
        self.rejected_crc = 0
        self.rejected_counter = 0
        self.rejected_sequence = 0
        self.sequence_gaps = 0
        self.overflows = 0
        self.underruns = 0
        self.samples_played = 0
        self.silent = False
        self.played_sequences: list[int] = []
        self.played_setpoints: list[FloatArray] = []

        self._setpoint_codecs = {c.frame_id: c for c in map(FrameCodec, profile.setpoint_messages)}
        self._feedback_codecs = [FrameCodec(name) for name in profile.feedback_messages]
        self._control = FrameCodec("Control")
        self._status = FrameCodec("Status")
        self._position = FrameCodec("RigPosition")
        self._counters = AliveCounterCheck()
        self._buffer: collections.deque[tuple[int, FloatArray]] = collections.deque()
        self._pending: dict[int, dict[str, float]] = {}
        self._expected: int | None = None
        self._last_setpoint = np.zeros(4)
        self._last_played_seq = -1
        self._ramp: FloatArray = np.empty((4, 0))
        self._ramp_index = 0
        self._last_heartbeat = 0
        self._status_counter = 0
        self._feedback_queue: collections.deque[tuple[int, bytes]] = collections.deque()
        self._feedback_tokens = 0.0
        self._pan = np.asarray(plant.pan_position, dtype=np.float64).copy()
        self._wheel_positions = [f"Position_{w}" for w in WHEELS]
        self._heartbeat_id = FrameCodec("Heartbeat").frame_id

    # -- public ---------------------------------------------------------------------------------

    @property
    def rejected_frames(self) -> int:
        """Frames rejected for a bad CRC, a bad alive counter or a stale sequence number."""
        return self.rejected_crc + self.rejected_counter + self.rejected_sequence

    @property
    def buffer_fill(self) -> int:
        """Complete setpoint samples waiting in the buffer."""
        return len(self._buffer)

    def inject_fault(self, fault: Fault) -> None:
        """Raise a fault bit as the rig's own monitoring would (e.g. an external interlock).

        Parameters
        ----------
        fault
            The fault bit(s) to raise (latched as the rig's own are).
        """
        self.faults |= fault

    def step(self, n_samples: int = 1) -> None:
        """Receive what arrived, then run ``n_samples`` controller samples.

        Parameters
        ----------
        n_samples
            Controller samples to run.
        """
        self._receive()
        setpoints: list[FloatArray] = []
        played_at: list[int] = []
        sequences: list[int] = []
        status_at: list[tuple[int, RigState, Fault, int, int]] = []
        for k in range(n_samples):
            setpoint, sequence = self._next_setpoint()
            if setpoint is not None:
                setpoints.append(setpoint)
                played_at.append(k)
                sequences.append(sequence)
            self.tick += 1
            if self.tick % self.profile.status_divider == 0:
                status_at.append((k, self.state, self.faults, self._last_played_seq,
                                  len(self._buffer)))
        response = self._advance(setpoints)
        pan_after = np.empty((n_samples, 4))
        column = -1
        for k in range(n_samples):
            if column + 1 < len(played_at) and played_at[column + 1] == k:
                column += 1
                self._pan = response[8:12, column].copy()
            pan_after[k] = self._pan
        self._queue_feedback(sequences, response)
        if not self.silent:
            for k, state, faults, last_seq, fill in status_at:
                self._send_status(state, faults, last_seq, fill, pan_after[k])
        self._send_feedback(n_samples)

    # -- receiving ------------------------------------------------------------------------------

    def _receive(self) -> None:
        while (message := self.bus.recv(timeout=0)) is not None:
            frame_id = message.arbitration_id
            data = bytes(message.data)
            if frame_id in self._setpoint_codecs:
                codec = self._setpoint_codecs[frame_id]
                if self._accept(codec, data):
                    self._on_setpoint(codec, codec.decode(data))
            elif frame_id == self._control.frame_id:
                if self._accept(self._control, data):
                    fields = self._control.decode(data)
                    self._on_control(bool(fields["Enable"]), Mode(fields["Mode"]))
            elif frame_id == self._heartbeat_id:
                self._last_heartbeat = self.tick

    def _accept(self, codec: FrameCodec, data: bytes) -> bool:
        if not codec.crc_ok(data):
            self.rejected_crc += 1
            return False
        if not self._counters.accept(codec.frame_id, data[1] & 0x0F):
            self.rejected_counter += 1
            return False
        return True

    def _on_control(self, enable: bool, mode: Mode) -> None:
        self._last_heartbeat = self.tick
        if self.state == RigState.IDLE and not enable:
            # Acknowledge: clear latched faults and start a new setpoint sequence.
            self.faults = Fault.NONE
            self._buffer.clear()
            self._pending.clear()
            self._expected = None
            self._last_played_seq = -1
            self.enabled = False
            return
        if mode == Mode.STOP or (not enable and self.state in _PLAYING):
            self._start_stopping()
            return
        self.enabled = enable
        if not enable or self.faults:
            return
        if self.state == RigState.IDLE and mode in (Mode.RAMP_IN, Mode.RUN, Mode.RAMP_OUT):
            self.state = RigState(int(mode))
        elif self.state in _PLAYING and mode in (Mode.RUN, Mode.RAMP_OUT):
            self.state = RigState(int(mode))

    def _on_setpoint(self, codec: FrameCodec, fields: dict[str, int]) -> None:
        reference = self._expected if self._expected is not None else 0
        sequence = unwrap(fields["Sequence"], reference, SEQUENCE_BITS)
        if self._expected is None:
            self._expected = sequence
        if sequence < self._expected:
            self.rejected_sequence += 1
            return
        entry = self._pending.setdefault(sequence, {})
        for name in self._wheel_positions:
            if name in fields:
                entry[name] = fields[name] * codec.signals[name].scale
        if len(entry) < 4:
            return
        # A complete sample: samples skipped before it lost a frame; hold what is missing.
        while self._expected < sequence:
            partial = self._pending.pop(self._expected, {})
            held = np.array([partial.get(n, self._hold(i)) for i, n in
                             enumerate(self._wheel_positions)])
            self.sequence_gaps += 1
            self._push(self._expected, held)
        del self._pending[sequence]
        self._push(sequence, np.array([entry[n] for n in self._wheel_positions]))

    def _hold(self, wheel: int) -> float:
        return float(self._buffer[-1][1][wheel]) if self._buffer else float(
            self._last_setpoint[wheel])

    def _push(self, sequence: int, setpoint: FloatArray) -> None:
        self._expected = sequence + 1
        if len(self._buffer) >= self.buffer_capacity:
            self.overflows += 1
            return
        self._buffer.append((sequence, setpoint))

    # -- playing --------------------------------------------------------------------------------

    def _start_stopping(self, fault: Fault = Fault.NONE) -> None:
        self.faults |= fault
        self._buffer.clear()
        self._pending.clear()
        rig = self.model.rig
        self._ramp = cosine_ramp(self._last_setpoint, np.zeros(4), self.fs,
                                 duration=self.ramp_duration, max_velocity=rig.max_velocity,
                                 max_acceleration=rig.max_acceleration)
        self._ramp_index = 0
        self.state = RigState.STOPPING if self._ramp.shape[1] else RigState.IDLE
        self.enabled = False

    def _next_setpoint(self) -> tuple[FloatArray | None, int]:
        """The setpoint of this sample and its sequence (-1: the node's own ramp), or None."""
        if self.state in _PLAYING:
            if self.tick - self._last_heartbeat > self.heartbeat_timeout * self.fs:
                logger.warning("host heartbeat lost at sample %d: ramping to neutral", self.tick)
                self._start_stopping(Fault.HEARTBEAT_LOST)
            elif not self._buffer:
                if self.state == RigState.RAMP_OUT:
                    self.state = RigState.IDLE
                    return None, -1
                self.underruns += 1
                logger.warning("setpoint buffer underrun at sample %d: ramping to neutral",
                               self.tick)
                self._start_stopping(Fault.UNDERRUN)
            else:
                sequence, setpoint = self._buffer.popleft()
                if np.any(np.abs(setpoint) > self.model.rig.stroke):
                    self._start_stopping(Fault.SETPOINT_LIMIT)
                else:
                    self._last_setpoint = setpoint
                    self._last_played_seq = sequence
                    self.samples_played += 1
                    if self.record_played:
                        self.played_sequences.append(sequence)
                        self.played_setpoints.append(setpoint)
                    return setpoint, sequence
        if self.state == RigState.STOPPING:
            setpoint = self._ramp[:, self._ramp_index]
            self._ramp_index += 1
            if self._ramp_index >= self._ramp.shape[1]:
                self.state = RigState.IDLE
            self._last_setpoint = setpoint
            return setpoint, -1
        return None, -1

    def _advance(self, setpoints: list[FloatArray]) -> FloatArray:
        if not setpoints:
            return np.empty((12, 0))
        return np.asarray(self.plant.advance(np.stack(setpoints, axis=1)), dtype=np.float64)

    # -- sending --------------------------------------------------------------------------------

    def _queue_feedback(self, sequences: list[int], response: FloatArray) -> None:
        keep = [i for i, s in enumerate(sequences) if s >= 0]
        if not keep:
            return
        index = np.asarray([sequences[i] for i in keep]) % (1 << SAMPLE_INDEX_BITS)
        values = response[:, keep]
        per_codec = []
        for codec in self._feedback_codecs:
            raw: dict[str, npt.ArrayLike] = {"SampleIndex": index}
            for row, signal in enumerate(RESPONSE_SIGNALS):
                if signal in codec.signals:
                    raw[signal] = codec.to_raw(signal, values[row], saturate=True)
            per_codec.append((codec.frame_id, codec.encode_raw(raw, len(keep))))
        for i in range(len(keep)):
            for frame_id, rows in per_codec:
                self._feedback_queue.append((frame_id, rows[i].tobytes()))

    def _send_feedback(self, n_samples: int) -> None:
        rate = (self.profile.feedback_rate_playing if self.state != RigState.IDLE
                else self.profile.feedback_rate_idle)
        self._feedback_tokens = min(self._feedback_tokens + rate * n_samples,
                                    max(1.0, rate * n_samples))
        if self.silent:
            return
        fd = self.profile.fd
        while self._feedback_queue and self._feedback_tokens >= 1.0:
            frame_id, data = self._feedback_queue.popleft()
            self._feedback_tokens -= 1.0
            self._send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False,
                                   is_fd=fd, bitrate_switch=fd, timestamp=self.tick / self.fs))

    def _send_status(self, state: RigState, faults: Fault, last_seq: int, fill: int,
                     pan: FloatArray) -> None:
        raw = {"State": int(state), "Faults": int(faults),
               "LastSequence": last_seq % (1 << SEQUENCE_BITS),
               "BufferFill": min(fill, 4095), "RejectedFrames": self.rejected_frames % 256}
        data = self._status.encode_one(raw, self._status_counter)
        self._status_counter = (self._status_counter + 1) % 16
        stamp = self.tick / self.fs
        self._send(can.Message(arbitration_id=self._status.frame_id, data=data,
                               is_extended_id=False, timestamp=stamp))
        position = {f"Pan_{w}": int(self._position.to_raw(f"Pan_{w}", p, saturate=True))
                    for w, p in zip(WHEELS, pan, strict=True)}
        self._send(can.Message(arbitration_id=self._position.frame_id,
                               data=self._position.encode_one(position), is_extended_id=False,
                               timestamp=stamp))

    def _send(self, message: can.Message) -> None:
        try:
            self.bus.send(message)
        except can.CanError as error:
            logger.warning("rig node could not send %s: %s", message, error)
