"""Drives in and out: one reader (lengths to m, nothing else) and one writer (RPC III as
DRIVE with the stroke as full scale, DAC per channel, resampled and checked as written)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import drivefiles
from drivefiles import TimeHistory
from rig_models import DRIVE_CHANNELS, RigModel
from rigdrive.errors import DriveLimitError, InputError, UnitError
from rigdrive.preprocess import load_drive, resample, write_drive

RunCli = Callable[[list[str]], tuple[int, str, str]]


@pytest.fixture
def drive(nominal: RigModel) -> TimeHistory:
    """2 s of a smooth 2 mm drive at the rig's rate."""
    fs = nominal.rig.sample_rate
    t = np.arange(int(2 * fs)) / fs
    window = np.sin(np.pi * t / t[-1]) ** 2
    values = np.array([0.002 * np.sin(2 * np.pi * (1 + k) * t) * window for k in range(4)])
    return TimeHistory(values, fs, DRIVE_CHANNELS, ("m",) * 4)


@pytest.mark.parametrize(("unit", "factor"), [("m", 1.0), ("mm", 1e3), ("um", 1e6),
                                             ("in", 1 / 0.0254)])
def test_every_length_unit_is_read_as_metres(drive: TimeHistory, tmp_path: Path, unit: str,
                                             factor: float) -> None:
    path = drivefiles.write_csv(drive.with_values(drive.values * factor, units=(unit,) * 4),
                                tmp_path / "d.csv")
    read, report = load_drive(path, fs=drive.fs)
    assert read.units == ("m",) * 4
    np.testing.assert_allclose(read.values, drive.values, rtol=1e-12, atol=0)
    assert (unit == "m") or any(f"from {unit} to m" in note for note in report.notes)


@pytest.mark.parametrize(("units", "message"), [
    (("m/s^2",) * 4, r"drive refused: channel 'drive_FL' is in 'm/s\^2', not a length"),
    (("",) * 4, r"drive refused: channel 'drive_FL' has no unit; declare it"),
    (("furlong",) * 4, r"unknown unit 'furlong'"),
])
def test_a_drive_that_is_not_a_length_is_refused(drive: TimeHistory, tmp_path: Path,
                                                 units: tuple[str, ...], message: str) -> None:
    path = drivefiles.write_csv(drive.with_values(drive.values, units=units), tmp_path / "d.csv")
    with pytest.raises(UnitError, match=message):
        load_drive(path, fs=drive.fs)


def test_a_drive_without_units_reads_when_they_are_declared(drive: TimeHistory,
                                                            tmp_path: Path) -> None:
    path = drivefiles.write_csv(drive.with_values(drive.values * 1e3, units=("",) * 4),
                                tmp_path / "d.csv")
    read, _ = load_drive(path, units=",".join(f"{n}=mm" for n in DRIVE_CHANNELS))
    np.testing.assert_allclose(read.values, drive.values, rtol=1e-12)


def test_a_drive_at_another_rate_or_without_drive_channels_is_refused(
        drive: TimeHistory, tmp_path: Path) -> None:
    path = drivefiles.write_csv(drive, tmp_path / "d.csv")
    with pytest.raises(InputError, match=r"the drive is at 1024 Hz, the rig plays 512 Hz"):
        load_drive(path, fs=512.0)
    other = drivefiles.write_csv(drive.renamed({"drive_FL": "x"}), tmp_path / "e.csv")
    with pytest.raises(InputError, match=r"not a drive: missing channels drive_FL"):
        load_drive(other)
    read, _ = load_drive(other, channel_map="x=drive_FL")
    np.testing.assert_array_equal(read.values, drive.values)


def test_write_drive_beyond_the_stroke_names_every_limit_it_leaves(
        drive: TimeHistory, nominal: RigModel, tmp_path: Path) -> None:
    """The stroke is the RPC III full scale: a drive beyond it cannot be written, and the
    refusal lists its limit violations under the path asked for, not the writer's first value
    under the temporary name."""
    path = tmp_path / "d.drv"
    too_big = drive.with_values(drive.values * 100)  # 0.2 m on a 0.125 m stroke
    with pytest.raises(DriveLimitError, match=r"d\.drv: the drive exceeds the rig's limits"
                       ) as raised:
        write_drive(too_big, path, model=nominal)
    message = str(raised.value)
    assert "|stroke|" in message and "|acceleration|" in message and ".part" not in message
    assert list(tmp_path.iterdir()) == []


