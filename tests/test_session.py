"""Iteration sessions: layout and checksums, run = hand-stepped, resuming after a kill, bad
input that leaves the session as it was, export."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import drivefiles
from drivefiles import TimeHistory
from rig_models import (
    ACCELERATION_CHANNELS,
    CONTROL_CHANNELS,
    DRIVE_CHANNELS,
    PAN_CHANNELS,
    ModelFileError,
    RigModel,
)
from rigdrive.errors import DriveLimitError, InputError, SessionError, SessionLockedError
from rigdrive.inverse import check_limits, predicted_pan
from rigdrive.iteration import DriveIteration, IterationSettings
from rigdrive.rigs import RigBackend, SimulatedRig
from rigdrive.session import MANIFEST, Session, control_checksum, model_digest, stored_values

MakeRig = Callable[[RigModel], SimulatedRig]
# Session mechanics with the paper's operator: no identification run (tests of it are below).
SETTINGS = IterationSettings(method="model", max_iterations=2)  # two runs: enough to resume


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def manifest_bytes(folder: Path) -> bytes:
    return (folder / MANIFEST).read_bytes()


def snapshot(folder: Path) -> dict[str, str]:
    """Every file and folder under ``folder``: relative path -> sha256 (folders: "")."""
    return {str(p.relative_to(folder)): file_sha256(p) if p.is_file() else ""
            for p in sorted(folder.rglob("*"))}


def hand_response(session: Session, rig: RigBackend, folder: Path) -> TimeHistory:
    """Play the drive the session awaits (an identification run's too) on a rig the way a rig
    operator would: the drive file in, a response file out, read back."""
    name = session.next_drive_name
    assert name is not None
    drive = drivefiles.read(session.path / name)
    response = rig.play(drive)
    path = folder / f"response_{name.replace('/', '_')}.csv"
    drivefiles.write_csv(response, path)
    return drivefiles.read_csv(path)


def drives_and_metrics(session: Session) -> tuple[list[np.ndarray], list[object]]:
    entries = session.entries
    return ([session.drive(e.iteration).values for e in entries],
            [e.metrics for e in entries])


@pytest.fixture(scope="module")
def fresh_folder(tmp_path_factory: pytest.TempPathFactory, nominal: RigModel,
                 target: TimeHistory) -> Path:
    folder = tmp_path_factory.mktemp("fresh") / "session"
    Session.create(folder, nominal, target, SETTINGS)
    return folder


@pytest.fixture
def fresh(fresh_folder: Path, tmp_path: Path) -> Path:
    """A private copy of a session whose first drive awaits its response."""
    copy = tmp_path / "session"
    shutil.copytree(fresh_folder, copy)
    return copy


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory, fresh_folder: Path,
                  truth: RigModel, make_rig: MakeRig) -> Session:
    """The reference: the fresh session run on the truth rig without interruption."""
    folder = tmp_path_factory.mktemp("uninterrupted") / "session"
    shutil.copytree(fresh_folder, folder)
    session = Session.open(folder)
    session.run(make_rig(truth))
    return session


@pytest.fixture(scope="module")
def stepped_once_folder(tmp_path_factory: pytest.TempPathFactory, fresh_folder: Path,
                        truth: RigModel, make_rig: MakeRig) -> Path:
    folder = tmp_path_factory.mktemp("stepped") / "session"
    shutil.copytree(fresh_folder, folder)
    session = Session.open(folder)
    session.step(hand_response(session, make_rig(truth), folder.parent), iteration=0)
    return folder


# -- creating -------------------------------------------------------------------------------

def test_create_writes_manifest_target_and_first_drive_with_checksums(
        tmp_path: Path, nominal: RigModel, target: TimeHistory) -> None:
    folder = tmp_path / "new"
    session = Session.create(folder, nominal, target, SETTINGS, target_source="field.rsp")
    assert sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) == [
        "iter_000", "iter_000/drive.drv", MANIFEST, "target.rsp"]
    manifest = json.loads(manifest_bytes(folder))
    assert manifest["format"] == "rigdrive-session" and manifest["version"] == 2
    assert manifest["state"] == "awaiting_response"
    assert set(manifest["files"]) == {"target.rsp", "iter_000/drive.drv"}
    for name, digest in manifest["files"].items():
        assert digest == file_sha256(folder / name), name
    assert manifest["target"]["source"] == "field.rsp"
    assert manifest["target"]["samples"] == target.n_samples
    assert IterationSettings.from_dict(manifest["settings"]) == SETTINGS
    assert manifest["model"]["data_sha256"] == model_digest(manifest["model"]["data"])
    # What is stored is what was given, rounded to float32; the model by value.
    stored = drivefiles.read(folder / "target.rsp")
    np.testing.assert_array_equal(stored.values, target.values.astype(np.float32))
    assert stored.names == target.names and stored.fs == target.fs
    assert session.target().fs == target.fs
    assert session.model == dataclasses.replace(nominal, source=session.model.source)
    drive = session.drive(0)
    assert drive.n_samples == target.n_samples and drive.names[0] == "drive_FL"
    assert [e.iteration for e in session.entries] == [0]
    assert session.current.response is None


def test_drives_are_stored_as_the_rig_plays_them(fresh: Path, nominal: RigModel) -> None:
    header = drivefiles.read_rpc3_header(fresh / "iter_000" / "drive.drv")
    assert header["TIME_TYPE"] == "DRIVE" and header["DATA_TYPE"] == "FLOATING_POINT"
    assert float(header["UPPER_LIMIT.CHAN_1"]) == nominal.rig.stroke
    assert header["DESC.CHAN_1"] == "drive_FL" and header["UNITS.CHAN_1"] == "m"


def test_the_first_drive_is_made_from_the_target_as_stored(
        fresh: Path, nominal: RigModel, target: TimeHistory) -> None:
    """The loop works on exactly what is stored: the float32 target, and the drive the
    rig plays is the float32 drive (bit for bit)."""
    session = Session.open(fresh)
    loop = DriveIteration(nominal, stored_values(target), SETTINGS)
    drive, _ = loop.first_drive()
    np.testing.assert_array_equal(session.drive(0).values,
                                  drive.values.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(session.target().values, stored_values(target).values)


def test_create_refuses_an_existing_session(fresh: Path, nominal: RigModel,
                                            target: TimeHistory) -> None:
    before = manifest_bytes(fresh)
    with pytest.raises(SessionError, match="exists already"):
        Session.create(fresh, nominal, target, SETTINGS)
    assert manifest_bytes(fresh) == before


def test_create_refuses_a_target_beyond_what_float32_stores(
        tmp_path: Path, nominal: RigModel, target: TimeHistory) -> None:
    """A session stores float32: a value beyond its range would be stored as infinite, so
    the channel is named and nothing is written."""
    values = np.array(target.values)
    values[target.index("acc_y_RL"), 100] = 1e300
    with pytest.raises(InputError, match=r"'acc_y_RL' holds values beyond .*float32"):
        Session.create(tmp_path / "session", nominal, target.with_values(values), SETTINGS)
    assert not (tmp_path / "session").exists()


# -- run = hand-stepped = resumed -----------------------------------------------------------

def test_run_and_hand_stepping_give_identical_drives_and_metrics(
        fresh: Path, truth: RigModel, make_rig: MakeRig,
        uninterrupted: Session, tmp_path: Path) -> None:
    session = Session.open(fresh)
    while session.state == "awaiting_response":
        k = session.current.iteration
        result, next_drive = session.step(hand_response(session, make_rig(truth), tmp_path),
                                          iteration=k)
        assert (next_drive is None) == result.stopped
    assert session.state == uninterrupted.state
    assert session.verdict == uninterrupted.verdict
    drives, metrics = drives_and_metrics(session)
    expected_drives, expected_metrics = drives_and_metrics(uninterrupted)
    assert len(drives) == len(expected_drives) >= 2
    for got, expected in zip(drives, expected_drives, strict=True):
        np.testing.assert_array_equal(got, expected)
    assert metrics == expected_metrics
    assert session.best_iteration == uninterrupted.best_iteration


def test_the_reference_run_records_everything(uninterrupted: Session) -> None:
    entries = uninterrupted.entries
    assert uninterrupted.state == "stopped"
    assert uninterrupted.verdict is not None
    assert uninterrupted.verdict.startswith("iteration limit (2 runs) reached")
    assert all(e.response is not None and e.metrics for e in entries)
    errors = [max(m["rms_error"] for c, m in e.metrics.items() if c in CONTROL_CHANNELS)
              for e in entries]
    assert uninterrupted.best_iteration == int(np.argmin(errors))
    status = uninterrupted.status()
    assert [s["iteration"] for s in status] == [e.iteration for e in entries]
    assert status[-1]["next_drive"] is None and status[0]["next_drive"].endswith(
        "iter_001/drive.drv")
    uninterrupted.verify()


def test_a_session_reopened_between_steps_resumes_where_it_was(
        fresh: Path, truth: RigModel, make_rig: MakeRig,
        uninterrupted: Session, tmp_path: Path) -> None:
    first = Session.open(fresh)
    first.step(hand_response(first, make_rig(truth), tmp_path), iteration=0)
    del first  # the process ends here
    resumed = Session.open(fresh)
    assert resumed.current.iteration == 1
    resumed.run(make_rig(truth))
    drives, metrics = drives_and_metrics(resumed)
    expected_drives, expected_metrics = drives_and_metrics(uninterrupted)
    assert len(drives) == len(expected_drives)
    for got, expected in zip(drives, expected_drives, strict=True):
        np.testing.assert_array_equal(got, expected)
    assert metrics == expected_metrics
    assert resumed.verdict == uninterrupted.verdict


def test_a_step_killed_before_its_commit_leaves_the_manifest_and_can_be_run_again(
        fresh: Path, truth: RigModel, make_rig: MakeRig, uninterrupted: Session, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    session = Session.open(fresh)
    response = hand_response(session, make_rig(truth), tmp_path)
    before = manifest_bytes(fresh)

    def killed(self: Session) -> None:
        raise KeyboardInterrupt("killed while committing")

    monkeypatch.setattr(Session, "_commit", killed)
    with pytest.raises(KeyboardInterrupt):
        session.step(response, iteration=0)
    monkeypatch.undo()
    assert manifest_bytes(fresh) == before
    reopened = Session.open(fresh)
    assert reopened.current.iteration == 0 and reopened.current.response is None
    _, next_drive = reopened.step(response, iteration=0)
    assert next_drive == "iter_001/drive.drv"
    np.testing.assert_array_equal(reopened.drive(1).values, uninterrupted.drive(1).values)
    assert reopened.entries[0].metrics == uninterrupted.entries[0].metrics
    Session.open(fresh).verify()


# -- bad input leaves the session as it was -------------------------------------------------

@pytest.fixture
def response_zero(fresh: Path, truth: RigModel, make_rig: MakeRig, tmp_path: Path) -> TimeHistory:
    session = Session.open(fresh)
    return hand_response(session, make_rig(truth), tmp_path)


def _refused(folder: Path, response: TimeHistory, error: type[Exception], match: str,
             iteration: int | None = None) -> None:
    before = manifest_bytes(folder)
    files_before = sorted(p.relative_to(folder) for p in folder.rglob("*"))
    session = Session.open(folder)
    with pytest.raises(error, match=match):
        session.step(response, iteration=iteration)
    assert manifest_bytes(folder) == before
    assert sorted(p.relative_to(folder) for p in folder.rglob("*")) == files_before
    # ... and the session still takes the right response.
    assert Session.open(folder).state == "awaiting_response"


def test_a_response_of_the_wrong_length_is_refused(fresh: Path,
                                                   response_zero: TimeHistory) -> None:
    short = response_zero.with_values(response_zero.values[:, :-1024])
    _refused(fresh, short, InputError, "samples")


def test_a_response_at_the_wrong_rate_is_refused(fresh: Path,
                                                 response_zero: TimeHistory) -> None:
    doubled = TimeHistory(response_zero.values, 2048.0, response_zero.names,
                          response_zero.units, {})
    _refused(fresh, doubled, InputError, "2048 Hz")


def test_a_response_without_its_control_channels_is_refused(
        fresh: Path, response_zero: TimeHistory) -> None:
    partial = response_zero.select([n for n in response_zero.names
                                    if n not in ("acc_z_FR", "acc_z_RR")])
    _refused(fresh, partial, InputError, "acc_z_FR")


def test_a_response_for_another_iteration_number_is_refused(
        fresh: Path, response_zero: TimeHistory) -> None:
    _refused(fresh, response_zero, SessionError, "iteration 1.*iteration 0", iteration=1)


def test_the_response_to_the_previous_drive_handed_in_again_is_refused(
        stepped_once_folder: Path, tmp_path: Path) -> None:
    folder = tmp_path / "session"
    shutil.copytree(stepped_once_folder, folder)
    old_response = Session.open(folder).response(0)
    assert old_response is not None and "pan_FL" in old_response.names
    _refused(folder, old_response, SessionError, "another drive")


def test_the_response_to_this_drive_passes_the_echo_check(
        stepped_once_folder: Path, tmp_path: Path, truth: RigModel, make_rig: MakeRig) -> None:
    folder = tmp_path / "session"
    shutil.copytree(stepped_once_folder, folder)
    session = Session.open(folder)
    result, _ = session.step(hand_response(session, make_rig(truth), tmp_path), iteration=1)
    assert result.iteration == 1


def _replayed(rig: RigBackend, drive: TimeHistory, *, pans: bool = True) -> TimeHistory:
    """A new measurement (the rig's own noise) of ``drive``: with its pan channels, or with
    the drive channels in their place as a controller's log would hold them."""
    response = rig.play(drive)
    if pans:
        return response
    kept = response.select(ACCELERATION_CHANNELS)
    return TimeHistory(np.vstack([kept.values, drive.values]), kept.fs,
                       kept.names + drive.names, kept.units + drive.units)


def test_a_response_to_the_previous_drive_close_to_this_one_is_refused(
        nominal: RigModel, truth: RigModel, make_rig: MakeRig, target: TimeHistory,
        tmp_path: Path) -> None:
    """Two iterations on, the drives differ by less than the echo check's 50 %: a fresh
    measurement of the previous drive shows none of the change to this one."""
    session = Session.create(tmp_path / "session", nominal, target,
                             IterationSettings(method="model", max_iterations=4))
    for k in (0, 1):
        session.step(hand_response(session, make_rig(truth), tmp_path), iteration=k)
    again = _replayed(SimulatedRig(truth, seed=99), session.drive(1))
    with pytest.raises(SessionError, match="follow the drive of iteration 1, not of "
                       "iteration 2") as refused:
        session.step(again, iteration=2)
    shown = re.search(r"show (-?\d+)% of the change", str(refused.value))
    assert shown is not None and abs(int(shown.group(1))) < 10


LATE = 3  # the iteration at which the earlier drive's pans fit the response better


def _stepped_to_late(nominal: RigModel, truth: RigModel, make_rig: MakeRig,
                     target: TimeHistory, folder: Path) -> tuple[Session, RigBackend]:
    """A session on the truth rig stepped until it awaits the response to iteration
    :data:`LATE`, and its rig."""
    session = Session.create(folder / "session", nominal, target,
                             IterationSettings(rms_tolerance=1e-4, max_iterations=10))
    rig = make_rig(truth)
    session.step(rig.play(session.identification_drive()))
    for k in range(LATE):
        session.step(rig.play(session.drive(k)), iteration=k)
    return session, rig


def test_a_converging_loop_on_a_rig_unlike_its_model_passes_the_echo_check(
        nominal: RigModel, truth: RigModel, make_rig: MakeRig, target: TimeHistory,
        tmp_path: Path) -> None:
    """Once the drives differ by less than the rig's pans differ from the model's, an earlier
    drive's predicted pans can fit the response better than its own drive's: the check
    judges the change from each earlier run, measured against measured, and passes the
    response to its own drive however late; a new measurement of the drive before is still
    refused."""
    session, rig = _stepped_to_late(nominal, truth, make_rig, target, tmp_path)
    assert session.state == "awaiting_response" and session.current.iteration == LATE
    drive, before = session.drive(LATE), session.drive(LATE - 1)
    measured = rig.play(drive)
    # The case the check is for: the drive before predicts the pans measured of this one
    # better than this drive does.
    misfit = [np.mean((measured.select(PAN_CHANNELS).values - predicted_pan(d, nominal)) ** 2)
              for d in (drive, before)]
    assert misfit[1] < misfit[0]
    replay = SimulatedRig(truth, seed=99).play(before)
    with pytest.raises(SessionError, match="another drive") as refused:
        session.step(replay, iteration=LATE)
    assert f"iteration {LATE - 1}" in str(refused.value)
    result, _ = session.step(measured, iteration=LATE)
    assert result.iteration == LATE


def test_a_step_reads_whole_only_the_responses_it_steps_from(
        nominal: RigModel, truth: RigModel, make_rig: MakeRig, target: TimeHistory,
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """What the operator learnt is stored, so a step at iteration k reads whole only the
    responses its step is made of (here the run before, whose error the last step
    corrected); of the other runs it reads the pan channels the echo check compares."""
    session, rig = _stepped_to_late(nominal, truth, make_rig, target, tmp_path)
    response = rig.play(session.drive(LATE))
    reads: list[tuple[str, tuple[str, ...] | None]] = []
    read = drivefiles.read

    def counted(path: Path, channels: tuple[str, ...] | None = None,
                **options: object) -> TimeHistory:
        reads.append((Path(path).relative_to(session.path).as_posix(),
                      None if channels is None else tuple(channels)))
        return read(path, channels, **options)

    monkeypatch.setattr(drivefiles, "read", counted)
    result, _ = Session.open(session.path).step(response, iteration=LATE)
    assert result.next_base == LATE  # the step is from this run: its response is in memory
    whole = sorted(name for name, channels in reads
                   if channels is None and name.endswith("response.rsp"))
    assert whole == [f"iter_{LATE - 1:03d}/response.rsp"]  # the error the last step corrected
    partial = sorted((name, channels) for name, channels in reads
                     if channels is not None and name.endswith("response.rsp"))
    # (The identification run has a length of its own here: the echo check passes it by.)
    assert partial == [(f"iter_{k:03d}/response.rsp", PAN_CHANNELS) for k in range(LATE)]


def test_a_response_whose_pans_follow_no_drive_is_refused(
        fresh: Path, response_zero: TimeHistory) -> None:
    """Pans that did not move are refused by the 50 % rule (with one drive there is
    nothing to compare against)."""
    still = np.array(response_zero.values)
    still[[response_zero.index(n) for n in PAN_CHANNELS]] = 0.0
    _refused(fresh, response_zero.with_values(still), SessionError,
             r"mismatch 100% of its rms, more than 50%")


def test_a_response_carrying_another_drive_in_its_drive_channels_is_refused(
        stepped_once_folder: Path, tmp_path: Path, truth: RigModel) -> None:
    folder = tmp_path / "session"
    shutil.copytree(stepped_once_folder, folder)
    previous = _replayed(SimulatedRig(truth, seed=99), Session.open(folder).drive(0),
                         pans=False)
    assert "pan_FL" not in previous.names and "drive_FL" in previous.names
    _refused(folder, previous, SessionError,
             "drive channels follow the drive of iteration 0, not of iteration 1")


def test_stepping_a_stopped_session_is_refused(uninterrupted: Session, truth: RigModel,
                                               make_rig: MakeRig,
                                               tmp_path: Path) -> None:
    folder = tmp_path / "session"
    shutil.copytree(uninterrupted.path, folder)
    session = Session.open(folder)
    assert session.state in ("converged", "stopped")
    response = make_rig(truth).play(session.drive(session.current.iteration))
    before = manifest_bytes(folder)
    with pytest.raises(SessionError, match=session.state):
        session.step(response)
    with pytest.raises(SessionError, match=session.state):
        session.run(make_rig(truth))
    with pytest.raises(SessionError):
        session.set_max_iterations(20)
    assert manifest_bytes(folder) == before


# -- damaged sessions -----------------------------------------------------------------------

def test_an_invalid_json_manifest_is_refused_on_open(fresh: Path) -> None:
    (fresh / MANIFEST).write_text('{"format": "rigdrive-session", "version": 1,')
    with pytest.raises(SessionError, match="corrupt manifest"):
        Session.open(fresh)


def test_a_manifest_of_another_format_is_refused_on_open(fresh: Path) -> None:
    manifest = json.loads(manifest_bytes(fresh))
    manifest["format"] = "something-else"
    (fresh / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(SessionError, match="not a rigdrive session manifest"):
        Session.open(fresh)
    (fresh / MANIFEST).write_text("[1, 2, 3]")
    with pytest.raises(SessionError, match="not a rigdrive session manifest"):
        Session.open(fresh)


def test_a_manifest_missing_its_iterations_is_refused_on_open(fresh: Path) -> None:
    manifest = json.loads(manifest_bytes(fresh))
    del manifest["iterations"]
    (fresh / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(SessionError, match="iterations"):
        Session.open(fresh)


def test_a_file_that_differs_from_its_checksum_is_refused_on_open(fresh: Path) -> None:
    drive = fresh / "iter_000" / "drive.drv"
    raw = bytearray(drive.read_bytes())
    raw[-100] ^= 0x01
    drive.write_bytes(bytes(raw))
    with pytest.raises(SessionError, match=r"iter_000/drive\.drv differs from its checksum"):
        Session.open(fresh)


def test_a_missing_file_is_refused_on_open(fresh: Path) -> None:
    (fresh / "target.rsp").unlink()
    with pytest.raises(SessionError, match=r"target\.rsp is missing"):
        Session.open(fresh)


def test_a_folder_without_a_session_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SessionError, match="not a session"):
        Session.open(tmp_path)


def test_finding_the_session_a_path_lies_in_does_not_load_the_session(fresh: Path) -> None:
    """``invert -o`` asks it of every output; loading the loop and its operators cost 0.3 s."""
    code = ("import sys; from rigdrive.guards import enclosing_session; "
            f"found = enclosing_session({str(fresh / 'iter_000' / 'x.drv')!r}); "
            f"assert str(found) == {str(fresh.resolve())!r}, found; "
            "assert 'rigdrive.session' not in sys.modules, 'rigdrive.session imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


# -- export ---------------------------------------------------------------------------------

def test_export_writes_the_best_drive_as_csv_and_rpc(converged_session_folder: Path,
                                                     tmp_path: Path) -> None:
    session = Session.open(converged_session_folder)
    best = session.best_iteration
    assert best is not None
    drive = session.drive(best)
    (written,), iteration = session.export(tmp_path / "best.csv")
    assert iteration == best
    exported = drivefiles.read(written)
    np.testing.assert_array_equal(exported.values, drive.values)
    assert exported.names == drive.names and exported.fs == drive.fs
    (written,), iteration = session.export(tmp_path / "best.drv")
    assert iteration == best and written.suffix == ".drv"
    exported = drivefiles.read(written)
    assert exported.names == drive.names and exported.fs == pytest.approx(drive.fs)
    assert exported.n_samples == drive.n_samples
    step = session.model.rig.stroke / 32767  # 16-bit integers, full scale = stroke
    np.testing.assert_allclose(exported.values, drive.values, rtol=0, atol=step)
    assert np.abs(exported.values - drive.values).max() > 0  # it is quantised


def test_export_rechecks_the_limits_of_a_drive_edited_with_its_checksum(
        converged_session_folder: Path, tmp_path: Path) -> None:
    folder = tmp_path / "session"
    shutil.copytree(converged_session_folder, folder)
    session = Session.open(folder)
    best = session.best_iteration
    assert best is not None
    name = session.entries[best].drive
    louder = session.drive(best).with_values(session.drive(best).values * 3.0)
    drivefiles.write_rpc3(louder, folder / name, floating_point=True, time_type="DRIVE",
                          full_scale=1.0)
    manifest = json.loads(manifest_bytes(folder))
    manifest["files"][name] = file_sha256(folder / name)
    (folder / MANIFEST).write_text(json.dumps(manifest))
    edited = Session.open(folder)  # the checksum fits: only the limits can tell
    output = tmp_path / "best.drv"
    with pytest.raises(DriveLimitError, match=f"iteration {best} exceeds the limits"):
        edited.export(output)
    assert not output.exists() and list(tmp_path.iterdir()) == [folder]


def test_export_never_writes_into_a_session_folder(converged_session_folder: Path,
                                                   fresh: Path) -> None:
    session = Session.open(converged_session_folder)
    before = snapshot(converged_session_folder), snapshot(fresh)
    for output in (converged_session_folder / "best.drv",
                   converged_session_folder / "iter_000" / "drive.csv",
                   fresh / "target.csv", fresh / "sub" / "best.csv"):
        with pytest.raises(InputError, match="session folder"):
            session.export(output)
    assert (snapshot(converged_session_folder), snapshot(fresh)) == before


def test_write_drive_checks_the_limits_on_the_quantised_file(nominal: RigModel,
                                                             tmp_path: Path) -> None:
    """Issue 11's stroke typed in mm: with a full scale of +-125 m a count is 3.8 mm, and
    the quantised drive's pan acceleration is far over the limit although the drive is not."""
    from rigdrive.inverse import check_limits
    from rigdrive.preprocess import write_drive

    wide = dataclasses.replace(nominal, rig=dataclasses.replace(nominal.rig, stroke=125.0))
    fs = nominal.rig.sample_rate
    t = np.arange(round(20 * fs)) / fs
    drive = TimeHistory(np.tile(0.02 * np.sin(2 * np.pi * 0.7 * t), (4, 1)), fs,
                        DRIVE_CHANNELS, ("m",) * 4)
    assert not check_limits(drive, wide)  # as computed it is inside the limits
    with pytest.raises(DriveLimitError, match=r"as written .*\|acceleration\|"):
        write_drive(drive, tmp_path / "drive.drv", model=wide)
    assert list(tmp_path.iterdir()) == []
    write_drive(drive, tmp_path / "drive.drv", model=nominal)  # +-125 mm: 3.8 um a count is fine
    assert not check_limits(drivefiles.read(tmp_path / "drive.drv"), nominal)


# -- what is stored is what the loop works on ------------------------------------------------

def test_a_response_is_stored_as_float32_and_the_loop_works_on_what_is_stored(
        fresh_folder: Path, response_zero: TimeHistory, tmp_path: Path) -> None:
    results = []
    for name, response in (("as measured", response_zero),
                           ("as stored", stored_values(response_zero))):
        folder = tmp_path / name
        shutil.copytree(fresh_folder, folder)
        session = Session.open(folder)
        session.step(response, iteration=0)
        stored = drivefiles.read(folder / "iter_000" / "response.rsp")
        np.testing.assert_array_equal(stored.values, response.values.astype(np.float32))
        results.append((session.drive(1).values, session.entries[0].metrics))
    np.testing.assert_array_equal(results[0][0], results[1][0])
    assert results[0][1] == results[1][1]


# -- one writer at a time --------------------------------------------------------------------

def test_a_second_writer_is_refused_naming_the_holder(fresh: Path,
                                                      response_zero: TimeHistory) -> None:
    before = snapshot(fresh)
    other = Session.open(fresh)
    with Session.open_for_writing(fresh) as holder:
        assert (fresh / ".rigdrive.lock").is_file()
        for attempt in (lambda: other.step(response_zero, iteration=0),
                        lambda: other.set_max_iterations(5),
                        lambda: other.run(SimulatedRig(holder.model, seed=0))):
            with pytest.raises(SessionLockedError, match=rf"being written by pid {os.getpid()} "):
                attempt()
        with pytest.raises(SessionLockedError):
            with Session.open_for_writing(fresh):
                pass
    assert snapshot(fresh) == before  # the lock file goes with its holder
    other.set_max_iterations(5)  # and the session is free again


def test_a_killed_holder_never_blocks_the_next_writer(fresh: Path) -> None:
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\n"
         "from pathlib import Path\n"
         "from rigdrive.session import SessionLock\n"
         "SessionLock(Path(sys.argv[1])).acquire()\n"
         "print('locked', flush=True)\n"
         "time.sleep(600)\n", str(fresh)],
        stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[1])
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "locked\n"
        with pytest.raises(SessionLockedError, match=rf"pid {holder.pid} on "):
            Session.open(fresh).set_max_iterations(5)
    finally:
        holder.kill()
        holder.wait(timeout=30)
        assert holder.stdout is not None
        holder.stdout.close()
    assert (fresh / ".rigdrive.lock").is_file()  # left behind by the killed holder
    Session.open(fresh).set_max_iterations(5)
    assert Session.open(fresh).settings.max_iterations == 5
    assert not (fresh / ".rigdrive.lock").exists()


def test_a_writer_whose_session_changed_since_it_opened_is_refused(fresh: Path) -> None:
    first, second = Session.open(fresh), Session.open(fresh)
    second.set_max_iterations(5)
    with pytest.raises(SessionError, match="changed on disk since it was opened"):
        first.set_max_iterations(6)
    assert Session.open(fresh).settings.max_iterations == 5


def test_stale_temporary_files_are_removed_when_a_writer_opens(fresh: Path) -> None:
    stale = [fresh / ".manifest.json.x1y2.part", fresh / "iter_000" / ".drive.drv.abc.part"]
    for file in stale:
        file.write_bytes(b"half a file")
    Session.open(fresh)  # a reader leaves them: a writer may be at work
    assert all(file.exists() for file in stale)
    with Session.open_for_writing(fresh):
        pass
    assert not any(file.exists() for file in stale)


# -- responses that say nothing new ----------------------------------------------------------

def test_the_same_response_without_its_pan_channels_is_refused(
        stepped_once_folder: Path, tmp_path: Path) -> None:
    folder = tmp_path / "session"
    shutil.copytree(stepped_once_folder, folder)
    old = Session.open(folder).response(0)
    assert old is not None
    accelerations_only = old.select(ACCELERATION_CHANNELS)
    _refused(folder, accelerations_only, SessionError, "the one of iteration 0 again")


def test_the_target_as_response_is_refused(fresh: Path, target: TimeHistory) -> None:
    _refused(fresh, target, SessionError, "control channels are the target's")
    _refused(fresh, target.select(CONTROL_CHANNELS),
             SessionError, "the target's")


def test_the_target_a_little_changed_is_still_the_target(fresh: Path,
                                                        target: TimeHistory) -> None:
    """Not the same bytes (another checksum), but no rig comes within a millionth of it."""
    rng = np.random.default_rng(5)
    changed = target.values * (1.0 + 3e-7 * rng.standard_normal(target.values.shape))
    nudged = target.with_values(changed)
    assert control_checksum(nudged) != control_checksum(target)
    _refused(fresh, nudged, SessionError, "control channels are the target's")


# -- creating: everything checked before anything is written ---------------------------------

@pytest.mark.parametrize(("what", "match"), [
    ("5 s target", "needs at least 6 s"),
    ("taper of half the target", "needs at least"),
    ("dead control channel", "acc_z_RL"),
    ("band above the rig's Nyquist", "Nyquist"),
])
def test_create_refuses_what_cannot_iterate_and_writes_nothing(
        tmp_path: Path, nominal: RigModel, target: TimeHistory, what: str, match: str) -> None:
    settings = SETTINGS
    given = target
    if what == "5 s target":
        given = target.with_values(target.values[:, :round(5 * target.fs)])
    elif what == "taper of half the target":
        settings = dataclasses.replace(SETTINGS, taper=target.duration / 2)
    elif what == "dead control channel":
        values = np.array(target.values)
        values[target.index("acc_z_RL")] = 0.3
        given = target.with_values(values)
    else:
        settings = dataclasses.replace(SETTINGS, band=(0.5, 400.0))
    folder = tmp_path / "new"
    with pytest.raises(InputError, match=match):
        Session.create(folder, nominal, given, settings)
    assert not folder.exists()
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match=match):
        Session.create(existing, nominal, given, settings)
    assert snapshot(existing) == {"notes.txt": file_sha256(existing / "notes.txt")}


@pytest.mark.parametrize(("changes", "match"), [
    ({"basquin_slope": 0.0}, "basquin_slope"),
    ({"basquin_slope": float("inf")}, "basquin_slope"),
    ({"taper": float("nan")}, "taper"),
])
def test_settings_strict_json_cannot_hold_are_refused(changes: dict[str, float],
                                                       match: str) -> None:
    with pytest.raises(InputError, match=match):
        IterationSettings(**changes)  # type: ignore[arg-type]


# -- damaged manifests: one named error, never a traceback -----------------------------------

def _edit(manifest: dict[str, object], path: str, value: object) -> None:
    keys = path.split(".")
    node: object = manifest
    for key in keys[:-1]:
        node = node[int(key)] if isinstance(node, list) else node[key]  # type: ignore[index]
    last = keys[-1]
    if isinstance(node, list):
        node[int(last)] = value
    elif value is _DELETE:
        del node[last]  # type: ignore[attr-defined]
    else:
        node[last] = value  # type: ignore[index]


_DELETE = object()
DAMAGED = [
    ("iterations a string", "iterations", "abc", "'iterations' must be a non-empty list"),
    ("iterations empty", "iterations", [], "'iterations' must be a non-empty list"),
    ("an iteration a number", "iterations.0", 3, "'iterations[0]' must be an object"),
    ("unknown key", "iterations.0.colour", "red", "unknown keys ['colour']"),
    ("iteration number wrong", "iterations.0.iteration", 4, "iteration must be 0"),
    ("best iteration 99", "best_iteration", 99, "'best_iteration' is 99"),
    ("best iteration -1", "best_iteration", -1, "'best_iteration' is -1"),
    ("best iteration unmeasured", "best_iteration", 1, "no measured iteration"),
    ("best iteration text", "best_iteration", "0", "'best_iteration' is '0'"),
    ("state unknown", "state", "done", "'state' is 'done'"),
    ("state not fitting", "state", "converged", "does not fit the last iteration"),
    ("file outside", "files.../outside.drv", "0" * 64, "outside the session folder"),
    ("absolute file", "files./etc/passwd", "0" * 64, "outside the session folder"),
    ("checksum not hex", "files.target.rsp", "x", "no sha256"),
    ("drive not registered", "iterations.1.drive", "../../drive.drv", "registered file"),
    ("metrics missing", "iterations.0.metrics", None, "metrics must hold"),
    ("metrics text", "iterations.0.metrics.acc_z_FL.rms_error", "0.1", "metrics must hold"),
    ("settings text", "settings.max_iterations", "ten", "'settings' are invalid"),
    ("settings missing", "settings.band", _DELETE, "'settings' are invalid"),
    ("gain scale zero", "iterations.1.gain_scale", 0, "gain_scale"),
    ("base in the future", "iterations.1.base", 1, "base must be an earlier iteration"),
    ("target fs", "target.fs", -1, "'target' must name"),
    ("model raised", "model.data.rig.max_velocity", 2.0, "not the one the session started"),
    ("model damaged", "model.data.chassis.mass", -1.0, "'chassis.mass'"),
]


@pytest.mark.parametrize(("what", "path", "value", "match"), DAMAGED,
                         ids=[case[0] for case in DAMAGED])
def test_a_damaged_manifest_is_one_named_error(stepped_once_folder: Path, tmp_path: Path,
                                               what: str, path: str, value: object,
                                               match: str) -> None:
    folder = tmp_path / "session"
    shutil.copytree(stepped_once_folder, folder)
    manifest = json.loads(manifest_bytes(folder))
    if path.startswith("files."):
        manifest["files"][path[len("files."):]] = value
    elif what == "model damaged":
        manifest["model"]["data"]["chassis"]["mass"] = value
        manifest["model"]["data_sha256"] = model_digest(manifest["model"]["data"])
    else:
        _edit(manifest, path, value)
    (folder / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises((SessionError, ModelFileError)) as caught:
        Session.open(folder)
    assert match in str(caught.value) and "\n" not in str(caught.value)


def test_infinity_in_a_manifest_is_not_json(fresh: Path) -> None:
    text = manifest_bytes(fresh).decode().replace('"basquin_slope": 5.0',
                                                  '"basquin_slope": Infinity')
    (fresh / MANIFEST).write_text(text)
    with pytest.raises(SessionError, match=r"corrupt manifest.*Infinity"):
        Session.open(fresh)


def test_a_file_linked_out_of_the_folder_is_refused(fresh: Path, tmp_path: Path) -> None:
    drive = fresh / "iter_000" / "drive.drv"
    outside = tmp_path / "elsewhere.drv"
    shutil.move(drive, outside)
    drive.symlink_to(outside)  # same bytes, same checksum: but not the session's file
    with pytest.raises(SessionError, match="outside the session folder"):
        Session.open(fresh)


# -- a measured response is never thrown away ------------------------------------------------

class CountingRig(RigBackend):
    """A rig that counts its runs."""

    def __init__(self, rig: RigBackend) -> None:
        self.rig = rig
        self.name = rig.name
        self.plays = 0

    def play(self, drive: TimeHistory) -> TimeHistory:
        self.plays += 1
        return self.rig.play(drive)


def test_a_response_whose_step_fails_is_kept_and_the_next_run_steps_it(
        fresh: Path, truth: RigModel, make_rig: MakeRig, uninterrupted: Session,
        monkeypatch: pytest.MonkeyPatch) -> None:
    def interrupted(self: DriveIteration, response: TimeHistory) -> None:
        raise KeyboardInterrupt("Ctrl-C while the next drive was computed")

    before = manifest_bytes(fresh)
    monkeypatch.setattr(DriveIteration, "record_response", interrupted)
    rig = CountingRig(make_rig(truth))
    with pytest.raises(KeyboardInterrupt):
        Session.open(fresh).run(rig)
    monkeypatch.undo()
    assert rig.plays == 1 and manifest_bytes(fresh) == before
    session = Session.open(fresh)
    kept = session.kept_response
    assert kept == fresh / "iter_000" / "response.rsp"
    measured = make_rig(truth).play(session.drive(0))
    np.testing.assert_array_equal(drivefiles.read(kept).values,
                                  measured.values.astype(np.float32))
    again = CountingRig(make_rig(truth))
    session.run(again)
    assert again.plays == len(uninterrupted.entries) - 1  # iteration 0 was not played again
    drives, metrics = drives_and_metrics(session)
    expected_drives, expected_metrics = drives_and_metrics(uninterrupted)
    for got, expected in zip(drives, expected_drives, strict=True):
        np.testing.assert_array_equal(got, expected)
    assert metrics == expected_metrics


def test_an_input_error_after_a_rig_run_says_where_the_response_is(
        fresh: Path, truth: RigModel, make_rig: MakeRig, monkeypatch: pytest.MonkeyPatch) -> None:
    def refused(self: DriveIteration, response: TimeHistory) -> None:
        raise InputError("something the step could not take")

    monkeypatch.setattr(DriveIteration, "record_response", refused)
    with pytest.raises(InputError, match=r"could not take; the rig's response to iteration 0 "
                                         r"is kept in .*iter_000/response\.rsp"):
        Session.open(fresh).run(make_rig(truth))
    assert (fresh / "iter_000" / "response.rsp").is_file()


# -- sessions written before (version 1, CSV) ------------------------------------------------

def as_version_1(folder: Path) -> None:
    """Turn a session into what rigdrive wrote before: CSV files, version 1, no hashes, no
    stored operator state (the loop learns its pairs again)."""
    manifest = json.loads(manifest_bytes(folder))
    renamed = {}
    if manifest["files"].pop("learned.npz", None):
        (folder / "learned.npz").unlink()
    for name in list(manifest["files"]):
        csv_name = name.replace("target.rsp", "target.csv").replace(
            "drive.drv", "drive.csv").replace("response.rsp", "response.csv")
        drivefiles.write_csv(drivefiles.read(folder / name), folder / csv_name)
        (folder / name).unlink()
        renamed[name] = csv_name
    manifest["files"] = {renamed[n]: file_sha256(folder / renamed[n]) for n in renamed}
    manifest["version"] = 1
    manifest["target"]["file"] = "target.csv"
    del manifest["target"]["checksum"], manifest["model"]["data_sha256"]
    for entry in manifest["iterations"]:
        entry["drive"] = renamed[entry["drive"]]
        if entry.get("response"):
            entry["response"] = renamed[entry["response"]]
        entry.pop("response_checksum", None)
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=1))


def test_a_csv_session_of_version_1_opens_and_steps_like_a_new_one(
        stepped_once_folder: Path, tmp_path: Path, truth: RigModel, make_rig: MakeRig) -> None:
    old, new = tmp_path / "old", tmp_path / "new"
    shutil.copytree(stepped_once_folder, old)
    shutil.copytree(stepped_once_folder, new)
    as_version_1(old)
    assert sorted(p.name for p in old.rglob("*.csv")) == [
        "drive.csv", "drive.csv", "response.csv", "target.csv"]
    results = []
    for folder in (old, new):
        session = Session.open(folder)
        assert session.current.iteration == 1
        session.step(hand_response(session, make_rig(truth), folder.parent), iteration=1)
        results.append(Session.open(folder))
    old_session, new_session = results
    assert old_session.manifest["version"] == 2
    assert "iter_000/response.csv" in old_session.manifest["files"]  # kept as it was
    assert "iter_001/response.rsp" in old_session.manifest["files"]  # new files: RPC III
    for k in range(len(new_session.entries)):
        np.testing.assert_array_equal(old_session.drive(k).values, new_session.drive(k).values)
    assert old_session.entries[1].metrics == new_session.entries[1].metrics


# -- an identification run first (the classic method; the default on a short target) -------

@pytest.mark.parametrize("method", ["frf", "adaptive"])
def test_a_session_that_identifies_first_writes_the_identification_drive(
        tmp_path: Path, nominal: RigModel, target: TimeHistory, method: str) -> None:
    folder = tmp_path / "session"
    session = Session.create(folder, nominal, target, IterationSettings(method=method))
    assert session.state == "awaiting_identification"
    assert session.next_drive_name == "identify/drive.drv"
    assert sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) == [
        "identify", "identify/drive.drv", MANIFEST, "target.rsp"]
    with pytest.raises(SessionError, match="awaits its identification run"):
        _ = session.current
    drive = session.identification_drive()
    assert drive.duration >= 120.0 > target.duration
    assert check_limits(drive, nominal) == ()
    assert session.status() == [] and session.runs_made == 0


