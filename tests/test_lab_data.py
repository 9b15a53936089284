"""Real lab data in: acquisition files as asammdf, npTDMS and pandas write them.

Each file holds the same four hub accelerations beside what a lab records with them (GPS at
10 Hz, CAN signals at 100 Hz, text and temperature channels, the same name in two groups,
units in the conventions of each format); the drive inverted from each must equal the drive
from the clean CSV of the same data.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import drivefiles
from drivefiles import TimeHistory
from rig_models import GRAVITY, RigModel
from rigdrive.errors import InputError, UnitError
from rigdrive.preprocess import load_field_data

FS = 1024.0
SECONDS = 6.0
FILE_NAMES = {"acc_z_FL": "LF_Z", "acc_z_FR": "RF_Z", "acc_z_RL": "LR_Z", "acc_z_RR": "RR_Z"}
CONTROL = tuple(FILE_NAMES)
MAP = ",".join(f"{source}={target}" for target, source in FILE_NAMES.items())
RunCli = Callable[[list[str]], tuple[int, str, str]]


@pytest.fixture(scope="module")
def field(target: TimeHistory) -> TimeHistory:
    """6 s of the session target's vertical hub accelerations, in g, as a lab records them."""
    n = int(SECONDS * FS)
    return TimeHistory(target.select(CONTROL).values[:, :n] / GRAVITY, FS,
                       tuple(FILE_NAMES.values()), ("g",) * 4)


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("lab")


@pytest.fixture(scope="module")
def clean_csv(field: TimeHistory, folder: Path) -> Path:
    return drivefiles.write_csv(field, folder / "clean.csv")


def _mdf(path: Path, field: TimeHistory, version: str) -> Path:
    from asammdf import MDF, Signal

    mdf = MDF(version=version)
    time = field.time
    mdf.append([Signal(v, time, name=n, unit="g") for n, v in zip(field.names, field.values,
                                                                   strict=True)],
               acq_name="Hubs")
    gps_time = np.arange(int(SECONDS * 10)) / 10.0
    mdf.append([Signal(np.linspace(0, 12, gps_time.size), gps_time, name="speed", unit="km/h"),
                Signal(np.full(gps_time.size, 48.2), gps_time, name="LF_Z", unit="deg")],
               acq_name="GPS")
    can_time = np.arange(int(SECONDS * 100)) / 100.0 + 0.003
    encoding = {"encoding": "latin-1"} if version.startswith("4") else {}
    mdf.append([Signal(np.full(can_time.size, 1500.0), can_time, name="engine_rpm", unit="rpm"),
                Signal(np.array([b"RUN"] * can_time.size), can_time, name="status",
                       **encoding)], acq_name="CAN")
    mdf.save(path, overwrite=True)
    mdf.close()
    return path


def _tdms(path: Path, field: TimeHistory, waveform: bool) -> Path:
    from nptdms import ChannelObject, TdmsWriter

    objects: list[Any] = []
    if not waveform:  # a time channel named otherwise, found by its unit
        objects.append(ChannelObject("Hubs", "Zeitachse", field.time * 1e3,
                                     properties={"unit_string": "ms"}))
    for name, values in zip(field.names, field.values, strict=True):
        properties: dict[str, Any] = {"NI_UnitDescription": "g"}
        if waveform:
            properties.update(wf_increment=1 / FS, wf_start_offset=0.0)
        objects.append(ChannelObject("Hubs", name, values, properties=properties))
    objects.append(ChannelObject("Slow", "LF_Z", np.zeros(60),
                                 properties={"wf_increment": 0.1, "unit_string": "degC"}))
    objects.append(ChannelObject("Slow", "comment", np.array(["ok"] * 60)))
    with TdmsWriter(path) as writer:
        writer.write_segment(objects)
    return path


def _lab_csv(path: Path, field: TimeHistory, dialect: str) -> Path:
    import pandas as pd

    frame = pd.DataFrame(field.values.T, columns=list(field.names))
    frame.insert(0, "Zeit" if dialect == "excel-de" else "Time", field.time)
    frame["Status"] = "OK"
    if dialect == "excel-de":  # ; and decimal commas, a units row, time to 4 decimals, cp1252
        frame["Zeit"] = frame["Zeit"].round(4)
        units = pd.DataFrame([["s", "g", "g", "g", "g", ""]], columns=frame.columns)
        text = pd.concat([units, frame.astype(object)]).to_csv(
            sep=";", decimal=",", index=False, float_format="%.10g")
        path.write_bytes(text.replace("OK", "Lauf ä").encode("cp1252"))
    else:  # units in parentheses, time in ms, UTF-8 with a BOM
        frame = frame.rename(columns={"Time": "time (ms)", **{
            n: f"{n} (g)" for n in field.names}})
        frame["time (ms)"] = frame["time (ms)"] * 1e3
        path.write_text(frame.to_csv(index=False, float_format="%.10g"), encoding="utf-8-sig")
    return path