def _fast_over_limit_drive(nominal: RigModel) -> TimeHistory:
    """2 s at the rig's rate, over the pan acceleration limit (1.4 times) with 40 Hz alone:
    stroke and velocity well inside."""
    from rigdrive.inverse import limit_usage

    fs = nominal.rig.sample_rate
    t = np.arange(int(2 * fs)) / fs
    burst = np.zeros((4, t.size))
    burst[0] = np.exp(-0.5 * ((t - 1.0) / 0.05) ** 2) * np.sin(2 * np.pi * 40.0 * t)
    drive = TimeHistory(burst, fs, DRIVE_CHANNELS, ("m",) * 4)
    return drive.with_values(burst * 1.4 / limit_usage(drive, nominal)["acceleration"].max())


def test_write_drive_resampled_down_is_checked_at_its_own_rate_too(
        nominal: RigModel, tmp_path: Path) -> None:
    """At 256 Hz the position loop and the differences see 0.6 of a 50 Hz acceleration, so a
    drive over the limit at the rig's rate can look inside it as written: it is refused."""
    from rigdrive.inverse import limit_usage

    drive = _fast_over_limit_drive(nominal)
    resampled, _ = resample(drive, 256.0)
    assert limit_usage(resampled, nominal)["acceleration"].max() < 1.0  # the blind spot
    with pytest.raises(DriveLimitError, match=r"d\.drv: the drive exceeds the rig's limits at "
                       r"1024 Hz, before it is resampled: drive_FL: \|acceleration\|"):
        write_drive(drive, tmp_path / "d.drv", model=nominal, rate=256.0)
    assert list(tmp_path.iterdir()) == []


def test_a_refused_drive_leaves_no_folder_made_for_it(nominal: RigModel,
                                                      tmp_path: Path) -> None:
    with pytest.raises(DriveLimitError, match="as written exceeds"):
        write_drive(_fast_over_limit_drive(nominal), tmp_path / "new" / "deeper" / "d.drv",
                    model=nominal)
    assert list(tmp_path.iterdir()) == []
    kept = tmp_path / "kept"
    kept.mkdir()
    with pytest.raises(DriveLimitError):
        write_drive(_fast_over_limit_drive(nominal), kept / "dac" / "d.dac", model=nominal)
    assert list(tmp_path.iterdir()) == [kept] and list(kept.iterdir()) == []


def test_a_drive_beyond_a_given_full_scale_is_refused_under_its_own_name(
        drive: TimeHistory, tmp_path: Path) -> None:
    with pytest.raises(drivefiles.FullScaleError, match=r"^\S*d\.drv: channel 'drive_FL'"
                       ) as raised:
        write_drive(drive, tmp_path / "d.drv", full_scale=0.001)
    assert ".part" not in str(raised.value)
    assert list(tmp_path.iterdir()) == []


def test_a_file_error_inside_atomic_path_names_the_file_asked_for(tmp_path: Path) -> None:
    """A writer names the path it is given, the temporary: atomic_path raises the error again
    under the file asked for, of the same type; one that names no temporary passes as it is."""
    asked = tmp_path / "new" / "x.rsp"
    with pytest.raises(drivefiles.FullScaleError) as raised, \
            drivefiles.atomic_path(asked) as temporary:
        raise drivefiles.FullScaleError(f"{temporary}: channel 'a' beyond its full scale")
    assert str(raised.value) == f"{asked}: channel 'a' beyond its full scale"
    other = drivefiles.FileFormatError("no file named")
    with pytest.raises(drivefiles.FileFormatError) as passed, drivefiles.atomic_path(asked):
        raise other
    assert passed.value is other
    assert list(tmp_path.iterdir()) == []


def test_rpc3_drive_keeps_its_full_scale_in_metres(drive: TimeHistory, tmp_path: Path) -> None:
    path = drivefiles.write_rpc3(drive.with_values(drive.values * 1e3, units=("mm",) * 4),
                                 tmp_path / "d.drv", full_scale=125.0, time_type="DRIVE")
    read, _ = load_drive(path)
    assert read.meta["time_type"] == "DRIVE"
    assert read.meta["full_scale"] == {n: pytest.approx(0.125) for n in DRIVE_CHANNELS}
    np.testing.assert_allclose(read.values, drive.values, atol=0.5 * 0.125 / 32752 * 1.0001)


def test_write_drive_checks_limits_as_written_and_writes_nothing_over(
        drive: TimeHistory, nominal: RigModel, tmp_path: Path) -> None:
    path = tmp_path / "d.drv"
    too_big = drive.with_values(drive.values * 100)  # 0.2 m on a 0.125 m stroke
    with pytest.raises(DriveLimitError, match=r"the drive as written exceeds the rig's limits"):
        write_drive(too_big, path, full_scale=1.0, model=nominal)
    assert list(tmp_path.iterdir()) == []
    paths, played = write_drive(drive, path, full_scale=nominal.rig.stroke, model=nominal)
    back = drivefiles.read(path)
    assert paths == [path] and back.meta["time_type"] == "DRIVE"
    np.testing.assert_array_equal(back.values, played.values)  # checked = written


