"""The streaming protocol: the DBC, frame codecs, end-to-end protection, profiles, bus load.

Every frame layout comes from ``rigdrive.dbc`` (loaded with cantools). Encoding and
decoding in the hot paths use :class:`FrameCodec`, a vectorised packer built from the DBC's
signal definitions, because a cantools ``encode`` per frame costs tens of microseconds and a
ten-minute drive has over a million frames; the tests check it against cantools frame by frame.
"""

from __future__ import annotations

import enum
import functools
import importlib.resources
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from rig_models import RESPONSE_CHANNELS, WHEELS
from rigdrive.errors import InputError

if TYPE_CHECKING:
    import cantools.database

IntArray = npt.NDArray[np.int64]
ByteRows = npt.NDArray[np.uint8]

#: Position resolution of setpoint and pan frames, m per bit (signed 16 bit).
POSITION_SCALE = 5e-6
#: Largest position the 16-bit signals carry, m: the largest rig stroke the protocol allows.
MAX_POSITION = (2**15 - 1) * POSITION_SCALE
#: Acceleration resolution of the feedback frames, m/s^2 per bit (signed 16 bit, +-327.67).
ACCELERATION_SCALE = 0.01
#: Sequence numbers on setpoints and status are this many bits wide (they wrap; receivers unwrap).
SEQUENCE_BITS = 20
#: Sample indices on feedback frames are this many bits wide.
SAMPLE_INDEX_BITS = 16

#: The DBC's signal prefix for each response channel's prefix (``acc_z_FL`` -> ``AccZ_FL``).
_SIGNAL_PREFIXES = {"acc_z_": "AccZ_", "acc_y_": "AccY_", "pan_": "Pan_"}


def _response_signal(channel: str) -> str:
    prefix = next(p for p in _SIGNAL_PREFIXES if channel.startswith(p))
    return _SIGNAL_PREFIXES[prefix] + channel[len(prefix):]


#: DBC signal of each response channel, in :data:`rig_models.RESPONSE_CHANNELS` order (the
#: order the feedback frames are decoded into).
RESPONSE_SIGNALS: tuple[str, ...] = tuple(_response_signal(c) for c in RESPONSE_CHANNELS)


class Mode(enum.IntEnum):
    """The host's phase, carried by the ``Control`` frame."""

    IDLE = 0
    RAMP_IN = 1
    RUN = 2
    RAMP_OUT = 3
    STOP = 4


class RigState(enum.IntEnum):
    """The rig node's state, carried by the ``Status`` frame."""

    IDLE = 0
    RAMP_IN = 1
    RUN = 2
    RAMP_OUT = 3
    STOPPING = 4


class Fault(enum.IntFlag):
    """Fault bits of the ``Status`` frame; latched until the host acknowledges them in idle."""

    NONE = 0
    UNDERRUN = 1
    HEARTBEAT_LOST = 2
    EXTERNAL = 4
    SETPOINT_LIMIT = 8


@functools.cache
def load_database() -> cantools.database.can.Database:
    """Return the protocol's cantools database, read from the packaged ``rigdrive.dbc``."""
    import cantools

    text = importlib.resources.files("rigdrive.can").joinpath("rigdrive.dbc").read_text()
    database = cantools.database.load_string(text, database_format="dbc")
    assert isinstance(database, cantools.database.can.Database)
    return database


# ---------------------------------------------------------------------------------------------
# CRC-8 SAE J1850 (polynomial 0x1D, init 0xFF, final xor 0xFF), as AUTOSAR's Crc_CalculateCRC8.
# Hand-written: cantools has no CRC, and none of our dependencies ships this one; a 256-entry
# table is a dozen lines and lets numpy protect a whole drive's frames in one pass.

def _crc8_table() -> npt.NDArray[np.uint8]:
    table = np.zeros(256, dtype=np.uint8)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return table


CRC8_TABLE = _crc8_table()
_CRC8_LIST = [int(v) for v in CRC8_TABLE]