@pytest.fixture(scope="module")
def acquisition_files(field: TimeHistory, folder: Path) -> dict[str, Path]:
    return {
        "mdf4": _mdf(folder / "run.mf4", field, "4.10"),
        "mdf3": _mdf(folder / "run.mdf", field, "3.30"),
        "tdms-waveform": _tdms(folder / "wave.tdms", field, waveform=True),
        "tdms-time-channel": _tdms(folder / "time.tdms", field, waveform=False),
        "csv-excel-de": _lab_csv(folder / "de.csv", field, "excel-de"),
        "csv-parentheses-ms": _lab_csv(folder / "ms.csv", field, "parentheses-ms"),
    }


@pytest.fixture(scope="module")
def reference(clean_csv: Path, nominal: RigModel) -> TimeHistory:
    history, _ = load_field_data(clean_csv, fs=nominal.rig.sample_rate, channel_map=MAP,
                                 required=CONTROL)
    return history


@pytest.mark.parametrize("kind", ["mdf4", "mdf3", "tdms-waveform", "tdms-time-channel",
                                  "csv-excel-de", "csv-parentheses-ms"])
def test_every_acquisition_file_gives_the_drive_of_the_clean_csv(
        kind: str, acquisition_files: dict[str, Path], reference: TimeHistory,
        clean_csv: Path, nominal: RigModel, run_cli: RunCli, folder: Path) -> None:
    path = acquisition_files[kind]
    # Groups by name; MDF3 has no group names, its groups go by number.
    group = {"mdf3": "0/", "csv-excel-de": "", "csv-parentheses-ms": ""}.get(kind, "Hubs/")
    channel_map = ",".join(f"{group}{source}={target}" for target, source in FILE_NAMES.items())
    history, report = load_field_data(path, fs=nominal.rig.sample_rate,
                                      channel_map=channel_map, required=CONTROL)
    assert history.names == CONTROL and history.units == ("m/s^2",) * 4
    # The clean CSV prints full precision; the lab files round to 10 digits and float32.
    np.testing.assert_allclose(history.values, reference.values, rtol=0, atol=1e-8)
    assert any("not mapped, not read" in note for note in report.notes)
    drive_of = {}
    for name, source, mapping in (("lab", path, channel_map), ("clean", clean_csv, MAP)):
        output = folder / f"{kind}-{name}.csv"
        code, _, err = run_cli(["invert", str(source), "--model", "mid_size_tractor",
                                "--map", mapping, "-o", str(output)])
        assert code == 0, err
        drive_of[name] = drivefiles.read(output)
    np.testing.assert_allclose(drive_of["lab"].values, drive_of["clean"].values, rtol=0,
                               atol=1e-9)


def test_a_bare_name_in_two_groups_is_refused_with_the_names_to_use(
        acquisition_files: dict[str, Path], nominal: RigModel) -> None:
    with pytest.raises(drivefiles.ChannelNotFoundError,
                       match=r"channel 'LF_Z' is in 2 groups; name one of 'Hubs/LF_Z', "
                             r"'GPS/LF_Z'"):
        load_field_data(acquisition_files["mdf4"], fs=nominal.rig.sample_rate,
                        channel_map=MAP, required=CONTROL)


def test_mapped_channels_on_two_rasters_name_the_rate_that_differs(
        acquisition_files: dict[str, Path]) -> None:
    with pytest.raises(drivefiles.RasterError, match=r"the rates differ: 100 Hz against "
                                                     r"1024 Hz"):
        drivefiles.read(acquisition_files["mdf4"], ["Hubs/RF_Z", "engine_rpm"])
    with pytest.raises(drivefiles.FileFormatError, match=r"channel 'CAN/status' does not hold "
                                                         r"numbers|channel 'status' does not"):
        drivefiles.read(acquisition_files["mdf4"], ["status"])


