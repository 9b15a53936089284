"""Field-data preparation: channel maps, SI units, resampling, clipping, the report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import drivefiles
from drivefiles import TimeHistory
from rig_models import CONTROL_CHANNELS, GRAVITY
from rigdrive.errors import InputError, UnitError
from rigdrive.preprocess import (
    DataReport,
    find_clipping,
    load_field_data,
    parse_channel_map,
    prepare_field_data,
    resample,
    si_factor,
    to_si,
)


def field_history(fs: float = 512.0, seconds: float = 4.0, unit: str = "g") -> TimeHistory:
    t = np.arange(int(fs * seconds)) / fs
    values = np.array([0.1 * (i + 1) * np.sin(2 * np.pi * (3 + i) * t + i) for i in range(4)])
    return TimeHistory(values, fs, ("LF", "RF", "LR", "RR"), (unit,) * 4, {"source": "field"})


# --- channel maps -------------------------------------------------------------------------------


def test_channel_map_from_command_line_text() -> None:
    assert parse_channel_map(" LF=acc_z_FL, RF = acc_z_FR ,") == {
        "LF": "acc_z_FL", "RF": "acc_z_FR",
    }


def test_channel_map_from_toml(tmp_path: Path) -> None:
    path = tmp_path / "map.toml"
    path.write_text('[channels]\nLF = "acc_z_FL"\n"Right front" = "acc_z_FR"\n')
    assert parse_channel_map(path) == {"LF": "acc_z_FL", "Right front": "acc_z_FR"}
    assert parse_channel_map(str(path)) == {"LF": "acc_z_FL", "Right front": "acc_z_FR"}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("LF=acc_z_FL,RF", "'RF' is not of the form"),
        ("LF=acc_z_FL,LF=acc_z_FR", "'LF' is given twice"),
        ("LF=acc_z_FL,RF=acc_z_FL", "several channels map to acc_z_FL"),
        ("LF=", "empty name"),
    ],
)
def test_bad_channel_map_text_names_the_entry(text: str, message: str) -> None:
    with pytest.raises(InputError, match=message):
        parse_channel_map(text)


def test_toml_channel_map_without_table_is_named(tmp_path: Path) -> None:
    path = tmp_path / "map.toml"
    path.write_text('LF = "acc_z_FL"\n')
    with pytest.raises(InputError, match=r"map.toml: needs a \[channels\] table"):
        parse_channel_map(path)
    with pytest.raises(FileNotFoundError, match=r"nothere\.toml"):
        parse_channel_map(tmp_path / "nothere.toml")


# --- units --------------------------------------------------------------------------------------


def test_one_gravity_weighs_the_model_and_converts_g() -> None:
    # The standard value (exact by definition): a load cell's g, a file in g and the model's
    # weight on its tyres are one number.
    assert GRAVITY == 9.80665
    assert si_factor("g") == GRAVITY



@pytest.mark.parametrize(
    ("unit", "si", "factor"),
    [
        ("g", "m/s^2", GRAVITY), ("G", "m/s^2", GRAVITY),
        ("m/s^2", "m/s^2", 1.0), ("m/s²", "m/s^2", 1.0), ("m/s2", "m/s^2", 1.0),
        ("mm/s^2", "m/s^2", 1e-3), ("cm/s^2", "m/s^2", 1e-2), ("ft/s^2", "m/s^2", 0.3048),
        ("m", "m", 1.0), ("mm", "m", 1e-3), ("cm", "m", 1e-2), ("um", "m", 1e-6),
        ("in", "m", 0.0254), ("N", "N", 1.0), ("kN", "N", 1e3), ("lbf", "N", 4.4482216152605),
    ],
)
def test_to_si_scales_by_the_exact_factor(unit: str, si: str, factor: float) -> None:
    history = field_history(unit=unit)
    converted, notes = to_si(history)
    assert converted.units == (si,) * 4
    np.testing.assert_array_equal(converted.values, history.values * factor)
    assert len(notes) == (4 if factor != 1.0 else 0)


def test_to_si_notes_unitless_channels_and_keeps_them() -> None:
    history = field_history(unit="")
    converted, notes = to_si(history)
    np.testing.assert_array_equal(converted.values, history.values)
    assert notes[0] == "LF has no unit; kept as is (assumed SI)"


def test_unknown_unit_names_channel_and_unit() -> None:
    history = field_history().with_values(
        field_history().values, units=("g", "g", "furlong", "g")
    )
    with pytest.raises(UnitError, match=r"channel 'LR': unknown unit 'furlong'"):
        to_si(history)


# --- resampling ---------------------------------------------------------------------------------


def test_resample_doubles_rate_and_keeps_a_band_limited_sine() -> None:
    history = field_history(fs=512.0, seconds=8.0)
    resampled, note = resample(history, 1024.0)
    assert resampled.fs == 1024.0
    assert resampled.n_samples == 2 * history.n_samples
    assert note == "resampled LF, RF, LR, RR from 512 Hz to 1024 Hz (polyphase, up 2 / down 1)"
    # Away from the ends (filter transients), the upsampled sine is the sine on the finer grid.
    t = resampled.time
    expected = 0.1 * np.sin(2 * np.pi * 3 * t)
    middle = slice(200, -200)
    np.testing.assert_allclose(resampled.values[0, middle], expected[middle], atol=2e-4)


def test_resample_with_a_rational_factor() -> None:
    history = field_history(fs=800.0)
    resampled, note = resample(history, 1024.0)
    assert "up 32 / down 25" in note
    assert resampled.n_samples == history.n_samples * 32 // 25


def test_resample_refuses_an_irrational_ratio() -> None:
    with pytest.raises(InputError, match=r"no fraction p/q with q <= 1000"):
        resample(field_history(fs=1000.3), 1024.0)  # best 821/802 is 2.1e-6 off


def test_resample_to_the_same_rate_is_identity() -> None:
    history = field_history()
    same, note = resample(history, history.fs)
    assert same is history
    assert "no resampling" in note


# --- clipping -----------------------------------------------------------------------------------


def test_clipping_found_at_maximum_with_time_and_length() -> None:
    fs = 100.0
    signal = np.sin(2 * np.pi * np.arange(1000) / 200.0) * 60.0
    clipped = np.clip(signal, -100.0, 49.03)
    # One long flat top of the first half-wave reaches a maximum 12 samples long? Count it.
    flat = np.flatnonzero(clipped == 49.03)
    history = TimeHistory(clipped, fs, ("acc_z_FL",), ("m/s^2",))
    warnings = find_clipping(history)
    assert len(warnings) == 1
    first_run = flat[: np.argmax(np.diff(flat) > 1) + 1]
    assert warnings[0].startswith(
        f"acc_z_FL is flat at its maximum 49.03 m/s^2 for {first_run.size} samples at "
        f"{first_run[0] / fs:.4g} s (clipped?)"
    )
    assert warnings[0].endswith("; 5 such runs")


def test_clipping_at_full_scale_from_meta_and_no_false_alarm() -> None:
    values = np.array([0.0, 1.0, 2.0, 2.0, 2.0, 2.0, 2.0, 1.0, 3.0, -1.0])
    history = TimeHistory(values, 10.0, ("x",), meta={"full_scale": {"x": 2.0}})
    warnings = find_clipping(history)
    assert warnings == ["x is flat at full scale 2 for 5 samples at 0.2 s (clipped?)"]
    assert find_clipping(history.with_values(values), min_run=6) == []
    smooth = field_history()
    assert find_clipping(smooth) == []


def test_constant_channel_is_reported() -> None:
    history = TimeHistory(np.full(50, 0.5), 10.0, ("dead",), ("g",))
    assert find_clipping(history) == [
        "dead is constant at 0.5 g for the whole record (dead sensor?)"
    ]


# --- the whole preparation ----------------------------------------------------------------------


def test_prepare_renames_converts_resamples_and_reports() -> None:
    history = field_history(fs=512.0, unit="g")
    channel_map = {"LF": "acc_z_FL", "RF": "acc_z_FR", "LR": "acc_z_RL", "RR": "acc_z_RR",
                   "LM": "acc_z_ML"}
    required = CONTROL_CHANNELS
    prepared, report = prepare_field_data(
        history, fs=1024.0, channel_map=channel_map, required=required
    )
    assert prepared.names == tuple(required)
    assert prepared.units == ("m/s^2",) * 4
    assert prepared.fs == 1024.0
    assert report.notes[0] == (
        "renamed LF -> acc_z_FL, RF -> acc_z_FR, LR -> acc_z_RL, RR -> acc_z_RR"
    )
    assert "converted acc_z_FL from g to m/s^2 (x 9.80665)" in report.notes
    assert report.notes[-1].endswith("from 512 Hz to 1024 Hz (polyphase, up 2 / down 1)")
    assert report.warnings == (
        "channel map entries not in the data: LM (available: LF, RF, LR, RR)",
    )
    # Peak of the rescaled sine: 0.1 g -> 0.980665 m/s^2 (within the resampling ripple).
    assert np.max(np.abs(prepared.values[0])) == pytest.approx(0.1 * GRAVITY, rel=1e-3)
    assert report.as_dict() == {"notes": list(report.notes), "warnings": list(report.warnings)}


def test_prepare_with_a_map_keeps_only_mapped_and_rigdrive_channels() -> None:
    history = field_history(fs=1024.0, unit="m/s^2")
    history = history.renamed({"RR": "acc_y_RR"})
    prepared, report = prepare_field_data(history, fs=1024.0, channel_map="LF=acc_z_FL",
                                          required=["acc_z_FL"])
    assert prepared.names == ("acc_z_FL", "acc_y_RR")
    assert "not mapped, not used: RF, LR" in report.notes
    with pytest.raises(InputError, match=r"missing channels acc_z_FR, acc_z_RR; available: "
                                         r"acc_z_FL, acc_y_RR"):
        prepare_field_data(history, fs=1024.0, channel_map={"LF": "acc_z_FL"},
                           required=["acc_z_FL", "acc_z_FR", "acc_z_RR"])


def test_prepare_without_a_map_keeps_every_channel() -> None:
    prepared, _ = prepare_field_data(field_history(unit="m/s^2"), fs=512.0)
    assert prepared.names == ("LF", "RF", "LR", "RR")


def test_a_channel_named_as_a_map_target_gives_way_to_the_mapped_one() -> None:
    history = field_history(unit="m/s^2").renamed({"RF": "acc_z_FL"})
    prepared, _ = prepare_field_data(history, fs=512.0, channel_map={"LF": "acc_z_FL"})
    assert prepared.names == ("acc_z_FL",)
    np.testing.assert_array_equal(prepared.values[0], history.channel("LF"))


def test_load_field_data_reads_and_prepares(tmp_path: Path) -> None:
    path = drivefiles.write_csv(field_history(fs=256.0, unit="g"), tmp_path / "field.csv")
    prepared, report = load_field_data(path, fs=512.0, channel_map="LF=acc_z_FL,RR=acc_z_RR")
    assert prepared.fs == 512.0
    assert prepared.names == ("acc_z_FL", "acc_z_RR") and prepared.units == ("m/s^2",) * 2
    assert report.notes[0].startswith(f"read {path}: 2 channels, 1024 samples at 256 Hz")
    assert report.notes[1] == "not mapped, not read: RF, LR"
    assert isinstance(report, DataReport)


def test_load_field_data_reads_only_the_channels_asked_for(tmp_path: Path) -> None:
    path = drivefiles.write_csv(field_history(fs=256.0, unit="g"), tmp_path / "field.csv")
    prepared, report = load_field_data(path, fs=256.0,
                                       channel_map="LF=acc_z_FL,RR=acc_z_RR,RF=acc_y_FL",
                                       only=("acc_z_FL", "acc_z_RR", "acc_z_RL"))
    assert prepared.names == ("acc_z_FL", "acc_z_RR")
    assert report.notes[0].startswith(f"read {path}: 2 channels")
    assert report.notes[1:3] == ("not used by this command, not read: RF",
                                 "not mapped, not read: LR")
    assert not report.warnings  # the map's RF entry is in the file: not "unused"


def test_channels_left_out_by_only_are_named_once_and_missing_ones_against_all(
        tmp_path: Path) -> None:
    """A channel left out is not also "not mapped"; a required channel the file lacks is
    named with every channel the selection holds, read or not."""
    history = field_history(fs=256.0, unit="g").renamed({"LR": "acc_y_RL"})
    path = drivefiles.write_csv(history, tmp_path / "field.csv")
    control = ("acc_z_FL", "acc_z_FR", "acc_z_RL", "acc_z_RR")
    _, report = load_field_data(path, fs=256.0, channel_map="LF=acc_z_FL,RR=acc_z_RR",
                                only=control)
    assert report.notes[1:3] == ("not used by this command, not read: acc_y_RL",
                                 "not mapped, not read: RF")
    with pytest.raises(InputError, match=r"missing channels acc_z_FR, acc_z_RL; available: "
                                         r"acc_z_FL, acc_z_RR, acc_y_RL$"):
        load_field_data(path, fs=256.0, channel_map="LF=acc_z_FL,RR=acc_z_RR",
                        only=control, required=control)


def test_load_field_data_reports_a_gap_in_the_time_column(tmp_path: Path) -> None:
    path = tmp_path / "gap.csv"
    rows = [f"{i / 100:.2f},{np.sin(i / 10):.6f}" for i in range(50) if i != 23]
    path.write_text("time,acc [g]\n" + "\n".join(rows) + "\n")
    with pytest.raises(drivefiles.DriveFileError, match=r"t = 0.24 s"):
        load_field_data(path, fs=100.0, channel_map="acc=acc_z_FL")
