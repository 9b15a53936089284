"""RPC III: the interop files against nCode's own statistics, the MTS writer, named errors.

The interop files skip where ``../shared/interop`` is absent; the damaged-file tests run on
files rigdrive writes itself (``own_files``).
"""

from __future__ import annotations

import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import drivefiles
from drivefiles import (
    MTS_SAMPLE_RATES,
    FullScaleError,
    HeaderError,
    SampleRateError,
    TimeHistory,
    TruncatedFileError,
    UnsupportedFormatError,
    nice_full_scale,
    read_rpc3,
    read_rpc3_header,
    write_rpc3,
)

TEST1 = "galuszkm_pyRPC3_test1.rsp"
BELGIUM = "kevin0jung_acc_Belgium_road_half_20Kph_Pass02_DATA7.rsp"
Interop = Callable[[str], Path]


def set_record(data: bytearray, key: str, value: str) -> bytearray:
    """Replace the value of header ``key`` in raw RPC III bytes."""
    for offset in range(0, len(data), 128):
        if data[offset:offset + 32].rstrip(b"\0").decode("latin-1") == key:
            data[offset + 32:offset + 128] = value.encode("latin-1").ljust(96, b"\0")
            return data
    raise AssertionError(f"no key {key}")


def drop_record(data: bytearray, key: str) -> bytearray:
    """Remove header ``key`` (shifting the later records) and decrement NUM_PARAMS."""
    n_params = int(read_header_value(data, "NUM_PARAMS"))
    for index in range(n_params):
        offset = index * 128
        if data[offset:offset + 32].rstrip(b"\0").decode("latin-1") == key:
            end = n_params * 128
            data[offset:end] = data[offset + 128:end] + b"\0" * 128
            return set_record(data, "NUM_PARAMS", str(n_params - 1))
    raise AssertionError(f"no key {key}")


def read_header_value(data: bytes, key: str) -> str:
    for offset in range(0, len(data), 128):
        if data[offset:offset + 32].rstrip(b"\0").decode("latin-1") == key:
            return data[offset + 32:offset + 128].rstrip(b"\0").decode("latin-1")
    raise AssertionError(f"no key {key}")


# --- the interop files --------------------------------------------------------------------------


@pytest.mark.parametrize("name", [TEST1, BELGIUM], ids=["test1", "belgium"])
def test_every_channel_matches_ncode_statistics(interop: Interop, name: str) -> None:
    history = read_rpc3(interop(name))
    header = history.meta["header"]
    for number, name in enumerate(history.names, 1):
        values = history.channel(name)
        step = float(header[f"SCALE.CHAN_{number}"])
        stat1, stat2 = header[f"NCODE_STAT1_CHAN_{number}"], header[f"NCODE_STAT2_CHAN_{number}"]
        maximum, minimum, mean, std, rms = map(float, stat1.split(","))
        index_max, index_min, index_abs = map(int, stat2.split(","))
        # nCode computed its statistics before quantising: its peak sits at 32768 counts,
        # stored clipped to 32767, one step below; SCALE is printed with 7 digits (+1 %).
        tolerance = 1.01 * step
        assert values.max() == pytest.approx(maximum, abs=tolerance)
        assert values.min() == pytest.approx(minimum, abs=tolerance)
        assert values.mean() == pytest.approx(mean, abs=tolerance)
        assert values.std(ddof=1) == pytest.approx(std, abs=tolerance)
        assert np.sqrt(np.mean(values**2)) == pytest.approx(rms, abs=tolerance)
        assert int(np.argmax(values)) + 1 == index_max
        assert int(np.argmin(values)) + 1 == index_min
        assert int(np.argmax(np.abs(values))) + 1 == index_abs


def test_test1_header_names_units_and_rate(interop: Interop) -> None:
    history = read_rpc3(interop(TEST1))
    assert history.names == ("FDO_54xLoc_sh", "ACC_76zGlob", "FFG_78zGlob", "FAD_7yknc",
                             "D_23magLo")
    assert history.units == ("N", "m/s^2", "N", "N", "mm")
    assert history.fs == 250.0  # DELTA_T 4 ms printed as 4.000000E-03
    assert history.n_samples == 2048
    assert history.meta["time_type"] == "RESPONSE"
    assert history.channel("FDO_54xLoc_sh").max() == pytest.approx(241.96741, abs=7.4e-3)