def test_write_drive_resamples_refuses_other_rates_and_writes_mm(
        drive: TimeHistory, nominal: RigModel, tmp_path: Path) -> None:
    slow = drive.with_values(drive.values)
    with pytest.raises(drivefiles.SampleRateError, match=r"800 Hz is not a rate an MTS "
                                                         r".*--rate HZ.*--allow-any-rate"):
        write_drive(TimeHistory(slow.values[:, ::2], 800.0, slow.names, slow.units),
                    tmp_path / "x.drv", full_scale=0.125)
    paths, written = write_drive(drive, tmp_path / "r.drv", full_scale=0.125, rate=512.0,
                                 model=nominal, unit="mm")
    back = drivefiles.read(paths[0])
    assert back.fs == 512.0 and back.units == ("mm",) * 4 and written.fs == 512.0
    assert back.meta["header"]["UPPER_LIMIT.CHAN_1"] == "125.0"
    np.testing.assert_allclose(back.values / 1e3, written.values, atol=1e-9)


def test_write_drive_dac_one_file_per_channel(drive: TimeHistory, tmp_path: Path) -> None:
    paths, _ = write_drive(drive, tmp_path / "out" / "", full_scale=0.125)
    assert [p.name for p in paths] == [f"{n}.dac" for n in DRIVE_CHANNELS]
    for path, values in zip(paths, drive.values, strict=True):
        np.testing.assert_array_equal(drivefiles.read(path).values[0],
                                      values.astype(np.float32))


# -- the command line -----------------------------------------------------------------------


def test_convert_keeps_a_drive_a_drive(drive: TimeHistory, tmp_path: Path,
                                       run_cli: RunCli) -> None:
    source = drivefiles.write_rpc3(drive, tmp_path / "d.drv", full_scale=0.125,
                                   time_type="DRIVE")
    for target in ("copy.drv", "copy.rsp"):
        code, _, err = run_cli(["convert", str(source), str(tmp_path / target)])
        assert code == 0, err
        header = drivefiles.read(tmp_path / target).meta["header"]
        assert header["TIME_TYPE"] == "DRIVE" and header["UPPER_LIMIT.CHAN_3"] == "0.125"
    csv = drivefiles.write_csv(drive, tmp_path / "d.csv")
    code, _, err = run_cli(["convert", str(csv), str(tmp_path / "from_csv.drv"),
                            "--drive-unit", "mm", "--full-scale", "125"])
    assert code == 0, err
    back = drivefiles.read(tmp_path / "from_csv.drv")
    assert back.meta["time_type"] == "DRIVE" and back.units == ("mm",) * 4
    assert back.meta["header"]["UPPER_LIMIT.CHAN_1"] == "125.0"
    np.testing.assert_allclose(back.values / 1e3, drive.values, atol=0.125 / 32752)
    remapped = drivefiles.write_csv(drive.renamed({"drive_FL": "LF act"}), tmp_path / "r.csv")
    code, _, err = run_cli(["convert", str(remapped), str(tmp_path / "r.drv"), "--map",
                            "LF act=drive_FL"])
    assert code == 0, err
    assert drivefiles.read(tmp_path / "r.drv").meta["time_type"] == "DRIVE"


def test_convert_refuses_a_drive_in_an_acceleration_unit(drive: TimeHistory, tmp_path: Path,
                                                         run_cli: RunCli) -> None:
    source = drivefiles.write_csv(drive.with_values(drive.values, units=("m/s^2",) * 4),
                                  tmp_path / "d.csv")
    code, _, err = run_cli(["convert", str(source), str(tmp_path / "d.drv")])
    assert code == 2 and err.count("\n") == 1 and "not a length" in err
    assert not (tmp_path / "d.drv").exists()


