"""nCode DAC: the interop files against their own header statistics, round trips, errors.

Interop files skip where ``../shared/interop`` is absent; damaged files are made from a DAC
file rigdrive writes itself.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import drivefiles
from drivefiles import HeaderError, TimeHistory, TruncatedFileError, read_dac, write_dac

FILES = ["fedem_kerb_lhfz.dac", "fedem_kerb_lhfx.dac"]
Interop = Callable[[str], Path]


@pytest.mark.parametrize("name", FILES, ids=["lhfz", "lhfx"])
def test_interop_file_agrees_with_its_header_statistics(interop: Interop, name: str) -> None:
    history = read_dac(interop(name))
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


def test_names_come_from_the_header_title(interop: Interop) -> None:
    assert read_dac(interop(FILES[0])).names == ("001 LHF Wheel Vertic",)
    assert read_dac(interop(FILES[1])).names == ("009 LHF Wheel Fore/A",)


@pytest.mark.parametrize("name", FILES, ids=["lhfz", "lhfx"])
def test_rewriting_an_interop_file_reproduces_ncode_header_bytes(interop: Interop, name: str,
                                                                 tmp_path: Path) -> None:
    path = interop(name)
    written = write_dac(read_dac(path), tmp_path / "copy.dac").read_bytes()
    original = path.read_bytes()
    assert len(written) == len(original)
    assert written[:512] == original[:512]
    assert written[512:512 + 4 * 4001] == original[512:512 + 4 * 4001]


def test_little_endian_file_reads_the_same(own_files: dict[str, Path], tmp_path: Path) -> None:
    source = own_files["kerb.dac"]
    original = source.read_bytes()
    swapped = np.frombuffer(original, dtype=">u4").astype("<u4").tobytes()
    # Text fields are bytes, not words: put them back unswapped.
    swapped = swapped[:356] + original[356:512] + swapped[512:]
    path = tmp_path / "little.dac"
    path.write_bytes(swapped)
    history = read_dac(path)
    assert history.meta["byte_order"] == "little"
    np.testing.assert_array_equal(history.values, read_dac(source).values)
    assert history.names == read_dac(source).names


def test_round_trip_of_float32_values_and_rate(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    values = rng.normal(size=1000).astype(np.float32).astype(np.float64)
    history = TimeHistory(values, 409.6, ("acc_z_FL",), ("m/s^2",))
    back = read_dac(write_dac(history, tmp_path / "a.dac"))
    np.testing.assert_array_equal(back.values, history.values)
    assert back.fs == 409.6
    assert back.names == ("acc_z_FL",) and back.units == ("m/s^2",)


def test_blank_title_falls_back_to_the_file_stem(own_files: dict[str, Path],
                                                 tmp_path: Path) -> None:
    raw = bytearray(own_files["kerb.dac"].read_bytes())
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


@pytest.mark.parametrize(
    ("target", "expected"),
    [("out/", ["out/a.dac", "out/b.dac"]), ("out", ["out/a.dac", "out/b.dac"]),
     ("drive_{channel}.dac", ["drive_a.dac", "drive_b.dac"]),
     ("run1.dac", ["run1_a.dac", "run1_b.dac"])],
)
def test_one_file_per_channel_into_a_folder_or_a_pattern(tmp_path: Path, target: str,
                                                         expected: list[str]) -> None:
    history = TimeHistory(np.arange(20.0).reshape(2, 10), 100.0, ("a", "b"), ("m", "m"))
    paths = drivefiles.write_dac_channels(history, f"{tmp_path}/{target}")
    assert paths == [tmp_path / e for e in expected]
    for path, name in zip(paths, history.names, strict=True):
        np.testing.assert_array_equal(read_dac(path).values[0], history.channel(name))
    with pytest.raises(drivefiles.FileFormatError, match=r"may only hold \{channel\}"):
        drivefiles.write_dac_channels(history, tmp_path / "x_{wheel}.dac")


def test_damaged_files_raise_named_errors(own_files: dict[str, Path], tmp_path: Path) -> None:
    original = own_files["kerb.dac"].read_bytes()
    path = tmp_path / "bad.dac"
    path.write_bytes(original[:400])
    with pytest.raises(TruncatedFileError, match="shorter than the 512-byte DAC header"):
        read_dac(path)
    path.write_bytes(original[:10_000])
    with pytest.raises(TruncatedFileError, match="4001 samples need 16516"):
        read_dac(path)
    path.write_bytes(original + b"\0" * 512)
    with pytest.raises(HeaderError, match="more than 4001 samples padded"):
        read_dac(path)
    path.write_bytes(b"\x7f" * 2048)
    with pytest.raises(HeaderError, match="not a DAC file"):
        read_dac(path)
    raw = bytearray(original)
    raw[4:8] = np.array([1e30], dtype=">f4").tobytes()
    path.write_bytes(bytes(raw))
    with pytest.raises(HeaderError, match=r"rate 1e\+30 Hz is not a sample rate"):
        read_dac(path)


def test_dispatch_by_extension(tmp_path: Path) -> None:
    history = TimeHistory(np.arange(5.0), 100.0, ("x",))
    path = drivefiles.write(history, tmp_path / "x.DAC")
    np.testing.assert_array_equal(drivefiles.read(path).values, history.values)