def test_belgium_partial_last_group_and_three_digit_exponent(interop: Interop) -> None:
    history = read_rpc3(interop(BELGIUM))
    assert history.meta["header"]["DELTA_T"] == "3.906250E-003"
    assert history.fs == 256.0
    # 75 frames of 1024: the 38th group is only half filled and its padding is not data.
    assert history.n_samples == 76_800
    assert history.units == ("g",) * 6
    assert history.names[0] == "WFT1@LF_Z_Acceler.RN_1"


def test_header_is_returned_in_file_order(interop: Interop) -> None:
    header = read_rpc3_header(interop(TEST1))
    assert list(header)[:6] == ["FORMAT", "NUM_HEADER_BLOCKS", "NUM_PARAMS", "FILE_TYPE",
                                "TIME_TYPE", "DELTA_T"]
    assert len(header) == 59


@pytest.fixture
def five(own_files: dict[str, Path]) -> Path:
    """5 channels x 2048 samples at 250 Hz, 16-bit, no SAMPLES key (nCode's layout)."""
    return own_files["five.rsp"]


@pytest.fixture
def partial(own_files: dict[str, Path]) -> Path:
    """3 float channels x 3000 samples at 1024 Hz: the second group is partly filled."""
    return own_files["partial.rsp"]


def header_blocks(raw: bytes) -> int:
    return int(read_header_value(raw, "NUM_HEADER_BLOCKS"))


def test_big_endian_file_reads_the_same(five: Path, tmp_path: Path) -> None:
    raw = bytearray(five.read_bytes())
    offset = 512 * header_blocks(raw)
    raw[offset:] = np.frombuffer(bytes(raw[offset:]), dtype="<i2").astype(">i2").tobytes()
    path = tmp_path / "big.rsp"
    path.write_bytes(bytes(set_record(raw, "FORMAT", "BINARY_IEEE_BIG_END")))
    np.testing.assert_array_equal(read_rpc3(path).values, read_rpc3(five).values)


def test_optional_keys_take_their_defaults(five: Path, tmp_path: Path) -> None:
    raw = bytearray(five.read_bytes())
    for key in ("FILE_TYPE", "DESC.CHAN_2", "UNITS.CHAN_3"):
        raw = drop_record(raw, key)
    path = tmp_path / "sparse.rsp"
    path.write_bytes(bytes(raw))
    history = read_rpc3(path)
    np.testing.assert_array_equal(history.values, read_rpc3(five).values)
    assert history.names[1] == "channel_2"
    assert history.units[2] == ""


def test_half_frames_count_half_a_frame(five: Path, tmp_path: Path) -> None:
    raw = set_record(bytearray(five.read_bytes()), "FRAMES", "1")
    path = tmp_path / "half.rsp"
    path.write_bytes(bytes(set_record(raw, "HALF_FRAMES", "1")))
    assert read_rpc3(path).n_samples == 1024 + 512


def test_channels_are_selected_by_name_in_the_order_asked(five: Path) -> None:
    every = read_rpc3(five)
    chosen = read_rpc3(five, ["FAD", "ACC"])
    assert chosen.names == ("FAD", "ACC") and chosen.units == ("N", "m/s^2")
    np.testing.assert_array_equal(chosen.values, every.select(["FAD", "ACC"]).values)
    assert set(chosen.meta["full_scale"]) == {"FAD", "ACC"}
    with pytest.raises(drivefiles.ChannelNotFoundError, match="no channel 'LF'; channels are "
                                                              "FDO, ACC, FFG, FAD, D_mag"):
        read_rpc3(five, ["LF"])


@pytest.mark.parametrize(
    ("delta_t", "fs"),
    [("2.441406E-03", 409.6), ("2.441406E-003", 409.6), ("4.882812E-03", 204.8),
     ("9.765625E-04", 1024.0), ("3.906250E-003", 256.0), ("1.000000E-03", 1000.0),
     ("0.00244140625", 409.6), ("2.4414E-03", 409.6), ("1.25E-03", 800.0)],
)
def test_delta_t_snaps_to_the_rate_it_was_printed_for(five: Path, tmp_path: Path,
                                                      delta_t: str, fs: float) -> None:
    path = tmp_path / "rate.rsp"
    path.write_bytes(bytes(set_record(bytearray(five.read_bytes()), "DELTA_T", delta_t)))
    assert read_rpc3(path).fs == fs


