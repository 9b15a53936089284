"""``rigdrive info`` and ``rigdrive convert`` through the real entry point."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import drivefiles
from drivefiles import TimeHistory
from rig_models import GRAVITY

RunCli = Callable[[list[str]], tuple[int, str, str]]
Interop = Callable[[str], Path]


@pytest.fixture
def test1(interop: Interop) -> Path:
    """nCode's test1.rsp (skips where ../shared/interop is absent)."""
    return interop("galuszkm_pyRPC3_test1.rsp")


def field_csv(tmp_path: Path, fs: float = 1024.0) -> Path:
    t = np.arange(2048) / fs
    history = TimeHistory(np.vstack([0.5 * np.sin(2 * np.pi * t), 0.2 * np.cos(t)]), fs,
                          ("LF", "RF"), ("g", "g"))
    return drivefiles.write_csv(history, tmp_path / "field.csv")


def test_info_prints_header_and_statistics_of_every_channel(
        run_cli: RunCli, test1: Path) -> None:
    code, out, _ = run_cli(["info", str(test1)])
    assert code == 0
    assert "RPC III" in out and "sample rate  250 Hz" in out and "samples      2048" in out
    assert "time type    RESPONSE" in out
    history = drivefiles.read(test1)
    line = next(row for row in out.splitlines() if row.startswith("FDO_54xLoc_sh"))
    name, unit, *numbers = line.split()
    values = history.channel("FDO_54xLoc_sh")
    assert (name, unit) == ("FDO_54xLoc_sh", "N")
    np.testing.assert_allclose(
        [float(x) for x in numbers],
        [values.min(), values.max(), values.mean(), values.std(ddof=1),
         np.sqrt(np.mean(values**2))], rtol=1e-5)
    assert sum(1 for row in out.splitlines() if row.split()[:1] and
               row.split()[0] in history.names) == 5


def test_convert_csv_to_drive_file_with_map_and_si(tmp_path: Path,
                                                   run_cli: RunCli) -> None:
    target = tmp_path / "target.rsp"
    code, out, err = run_cli(["convert", str(field_csv(tmp_path)), str(target), "--map",
                          "LF=acc_z_FL,RF=acc_z_FR", "--to-si", "--full-scale", "10",
                          "--time-type", "drive"])
    assert code == 0, err
    assert out.startswith(f"wrote {target}: 2 channels, 2048 samples at 1024 Hz")
    assert "converted acc_z_FL from g to m/s^2" in err
    back = drivefiles.read(target)
    assert back.names == ("acc_z_FL", "acc_z_FR") and back.units == ("m/s^2", "m/s^2")
    assert back.meta["header"]["TIME_TYPE"] == "DRIVE"
    assert back.meta["header"]["UPPER_LIMIT.CHAN_1"] == "10.0"
    assert np.max(back.channel("acc_z_FL")) == pytest.approx(0.5 * GRAVITY, abs=10 / 32752)


@pytest.mark.parametrize("channel_map", [None, "LF=acc_z_FL,RF=acc_z_FR"])
def test_convert_warns_of_units_declared_for_channels_the_file_does_not_have(
        tmp_path: Path, run_cli: RunCli, channel_map: str | None) -> None:
    t = np.arange(256) / 256.0
    bare = drivefiles.write_csv(TimeHistory(np.vstack([np.sin(t), np.cos(t)]), 256.0,
                                            ("LF", "RF"), ("", "")), tmp_path / "bare.csv")
    target = tmp_path / "out.csv"
    code, _, err = run_cli(["convert", str(bare), str(target), "--units", "LF=g,RFF=g",
                            *(["--map", channel_map] if channel_map else [])])
    assert code == 0, err
    assert "warning: units declared for channels not in the file, not used: RFF (it holds " in err
    assert "in g as declared" in err  # the declaration that names a channel is used


def test_converting_a_drive_says_what_it_found_once(tmp_path: Path, run_cli: RunCli) -> None:
    t = np.arange(512) / 256.0
    values = 1e-3 * np.vstack([np.sin(k * t) for k in (1, 2, 3, 4)])
    drive = drivefiles.write_csv(
        TimeHistory(values, 256.0, ("drive_FL", "drive_FR", "drive_RL", "drive_RR"),
                    ("m",) * 4), tmp_path / "drive.csv")
    code, _, err = run_cli(["convert", str(drive), str(tmp_path / "out.csv"), "--units",
                            "drive_XX=mm"])
    assert code == 0, err
    assert err.count("units declared for channels not in the file, not used: drive_XX") == 1
    assert err.count(f"read {drive}") == 1


def test_convert_rpc3_to_csv_and_back_keeps_values(tmp_path: Path, run_cli: RunCli,
                                                   test1: Path) -> None:
    csv = tmp_path / "t.csv"
    assert run_cli(["convert", str(test1), str(csv)])[0] == 0
    np.testing.assert_array_equal(drivefiles.read(csv).values, drivefiles.read(test1).values)
    code, _, err = run_cli(["convert", str(csv), str(tmp_path / "t.rsp")])
    # 250 Hz is not an MTS rate: refused in one line, then allowed on request.
    assert code == 2
    assert err.count("\n") == 1 and "250 Hz is not a rate an MTS controller plays" in err
    code, _, _ = run_cli(["convert", str(csv), str(tmp_path / "t.rsp"), "--allow-any-rate"])
    assert code == 0 and drivefiles.read(tmp_path / "t.rsp").fs == pytest.approx(250.0)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--full-scale", "0.1"], "beyond its full scale"),
        (["--full-scale", "ten"], "--full-scale 'ten' is not a number"),
        (["--map", "LF"], "LF: no such channel map file (an inline channel map reads NAME=NAME"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path: Path, run_cli: RunCli,
                                         extra: list[str], message: str) -> None:
    code, _, err = run_cli(["convert", str(field_csv(tmp_path)), str(tmp_path / "x.rsp"), *extra])
    assert code == 2
    assert err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "x.rsp").exists()


def test_rpc3_options_for_other_targets_and_missing_files(
        tmp_path: Path, run_cli: RunCli) -> None:
    source = field_csv(tmp_path)
    code, _, err = run_cli(["convert", str(source), str(tmp_path / "x.csv"), "--time-type",
                            "DRIVE"])
    assert code == 2 and "--time-type only apply to RPC III targets" in err
    code, _, err = run_cli(["info", str(tmp_path / "none.rsp")])
    assert code == 2 and err.count("\n") == 1 and "none.rsp: no such file" in err
    code, _, err = run_cli(["info", str(tmp_path / "x.xyz")])
    assert code == 2 and "cannot read '.xyz' files" in err
