"""nCode DAC: the interop files against their own header statistics, round trips, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import drivefiles
from drivefiles import HeaderError, TimeHistory, TruncatedFileError, read_dac, write_dac

INTEROP = Path(__file__).resolve().parents[2] / ".." / "shared" / "interop"
FILES = [INTEROP / "fedem_kerb_lhfz.dac", INTEROP / "fedem_kerb_lhfx.dac"]


@pytest.mark.parametrize("path", FILES, ids=["lhfz", "lhfx"])
def test_interop_file_agrees_with_its_header_statistics(path: Path) -> None:
    history = read_dac(path)
    assert history.n_channels == 1 and history.n_samples == 4001 and history.fs == 800.0
    assert history.units == ("N",)
    assert history.meta["byte_order"] == "big"
    values = history.values[0]
    stats = history.meta["header_statistics"]
    # The header holds float32 statistics: agreement to float32 precision.
    assert values.mean() == pytest.approx(stats["mean"], rel=1e-6)
    assert values.std(ddof=1) == pytest.approx(stats["std"], rel=1e-6)
    assert np.sqrt(np.mean(values**2)) == pytest.approx(stats["rms"], rel=1e-6)
    assert values.max() == stats["max"] and values.min() == stats["min"]
    assert int(np.argmax(values)) + 1 == stats["index_max"]
    assert int(np.argmin(values)) + 1 == stats["index_min"]
    assert int(np.argmax(np.abs(values))) + 1 == stats["index_abs_max"]


def test_names_come_from_the_header_title() -> None:
    assert read_dac(FILES[0]).names == ("001 LHF Wheel Vertic",)
    assert read_dac(FILES[1]).names == ("009 LHF Wheel Fore/A",)


@pytest.mark.parametrize("path", FILES, ids=["lhfz", "lhfx"])
def test_rewriting_an_interop_file_reproduces_ncode_header_bytes(path: Path,
                                                                 tmp_path: Path) -> None:
    written = write_dac(read_dac(path), tmp_path / "copy.dac").read_bytes()
    original = path.read_bytes()
    assert len(written) == len(original)
    assert written[:512] == original[:512]
    assert written[512:512 + 4 * 4001] == original[512:512 + 4 * 4001]


def test_little_endian_file_reads_the_same(tmp_path: Path) -> None:
    original = FILES[1].read_bytes()
    swapped = np.frombuffer(original, dtype=">u4").astype("<u4").tobytes()
    # Text fields are bytes, not words: put them back unswapped.
    swapped = swapped[:356] + original[356:512] + swapped[512:]
    path = tmp_path / "little.dac"
    path.write_bytes(swapped)
    history = read_dac(path)
    assert history.meta["byte_order"] == "little"
    np.testing.assert_array_equal(history.values, read_dac(FILES[1]).values)
    assert history.names == read_dac(FILES[1]).names


def test_round_trip_of_float32_values_and_rate(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    values = rng.normal(size=1000).astype(np.float32).astype(np.float64)
    history = TimeHistory(values, 409.6, ("acc_z_FL",), ("m/s^2",))
    back = read_dac(write_dac(history, tmp_path / "a.dac"))
    np.testing.assert_array_equal(back.values, history.values)
    assert back.fs == 409.6
    assert back.names == ("acc_z_FL",) and back.units == ("m/s^2",)


def test_blank_title_falls_back_to_the_file_stem(tmp_path: Path) -> None:
    raw = bytearray(FILES[0].read_bytes())
    raw[356:380] = b" " * 24
    path = tmp_path / "kerb_z.dac"
    path.write_bytes(bytes(raw))
    assert read_dac(path).names == ("kerb_z",)


def test_multi_channel_write_names_the_count_and_per_channel_files(tmp_path: Path) -> None:
    history = TimeHistory(np.ones((2, 10)), 100.0, ("a", "b"), ("N", "N"))
    with pytest.raises(drivefiles.FileFormatError, match=r"holds one channel, got 2 \(a, b\)"):
        write_dac(history, tmp_path / "x.dac")
    paths = drivefiles.write_dac_channels(history, tmp_path / "x.dac")
    assert [p.name for p in paths] == ["x_a.dac", "x_b.dac"]
    assert [read_dac(p).names for p in paths] == [("a",), ("b",)]


def test_damaged_files_raise_named_errors(tmp_path: Path) -> None:
    path = tmp_path / "bad.dac"
    path.write_bytes(FILES[0].read_bytes()[:400])
    with pytest.raises(TruncatedFileError, match="shorter than the 512-byte DAC header"):
        read_dac(path)
    path.write_bytes(FILES[0].read_bytes()[:10_000])
    with pytest.raises(TruncatedFileError, match="4001 samples need 16516"):
        read_dac(path)
    path.write_bytes(FILES[0].read_bytes() + b"\0" * 512)
    with pytest.raises(HeaderError, match="more than 4001 samples padded"):
        read_dac(path)
    path.write_bytes(b"\x7f" * 2048)
    with pytest.raises(HeaderError, match="not a DAC file"):
        read_dac(path)


def test_dispatch_by_extension(tmp_path: Path) -> None:
    history = TimeHistory(np.arange(5.0), 100.0, ("x",))
    path = drivefiles.write(history, tmp_path / "x.DAC")
    np.testing.assert_array_equal(drivefiles.read(path).values, history.values)