def test_delta_t_off_an_mts_rate_beyond_its_digits_is_kept(five: Path, tmp_path: Path) -> None:
    path = tmp_path / "rate.rsp"
    path.write_bytes(bytes(set_record(bytearray(five.read_bytes()), "DELTA_T", "2.441500E-03")))
    fs = read_rpc3(path).fs
    # Not 409.6 Hz: the shortest rate whose period is 2.441500E-03 to the printed digits.
    assert fs == 409.5843 and abs(1 / fs - 2.4415e-3) <= 0.5e-9


# --- named errors -------------------------------------------------------------------------------


def test_truncated_file_names_sizes(partial: Path, tmp_path: Path) -> None:
    size = partial.stat().st_size
    path = tmp_path / "cut.rsp"
    path.write_bytes(partial.read_bytes()[:-1000])
    with pytest.raises(TruncatedFileError, match=rf"{size - 1000} bytes, but the header needs "
                                                 rf"{size} \(.* 2 groups x 3 channels x 2048"):
        read_rpc3(path)
    path.write_bytes(partial.read_bytes()[:300])
    with pytest.raises(TruncatedFileError, match="shorter than one 512-byte header block"):
        read_rpc3(path)


def test_counts_that_disagree_with_the_size_are_named(five: Path, tmp_path: Path) -> None:
    path = tmp_path / "long.rsp"
    path.write_bytes(bytes(set_record(bytearray(five.read_bytes()), "FRAMES", "1")))
    # One frame of 1024 still needs one whole group; the file has exactly that, so it reads.
    assert read_rpc3(path).n_samples == 1024
    path.write_bytes(five.read_bytes() + b"\0" * 512)
    with pytest.raises(HeaderError, match="512 more than the header announces"):
        read_rpc3(path)
    path.write_bytes(bytes(set_record(bytearray(five.read_bytes()), "FRAMES", "3")))
    with pytest.raises(TruncatedFileError, match="2 groups x 5 channels x 2048 points"):
        read_rpc3(path)


@pytest.mark.parametrize(
    ("key", "value"),
    [("CHANNELS", "1000000000"), ("FRAMES", "99999999999999"), ("PTS_PER_GROUP", "2048000000"),
     ("NUM_PARAMS", "2000000000"), ("NUM_HEADER_BLOCKS", "500000000")],
)
def test_huge_counts_are_refused_before_anything_is_allocated(five: Path, tmp_path: Path,
                                                              key: str, value: str) -> None:
    raw = bytearray(five.read_bytes())
    if key == "PTS_PER_GROUP":
        raw = set_record(raw, "PTS_PER_FRAME", "1024000000")
    path = tmp_path / "huge.rsp"
    path.write_bytes(bytes(set_record(raw, key, value)))
    tracemalloc.start()
    try:
        with pytest.raises((TruncatedFileError, HeaderError)):
            drivefiles.read(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 2**22, f"{peak} bytes allocated for a {path.stat().st_size}-byte file"


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("DELTA_T", "4,0E-03", r"DELTA_T = '4,0E-03' is not a number"),
        ("DELTA_T", "-1", "DELTA_T must be positive"),
        ("DELTA_T", "1e300", r"DELTA_T = '1e300' gives 1e-300 Hz, not a sample rate between"),
        ("DELTA_T", "1e-300", r"gives 1e\+300 Hz, not a sample rate"),
        ("CHANNELS", "five", r"CHANNELS = 'five' is not an integer"),
        ("PTS_PER_GROUP", "1000", "not a multiple of PTS_PER_FRAME"),
        ("SCALE.CHAN_3", "nan", r"SCALE.CHAN_3 = 'nan' is not finite"),
        ("DATA_TYPE", "DOUBLE", "DATA_TYPE must be SHORT_INTEGER or FLOATING_POINT"),
        ("FORMAT", "EBCDIC", "FORMAT must be one of"),
        ("SAMPLES", "5000", "SAMPLES = 5000 exceeds the 2048 points"),
    ],
)
def test_unparsable_keys_are_named(five: Path, tmp_path: Path, key: str, value: str,
                                   message: str) -> None:
    raw = bytearray(five.read_bytes())
    if key == "SAMPLES":  # not in the file: rename the OPERATION record
        offset = next(i for i in range(0, len(raw), 128)
                      if raw[i:i + 32].rstrip(b"\0") == b"OPERATION")
        raw[offset:offset + 32] = key.encode().ljust(32, b"\0")
    path = tmp_path / "bad.rsp"
    path.write_bytes(bytes(set_record(raw, key, value)))
    with pytest.raises(HeaderError, match=message):
        read_rpc3(path)


