"""Property tests: every writable format round-trips; damaged files raise named errors.

The damaged files are made from files rigdrive writes itself (``own_files``), so the fuzz
runs everywhere, ``../shared/interop`` or not.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import drivefiles
from drivefiles import (
    MTS_SAMPLE_RATES,
    DriveFileError,
    TimeHistory,
    read_csv,
    read_dac,
    read_rpc3,
    write_csv,
    write_dac,
    write_rpc3,
)

RPC_FILES = ["five.rsp", "partial.rsp"]
DAC_FILES = ["kerb.dac"]

SETTINGS = settings(max_examples=40, deadline=None)
names = st.text(alphabet="abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_@.-",
                min_size=1, max_size=20).filter(lambda n: not n[0].isdigit() and n != "time")
units = st.sampled_from(["", "m", "m/s^2", "g", "N", "kN", "mm"])
float32_values = st.floats(-(2.0**100), 2.0**100, allow_nan=False, width=32)


@st.composite
def histories(draw: st.DrawFn, max_channels: int = 5, fs: st.SearchStrategy[float] | None = None,
              elements: st.SearchStrategy[float] = float32_values) -> TimeHistory:
    n_channels = draw(st.integers(1, max_channels))
    n_samples = draw(st.integers(1, 5000))
    channel_names = draw(st.lists(names, min_size=n_channels, max_size=n_channels, unique=True))
    values = draw(hnp.arrays(np.float64, (n_channels, n_samples), elements=elements))
    rate = draw(fs if fs is not None else st.sampled_from(MTS_SAMPLE_RATES))
    channel_units = draw(st.lists(units, min_size=n_channels, max_size=n_channels))
    return TimeHistory(values, rate, tuple(channel_names), tuple(channel_units))


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One folder per module: examples overwrite their file instead of piling up folders."""
    return tmp_path_factory.mktemp("properties")


@SETTINGS
@given(histories())
def test_rpc3_floating_point_round_trip_is_exact(folder: Path, history: TimeHistory) -> None:
    back = read_rpc3(write_rpc3(history, folder / "x.rsp", floating_point=True))
    np.testing.assert_array_equal(back.values, history.values)
    assert (back.names, back.units, back.fs) == (history.names, history.units, history.fs)


@SETTINGS
@given(histories(elements=st.floats(-1e6, 1e6, allow_nan=False)))
def test_rpc3_short_integer_round_trip_within_half_a_step(folder: Path,
                                                          history: TimeHistory) -> None:
    back = read_rpc3(write_rpc3(history, folder / "x.rsp"))
    step = np.array([float(back.meta["header"][f"SCALE.CHAN_{c}"])
                     for c in range(1, history.n_channels + 1)])
    error = np.abs(back.values - history.values)
    assert np.all(error <= 0.5 * step[:, np.newaxis] * (1 + 1e-9) + 1e-300)
    assert (back.names, back.units, back.fs) == (history.names, history.units, history.fs)


@SETTINGS
@given(histories(max_channels=4, elements=st.floats(-1e3, 1e3, allow_nan=False)),
       st.booleans())
def test_independent_reader_reads_what_write_rpc3_writes(
        folder: Path, agrees_with_rpc3_file: Callable[[Path, TimeHistory], None],
        history: TimeHistory, floating_point: bool) -> None:
    path = write_rpc3(history, folder / "x.rsp", floating_point=floating_point)
    ours = read_rpc3(path)
    assert (ours.names, ours.units, ours.fs) == (history.names, history.units, history.fs)
    agrees_with_rpc3_file(path, ours)


@SETTINGS
@given(histories(max_channels=1, fs=st.sampled_from([100.0, 409.6, 800.0, 1024.0, 2000.0])),
       st.sampled_from(["<", ">"]))
def test_dac_round_trip_is_exact_in_both_byte_orders(folder: Path, history: TimeHistory,
                                                     order: str) -> None:
    history = history.renamed({history.names[0]: history.names[0][:24]})
    path = write_dac(history, folder / "x.dac")
    if order == "<":  # the writer is big-endian; swap words (not text) to test the other order
        raw = path.read_bytes()
        swapped = np.frombuffer(raw, dtype=">u4").astype("<u4").tobytes()
        path.write_bytes(swapped[:356] + raw[356:512] + swapped[512:])
    back = read_dac(path)
    np.testing.assert_array_equal(back.values, history.values)
    assert (back.names, back.units, back.fs) == (history.names, history.units, history.fs)


@SETTINGS
@given(histories(fs=st.floats(0.01, 1e5),
                 elements=st.floats(allow_nan=False, allow_infinity=False)),
       st.sampled_from([(",", "."), (";", ","), ("\t", ".")]))