@pytest.fixture(scope="module")
def identifying_folder(tmp_path_factory: pytest.TempPathFactory, nominal: RigModel,
                       target: TimeHistory) -> Path:
    folder = tmp_path_factory.mktemp("identifying") / "session"
    Session.create(folder, nominal, target, IterationSettings(max_iterations=3))
    return folder


def test_an_identification_step_writes_the_first_drive_and_what_was_learnt(
        identifying_folder: Path, truth: RigModel, make_rig: MakeRig, tmp_path: Path) -> None:
    folder = tmp_path / "session"
    shutil.copytree(identifying_folder, folder)
    session = Session.open(folder)
    with pytest.raises(SessionError, match="awaits its identification run"):
        session.step(hand_response(session, make_rig(truth), tmp_path), iteration=0)
    result, next_drive = session.step(hand_response(session, make_rig(truth), tmp_path))
    assert result.iteration == -1 and not result.stopped
    assert next_drive == "iter_000/drive.drv"
    reopened = Session.open(folder)
    assert reopened.state == "awaiting_response" and reopened.current.iteration == 0
    files = reopened.manifest["files"]
    assert {"identify/response.rsp", "iter_000/drive.drv", "learned.npz"} <= set(files)
    assert reopened.status()[0]["identification"] is True
    assert reopened.status()[0]["next_drive"].endswith("iter_000/drive.drv")
    # The identification response is refused as a response to the first drive: it is not.
    with pytest.raises((SessionError, InputError)):
        reopened.step(drivefiles.read(folder / "identify" / "response.rsp"))


