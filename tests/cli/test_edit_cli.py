"""``rigdrive edit`` through the real entry point: files written, damage kept by an independent
count, one-line errors with exit code 2 that leave every file as it was, and the edited target
accepted by ``session start``."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import rainflow
from scipy import signal

import drivefiles
from drivefiles import TimeHistory
from rig_models import CONTROL_CHANNELS
from rigdrive.editing import load_edit_summary
from rigdrive.metrics import band_limit

BELGIAN_BLOCK = "kevin0jung_acc_Belgium_road_half_20Kph_Pass02_DATA7.rsp"

RunCli = Callable[[list[str]], tuple[int, str, str]]
FS = 1024.0
FILE_NAMES = ("LF", "RF", "LR", "RR")
MAP = "LF=acc_z_FL,RF=acc_z_FR,LR=acc_z_RL,RR=acc_z_RR"


def rainflow_damage(values: np.ndarray, slope: float = 5.0) -> np.ndarray:
    return np.array([sum(count * rng**slope for rng, count in rainflow.count_cycles(row))
                     for row in values])


def field_csv(path: Path, *, scale: float = 1.0, duration: float = 60.0) -> Path:
    """Hub accelerations in g under file names: rough road 10-25 s and 40-48 s, smooth road
    elsewhere."""
    rng = np.random.default_rng(4)
    n = round(duration * FS)
    road_filter = signal.butter(2, [2.0, 30.0], btype="bandpass", fs=FS, output="sos")
    road = signal.sosfilt(road_filter, rng.standard_normal((4, n)), axis=-1)
    level = np.full(n, 0.05)
    for start, stop in ((10.0, 25.0), (40.0, 48.0)):
        level[round(start * FS):round(stop * FS)] = 1.0
    values = scale * 0.4 * level * road / road.std()
    return drivefiles.write_csv(TimeHistory(values, FS, FILE_NAMES, ("g",) * 4), path)


@pytest.fixture
def field(tmp_path: Path) -> Path:
    return field_csv(tmp_path / "field.csv")


def test_edit_writes_short_target_summary_and_intervals(tmp_path: Path, field: Path,
                                                        run_cli: RunCli) -> None:
    short = tmp_path / "short.csv"
    plot = tmp_path / "kept.png"
    before = field.read_bytes()
    code, out, err = run_cli(["edit", str(field), "-o", str(short), "--map", MAP,
                              "--plot", str(plot)])
    assert code == 0, err
    assert field.read_bytes() == before
    assert "round 1:" in err
    summary = load_edit_summary(short)
    assert summary is not None and summary["changed"]
    assert summary["channels"] == list(CONTROL_CHANNELS)
    edited = drivefiles.read(short)
    original = drivefiles.read(field)
    assert list(edited.names) == summary["channels"] and edited.units == ("g",) * 4
    assert 23.0 <= edited.duration <= 30.0, edited.duration
    ratio = rainflow_damage(band_limit(edited.values, FS)) / rainflow_damage(
        band_limit(original.values, FS))
    assert ((0.98 <= ratio) & (ratio <= 1.02)).all(), ratio
    assert f"time kept: {edited.duration:.6g} s of 60 s" in out
    for name in summary["channels"]:
        line = next(row for row in out.splitlines() if row.startswith(name))
        assert float(line.split()[1]) == pytest.approx(summary["damage_kept"][name], abs=1e-4)
    assert "no model given: the rig's limits were not checked" in out
    assert (tmp_path / "short.csv.kept.csv").is_file() and summary["intervals_csv"] == \
        "short.csv.kept.csv"
    assert plot.read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    assert f"wrote {short}, {tmp_path / 'short.csv.kept.csv'}, {short}.edit.json, {plot}" in out


@pytest.mark.parametrize("group", ["Hubs/", ""])
def test_edit_takes_map_entries_by_group_and_name(tmp_path: Path, field: Path, run_cli: RunCli,
                                                  group: str) -> None:
    from nptdms import ChannelObject, TdmsWriter

    history = drivefiles.read(field)
    tdms = tmp_path / "field.tdms"
    with TdmsWriter(tdms) as writer:
        writer.write_segment([ChannelObject("Hubs", name, values, properties={
            "wf_increment": 1 / FS, "unit_string": "g"})
            for name, values in zip(history.names, history.values, strict=True)])
    channel_map = ",".join(f"{group}{entry}" for entry in MAP.split(","))
    code, _, err = run_cli(["edit", str(tdms), "-o", str(tmp_path / "short.csv"), "--map",
                            channel_map])
    assert code == 0, err
    assert "channel map entries not in" not in err
    assert drivefiles.read(tmp_path / "short.csv").names == CONTROL_CHANNELS


def test_json_output_and_selected_channels(tmp_path: Path, field: Path,
                                           run_cli: RunCli) -> None:
    code, out, err = run_cli(["edit", str(field), "-o", str(tmp_path / "short.rsp"), "--map",
                              MAP, "--channels", "acc_z_FL, acc_z_RR", "--keep-damage", "0.95",
                              "--json"])
    assert code == 0, err
    printed = json.loads(out)
    assert printed["channels"] == ["acc_z_FL", "acc_z_RR"]
    assert printed["settings"]["keep_damage"] == 0.95
    assert "envelope" not in printed and "psd_curves" not in printed
    assert all(ratio >= 0.95 for ratio in printed["damage_kept"].values())
    assert drivefiles.read(tmp_path / "short.rsp").n_channels == 4


@pytest.mark.parametrize(("arguments", "message"), [
    (["--keep-damage", "1.5"], "keep_damage must be 0 < keep_damage <= 1, got 1.5"),
    (["--channels", "acc_z_FL,acc_z_XX"], "acc_z_XX not in the target"),
    (["--min-cut", "0.1"], "min_cut must be at least twice the blend"),
    (["--band", "60", "10"], "band"),
])
def test_bad_options_end_with_one_line_and_exit_code_2(tmp_path: Path, field: Path,
                                                       run_cli: RunCli, arguments: list[str],
                                                       message: str) -> None:
    code, _, err = run_cli(["edit", str(field), "-o", str(tmp_path / "short.csv"), "--map",
                            MAP, *arguments])
    assert code == 2
    assert err.startswith("rigdrive: error: ") and message in err
    assert len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["field.csv"]


def test_output_over_the_source_or_of_unknown_format_is_refused(tmp_path: Path, field: Path,
                                                                 run_cli: RunCli) -> None:
    before = field.read_bytes()
    code, _, err = run_cli(["edit", str(field), "-o", str(tmp_path / "." / "field.csv")])
    assert code == 2 and "would overwrite the input" in err
    code, _, err = run_cli(["edit", str(field), "-o", str(tmp_path / "short.mf4")])
    assert code == 2 and "cannot be written as '.mf4'" in err
    code, _, err = run_cli(["edit", str(tmp_path / "missing.csv"), "-o",
                            str(tmp_path / "short.csv")])
    assert code == 2 and "missing.csv" in err
    assert field.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["field.csv"]


def test_target_without_low_damage_stretch_is_written_unchanged(tmp_path: Path,
                                                                 run_cli: RunCli) -> None:
    t = np.arange(round(30 * FS)) / FS
    steady = TimeHistory(np.sin(2 * np.pi * 9.0 * t)[np.newaxis], FS, ("acc_z_FL",), ("g",))
    source = drivefiles.write_csv(steady, tmp_path / "steady.csv")
    code, out, err = run_cli(["edit", str(source), "-o", str(tmp_path / "short.csv")])
    assert code == 0, err
    assert "no low-damage stretch of 1 s or more: the target is left as it is" in out
    np.testing.assert_allclose(drivefiles.read(tmp_path / "short.csv").values, steady.values,
                               atol=1e-12)
    summary = load_edit_summary(tmp_path / "short.csv")
    assert summary is not None and summary["changed"] is False and summary["joins"] == []


def test_model_checks_the_limits_and_refuses_a_target_beyond_them(tmp_path: Path,
                                                                   run_cli: RunCli) -> None:
    gentle = field_csv(tmp_path / "gentle.csv", scale=0.02)
    code, out, err = run_cli(["edit", str(gentle), "-o", str(tmp_path / "short.csv"), "--map",
                              MAP, "--model", "mid_size_tractor"])
    assert code == 0, err
    assert "rig limits (mid-size tractor" in out and "within; peak use stroke" in out
    summary = load_edit_summary(tmp_path / "short.csv")
    assert summary is not None and summary["limits"]["checked"] and summary["limits"]["within"]

    rough = field_csv(tmp_path / "rough.csv", scale=3.0)
    code, _, err = run_cli(["edit", str(rough), "-o", str(tmp_path / "rough_short.csv"),
                            "--map", MAP, "--model", "mid_size_tractor"])
    assert code == 2 and "the edited target's drive leaves the rig's limits" in err
    assert not (tmp_path / "rough_short.csv").exists()
    assert not (tmp_path / "rough_short.csv.edit.json").exists()


def test_session_start_accepts_an_edited_target(tmp_path: Path, run_cli: RunCli) -> None:
    gentle = field_csv(tmp_path / "gentle.csv", scale=0.02)
    short = tmp_path / "short.rsp"
    code, _, err = run_cli(["edit", str(gentle), "-o", str(short), "--map", MAP])
    assert code == 0, err
    code, _, err = run_cli(["session", "start", str(tmp_path / "session"), "--model",
                            "mid_size_tractor", "--target", str(short)])
    assert code == 0, err
    manifest = json.loads((tmp_path / "session" / "manifest.json").read_text())
    assert manifest["target"]["samples"] == round(drivefiles.read(short).duration * 1024)


def test_help_lists_edit(run_cli: RunCli) -> None:
    code, out, _ = run_cli(["--help"])
    assert code == 0 and "edit" in out and "Cut low-damage stretches" in out


def test_belgian_block_edited_to_rpc3_keeps_its_damage(tmp_path: Path, run_cli: RunCli,
                                                       interop: Callable[[str], Path]) -> None:
    recording = interop(BELGIAN_BLOCK)
    short = tmp_path / "belgian_short.rsp"
    code, _, err = run_cli(["edit", str(recording), "-o", str(short)])
    assert code == 0, err
    original = drivefiles.read(recording)
    edited = drivefiles.read(short)   # as written: 16-bit integers, like the original
    assert edited.names == original.names and edited.fs == original.fs
    assert edited.duration < 0.9 * original.duration
    ratio = rainflow_damage(band_limit(edited.values, edited.fs)) / rainflow_damage(
        band_limit(original.values, original.fs))
    assert ((0.98 <= ratio) & (ratio <= 1.02)).all(), ratio
    summary = load_edit_summary(short)
    assert summary is not None and len(summary["channels"]) == 6
    assert summary["source"]["path"] == str(recording)


def test_edit_then_session_start_then_report_shows_the_editing(tmp_path: Path,
                                                               run_cli: RunCli) -> None:
    gentle = field_csv(tmp_path / "gentle.csv", scale=0.02)
    short = tmp_path / "short.rsp"
    code, _, err = run_cli(["edit", str(gentle), "-o", str(short), "--map", MAP])
    assert code == 0, err
    summary = load_edit_summary(short)
    assert summary is not None and summary["changed"]
    folder = tmp_path / "session"
    code, _, err = run_cli(["session", "start", str(folder), "--model", "mid_size_tractor",
                            "--target", str(short)])
    assert code == 0, err
    manifest = json.loads((folder / "manifest.json").read_text())
    stored = manifest["target"]["editing"]
    assert stored["output"]["sha256"] == summary["output"]["sha256"]
    assert stored["damage_kept"] == summary["damage_kept"]
    report = tmp_path / "report.html"
    code, _, err = run_cli(["report", str(folder), "-o", str(report)])
    assert code == 0, err
    document = report.read_text()
    assert "<h2>Target editing</h2>" in document and summary["note"] in document
    time = summary["time"]
    assert f"{time['kept_s']:.6g} s of {time['original_s']:.6g} s" in document


def test_session_start_refuses_an_edited_target_changed_since(tmp_path: Path,
                                                               run_cli: RunCli) -> None:
    gentle = field_csv(tmp_path / "gentle.csv", scale=0.02)
    short = tmp_path / "short.csv"
    code, _, err = run_cli(["edit", str(gentle), "-o", str(short), "--map", MAP])
    assert code == 0, err
    short.write_text(short.read_text() + "\n")  # changed after the edit
    code, _, err = run_cli(["session", "start", str(tmp_path / "session"), "--model",
                            "mid_size_tractor", "--target", str(short)])
    assert code == 2 and "describes another file" in err and "Traceback" not in err
    assert not (tmp_path / "session").exists()
