"""CSV: settable delimiter and decimal mark, exact round trips, gaps and NaNs reported."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivefiles import DriveFileError, FileFormatError, TimeHistory, read_csv, write_csv


def history(fs: float) -> TimeHistory:
    rng = np.random.default_rng(7)
    return TimeHistory(rng.normal(size=(2, 700)) * 10.0 ** rng.integers(-8, 8, (2, 1)), fs,
                       ("acc_z_FL", "acc_z_FR"), ("m/s^2", "g"))


@pytest.mark.parametrize(("delimiter", "decimal"), [(",", "."), (";", ","), ("\t", ".")])
@pytest.mark.parametrize("fs", [1024.0, 409.6, 1 / 3, 800.0, 123.456789])
def test_round_trip_is_exact(tmp_path: Path, delimiter: str, decimal: str, fs: float) -> None:
    original = history(fs)
    path = write_csv(original, tmp_path / "x.csv", delimiter=delimiter, decimal=decimal)
    back = read_csv(path, delimiter=delimiter, decimal=decimal)
    np.testing.assert_array_equal(back.values, original.values)
    assert back.fs == fs
    assert back.names == original.names and back.units == original.units


def test_german_spreadsheet_layout(tmp_path: Path) -> None:
    path = tmp_path / "de.csv"
    path.write_text("time;FZ [kN]\n0,0;1,5\n0,5;-2,25\n1,0;3\n")
    back = read_csv(path, delimiter=";", decimal=",")
    np.testing.assert_array_equal(back.values, [[1.5, -2.25, 3.0]])
    assert back.fs == 2.0 and back.units == ("kN",)


def test_missing_sample_in_time_is_named(tmp_path: Path) -> None:
    path = tmp_path / "gap.csv"
    rows = [f"{i / 1000:.3f},{i}" for i in range(100) if i != 41]
    path.write_text("time,x\n" + "\n".join(rows) + "\n")
    with pytest.raises(FileFormatError, match=r"gap.csv: time is not uniform: .* \(t = 0.042 s\)"):
        read_csv(path)


@pytest.mark.parametrize("cell", ["nan", "", "inf"])
def test_non_finite_or_missing_values_name_channel_sample_time(tmp_path: Path, cell: str) -> None:
    path = tmp_path / "nan.csv"
    rows = [f"{i / 100},{1.0},{cell if i in (7, 9) else 2.0}" for i in range(20)]
    path.write_text("time,a,b\n" + "\n".join(rows) + "\n")
    with pytest.raises(DriveFileError, match=r"channel 'b' has a non-finite value .* at sample 7 "
                                             r"\(t = 0.07 s\); 2 such samples"):
        read_csv(path)


def test_same_delimiter_and_decimal_is_refused(tmp_path: Path) -> None:
    with pytest.raises(FileFormatError, match="decimal mark different from it"):
        write_csv(history(100.0), tmp_path / "x.csv", delimiter=",", decimal=",")