def test_csv_round_trip_is_exact(folder: Path, history: TimeHistory,
                                 separators: tuple[str, str]) -> None:
    assume(history.n_samples >= 2)  # a CSV needs two rows to give a rate
    delimiter, decimal = separators
    path = write_csv(history, folder / "x.csv", delimiter=delimiter, decimal=decimal)
    back = read_csv(path, delimiter=delimiter, decimal=decimal)
    np.testing.assert_array_equal(back.values, history.values)
    assert (back.names, back.units) == (history.names, history.units)
    assert back.fs == pytest.approx(history.fs, rel=1e-12)


@SETTINGS
@given(histories(fs=st.floats(0.01, 1e5),
                 elements=st.floats(allow_nan=False, allow_infinity=False)))
def test_dataframe_round_trip_is_exact_and_keeps_the_units(history: TimeHistory) -> None:
    assume(history.n_samples >= 2)  # a time index needs two rows to give a rate
    frame = history.to_dataframe()
    assert frame.index.name == "time" and list(frame.columns) == list(history.names)
    np.testing.assert_array_equal(frame.index.to_numpy(), history.time)
    back = TimeHistory.from_dataframe(frame, meta={"source": "frame"})
    np.testing.assert_array_equal(back.values, history.values)
    assert (back.names, back.units, back.meta) == (history.names, history.units,
                                                   {"source": "frame"})
    assert back.fs == pytest.approx(history.fs, rel=1e-9)


def test_a_frame_made_and_changed_by_pandas_becomes_a_history() -> None:
    import pandas as pd

    fs = 512.0
    t = np.arange(1024) / fs
    frame = pd.DataFrame({"acc_z_FL": np.sin(2 * np.pi * 4 * t), "speed": 2.0 + 0 * t},
                         index=pd.Index(t, name="time"))
    frame.attrs["units"] = {"acc_z_FL": "g", "speed": "m/s"}
    every_other = TimeHistory.from_dataframe(frame.iloc[::2] * 2.0)
    assert every_other.fs == pytest.approx(fs / 2)
    assert every_other.units == ("g", "m/s")  # pandas keeps attrs through both operations
    np.testing.assert_array_equal(every_other.channel("acc_z_FL"),
                                  2.0 * np.sin(2 * np.pi * 4 * t[::2]))
    given = TimeHistory.from_dataframe(frame, units={"acc_z_FL": "m/s^2"})
    assert given.units == ("m/s^2", "")
    with pytest.raises(DriveFileError, match=r"uniform|increasing"):
        TimeHistory.from_dataframe(frame.drop(frame.index[100]))


# --- fuzzing the readers with damaged files -----------------------------------------------------

ALLOWED = (DriveFileError,)


def read_or_named_error(path: Path) -> None:
    try:
        drivefiles.read(path)
    except ALLOWED:
        pass
    except (IndexError, KeyError, struct.error, ZeroDivisionError, OverflowError,
            MemoryError, TypeError) as exc:
        raise AssertionError(f"{type(exc).__name__} instead of a DriveFileError: {exc}") from exc
    except ValueError as exc:  # DriveFileError is a ValueError; anything else is not allowed
        raise AssertionError(f"bare ValueError: {exc}") from exc


header_values = st.one_of(
    st.sampled_from(["", "0", "-1", "1", "2", "3", "1e400", "nan", "inf", "-inf", "1.5",
                     "99999999999999999999", "1024", "2048", "7", "abc", "3.906250E-003",
                     "BINARY_IEEE_BIG_END", "FLOATING_POINT", "SHORT_INTEGER", "ASCII", "0.0"]),
    st.text(alphabet=st.characters(min_codepoint=1, max_codepoint=255), max_size=96),
)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(RPC_FILES), st.data())
def test_mutated_rpc3_headers_raise_named_errors(folder: Path, own_files: dict[str, Path],
                                                 source: str, data: st.DataObject) -> None:
    raw = bytearray(own_files[source].read_bytes())
    n_params = int(raw[2 * 128 + 32:3 * 128].rstrip(b"\0"))
    for _ in range(data.draw(st.integers(1, 3))):
        record = data.draw(st.integers(0, n_params - 1)) * 128
        value = data.draw(header_values).encode("latin-1")[:96]
        raw[record + 32:record + 128] = value.ljust(96, b"\0")
    path = folder / "mutated.rsp"
    path.write_bytes(bytes(raw))
    read_or_named_error(path)


@settings(max_examples=100, deadline=None)
@given(st.sampled_from([*RPC_FILES, *DAC_FILES, "lab.csv"]), st.data())
def test_truncated_and_bit_flipped_files_raise_named_errors(folder: Path,
                                                            own_files: dict[str, Path],
                                                            source: str,
                                                            data: st.DataObject) -> None:
    raw = bytearray(own_files[source].read_bytes())
    cut = data.draw(st.integers(0, len(raw)))
    raw = raw[:cut] if data.draw(st.booleans()) else raw
    for _ in range(data.draw(st.integers(0, 4))):
        if raw:
            position = data.draw(st.integers(0, min(len(raw), 1024) - 1))
            raw[position] = data.draw(st.integers(0, 255))
    path = folder / f"damaged{Path(source).suffix}"
    path.write_bytes(bytes(raw))
    read_or_named_error(path)