def test_stream_converts_a_drive_in_mm_and_refuses_one_in_m_s2(
        drive: TimeHistory, tmp_path: Path, run_cli: RunCli) -> None:
    mm = drivefiles.write_csv(drive.with_values(drive.values * 1e3, units=("mm",) * 4),
                              tmp_path / "mm.csv")
    record = tmp_path / "response.csv"
    code, _, err = run_cli(["stream", str(mm), "--model", "mid_size_tractor", "--interface",
                            "virtual", "--channel", f"mm-{tmp_path.name}", "--record",
                            str(record), "--seed", "2"])
    assert code == 0, err
    pan = drivefiles.read(record).select([f"pan_{w}" for w in ("FL", "FR", "RL", "RR")])
    # Streamed as 2 mm, not 2 m: the pans follow the drive to within the actuator's lag.
    assert 0.0015 < np.abs(pan.values).max() < 0.003
    wrong = drivefiles.write_csv(drive.with_values(drive.values, units=("m/s^2",) * 4),
                                 tmp_path / "acc.csv")
    code, _, err = run_cli(["stream", str(wrong), "--model", "mid_size_tractor",
                            "--interface", "virtual"])
    assert code == 2 and "not a length" in err and "Traceback" not in err


def test_invert_rate_allow_any_rate_and_dac_per_channel(target: TimeHistory, tmp_path: Path,
                                                        run_cli: RunCli) -> None:
    source = drivefiles.write_csv(target.select([f"acc_z_{w}" for w in ("FL", "FR", "RL",
                                                                         "RR")]),
                                  tmp_path / "t.csv")
    base = ["invert", str(source), "--model", "mid_size_tractor"]
    code, _, err = run_cli([*base, "-o", str(tmp_path / "d.drv"), "--rate", "512"])
    assert code == 0, err
    assert drivefiles.read(tmp_path / "d.drv").fs == 512.0
    code, _, err = run_cli([*base, "-o", str(tmp_path / "e.drv"), "--rate", "800"])
    assert code == 2 and "--rate HZ" in err and "--allow-any-rate" in err
    code, _, err = run_cli([*base, "-o", str(tmp_path / "e.drv"), "--rate", "800",
                            "--allow-any-rate"])
    assert code == 0, err
    assert drivefiles.read(tmp_path / "e.drv").fs == 800.0
    code, _, err = run_cli([*base, "-o", str(tmp_path / "dac") + "/"])
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "dac").iterdir()) == sorted(
        f"{n}.dac" for n in DRIVE_CHANNELS)
    code, help_text, _ = run_cli(["invert", "--help"])
    assert code == 0 and "DAC, one file per channel" in " ".join(help_text.split())


def test_write_drive_over_the_limits_writes_no_dac_file(drive: TimeHistory, nominal: RigModel,
                                                        tmp_path: Path) -> None:
    too_big = drive.with_values(drive.values * 100)  # 0.2 m on a 0.125 m stroke
    with pytest.raises(DriveLimitError, match=r"as written exceeds the rig's limits"):
        write_drive(too_big, tmp_path / "out" / "", model=nominal)
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []


def test_write_drive_refuses_an_input_and_a_session_folder(
        drive: TimeHistory, nominal: RigModel, tmp_path: Path,
        converged_session_folder: Path) -> None:
    source = drivefiles.write_csv(drive, tmp_path / "d.csv")
    before = source.read_bytes()
    with pytest.raises(InputError, match=r"d.csv: the drive would overwrite the input"):
        write_drive(drive, tmp_path / "." / "d.csv", model=nominal, inputs=[source])
    assert source.read_bytes() == before
    files = sorted(converged_session_folder.rglob("*"))
    with pytest.raises(InputError, match=r"would go into the session folder"):
        write_drive(drive, converged_session_folder / "copy.drv", model=nominal)
    assert sorted(converged_session_folder.rglob("*")) == files


@pytest.mark.parametrize("name", ["d.drv", "d.csv", "acc.csv"])
def test_convert_never_writes_over_its_input(drive: TimeHistory, target: TimeHistory,
                                             tmp_path: Path, run_cli: RunCli,
                                             name: str) -> None:
    history = target.select(["acc_z_FL", "acc_z_FR"]) if name == "acc.csv" else drive
    source = drivefiles.write(history, tmp_path / name)
    before = source.read_bytes()
    code, _, err = run_cli(["convert", str(source), str(tmp_path / "." / name)])
    errors = [line for line in err.splitlines() if not line.startswith("  ")]
    assert code == 2 and len(errors) == 1 and "would overwrite the input" in errors[0], err
    assert source.read_bytes() == before and sorted(tmp_path.iterdir()) == [source]


def test_convert_checks_every_output_before_it_writes(target: TimeHistory, tmp_path: Path,
                                                      run_cli: RunCli,
                                                      converged_session_folder: Path) -> None:
    source = drivefiles.write_csv(target.select(["acc_z_FL", "acc_z_FR"]), tmp_path / "a.csv")
    files = sorted(converged_session_folder.rglob("*"))
    code, _, err = run_cli(["convert", str(source),
                            str(converged_session_folder / "iter_000" / "a.csv")])
    assert code == 2 and "session folder" in err
    # DAC, one file per channel: the second channel's file is a folder, so nothing is written.
    (tmp_path / "out" / "acc_z_FR.dac").mkdir(parents=True)
    code, _, err = run_cli(["convert", str(source), str(tmp_path / "out") + "/"])
    assert code == 2 and "acc_z_FR.dac" in err and "is a folder" in err
    assert sorted(converged_session_folder.rglob("*")) == files
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["acc_z_FR.dac"]


