"""The DBC, the vectorised codec against cantools, end-to-end protection, bus load, ramps."""

from __future__ import annotations

import numpy as np
import pytest

from rig_models import RigModel
from rigdrive.can import (
    CLASSIC,
    FD,
    MAX_POSITION,
    POSITION_SCALE,
    FrameCodec,
    bus_load,
    cosine_ramp,
    crc8,
    frame_time_worst_case,
    load_database,
)
from rigdrive.can._protocol import AliveCounterCheck, crc8_rows, unwrap
from rigdrive.errors import InputError


def test_crc8_sae_j1850_check_value_and_vectorised_form_agree() -> None:
    assert crc8(b"123456789") == 0x4B  # the catalogued check value of CRC-8/SAE-J1850
    rng = np.random.default_rng(1)
    rows = rng.integers(0, 256, size=(50, 9), dtype=np.uint8)
    assert [crc8(bytes(r)) for r in rows] == list(crc8_rows(rows))


@pytest.mark.parametrize("name", [m.name for m in load_database().messages])
def test_codec_matches_cantools_frame_by_frame(name: str) -> None:
    message = load_database().get_message_by_name(name)
    codec = FrameCodec(name)
    rng = np.random.default_rng(len(name))
    raw = {}
    for signal in message.signals:
        low = -(2 ** (signal.length - 1)) if signal.is_signed else 0
        high = 2 ** (signal.length - 1) if signal.is_signed else 2**signal.length
        raw[signal.name] = rng.integers(low, high, size=20)
    rows = codec.encode_raw(raw, 20)
    for i, row in enumerate(rows):
        expected = message.encode({k: int(v[i]) for k, v in raw.items()}, scaling=False,
                                  strict=True)
        assert bytes(row) == bytes(expected)
        assert codec.decode(bytes(row)) == {k: int(v[i]) for k, v in raw.items()}
    decoded = codec.decode_rows(rows)
    for key, values in raw.items():
        np.testing.assert_array_equal(decoded[key], values)


def test_protected_frames_carry_counter_and_crc_over_the_frame_id() -> None:
    codec = FrameCodec("SetpointFront")
    rows = codec.protect(codec.encode_raw({"Sequence": np.arange(20)}, 20), 14)
    assert [row[1] & 0x0F for row in rows] == [(14 + i) % 16 for i in range(20)]
    assert all(codec.crc_ok(bytes(row)) for row in rows)
    flipped = bytearray(rows[3])
    flipped[5] ^= 0x04
    assert not codec.crc_ok(bytes(flipped))
    # The same payload under another frame ID fails: a frame cannot pose as another.
    rear = FrameCodec("SetpointRear")
    assert not rear.crc_ok(bytes(rows[3]))


def test_alive_counter_accepts_small_steps_and_rejects_repeats() -> None:
    check = AliveCounterCheck(max_delta=3)
    assert check.accept(1, 15)
    assert check.accept(1, 0)       # wraps
    assert not check.accept(1, 0)   # repeated
    assert check.accept(1, 3)       # two frames lost: tolerated
    assert not check.accept(1, 9)   # far off
    assert check.accept(2, 9)       # counters are per frame ID


def test_sequence_unwrap_crosses_the_wrap() -> None:
    assert unwrap(3, (1 << 20) - 2, 20) == (1 << 20) + 3
    assert unwrap((1 << 20) - 1, 0, 20) == -1


def test_position_scaling_covers_the_stroke_at_better_than_a_hundredth_mm(
        model: RigModel) -> None:
    assert POSITION_SCALE < 1e-5
    assert MAX_POSITION >= model.rig.stroke
    codec = FrameCodec("SetpointAll")
    with pytest.raises(InputError, match="Position_FL"):
        codec.to_raw("Position_FL", [MAX_POSITION + POSITION_SCALE])


def test_worst_case_frame_times() -> None:
    # 8 data bytes, 11-bit ID: 135 bits with worst-case stuffing; 0 bytes: 55 bits.
    assert frame_time_worst_case(8, fd=False, bitrate=1e6) == pytest.approx(135e-6)
    assert frame_time_worst_case(0, fd=False, bitrate=1e6) == pytest.approx(55e-6)
    # An FD frame with bit-rate switch is shorter than its bytes at the nominal rate.
    fd_time = frame_time_worst_case(32, fd=True, bitrate=1e6, data_bitrate=2e6)
    assert 34e-6 + 256 / 2e6 < fd_time < 4 * 135e-6


def test_bus_load_at_1024_hz_stays_under_60_percent(model: RigModel) -> None:
    fs = model.rig.sample_rate
    classic = bus_load(CLASSIC, fs, bitrate=1e6)
    assert classic.playing < 0.6 and classic.idle < 0.6
    # Two setpoint frames per sample alone: 2 * 135 us * 1024 Hz.
    assert classic.playing > 2 * 135e-6 * fs
    fd = bus_load(FD, fs, bitrate=1e6, data_bitrate=2e6)
    assert fd.playing < 0.6 and fd.idle < 0.6
    assert fd.frames_per_second["FeedbackAll"] == fs   # the whole response at full rate


def test_cosine_ramp_respects_velocity_and_acceleration(model: RigModel) -> None:
    rig = model.rig
    fs = rig.sample_rate
    ramp = cosine_ramp(np.zeros(4), np.array([0.1, -0.1, 0.05, 0.0]), fs, duration=0.1,
                       max_velocity=rig.max_velocity, max_acceleration=rig.max_acceleration)
    np.testing.assert_allclose(ramp[:, -1], [0.1, -0.1, 0.05, 0.0])
    velocity = np.diff(ramp, axis=1, prepend=0.0) * fs
    assert np.abs(velocity).max() <= rig.max_velocity
    assert np.abs(np.diff(velocity, axis=1)).max() * fs <= rig.max_acceleration * 1.01
    assert cosine_ramp(np.ones(4), np.ones(4), fs, duration=1.0, max_velocity=1.0,
                       max_acceleration=1.0).shape == (4, 0)


@pytest.mark.parametrize("name", ["Control", "Status", "RigPosition", "SetpointAll"])
def test_single_frame_encoder_matches_the_vectorised_one(name: str) -> None:
    codec = FrameCodec(name)
    raw = {s: (3 * i + 1) % (1 << (codec.signals[s].length - 1))
           for i, s in enumerate(codec.signals) if s not in ("CRC", "AliveCounter")}
    rows = codec.encode_raw(raw, 1)
    if codec.protected:
        codec.protect(rows, 5)
    assert codec.encode_one(raw, 5) == bytes(rows[0])
