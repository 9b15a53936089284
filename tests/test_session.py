"""Iteration sessions: layout and checksums, run = hand-stepped, resuming after a kill, bad
input that leaves the session as it was, export."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import drivefiles
from drivefiles import TimeHistory
from rig_models import RigModel
from rigdrive.errors import InputError, SessionError
from rigdrive.iteration import DriveIteration, IterationSettings
from rigdrive.rigs import SimulatedRig
from rigdrive.session import MANIFEST, Session, model_digest, stored_values

RIG_SEED = 3
SETTINGS = IterationSettings(max_iterations=2)  # two runs: enough to resume between them


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def manifest_bytes(folder: Path) -> bytes:
    return (folder / MANIFEST).read_bytes()


def hand_response(session: Session, truth: RigModel, folder: Path) -> TimeHistory:
    """Play the current drive on the truth rig the way a rig operator would: the drive file
    in, a response file out, read back."""
    drive = drivefiles.read(session.path / session.current.drive)
    response = SimulatedRig(truth, seed=RIG_SEED).play(drive)
    path = folder / f"response_{session.current.iteration}.csv"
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
                  truth: RigModel) -> Session:
    """The reference: the fresh session run on the truth rig without interruption."""
    folder = tmp_path_factory.mktemp("uninterrupted") / "session"
    shutil.copytree(fresh_folder, folder)
    session = Session.open(folder)
    session.run(SimulatedRig(truth, seed=RIG_SEED))
    return session


@pytest.fixture(scope="module")
def stepped_once_folder(tmp_path_factory: pytest.TempPathFactory, fresh_folder: Path,
                        truth: RigModel) -> Path:
    folder = tmp_path_factory.mktemp("stepped") / "session"
    shutil.copytree(fresh_folder, folder)
    session = Session.open(folder)
    session.step(hand_response(session, truth, folder.parent), iteration=0)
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


# -- run = hand-stepped = resumed -----------------------------------------------------------

def test_run_and_hand_stepping_give_identical_drives_and_metrics(
        fresh: Path, truth: RigModel, uninterrupted: Session, tmp_path: Path) -> None:
    session = Session.open(fresh)
    while session.state == "awaiting_response":
        k = session.current.iteration
        result, next_drive = session.step(hand_response(session, truth, tmp_path), iteration=k)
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


def test_the_reference_run_improves_and_records_everything(uninterrupted: Session) -> None:
    entries = uninterrupted.entries
    assert uninterrupted.state == "stopped"
    assert uninterrupted.verdict is not None
    assert uninterrupted.verdict.startswith("iteration limit (2 runs) reached")
    assert all(e.response is not None and e.metrics for e in entries)
    errors = [max(m["rms_error"] for c, m in e.metrics.items() if c.startswith("acc_z"))
              for e in entries]
    assert errors[-1] < 0.5 * errors[0]
    assert uninterrupted.best_iteration == int(np.argmin(errors))
    status = uninterrupted.status()
    assert [s["iteration"] for s in status] == [e.iteration for e in entries]
    assert status[-1]["next_drive"] is None and status[0]["next_drive"].endswith(
        "iter_001/drive.drv")
    uninterrupted.verify()


def test_a_session_reopened_between_steps_resumes_where_it_was(
        fresh: Path, truth: RigModel, uninterrupted: Session, tmp_path: Path) -> None:
    first = Session.open(fresh)
    first.step(hand_response(first, truth, tmp_path), iteration=0)
    del first  # the process ends here
    resumed = Session.open(fresh)
    assert resumed.current.iteration == 1
    resumed.run(SimulatedRig(truth, seed=RIG_SEED))
    drives, metrics = drives_and_metrics(resumed)
    expected_drives, expected_metrics = drives_and_metrics(uninterrupted)
    assert len(drives) == len(expected_drives)
    for got, expected in zip(drives, expected_drives, strict=True):
        np.testing.assert_array_equal(got, expected)
    assert metrics == expected_metrics
    assert resumed.verdict == uninterrupted.verdict


def test_a_step_killed_before_its_commit_leaves_the_manifest_and_can_be_run_again(
        fresh: Path, truth: RigModel, uninterrupted: Session, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    session = Session.open(fresh)
    response = hand_response(session, truth, tmp_path)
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
def response_zero(fresh: Path, truth: RigModel, tmp_path: Path) -> TimeHistory:
    session = Session.open(fresh)
    return hand_response(session, truth, tmp_path)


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
        stepped_once_folder: Path, tmp_path: Path, truth: RigModel) -> None:
    folder = tmp_path / "session"
    shutil.copytree(stepped_once_folder, folder)
    session = Session.open(folder)
    result, _ = session.step(hand_response(session, truth, tmp_path), iteration=1)
    assert result.iteration == 1


def test_stepping_a_stopped_session_is_refused(uninterrupted: Session, truth: RigModel,
                                               tmp_path: Path) -> None:
    folder = tmp_path / "session"
    shutil.copytree(uninterrupted.path, folder)
    session = Session.open(folder)
    assert session.state in ("converged", "stopped")
    response = SimulatedRig(truth, seed=RIG_SEED).play(session.drive(session.current.iteration))
    before = manifest_bytes(folder)
    with pytest.raises(SessionError, match=session.state):
        session.step(response)
    with pytest.raises(SessionError, match=session.state):
        session.run(SimulatedRig(truth, seed=RIG_SEED))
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


# -- export ---------------------------------------------------------------------------------

def test_export_writes_the_best_drive_as_csv_and_rpc(converged_session_folder: Path,
                                                     tmp_path: Path) -> None:
    session = Session.open(converged_session_folder)
    best = session.best_iteration
    assert best is not None
    drive = session.drive(best)
    written, iteration = session.export(tmp_path / "best.csv")
    assert iteration == best
    exported = drivefiles.read(written)
    np.testing.assert_array_equal(exported.values, drive.values)
    assert exported.names == drive.names and exported.fs == drive.fs
    written, iteration = session.export(tmp_path / "best.drv")
    assert iteration == best and written.suffix == ".drv"
    exported = drivefiles.read(written)
    assert exported.names == drive.names and exported.fs == pytest.approx(drive.fs)
    assert exported.n_samples == drive.n_samples
    step = session.model.rig.stroke / 32767  # 16-bit integers, full scale = stroke
    np.testing.assert_allclose(exported.values, drive.values, rtol=0, atol=step)
    assert np.abs(exported.values - drive.values).max() > 0  # it is quantised