def test_session_export_reads_and_writes_through_the_one_drive_reader_and_writer(
        converged_session_folder: Path, tmp_path: Path, run_cli: RunCli) -> None:
    from rigdrive.preprocess import resample
    from rigdrive.session import Session

    session = Session.open(converged_session_folder)
    best = session.best_iteration
    assert best is not None
    stored = session.drive(best)
    assert stored.units == ("m",) * 4 and stored.meta["time_type"] == "DRIVE"
    exported = tmp_path / "best_mm.drv"
    code, out, err = run_cli(["session", "export", str(converged_session_folder), "-o",
                              str(exported), "--rate", "512", "--drive-unit", "mm"])
    assert code == 0, err
    assert f"the drive of iteration {best}" in out
    back, _ = load_drive(exported)
    assert drivefiles.read(exported).units == ("mm",) * 4 and back.fs == 512.0
    expected, _ = resample(stored, 512.0)
    np.testing.assert_allclose(back.values, expected.values,
                               atol=0.5 * session.model.rig.stroke / 32752 * 1.0001)
    code, _, err = run_cli(["session", "export", str(converged_session_folder), "-o",
                            str(tmp_path / "dac") + "/"])
    assert code == 0, err
    for name, values in zip(stored.names, stored.values, strict=True):
        np.testing.assert_array_equal(drivefiles.read(tmp_path / "dac" / f"{name}.dac")
                                      .values[0], values.astype(np.float32))


def test_a_history_keeps_its_values_from_being_changed_whoever_holds_them() -> None:
    values = np.arange(12.0).reshape(3, 4)
    kept = TimeHistory(values, 10.0, ("a", "b", "c"))
    values[0, 0] = 99.0  # the caller's array: the history holds a copy
    assert kept.values[0, 0] == 0.0
    handed = np.arange(12.0).reshape(3, 4).copy()
    adopted = TimeHistory(handed, 10.0, ("a", "b", "c"), copy=False)
    assert adopted.values is handed  # handed over, not copied ...
    with pytest.raises(ValueError, match="read-only"):
        handed[0, 0] = 99.0  # ... and nobody writes it any more
    view = np.arange(12.0).reshape(3, 4)[:2]  # not its own data: copied all the same
    assert TimeHistory(view, 10.0, ("a", "b"), copy=False).values is not view
    row = np.zeros(5)  # one channel, made 2-D: copied, and the caller's array stays apart
    single = TimeHistory(row, 10.0, ("a",), copy=False)
    row[0] = 42.0
    assert single.values[0, 0] == 0.0
    picked = adopted.select(["c", "a"])
    assert np.array_equal(picked.values, handed[[2, 0]]) and not picked.values.flags.writeable
    assert adopted.with_values(adopted.values).values is adopted.values
    assert adopted.renamed({"a": "x"}).values is adopted.values


def test_a_selection_shares_the_rows_that_lie_together_and_checks_its_names() -> None:
    """Every channel in order: the same values; rows that lie together: a read-only view of
    them; other picks: a read-only copy. Labels are checked all the same."""
    history = TimeHistory(np.arange(12.0).reshape(3, 4), 10.0, ("a", "b", "c"),
                          ("m", "s", "N"), {"source": "x"})
    whole = history.select(["a", "b", "c"])
    assert whole.values is history.values
    together = history.select(["b", "c"])
    assert np.shares_memory(together.values, history.values)
    assert not together.values.flags.writeable
    assert (together.names, together.units, together.fs) == (("b", "c"), ("s", "N"), 10.0)
    assert together.meta == history.meta and together.meta is not history.meta
    np.testing.assert_array_equal(together.values, history.values[1:])
    apart = history.select(["c", "a"])
    assert not np.shares_memory(apart.values, history.values)
    assert not apart.values.flags.writeable
    with pytest.raises(drivefiles.DriveFileError, match="unique, repeated: \\['a'\\]"):
        history.select(["a", "a"])
    with pytest.raises(drivefiles.DriveFileError, match="unique, repeated: \\['c'\\]"):
        history.renamed({"a": "c"})
    with pytest.raises(drivefiles.DriveFileError, match="3 channels of values but 2 names"):
        history.with_values(history.values, names=("x", "y"))