def test_an_offset_that_differs_is_named(field: TimeHistory, folder: Path) -> None:
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    mdf.append([Signal(field.values[0], field.time, name="a", unit="g")], acq_name="A")
    mdf.append([Signal(field.values[1], field.time + 0.5 / FS, name="b", unit="g")],
               acq_name="B")
    path = folder / "offset.mf4"
    mdf.save(path, overwrite=True)
    mdf.close()
    with pytest.raises(drivefiles.RasterError, match=r"the offset differs: 0.000488281 s "
                                                     r"against 0 s \(0.5 samples\)"):
        drivefiles.read(path, ["a", "b"])


def test_info_lists_groups_rasters_offsets_and_every_channel(
        acquisition_files: dict[str, Path], run_cli: RunCli) -> None:
    code, out, err = run_cli(["info", str(acquisition_files["mdf4"])])
    assert code == 0, err
    lines = out.splitlines()
    groups = {line.split()[0]: line.split()[1:] for line in lines
              if line.split()[:1] and line.split()[0] in ("Hubs", "GPS", "CAN")
              and len(line.split()) == 5}
    assert groups == {"Hubs": ["1024", "0", "6144", "4"], "GPS": ["10", "0", "60", "2"],
                      "CAN": ["100", "0.003", "600", "2"]}
    status = next(line for line in lines if line.startswith("status"))
    assert status.split()[1:3] == ["CAN", "100"] and status.rstrip().endswith("text")
    duplicated = [line.split()[0] for line in lines if line.startswith(("Hubs/", "GPS/"))]
    assert duplicated == ["Hubs/LF_Z", "GPS/LF_Z"]


def test_a_control_channel_without_a_unit_is_refused_unless_declared(
        field: TimeHistory, folder: Path, nominal: RigModel, tmp_path: Path) -> None:
    bare = drivefiles.write_csv(field.with_values(field.values, units=("",) * 4),
                                folder / "bare.csv")
    with pytest.raises(UnitError, match=r"channel 'acc_z_FL' has no unit; declare it"):
        load_field_data(bare, fs=FS, channel_map=MAP, required=CONTROL)
    declared, report = load_field_data(bare, fs=FS, channel_map=MAP, required=CONTROL,
                                       units="LF_Z=g,RF_Z=g,acc_z_RL=g,RR_Z=g")
    assert "acc_z_FL in g as declared" in report.notes
    reference, _ = load_field_data(drivefiles.write_csv(field, tmp_path / "g.csv"), fs=FS,
                                   channel_map=MAP, required=CONTROL)
    np.testing.assert_array_equal(declared.values, reference.values)
    map_file = tmp_path / "map.toml"
    map_file.write_text("[channels]\n" + "\n".join(f'{s} = "{t}"' for t, s in FILE_NAMES.items())
                        + '\n[units]\nLF_Z = "g"\nRF_Z = "g"\nLR_Z = "g"\nRR_Z = "g"\n')
    from_file, _ = load_field_data(bare, fs=FS, channel_map=map_file, required=CONTROL)
    np.testing.assert_array_equal(from_file.values, reference.values)
    with pytest.raises(UnitError, match=r"is in 'g' by its file, but declared 'm/s\^2'"):
        load_field_data(drivefiles.write_csv(field, tmp_path / "g.csv"), fs=FS,
                        channel_map=MAP, required=CONTROL, units="LF_Z=m/s^2")


def test_units_declared_for_channels_the_file_does_not_have_are_warned_about(
        field: TimeHistory, folder: Path) -> None:
    bare = drivefiles.write_csv(field.with_values(field.values, units=("",) * 4),
                                folder / "bare_typo.csv")
    # LF_Z and acc_z_RL name channels (by the file's and by rigdrive's name); LF_ZZ is a typo.
    history, report = load_field_data(bare, fs=FS, channel_map=MAP, required=CONTROL,
                                      units="LF_Z=g,RF_Z=g,acc_z_RL=g,RR_Z=g,LF_ZZ=g")
    unused = [w for w in report.warnings if "units declared for channels not in the file" in w]
    assert len(unused) == 1 and "not used: LF_ZZ (it holds " in unused[0]
    assert "LF_Z," in unused[0]  # the file's channels, to find the right name by
    assert history.units == ("m/s^2",) * 4
    _, clean = load_field_data(bare, fs=FS, channel_map=MAP, required=CONTROL,
                               units="LF_Z=g,RF_Z=g,acc_z_RL=g,RR_Z=g")
    assert not [w for w in clean.warnings if "units declared" in w]