def test_missing_required_key_and_wrong_first_records(five: Path, tmp_path: Path) -> None:
    path = tmp_path / "bad.rsp"
    path.write_bytes(bytes(drop_record(bytearray(five.read_bytes()), "DELTA_T")))
    with pytest.raises(HeaderError, match="the header has no DELTA_T key"):
        read_rpc3(path)
    path.write_bytes(b"time,a\n" + b"0" * 600)
    with pytest.raises(HeaderError, match="header record 1 must be FORMAT"):
        read_rpc3(path)
    raw = set_record(bytearray(five.read_bytes()), "FORMAT", "ASCII")
    path.write_bytes(bytes(raw))
    with pytest.raises(UnsupportedFormatError, match="ASCII"):
        read_rpc3(path)


def test_finite_values_whose_sum_overflows_are_a_valid_history() -> None:
    """Non-finite values are looked for only where the sum is not finite; a sum that
    overflows alone is no reason to refuse."""
    huge = TimeHistory(np.full((2, 4), 1e308), 1.0, ("a", "b"))
    with np.errstate(over="ignore"):
        assert np.isinf(huge.values.sum())
    assert np.isfinite(huge.values).all()
    with pytest.raises(drivefiles.DriveFileError, match=r"\(inf\) at sample 0 .* 2 such"):
        TimeHistory(np.array([[np.inf, -np.inf, 1.0]]), 1.0, ("a",))


def test_channels_read_in_any_order_and_length_match_what_was_written(tmp_path: Path) -> None:
    """Groups are 2048 points: a length that is not a whole number of groups, channels
    asked for out of order, integer and float data."""
    rng = np.random.default_rng(5)
    values = rng.uniform(-0.9, 0.9, size=(3, 2 * 2048 + 77))
    history = TimeHistory(values, 1024.0, ("a", "b", "c"))
    for floating in (False, True):
        path = write_rpc3(history, tmp_path / f"f{floating}.rsp", full_scale=1.0,
                          floating_point=floating)
        whole = read_rpc3(path)
        picked = read_rpc3(path, ["c", "a"])
        np.testing.assert_array_equal(picked.values, whole.values[[2, 0]])
        tolerance = 1e-7 if floating else 0.5 / 32752
        np.testing.assert_allclose(whole.values, values, rtol=0, atol=tolerance)


def four_groups_and_a_few_points(seed: int) -> TimeHistory:
    """Three channels of 4 groups of 2048 points and 5 more (a part-filled last group)."""
    rng = np.random.default_rng(seed)
    return TimeHistory(rng.uniform(-0.9, 0.9, size=(3, 4 * 2048 + 5)), 1024.0,
                       ("a", "b", "c"))


@pytest.mark.parametrize("block_groups", [1, 2, 3])
def test_a_file_read_in_blocks_of_groups_reads_as_in_one(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, block_groups: int) -> None:
    """Blocks of one to three groups of 2048 points (the last block short, the last group
    part-filled): every channel and a pick of them read as from one block."""
    from drivefiles import _rpc3

    history = four_groups_and_a_few_points(seed=6)
    for floating in (False, True):
        path = write_rpc3(history, tmp_path / f"f{floating}.rsp", full_scale=1.0,
                          floating_point=floating)
        whole, picked = read_rpc3(path), read_rpc3(path, ["c", "a"])
        itemsize = 4 if floating else 2
        monkeypatch.setattr(_rpc3, "READ_BLOCK_BYTES", block_groups * 3 * 2048 * itemsize)
        np.testing.assert_array_equal(read_rpc3(path).values, whole.values)
        np.testing.assert_array_equal(read_rpc3(path, ["c", "a"]).values, picked.values)
        monkeypatch.undo()


@pytest.mark.parametrize("block_groups", [1, 2, 3])
def test_a_file_written_in_blocks_of_groups_is_the_file_written_in_one(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, block_groups: int) -> None:
    """Blocks of one to three groups (the last short, the last group padded with each
    channel's last value): the same bytes as from one block, integer and float data."""
    from drivefiles import _rpc3

    history = four_groups_and_a_few_points(seed=7)
    for floating in (False, True):
        one = write_rpc3(history, tmp_path / f"one{floating}.rsp", full_scale=1.0,
                         floating_point=floating)
        monkeypatch.setattr(_rpc3, "WRITE_BLOCK_BYTES", block_groups * 3 * 2048 * 8)
        blocks = write_rpc3(history, tmp_path / f"blocks{floating}.rsp", full_scale=1.0,
                            floating_point=floating)
        monkeypatch.undo()
        header_bytes = 512 * int(read_header_value(one.read_bytes(), "NUM_HEADER_BLOCKS"))
        assert blocks.read_bytes()[header_bytes:] == one.read_bytes()[header_bytes:]
        back = read_rpc3(blocks).values
        assert back.shape == history.values.shape
        np.testing.assert_allclose(back, history.values, rtol=0,
                                   atol=1e-7 if floating else 0.5 / 32752)