def test_the_identification_response_is_refused_for_a_later_drive(
        tmp_path: Path, nominal: RigModel, truth: RigModel, make_rig: MakeRig,
        make_target: Callable[..., tuple[TimeHistory, TimeHistory]]) -> None:
    """On a target as long as the identification run, a response file of accelerations
    alone (no echo of the drive to check) from the identification run, handed in again for
    the first drive, is refused by its checksum: learnt, it would pair the first drive with
    another drive's response."""
    from rigdrive.learning import IDENTIFICATION_SECONDS

    target, _ = make_target(truth, IDENTIFICATION_SECONDS)
    folder = tmp_path / "session"
    session = Session.create(folder, nominal, target, IterationSettings(max_iterations=3))
    assert session.identification_drive().n_samples == target.n_samples
    identified = hand_response(session, make_rig(truth), tmp_path).select(
        ACCELERATION_CHANNELS)
    session.step(identified)
    _refused(folder, identified, SessionError, "the identification run's again")


def test_a_session_stepped_by_hand_and_reopened_makes_the_drives_of_a_run(
        identifying_folder: Path, truth: RigModel, make_rig: MakeRig, tmp_path: Path) -> None:
    """One loop alive through `session run` and a loop rebuilt from the folder (and its
    learned.npz) at every hand-made step give the same drives, bit for bit."""
    run, by_hand = tmp_path / "run", tmp_path / "by_hand"
    shutil.copytree(identifying_folder, run)
    shutil.copytree(identifying_folder, by_hand)
    Session.open(run).run(make_rig(truth))
    while (session := Session.open(by_hand)).next_drive_name is not None:
        session.step(hand_response(session, make_rig(truth), tmp_path))
    ran, stepped = Session.open(run), Session.open(by_hand)
    assert ran.verdict == stepped.verdict and len(ran.entries) == len(stepped.entries)
    for k in range(len(ran.entries)):
        np.testing.assert_array_equal(ran.drive(k).values, stepped.drive(k).values)
    assert [e.metrics for e in ran.entries] == [e.metrics for e in stepped.entries]