@pytest.fixture(scope="module")
def unitless_tdms(field: TimeHistory, folder: Path) -> Path:
    """The field in g as TDMS group "Hubs" with no unit on any channel."""
    from nptdms import ChannelObject, TdmsWriter

    path = folder / "unitless.tdms"
    with TdmsWriter(path) as writer:
        writer.write_segment([ChannelObject("Hubs", name, values,
                                            properties={"wf_increment": 1 / FS})
                              for name, values in zip(field.names, field.values, strict=True)])
    return path


@pytest.mark.parametrize(("group_in_map", "group_in_units"), [(True, False), (False, True)])
def test_a_declaration_finds_its_channel_whether_it_names_the_group_or_not(
        unitless_tdms: Path, reference: TimeHistory, group_in_map: bool,
        group_in_units: bool) -> None:
    channel_map = ",".join(f"{'Hubs/' if group_in_map else ''}{source}={target}"
                           for target, source in FILE_NAMES.items())
    units = ",".join(f"{'Hubs/' if group_in_units else ''}{source}=g"
                     for source in FILE_NAMES.values())
    history, report = load_field_data(unitless_tdms, fs=FS, channel_map=channel_map,
                                      required=CONTROL, units=units)
    assert not [w for w in report.warnings if "units declared" in w]
    np.testing.assert_allclose(history.values, reference.values, rtol=1e-6, atol=0)


def test_declarations_spelled_two_ways_and_a_name_of_channels_not_read(
        field: TimeHistory, folder: Path, reference: TimeHistory) -> None:
    from nptdms import ChannelObject, TdmsWriter

    path = folder / "two_groups.tdms"
    objects = [ChannelObject("Hubs", name, values, properties={"wf_increment": 1 / FS})
               for name, values in zip(field.names, field.values, strict=True)]
    # A name in two groups, neither of them read: a declaration for it does no harm.
    objects += [ChannelObject(group, "LF_Y", np.zeros(field.n_samples),
                              properties={"wf_increment": 1 / FS}) for group in ("Hubs", "Frame")]
    with TdmsWriter(path) as writer:
        writer.write_segment(objects)
    channel_map = ",".join(f"Hubs/{source}={target}" for target, source in FILE_NAMES.items())
    # One channel declared by key and by name in two spellings of one unit.
    history, _ = load_field_data(path, fs=FS, channel_map=channel_map, required=CONTROL,
                                 units="Hubs/LF_Z=g,LF_Z=G,RF_Z=g,LR_Z=g,RR_Z=g,LF_Y=g")
    np.testing.assert_allclose(history.values, reference.values, rtol=1e-6, atol=0)
    with pytest.raises(UnitError, match=r"channel 'Hubs/LF_Z' is declared in g \(as Hubs/LF_Z\) "
                                        r"and in mg \(as LF_Z\)"):
        load_field_data(path, fs=FS, channel_map=channel_map, required=CONTROL,
                        units="Hubs/LF_Z=g,LF_Z=mg,RF_Z=g,LR_Z=g,RR_Z=g")


def test_units_win_over_the_map_file_however_either_names_the_channel(
        unitless_tdms: Path, reference: TimeHistory, tmp_path: Path) -> None:
    map_file = tmp_path / "map.toml"
    map_file.write_text("[channels]\n" + "\n".join(f'{s} = "{t}"' for t, s in FILE_NAMES.items())
                        + '\n[units]\nLF_Z = "mg"\nRF_Z = "g"\nLR_Z = "g"\nRR_Z = "g"\n')
    history, report = load_field_data(unitless_tdms, fs=FS, channel_map=map_file,
                                      required=CONTROL, units="acc_z_FL=g")
    np.testing.assert_allclose(history.values, reference.values, rtol=1e-6, atol=0)
    assert "acc_z_FL in g as declared" in report.notes


def test_a_unit_missing_names_the_declarations_that_named_no_channel(
        unitless_tdms: Path) -> None:
    with pytest.raises(UnitError, match=r"has no unit; declare it.*not used: LF_ZZ"):
        load_field_data(unitless_tdms, fs=FS, channel_map=MAP, required=CONTROL,
                        units="LF_ZZ=g,RF_Z=g,LR_Z=g,RR_Z=g")