def test_a_file_that_shrinks_after_its_size_was_checked_is_named_truncated(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from drivefiles import _rpc3

    history = TimeHistory(np.zeros((2, 3 * 2048)), 1024.0, ("a", "b"))
    path = write_rpc3(history, tmp_path / "f.rsp", full_scale=1.0)
    layout = _rpc3._Layout.from_header

    def then_shrunk(where: Path, header: Any) -> Any:
        checked = layout(where, header)
        with open(where, "r+b") as handle:
            handle.truncate(where.stat().st_size - 100)
        return checked

    monkeypatch.setattr(_rpc3._Layout, "from_header", then_shrunk)
    with pytest.raises(TruncatedFileError, match="ended before its data"):
        read_rpc3(path)


def test_non_finite_float_samples_are_reported_with_channel_and_time(tmp_path: Path) -> None:
    history = TimeHistory(np.zeros((2, 3000)), 1024.0, ("a", "b"))
    path = write_rpc3(history, tmp_path / "f.rsp", floating_point=True, full_scale=1.0)
    raw = bytearray(path.read_bytes())
    blocks = int(read_header_value(raw, "NUM_HEADER_BLOCKS"))
    # Channel b, sample 100 of the first group: ((0 * 2 + 1) * 2048 + 100) * 4 bytes.
    offset = 512 * blocks + (2048 + 100) * 4
    raw[offset:offset + 4] = np.array([np.nan], dtype="<f4").tobytes()
    path.write_bytes(bytes(raw))
    with pytest.raises(drivefiles.DriveFileError,
                       match=r"channel 'b' has a non-finite value \(nan\) at sample 100 "
                             r"\(t = 0.0976562 s\); 1 such samples"):
        read_rpc3(path)
    # Only the channels read are checked.
    np.testing.assert_array_equal(read_rpc3(path, ["a"]).values, np.zeros((1, 3000)))


# --- the writer ---------------------------------------------------------------------------------


def drive(fs: float = 1024.0, n: int = 3000) -> TimeHistory:
    t = np.arange(n) / fs
    values = np.array([0.1 * np.sin(2 * np.pi * (1 + i) * t) for i in range(4)])
    return TimeHistory(values, fs, tuple(f"drive_{w}" for w in ("FL", "FR", "RL", "RR")),
                       ("m",) * 4)


def test_writer_mts_header(tmp_path: Path) -> None:
    path = write_rpc3(drive(), tmp_path / "drive.drv", full_scale=0.125, time_type="DRIVE")
    header = read_rpc3_header(path)
    assert header["FORMAT"] == "BINARY_IEEE_LITTLE_END"
    assert header["TIME_TYPE"] == "DRIVE"
    assert header["DATA_TYPE"] == "SHORT_INTEGER"
    assert header["INT_FULL_SCALE"] == "32752"
    assert (header["PTS_PER_FRAME"], header["PTS_PER_GROUP"]) == ("1024", "2048")
    assert (header["FRAMES"], header["SAMPLES"]) == ("3", "3000")
    assert float(header["DELTA_T"]) == 1 / 1024
    assert float(header["SCALE.CHAN_2"]) == 0.125 / 32752
    assert (header["UPPER_LIMIT.CHAN_4"], header["LOWER_LIMIT.CHAN_4"]) == ("0.125", "-0.125")
    assert (header["DESC.CHAN_3"], header["UNITS.CHAN_3"], header["MAP.CHAN_3"]) == (
        "drive_RL", "m", "3")
    assert header["PARTITIONS"] == "1"
    assert int(header["NUM_PARAMS"]) == len(header)
    # Two groups of 2048 points, the second padded; 512-byte blocks of header before.
    assert path.stat().st_size == 512 * int(header["NUM_HEADER_BLOCKS"]) + 2 * 2048 * 4 * 2


def test_writer_round_trip_within_a_step_and_pads_with_the_last_value(tmp_path: Path) -> None:
    history = drive()
    path = write_rpc3(history, tmp_path / "drive.drv", full_scale=0.125)
    back = read_rpc3(path)
    assert back.names == history.names and back.units == history.units
    assert back.fs == 1024.0 and back.n_samples == 3000
    assert np.max(np.abs(back.values - history.values)) <= 0.5 * 0.125 / 32752 * (1 + 1e-9)
    raw = np.fromfile(path, dtype="<i2", offset=512 * int(back.meta["header"]["NUM_HEADER_BLOCKS"]))
    last_group_fl = raw.reshape(2, 4, 2048)[1, 0]
    assert np.all(last_group_fl[3000 - 2048:] == last_group_fl[3000 - 2048 - 1])


def test_floating_point_round_trip_is_exact_in_float32(tmp_path: Path) -> None:
    history = drive()
    back = read_rpc3(write_rpc3(history, tmp_path / "r.rsp", floating_point=True))
    np.testing.assert_array_equal(back.values, history.values.astype(np.float32))
    assert back.meta["header"]["UPPER_LIMIT.CHAN_1"] == "0.1"  # peak 0.1 -> nice 0.1


def test_rates_a_controller_cannot_play_are_refused(tmp_path: Path) -> None:
    with pytest.raises(SampleRateError, match=r"800 Hz is not a rate an MTS controller plays; "
                                              r"use one of 1024, 512, 409.6, 256, 204.8, 128, "
                                              r"102.4 Hz"):
        write_rpc3(drive(fs=800.0), tmp_path / "x.rsp")
    assert not (tmp_path / "x.rsp").exists()
    back = read_rpc3(write_rpc3(drive(fs=800.0), tmp_path / "x.rsp", allow_any_rate=True))
    assert back.fs == 800.0
    for fs in MTS_SAMPLE_RATES:
        assert read_rpc3(write_rpc3(drive(fs=fs, n=100), tmp_path / "y.rsp")).fs == fs


def test_value_beyond_full_scale_is_refused_with_channel_time_value(tmp_path: Path) -> None:
    with pytest.raises(FullScaleError, match=r"channel 'drive_FR' is 0.0605511 m at "
                                             r"t = 0.0517578 s, beyond its full scale \+-0.06"):
        write_rpc3(drive(), tmp_path / "x.drv", full_scale=[0.125, 0.06, 0.125, 0.125])
    with pytest.raises(FullScaleError, match="3 full scales for 4 channels"):
        write_rpc3(drive(), tmp_path / "x.drv", full_scale=[0.125] * 3)
    with pytest.raises(FullScaleError, match="must be positive"):
        write_rpc3(drive(), tmp_path / "x.drv", full_scale=0.0)


def test_names_that_do_not_fit_the_header_are_refused(tmp_path: Path) -> None:
    history = TimeHistory(np.zeros((1, 10)), 1024.0, ("x" * 97,))
    with pytest.raises(drivefiles.FileFormatError, match="does not fit a 96-byte value field"):
        write_rpc3(history, tmp_path / "x.rsp")
    with pytest.raises(drivefiles.FileFormatError, match="TIME_TYPE must be one of"):
        write_rpc3(drive(), tmp_path / "x.rsp", time_type="PLAYBACK")


@pytest.mark.parametrize(
    ("peak", "nice"),
    [(0.0, 1.0), (0.1, 0.1), (0.11, 0.12), (0.123, 0.15), (49.03, 50.0), (7.0, 8.0),
     (8.5, 10.0), (1001.0, 1200.0)],
)
def test_nice_full_scale(peak: float, nice: float) -> None:
    assert nice_full_scale(peak) == pytest.approx(nice, rel=1e-12)


def test_independent_reader_agrees_with_the_writer(
        tmp_path: Path, agrees_with_rpc3_file: Callable[[Path, TimeHistory], None]) -> None:
    history = drive()
    for floating_point in (False, True):
        path = write_rpc3(history, tmp_path / "d.drv", full_scale=0.125,
                          floating_point=floating_point)
        ours = read_rpc3(path)
        assert ours.fs == 1024.0
        agrees_with_rpc3_file(path, ours)


def test_dispatch_by_extension(tmp_path: Path) -> None:
    for extension in (".rsp", ".drv", ".tim", ".RPC"):
        path = drivefiles.write(drive(), tmp_path / f"x{extension}", full_scale=0.125)
        assert drivefiles.read(path).n_samples == 3000
