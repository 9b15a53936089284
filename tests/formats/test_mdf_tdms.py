"""MDF4 and TDMS readers: files written here with asammdf and npTDMS, read back."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import drivefiles
from drivefiles import DriveFileError, RasterError, UnsupportedFormatError, read_mdf, read_tdms

FS = 512.0
TIME = np.arange(1000) / FS
SIGNALS = {"LF": np.sin(2 * np.pi * 3 * TIME), "RF": np.cos(2 * np.pi * 5 * TIME)}


def write_mdf(path: Path, groups: list[tuple[np.ndarray, dict[str, np.ndarray]]]) -> Path:
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    for time, signals in groups:
        mdf.append([Signal(v, time, name=n, unit="g") for n, v in signals.items()])
    mdf.save(path, overwrite=True)
    mdf.close()
    return path


def write_tdms(path: Path, channels: list[tuple[str, str, np.ndarray, dict[str, Any]]]) -> Path:
    from nptdms import ChannelObject, TdmsWriter

    with TdmsWriter(path) as writer:
        writer.write_segment([ChannelObject(g, n, d, properties=p) for g, n, d, p in channels])
    return path


def test_mdf_round_trip_values_names_units_rate(tmp_path: Path) -> None:
    path = write_mdf(tmp_path / "f.mf4", [(TIME, SIGNALS)])
    history = drivefiles.read(path)
    assert history.names == ("LF", "RF") and history.units == ("g", "g")
    assert history.fs == pytest.approx(FS, rel=1e-12)
    np.testing.assert_array_equal(history.values, np.vstack(list(SIGNALS.values())))


def test_mdf_groups_on_one_raster_are_merged(tmp_path: Path) -> None:
    path = write_mdf(tmp_path / "f.mf4", [(TIME, {"LF": SIGNALS["LF"]}),
                                          (TIME, {"RF": SIGNALS["RF"]})])
    assert read_mdf(path).names == ("LF", "RF")


def test_mdf_different_rasters_are_refused_unless_selected(tmp_path: Path) -> None:
    slow = np.arange(500) / 256.0
    path = write_mdf(tmp_path / "f.mf4", [(TIME, SIGNALS), (slow, {"T": np.zeros(500)})])
    with pytest.raises(RasterError, match=r"2 different time bases.*\(the rates differ: 256 Hz "
                                          r"against 512 Hz\): 1000 samples at 512 Hz from 0 s "
                                          r"\(0/LF, 0/RF\); 500 samples at 256 Hz from 0 s "
                                          r"\(1/T\)"):
        read_mdf(path)
    assert read_mdf(path, ["RF", "LF"]).names == ("RF", "LF")
    assert read_mdf(path, ["T"]).fs == 256.0


def test_mdf_time_gap_is_named(tmp_path: Path) -> None:
    time = np.delete(TIME, 300)
    path = write_mdf(tmp_path / "f.mf4", [(time, {"LF": np.delete(SIGNALS["LF"], 300)})])
    with pytest.raises(DriveFileError, match=r"time is not uniform: .*\(t = 0.587891 s\)"):
        read_mdf(path)


def test_tdms_waveform_channels(tmp_path: Path) -> None:
    props = {"wf_increment": 1 / FS, "wf_start_offset": 0.0, "unit_string": "m/s^2"}
    path = write_tdms(tmp_path / "f.tdms", [("road", n, v, props) for n, v in SIGNALS.items()])
    history = drivefiles.read(path)
    assert history.names == ("LF", "RF") and history.units == ("m/s^2", "m/s^2")
    assert history.fs == FS
    np.testing.assert_array_equal(history.values, np.vstack(list(SIGNALS.values())))
    assert history.meta["groups"] == {"road": ["LF", "RF"]}


def test_tdms_time_channel_is_the_time_base(tmp_path: Path) -> None:
    path = write_tdms(tmp_path / "f.tdms", [("road", "Time", TIME, {}),
                                            ("road", "LF", SIGNALS["LF"], {"unit_string": "g"})])
    history = read_tdms(path)
    assert history.names == ("LF",) and history.fs == pytest.approx(FS, rel=1e-12)


def test_tdms_mixed_rates_and_missing_time_base_are_refused(tmp_path: Path) -> None:
    path = write_tdms(tmp_path / "f.tdms", [
        ("a", "LF", SIGNALS["LF"], {"wf_increment": 1 / FS}),
        ("a", "RF", SIGNALS["RF"], {"wf_increment": 2 / FS}),
    ])
    with pytest.raises(RasterError, match="2 different time bases"):
        read_tdms(path)
    path = write_tdms(tmp_path / "g.tdms", [("a", "LF", SIGNALS["LF"], {})])
    with pytest.raises(RasterError, match="channel a/LF has no time base"):
        read_tdms(path)


def test_missing_extra_says_what_to_install(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    # A None entry in sys.modules makes the import fail as if the package were absent.
    monkeypatch.setitem(sys.modules, "asammdf", None)
    monkeypatch.setitem(sys.modules, "nptdms", None)
    with pytest.raises(UnsupportedFormatError, match=r"pip install 'rigdrive\[mdf\]'"):
        read_mdf(tmp_path / "x.mf4")
    with pytest.raises(UnsupportedFormatError, match=r"pip install 'rigdrive\[tdms\]'"):
        read_tdms(tmp_path / "x.tdms")


def test_damaged_file_is_a_format_error(tmp_path: Path) -> None:
    path = tmp_path / "junk.mf4"
    path.write_bytes(b"not an mdf file" * 10)
    with pytest.raises(drivefiles.FileFormatError, match=r"junk\.mf4: not a readable MDF file"):
        read_mdf(path)
    path = tmp_path / "junk.tdms"
    path.write_bytes(b"not a tdms file" * 10)
    with pytest.raises(drivefiles.FileFormatError, match=r"junk\.tdms: not a readable TDMS file"):
        read_tdms(path)


def test_mdf_cycle_count_beyond_its_data_is_refused_before_reading(tmp_path: Path) -> None:
    import struct
    import tracemalloc

    from asammdf import MDF

    path = write_mdf(tmp_path / "f.mf4", [(TIME, SIGNALS)])
    mdf = MDF(path)
    address = mdf.groups[0].channel_group.address
    mdf.close()
    raw = bytearray(path.read_bytes())
    at = raw.find(struct.pack("<Q", TIME.size), address)  # cycles_nr of the channel group
    raw[at:at + 8] = struct.pack("<Q", 10**12)
    path.write_bytes(bytes(raw))
    tracemalloc.start()
    try:
        with pytest.raises(drivefiles.FileFormatError,
                           match=r"announces 1000000000000 records of 24 bytes, but its data "
                                 r"blocks hold 24000 bytes"):
            read_mdf(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 100e6


def test_tdms_timestamps_and_time_units_give_the_time_base(tmp_path: Path) -> None:
    stamps = np.datetime64("2024-05-01T10:00:00") + (TIME * 1e9).astype("timedelta64[ns]")
    path = write_tdms(tmp_path / "f.tdms", [("road", "Zeitstempel", stamps, {}),
                                            ("road", "LF", SIGNALS["LF"], {"unit_string": "g"})])
    assert read_tdms(path).fs == FS
    path = write_tdms(tmp_path / "g.tdms", [
        ("road", "clock", TIME * 1e6, {"NI_UnitDescription": "us"}),
        ("road", "LF", SIGNALS["LF"], {"NI_UnitDescription": "g"})])
    history = read_tdms(path)
    assert history.names == ("LF",) and history.fs == FS and history.units == ("g",)


def test_channels_left_out_of_a_grouped_file_are_named_once(tmp_path: Path) -> None:
    """A channel left out (``only``) is named by what selected it and is not also
    "not mapped" under its group/name key."""
    from rigdrive.preprocess import load_field_data

    props = {"wf_increment": 1 / FS, "wf_start_offset": 0.0, "unit_string": "m/s^2"}
    signal = SIGNALS["LF"]
    path = write_tdms(tmp_path / "f.tdms", [
        ("front", "LF", signal, props), ("front", "Y", signal, props),
        ("rear", "LR", signal, props), ("rear", "Y", signal, props),
        ("rear", "acc_y_RR", signal, props)])
    _, report = load_field_data(path, fs=FS, channel_map="LF=acc_z_FL,LR=acc_z_RL,front/Y=acc_y_FL",
                                only=("acc_z_FL", "acc_z_RL"))
    assert report.notes[1:3] == ("not used by this command, not read: front/Y, acc_y_RR",
                                 "not mapped, not read: rear/Y")