def test_convert_without_a_map_takes_a_declaration_by_group_and_name(
        unitless_tdms: Path, run_cli: RunCli, tmp_path: Path, field: TimeHistory) -> None:
    output = tmp_path / "out.csv"
    code, _, err = run_cli(["convert", str(unitless_tdms), str(output), "--to-si",
                            "--units", "Hubs/LF_Z=g"])
    assert code == 0, err
    assert "LF_Z in g as declared" in err and "units declared for channels" not in err
    converted = drivefiles.read(output)
    np.testing.assert_allclose(converted.channel("LF_Z"), field.channel("LF_Z") * GRAVITY,
                               rtol=1e-6)


def test_tdms_unit_description_and_unknown_units(field: TimeHistory, folder: Path,
                                                 acquisition_files: dict[str, Path]) -> None:
    history = drivefiles.read(acquisition_files["tdms-waveform"], ["Hubs/LF_Z"])
    assert history.units == ("g",)
    with pytest.raises(UnitError, match=r"channel 'acc_z_FL': unknown unit 'degC'"):
        load_field_data(acquisition_files["tdms-waveform"], fs=FS,
                        channel_map="Slow/LF_Z=acc_z_FL", required=["acc_z_FL"])


@pytest.mark.parametrize(("unit", "factor"), [("s", 1.0), ("ms", 1e3), ("us", 1e6),
                                             ("ns", 1e9)])
def test_the_time_column_unit_is_honoured(tmp_path: Path, unit: str, factor: float) -> None:
    path = tmp_path / "t.csv"
    time = np.arange(2048) / FS * factor
    path.write_text(f"time [{unit}],a [g]\n" + "".join(f"{float(t)!r},{i}\n" for i, t in
                                                       enumerate(time)))
    history = drivefiles.read(path)
    assert history.fs == FS and history.duration == 2.0


def test_other_time_units_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("time [min],a [g]\n0,1\n1,2\n2,3\n")
    with pytest.raises(drivefiles.FileFormatError, match=r"the time column 'time' has the unit "
                                                         r"'min'; expected s, ms, us or ns"):
        drivefiles.read(path)


@pytest.mark.parametrize(("decimals", "fs"), [(4, 1024.0), (6, 2048.0), (5, 4096.0)])
def test_rounded_time_columns_are_judged_against_their_rounding(tmp_path: Path, decimals: int,
                                                                fs: float) -> None:
    path = tmp_path / "r.csv"
    rows = "".join(f"{i / fs:.{decimals}f};{i % 7}.5\n".replace(".", ",") for i in range(3000))
    path.write_text("Zeit;a [g]\n" + rows)
    history = drivefiles.read(path)
    assert history.fs == fs
    np.testing.assert_array_equal(history.values[0, :8], np.arange(8) % 7 + 0.5)
    gap = tmp_path / "gap.csv"
    gap.write_text("Zeit;a [g]\n" + "".join(r + "\n" for n, r in enumerate(rows.splitlines())
                                            if n != 1500))
    with pytest.raises(drivefiles.FileFormatError, match="time is not uniform"):
        drivefiles.read(gap)


@pytest.mark.parametrize("name", ["time", "Time", "t", "Zeit", "TIME [s]", "Time (s)"])
def test_time_column_names_labs_use(tmp_path: Path, name: str) -> None:
    path = tmp_path / "n.csv"
    path.write_text(f"{name},a [g]\n0,1\n0.5,2\n1.0,3\n")
    assert drivefiles.read(path).fs == 2.0


def test_separator_and_decimal_can_be_forced(tmp_path: Path) -> None:
    path = tmp_path / "f.csv"
    path.write_text("time\ta\n0\t1.5\n1\t2.5\n")
    assert drivefiles.read(path).channel("a").tolist() == [1.5, 2.5]
    forced = drivefiles.read(path, delimiter="\t", decimal=".")
    assert forced.channel("a").tolist() == [1.5, 2.5]
    (tmp_path / "x.rsp").write_bytes(b"")
    with pytest.raises(drivefiles.UnsupportedFormatError, match="only apply to CSV files"):
        drivefiles.read(tmp_path / "x.rsp", delimiter=";")


def test_a_file_without_selected_channels_lists_what_it_holds(
        acquisition_files: dict[str, Path]) -> None:
    with pytest.raises(InputError, match=r"no channel is selected: .* the file holds "
                                         r"Hubs/LF_Z \(Hubs, 1024 Hz, g\)"):
        load_field_data(acquisition_files["mdf4"], fs=FS, required=CONTROL)