def crc8(data: bytes) -> int:
    """CRC-8 SAE J1850 of ``data`` (check value of ``b"123456789"``: ``0x4B``).

    Parameters
    ----------
    data
        The bytes to protect.
    """
    crc = 0xFF
    for byte in data:
        crc = _CRC8_LIST[crc ^ byte]
    return crc ^ 0xFF


def crc8_rows(rows: ByteRows) -> npt.NDArray[np.uint8]:
    """CRC-8 SAE J1850 of every row of a ``(n_frames, n_bytes)`` uint8 array."""
    crc = np.full(rows.shape[0], 0xFF, dtype=np.uint8)
    for column in range(rows.shape[1]):
        crc = CRC8_TABLE[crc ^ rows[:, column]]
    return crc ^ np.uint8(0xFF)


def _data_id(frame_id: int) -> bytes:
    """The frame ID as it enters the CRC (AUTOSAR's Data ID), so a frame cannot pose as another."""
    return frame_id.to_bytes(2, "little")


# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _SignalLayout:
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float


class FrameCodec:
    """Vectorised encoder/decoder of one DBC message (Intel byte order, integer signals).

    Parameters
    ----------
    message_name
        Name of the message in ``rigdrive.dbc``.

    Notes
    -----
    Messages with ``CRC`` and ``AliveCounter`` signals are end-to-end protected: byte 0 is the
    CRC-8 over the 2-byte frame ID and bytes 1 .. DLC-1, the counter counts 0..15.
    """

    def __init__(self, message_name: str) -> None:
        message = load_database().get_message_by_name(message_name)
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.is_fd: bool = bool(message.is_fd)
        self.signals: dict[str, _SignalLayout] = {}
        for signal in message.signals:
            if signal.byte_order != "little_endian" or signal.is_float:
                raise InputError(f"{message.name}.{signal.name}: the frame codec packs only "
                                 "Intel (little-endian) integer signals")
            self.signals[signal.name] = _SignalLayout(
                signal.name, signal.start, signal.length, signal.is_signed,
                float(signal.scale), float(signal.offset),
            )
        self.protected: bool = "CRC" in self.signals and "AliveCounter" in self.signals
        self._data_id = np.frombuffer(_data_id(self.frame_id), dtype=np.uint8)

    def to_raw(self, name: str, physical: npt.ArrayLike, *, saturate: bool = False) -> IntArray:
        """Physical values of signal ``name`` -> raw integers.

        Parameters
        ----------
        name
            Signal name.
        physical
            Values in the signal's unit.
        saturate
            Clip to the signal's range (measurement feedback) instead of raising (setpoints).

        Raises
        ------
        InputError
            If a value does not fit the signal and ``saturate`` is false.
        """
        layout = self.signals[name]
        raw = np.rint((np.asarray(physical, dtype=np.float64) - layout.offset) / layout.scale)
        low, high = (-(2 ** (layout.length - 1)), 2 ** (layout.length - 1) - 1) if layout.signed \
            else (0, 2**layout.length - 1)
        if saturate:
            return np.clip(raw, low, high).astype(np.int64)
        if raw.size and (raw.min() < low or raw.max() > high):
            worst = float(np.asarray(physical).ravel()[np.argmax(np.abs(raw.ravel()))])
            raise InputError(
                f"{self.name}.{name}: value {worst:g} outside "
                f"[{low * layout.scale + layout.offset:g}, {high * layout.scale + layout.offset:g}]"
            )
        return raw.astype(np.int64)

    def encode_raw(self, raw: Mapping[str, npt.ArrayLike], n_frames: int) -> ByteRows:
        """Pack raw signal values into ``(n_frames, length)`` payload rows (missing signals: 0).

        Parameters
        ----------
        raw
            Signal name -> raw integers, one per frame (or one for all).
        n_frames
            Number of payload rows.
        """
        rows = np.zeros((n_frames, self.length), dtype=np.uint8)
        for name, values in raw.items():
            layout = self.signals[name]
            mask = (1 << layout.length) - 1
            unsigned = (np.broadcast_to(np.asarray(values, dtype=np.int64), (n_frames,))
                        & mask).astype(np.uint64) << np.uint64(layout.start % 8)
            first = layout.start // 8
            last = (layout.start + layout.length - 1) // 8
            for k in range(first, last + 1):
                rows[:, k] |= ((unsigned >> np.uint64(8 * (k - first))) & np.uint64(0xFF)).astype(
                    np.uint8)
        return rows

    def encode_one(self, raw: Mapping[str, int], counter: int | None = None) -> bytes:
        """Pack one frame from raw ints (plain Python: cheaper than numpy for single frames).

        Protected messages get ``counter`` (modulo 16) and their CRC.

        Parameters
        ----------
        raw
            Signal name -> raw integer; missing signals are 0.
        counter
            Alive counter of a protected message; None for unprotected ones.
        """
        word = 0
        for name, value in raw.items():
            layout = self.signals[name]
            word |= (int(value) & ((1 << layout.length) - 1)) << layout.start
        if self.protected:
            word = (word & ~0xF00) | ((0 if counter is None else counter % 16) << 8)
            body = word.to_bytes(self.length, "little")
            return bytes([crc8(_data_id(self.frame_id) + body[1:])]) + body[1:]
        return word.to_bytes(self.length, "little")

    def protect(self, rows: ByteRows, first_counter: int) -> ByteRows:
        """Write alive counters (from ``first_counter``, modulo 16) and CRCs into ``rows``.

        Parameters
        ----------
        rows
            ``(n_frames, length)`` payloads, changed in place.
        first_counter
            Alive counter of the first row.
        """
        counters = (first_counter + np.arange(rows.shape[0])) % 16
        rows[:, 1] = (rows[:, 1] & 0xF0) | counters.astype(np.uint8)
        head = np.broadcast_to(self._data_id, (rows.shape[0], 2))
        rows[:, 0] = crc8_rows(np.concatenate([head, rows[:, 1:]], axis=1))
        return rows

    def decode_rows(self, rows: ByteRows) -> dict[str, IntArray]:
        """Raw signal values of ``(n_frames, length)`` payload rows.

        Parameters
        ----------
        rows
            ``(n_frames, length)`` payloads of this message, uint8.
        """
        out: dict[str, IntArray] = {}
        for name, layout in self.signals.items():
            first = layout.start // 8
            last = (layout.start + layout.length - 1) // 8
            word = np.zeros(rows.shape[0], dtype=np.uint64)
            for k in range(first, last + 1):
                word |= rows[:, k].astype(np.uint64) << np.uint64(8 * (k - first))
            value = ((word >> np.uint64(layout.start % 8))
                     & np.uint64((1 << layout.length) - 1)).astype(np.int64)
            if layout.signed:
                value = np.where(value >= 1 << (layout.length - 1), value - (1 << layout.length),
                                 value)
            out[name] = value
        return out

    def decode(self, data: bytes) -> dict[str, int]:
        """Raw signal values of one payload (plain Python ints; cheap for single frames).

        Parameters
        ----------
        data
            One payload of this message.
        """
        word = int.from_bytes(data, "little")
        out: dict[str, int] = {}
        for name, layout in self.signals.items():
            value = (word >> layout.start) & ((1 << layout.length) - 1)
            if layout.signed and value >= 1 << (layout.length - 1):
                value -= 1 << layout.length
            out[name] = value
        return out

    def physical(self, name: str, raw: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Raw values of signal ``name`` -> physical values.

        Parameters
        ----------
        name
            Signal name.
        raw
            Raw integer values.
        """
        layout = self.signals[name]
        return np.asarray(raw, dtype=np.float64) * layout.scale + layout.offset

    def crc_ok(self, data: bytes) -> bool:
        """Whether a protected payload's CRC matches.

        Parameters
        ----------
        data
            One payload of this message.
        """
        return len(data) == self.length and crc8(_data_id(self.frame_id) + data[1:]) == data[0]


class AliveCounterCheck:
    """Receiver side of the alive counter (AUTOSAR E2E style).

    A frame is accepted when its counter is 1 .. ``max_delta`` ahead of the last accepted one
    (``max_delta - 1`` lost frames are tolerated); a repeated or far-off counter is rejected.
    The first frame after :meth:`resync` is always accepted.
    """

    def __init__(self, max_delta: int = 3) -> None:
        self.max_delta = max_delta
        self._last: dict[int, int] = {}

    def resync(self) -> None:
        """Forget the last counters (a new session starts)."""
        self._last.clear()

    def accept(self, frame_id: int, counter: int) -> bool:
        """Check ``counter`` of a frame whose CRC is good; remember it when accepted."""
        last = self._last.get(frame_id)
        if last is not None and not 1 <= (counter - last) % 16 <= self.max_delta:
            return False
        self._last[frame_id] = counter
        return True


def unwrap(raw: int, reference: int, bits: int) -> int:
    """The integer congruent to ``raw`` modulo ``2**bits`` nearest to ``reference``."""
    modulus = 1 << bits
    delta = (raw - reference) % modulus
    if delta >= modulus // 2:
        delta -= modulus
    return reference + delta


# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Profile:
    """Which frames carry setpoints and feedback, and how fast the rig may send feedback.

    Attributes
    ----------
    name
        ``"classic"`` or ``"fd"``.
    fd
        Whether the bus runs CAN FD.
    setpoint_messages
        DBC messages that together carry one controller sample of setpoints.
    feedback_messages
        DBC messages that together carry one sample of recorded response.
    feedback_rate_playing, feedback_rate_idle
        Feedback frames the rig may send per controller sample while it plays setpoints and
        while it is idle (draining its feedback backlog); chosen so the bus stays under 60 %.
    status_divider
        The rig sends ``Status`` and ``RigPosition`` every this many controller samples.
    heartbeat_rate
        Host heartbeats per second.
    """

    name: str
    fd: bool
    setpoint_messages: tuple[str, ...]
    feedback_messages: tuple[str, ...]
    feedback_rate_playing: float
    feedback_rate_idle: float
    status_divider: int = 8
    heartbeat_rate: float = 10.0


#: Classic CAN: setpoints as two pairs, response as one frame per wheel. The response needs
#: 4 frames per sample but only 1.75 fit next to the setpoints: the rest is a backlog the rig
#: sends after the drive (0.6 s per second of drive).
CLASSIC = Profile("classic", False, ("SetpointFront", "SetpointRear"),
                  tuple(f"Feedback_{w}" for w in WHEELS), 1.75, 3.75)
#: CAN FD: all four setpoints in one frame, the whole response in one frame; no backlog.
FD = Profile("fd", True, ("SetpointAll",), ("FeedbackAll",), 1.0, 2.0)
PROFILES: dict[str, Profile] = {"classic": CLASSIC, "fd": FD}


def frame_time_worst_case(n_bytes: int, *, fd: bool, bitrate: float,
                          data_bitrate: float | None = None) -> float:
    """Worst-case time on the bus of one 11-bit-ID data frame with ``n_bytes`` of payload, s.

    Classic CAN (Davis et al., 2007): ``8n + 47 + floor((34 + 8n - 1) / 4)`` bits including
    worst-case stuffing and the 3-bit interframe space (135 bits for 8 bytes). CAN FD
    (ISO 11898-1:2015): the arbitration phase (SOF..BRS, 17 bits + 4 stuff bits) and the tail
    (CRC delimiter, ACK, EOF, IFS: 13 bits) at ``bitrate``; ESI, DLC and data with worst-case
    dynamic stuffing, the stuff count and the 17/21-bit CRC with their fixed stuff bits at
    ``data_bitrate``.

    Parameters
    ----------
    n_bytes
        Payload length, bytes.
    fd
        A CAN FD frame (with bit-rate switch) instead of a classic one.
    bitrate
        Nominal (arbitration) bit rate, bit/s.
    data_bitrate
        CAN FD data-phase bit rate, bit/s; None: ``bitrate``.
    """
    if not fd:
        return (8 * n_bytes + 47 + (34 + 8 * n_bytes - 1) // 4) / bitrate
    data_rate = data_bitrate or bitrate
    crc_bits = 17 if n_bytes <= 16 else 21
    dynamic = 5 + 8 * n_bytes
    data_phase = dynamic + (dynamic - 1) // 4 + (4 + crc_bits) + math.ceil((4 + crc_bits) / 4)
    return (21 + 13) / bitrate + data_phase / data_rate


@dataclass(frozen=True)
class BusLoad:
    """Worst-case bus load of a profile.

    Attributes
    ----------
    playing, idle
        Fraction of bus time used while setpoints stream and while the rig drains feedback.
    frames_per_second
        Per message name, frames per second while playing.
    """

    playing: float
    idle: float
    frames_per_second: dict[str, float]


def bus_load(profile: Profile, fs: float, *, bitrate: float = 1e6,
             data_bitrate: float | None = None) -> BusLoad:
    """Worst-case bus load (bit stuffing included) of streaming at ``fs`` with ``profile``.

    Parameters
    ----------
    profile
        :data:`CLASSIC` or :data:`FD`.
    fs
        Controller sample rate, Hz.
    bitrate
        Nominal (arbitration) bit rate, bit/s.
    data_bitrate
        CAN FD data-phase bit rate, bit/s (default: ``bitrate``).

    Returns
    -------
    BusLoad
        Load fractions while playing and while idle, and frame rates.
    """
    database = load_database()

    def time_of(name: str) -> float:
        message = database.get_message_by_name(name)
        return frame_time_worst_case(message.length, fd=bool(message.is_fd), bitrate=bitrate,
                                     data_bitrate=data_bitrate)

    housekeeping = {"Status": fs / profile.status_divider,
                    "RigPosition": fs / profile.status_divider,
                    "Heartbeat": profile.heartbeat_rate}
    per_feedback_frame = float(np.mean([time_of(m) for m in profile.feedback_messages]))
    base = sum(rate * time_of(name) for name, rate in housekeeping.items())
    setpoints = sum(fs * time_of(name) for name in profile.setpoint_messages)
    playing = base + setpoints + profile.feedback_rate_playing * fs * per_feedback_frame
    idle = base + profile.feedback_rate_idle * fs * per_feedback_frame
    rates = dict(housekeeping)
    rates.update({name: fs for name in profile.setpoint_messages})
    rates.update({name: profile.feedback_rate_playing * fs / len(profile.feedback_messages)
                  for name in profile.feedback_messages})
    return BusLoad(playing=playing, idle=idle, frames_per_second=rates)


def cosine_ramp(start: npt.ArrayLike, end: npt.ArrayLike, fs: float, *, duration: float,
                max_velocity: float, max_acceleration: float,
                margin: float = 0.8) -> npt.NDArray[np.float64]:
    """Cosine ramp from ``start`` to ``end`` (both ``(4,)``, m), ``(4, n)``, ending at ``end``.

    The duration is at least ``duration`` and long enough that the ramp's peak velocity
    (``pi d / 2T``) and acceleration (``pi^2 d / 2T^2``) stay within ``margin`` times the limits.
    The first sample is one step away from ``start``; the last equals ``end``.

    Parameters
    ----------
    start, end
        Positions at the start and the end, ``(4,)``, m.
    fs
        Sample rate, Hz.
    duration
        Shortest ramp, s.
    max_velocity, max_acceleration
        The rig's limits, m/s and m/s^2.
    margin
        Share of the limits the ramp may use.
    """
    start_ = np.asarray(start, dtype=np.float64)
    end_ = np.asarray(end, dtype=np.float64)
    distance = float(np.max(np.abs(end_ - start_))) if start_.size else 0.0
    if distance == 0.0:
        return np.empty((start_.size, 0))
    needed = max(duration, math.pi * distance / (2 * margin * max_velocity),
                 math.sqrt(math.pi**2 * distance / (2 * margin * max_acceleration)))
    n = max(1, math.ceil(needed * fs))
    shape = (1 - np.cos(np.pi * np.arange(1, n + 1) / n)) / 2
    ramp: npt.NDArray[np.float64] = start_[:, None] + (end_ - start_)[:, None] * shape[None, :]
    return ramp
