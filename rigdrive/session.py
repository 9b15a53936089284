"""Iteration sessions: a folder that keeps everything of every iteration (DESIGN.md
"Sessions").

Layout::

    DIR/manifest.json          model and its hash, target, settings, per-iteration metrics,
                               sha256 of every file: the commit point of each step
    DIR/target.rsp             the target as prepared (SI units, the rig's rate)
    DIR/identify/drive.drv     an identification run, for a method that wants one (frf)
    DIR/identify/response.rsp  its response
    DIR/iter_000/drive.drv     the first drive, as the rig plays it
    DIR/iter_000/response.rsp  its response
    DIR/iter_001/drive.drv     ...
    DIR/learned.npz            what the learning operator learnt (pooled pair spectra, the
                               measured response): a step adds only its new pair

Drives and responses are RPC III files of float32 samples, the controller's own format
(drives: TIME_TYPE DRIVE, full scale = the rig's stroke), so the rig can play a drive straight
from the folder; a 10-min, 12-channel response is 30 MB instead of 150 MB of CSV. The loop
works on exactly what is stored: targets, drives and responses are rounded to float32 before
anything is computed from them, so a session run, stepped by hand or resumed gives the same
drives bit for bit. Sessions written before (version 1: ``target.csv``,
``iter_NNN/drive.csv``, ``response.csv``) keep opening and stepping; the files they gain
are written in the new format. CSV appears only on ``session export -o x.csv``.

Every file is written to a temporary name and renamed; the manifest is written last, so it
is the commit point of each step. A step killed half-way leaves the manifest as it was, and
the same step can simply be run again: nothing is lost and nothing is repeated. A response
that was measured but not committed (a run killed while it computed the next drive) stays
at ``iter_NNN/response.rsp``, and the next ``run`` steps it instead of playing the drive
again.

One writer at a time: every writing method holds an exclusive lock on the folder
(:class:`SessionLock`); stale temporary files are removed when a writer takes the lock.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import math
import os
import re
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import numpy.typing as npt

import drivefiles
from drivefiles import DriveFileError, TimeHistory, atomic_path
from rig_models import (
    CONTROL_CHANNELS,
    DRIVE_CHANNELS,
    PAN_CHANNELS,
    RigModel,
    model_from_dict,
    model_to_dict,
)
from rigdrive._session_marks import FORMAT, MANIFEST
from rigdrive.errors import (
    DriveLimitError,
    InputError,
    RigdriveError,
    SessionError,
    SessionLockedError,
)
from rigdrive.guards import check_first_drive, check_target_span, refuse_session_output
from rigdrive.inverse import check_limits, predicted_pan
from rigdrive.iteration import (
    DriveIteration,
    IdentificationRun,
    IterationRecord,
    IterationSettings,
    StepResult,
)
from rigdrive.metrics import ChannelMetrics
from rigdrive.preprocess import load_drive, write_drive
from rigdrive.rigs import RigBackend

__all__ = [
    "IDENTIFY_FOLDER", "LEARNED_FILE", "MANIFEST", "IterationEntry", "Session", "SessionLock",
    "control_checksum", "is_session_file", "iteration_folder", "model_digest", "sha256",
    "stored_values",
]

logger = logging.getLogger(__name__)

TARGET_FILE = "target.rsp"
DRIVE_FILE = "drive.drv"
#: A drive given to :meth:`Session.create`, kept in ``identify/`` until the identification run
#: is measured, then played as iteration 0.
GIVEN_FIRST_DRIVE_FILE = "first_drive.drv"
RESPONSE_FILE = "response.rsp"
LOCK_FILE = ".rigdrive.lock"
IDENTIFY_FOLDER = "identify"
LEARNED_FILE = "learned.npz"
VERSION = 2
#: Version 1: the same layout with CSV files.
READABLE_VERSIONS = (1, 2)
STATES = ("awaiting_identification", "awaiting_response", "converged", "stopped")
#: A response whose control channels differ from the target's by less than this (relative
#: RMS) is the target itself: no rig reproduces a field measurement to a millionth.
SAME_AS_TARGET = 1e-6

_SHA256 = re.compile(r"[0-9a-f]{64}")


def sha256(path: Path) -> str:
    """Hex sha256 of a file.

    Parameters
    ----------
    path
        The file.
    """
    with open(path, "rb") as handle:
        return hashlib.file_digest(handle, "sha256").hexdigest()


def stored_values(history: TimeHistory) -> TimeHistory:
    """``history`` as the session stores it: float32 samples, as its RPC III files read back.

    Parameters
    ----------
    history
        A target, drive or response.

    Raises
    ------
    InputError
        If a value lies beyond float32's range (naming the channel): stored, it would be
        infinite.
    """
    try:
        with np.errstate(over="raise"):
            single = history.values.astype(np.float32)
    except FloatingPointError:
        largest = float(np.finfo(np.float32).max)
        row = int(np.argmax(np.abs(history.values).max(axis=1) > largest))
        raise InputError(
            f"channel {history.names[row]!r} holds values beyond +-{largest:.4g} "
            f"{history.units[row]}: a session stores float32, and no measurement is that large"
        ) from None
    return TimeHistory(single.astype(np.float64), history.fs, history.names, history.units,
                       history.meta, copy=False)


def control_checksum(history: TimeHistory) -> str:
    """sha256 of a target's or response's control channels as stored (float32): two
    responses with the same checksum are the same measurement, whatever else they hold.

    Parameters
    ----------
    history
        A target or response with the four control channels.
    """
    values = np.ascontiguousarray(history.select(CONTROL_CHANNELS).values, dtype="<f4")
    return hashlib.sha256(values.tobytes()).hexdigest()


def model_digest(data: dict[str, Any]) -> str:
    """sha256 of a model as the manifest holds it (canonical JSON): the session's model is
    the one it started with as long as this matches.

    Parameters
    ----------
    data
        The model as a dict (:func:`rig_models.model_to_dict`).
    """
    text = json.dumps(data, sort_keys=True, allow_nan=False, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def iteration_folder(iteration: int) -> str:
    """``iter_NNN`` for an iteration number.

    Parameters
    ----------
    iteration
        Number of the iteration.
    """
    return f"iter_{iteration:03d}"


def is_session_file(folder: str | os.PathLike[str], path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is (or would be) one of the files a session in ``folder`` writes:
    its manifest, lock, target, or anything in an ``iter_NNN`` or ``identify`` folder.

    Parameters
    ----------
    folder
        The session folder.
    path
        The file in question.
    """
    root = Path(folder).resolve()
    candidate = Path(path).resolve()
    if not candidate.is_relative_to(root) or candidate == root:
        return False
    first = candidate.relative_to(root).parts[0]
    return (first in (MANIFEST, LOCK_FILE, TARGET_FILE, "target.csv", IDENTIFY_FOLDER,
                      LEARNED_FILE)
            or re.fullmatch(r"iter_\d{3,}", first) is not None)


class SessionLock:
    """An exclusive lock on a session folder: ``flock`` on ``DIR/.rigdrive.lock``.

    The kernel releases the lock when its holder dies, so a killed writer never blocks the
    next one; the file holds the holder's pid, host, command and start time, for the message
    the next writer gives. The file is removed on release (after checking, on acquiring, that
    the file locked is still the one in the folder, so a release and an acquire that cross
    never give two holders).

    Parameters
    ----------
    folder
        The session folder.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.path = folder / LOCK_FILE
        self._descriptor: int | None = None

    def acquire(self) -> None:
        """Take the lock, or fail at once.

        Raises
        ------
        SessionLockedError
            If another process holds it (naming who, where and since when).
        SessionError
            If the lock file cannot be created (a read-only folder).
        """
        import fcntl
        import socket
        import sys

        while True:
            try:
                descriptor = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise SessionError(f"{self.folder}: cannot lock the session for writing "
                                   f"({exc.strerror})") from None
            try:
                fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = self._holder(descriptor)
                os.close(descriptor)
                raise SessionLockedError(
                    f"{self.folder}: the session is being written by {holder}; wait until it "
                    "has finished (a holder that was killed frees the lock by itself)") from None
            try:
                current = os.stat(self.path)
                locked = os.fstat(descriptor)
                if (current.st_ino, current.st_dev) == (locked.st_ino, locked.st_dev):
                    break
            except FileNotFoundError:
                pass
            os.close(descriptor)  # the previous holder removed the file we opened: again
        identity = {"pid": os.getpid(), "host": socket.gethostname(),
                    "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
                    "since": _now()}
        os.ftruncate(descriptor, 0)
        os.write(descriptor, json.dumps(identity).encode())
        self._descriptor = descriptor

    @staticmethod
    def _holder(descriptor: int) -> str:
        try:
            holder = json.loads(os.pread(descriptor, 4096, 0))
            return (f"pid {holder['pid']} on {holder['host']} since {holder['since']} "
                    f"({holder['command']})")
        except (ValueError, KeyError, TypeError, OSError):
            return "another process (it has not said who yet)"

    def release(self) -> None:
        """Give the lock up (nothing if not held)."""
        if self._descriptor is None:
            return
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        os.close(self._descriptor)
        self._descriptor = None


@dataclass(frozen=True)
class IterationEntry:
    """One iteration as the manifest holds it."""

    iteration: int
    drive: str
    gain_scale: float
    base: int | None
    note: str
    response: str | None = None
    metrics: dict[str, dict[str, float]] | None = None
    converged: bool = False
    stopped: bool = False
    verdict: str | None = None
    operator: dict[str, Any] | None = None
    response_source: str = ""
    response_checksum: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)

    def step_json(self, session: Path, next_drive: str | None) -> dict[str, Any]:
        """The object ``session step --json`` prints for this iteration.

        Parameters
        ----------
        session
            The session folder (paths in the object are given in it).
        next_drive
            The next drive's path inside the folder; None when the session stopped.
        """
        return {
            "iteration": self.iteration, "identification": False, "converged": self.converged,
            "verdict": self.verdict or "", "channels": self.metrics or {},
            "next_drive": str(session / next_drive) if next_drive else None,
        }


_ENTRY_KEYS = {f.name for f in dataclasses.fields(IterationEntry)}
_ENTRY_REQUIRED = ("iteration", "drive", "gain_scale", "base", "note")


class Session:
    """An iteration session folder: open, start, step, run, export.

    Use :meth:`create` for a new session, :meth:`open` for an existing one, and
    :meth:`open_for_writing` to hold the session's lock over several operations (every
    writing method takes the lock itself otherwise).

    Parameters
    ----------
    path
        The session folder.
    manifest
        The manifest as read (validated) or about to be written.
    manifest_bytes
        The manifest as last read or written, to tell whether another writer changed it.
    """

    def __init__(self, path: Path, manifest: dict[str, Any],
                 manifest_bytes: bytes | None = None) -> None:
        self.path = path
        self._manifest = manifest
        self._on_disk = manifest_bytes  # the manifest as last read or written
        self._lock: SessionLock | None = None
        self._lock_depth = 0

    # -- opening ------------------------------------------------------------------------

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> Session:
        """Open a session folder and verify its manifest and every file against its checksum.

        Parameters
        ----------
        path
            The session folder.

        Raises
        ------
        SessionError
            If the folder or manifest is missing, the manifest is not a session manifest or
            is damaged (named), the model differs from the one the session started with, a
            path points outside the folder, or a file is missing or differs from its
            checksum.
        """
        folder = Path(path)
        manifest_path = folder / MANIFEST
        if not manifest_path.is_file():
            raise SessionError(f"{folder}: not a session (no {MANIFEST})")
        raw = manifest_path.read_bytes()
        session = cls(folder, _parse_manifest(raw, manifest_path), raw)
        session.verify()
        return session

    @classmethod
    @contextlib.contextmanager
    def open_for_writing(cls, path: str | os.PathLike[str]) -> Iterator[Session]:
        """Lock the session folder, then open it: ``with Session.open_for_writing(d) as s``.

        Parameters
        ----------
        path
            The session folder.

        Raises
        ------
        SessionLockedError
            If another process is writing to the session.
        SessionError
            As :meth:`open`.
        """
        folder = Path(path)
        if not (folder / MANIFEST).is_file():
            raise SessionError(f"{folder}: not a session (no {MANIFEST})")
        lock = SessionLock(folder)
        lock.acquire()
        try:
            session = cls.open(folder)
            with session._writing(lock):
                yield session
        finally:
            lock.release()

    def verify(self) -> None:
        """Check every file the manifest names against its sha256.

        Raises
        ------
        SessionError
            Naming the first missing or changed file, or one outside the folder.
        """
        files = {name: self._file(name) for name in self._manifest["files"]}
        for name, file in files.items():
            if not file.is_file():
                raise SessionError(f"{self.path}: {name} is missing")
        # On threads, as hashlib frees the GIL: at iteration 5 of a 10-min session (236 MB)
        # 0.10 s on two cores against 0.20 s one file after the other.
        with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
            digests = dict(zip(files, pool.map(sha256, files.values()), strict=True))
        for name, digest in self._manifest["files"].items():
            if digests[name] != digest:
                raise SessionError(f"{self.path}: {name} differs from its checksum (changed "
                                   "or damaged since it was written)")

    def _file(self, name: str) -> Path:
        """The path of a file the manifest names, refused if it leads outside the folder."""
        file = self.path / name
        if not file.resolve().is_relative_to(self.path.resolve()):
            raise SessionError(f"{self.path}: {name} lies outside the session folder")
        return file

    @classmethod
    def create(cls, path: str | os.PathLike[str], model: RigModel, target: TimeHistory,
               settings: IterationSettings, *, target_source: str = "",
               target_report: dict[str, list[str]] | None = None,
               model_file: str | os.PathLike[str] | None = None,
               first_drive: TimeHistory | None = None,
               target_editing: dict[str, Any] | None = None) -> Session:
        """Create a session and write the drive to play first: the identification run's
        ``identify/drive.drv`` where the method measures the rig, else ``iter_000/drive.drv``.

        Everything is checked before anything is written: the target's length against the
        fades and the band, its control channels (a dead sensor is refused), the first drive
        against the rig's limits.

        Parameters
        ----------
        path
            The session folder (new, or empty of a session).
        model, target, settings
            The rig model, the prepared target (SI, the rig's rate) and the loop's settings.
        target_source, target_report, model_file
            Where target and model came from and what was done to the target (manifest).
        first_drive
            Start from this drive (a retargeted one, read by
            :func:`~rigdrive.preprocess.load_drive`) instead of the model's inverse; checked
            against the target's rate and length and the rig's limits, stored as it is.
        target_editing
            The target's editing summary (:func:`~rigdrive.editing.load_edit_summary`), kept
            under ``manifest["target"]["editing"]`` for the report.

        Raises
        ------
        SessionError
            If ``path`` already holds a session or is a file.
        InputError
            If the target is too short, a control channel is dead or missing, or the
            settings do not fit the model's rig (nothing is written).
        DriveLimitError
            If the first drive cannot be kept inside the rig's limits (nothing is written).
        """
        folder = Path(path)
        if folder.exists() and not folder.is_dir():
            raise SessionError(f"{folder}: is a file, not a session folder")
        if (folder / MANIFEST).exists():
            raise SessionError(f"{folder}: a session exists already")
        stored_target = stored_values(target)
        check_target_span(stored_target, settings.band, settings.taper)
        iteration = DriveIteration(model, stored_target, settings)
        iteration.metrics(stored_target)  # the metrics refuse a dead control channel
        identify = iteration.needs_identification
        given = None
        if identify:
            drive = iteration.identification_drive()
            note = (f"identification run: {drive.duration:g} s of uncorrelated noise on every "
                    "actuator; " + ("the given first drive follows it" if first_drive is not None
                                    else "its response gives the first drive"))
            if first_drive is not None:  # checked now, played after the identification run
                given = check_first_drive(first_drive, stored_target, model)
        else:
            drive, note = iteration.first_drive(first_drive)
        model_data = model_to_dict(model)
        manifest: dict[str, Any] = {
            "format": FORMAT, "version": VERSION, "created": _now(), "updated": _now(),
            "model": {
                "name": model.name, "source": str(model_file or model.source),
                "sha256": sha256(Path(model_file)) if model_file else None,
                "data_sha256": model_digest(model_data), "data": model_data,
            },
            "target": {"file": TARGET_FILE, "source": target_source,
                       "report": target_report or {"notes": [], "warnings": []},
                       "channels": list(target.names), "fs": target.fs,
                       "samples": target.n_samples,
                       "checksum": control_checksum(stored_target),
                       **({"editing": target_editing} if target_editing else {})},
            "settings": settings.as_dict(),
            "iterations": [], "files": {},
            "state": "awaiting_identification" if identify else "awaiting_response",
            "verdict": None, "best_iteration": None,
        }
        session = cls(folder, manifest)
        _check_json(manifest, folder / MANIFEST)
        made = not folder.exists()
        folder.mkdir(parents=True, exist_ok=True)
        lock = SessionLock(folder)
        lock.acquire()
        try:
            if (folder / MANIFEST).exists():
                raise SessionError(f"{folder}: a session exists already")
            with session._writing(lock):
                session._store(stored_target, TARGET_FILE)
                if identify:
                    session._write_identification(drive, note, given)
                else:
                    session._write_drive(IterationEntry(0, "", 1.0, None, note), drive)
                session._commit()
        except BaseException:
            session._remove_written(made)
            lock.release()
            raise
        lock.release()
        return session

    def _remove_written(self, made: bool) -> None:
        """After a failed :meth:`create`: nothing of a session that never was is left."""
        import shutil

        if made:
            shutil.rmtree(self.path, ignore_errors=True)
            return
        for name in self._manifest["files"]:
            with contextlib.suppress(OSError):
                (self.path / name).unlink()
        for folder in (iteration_folder(0), IDENTIFY_FOLDER):
            with contextlib.suppress(OSError):
                (self.path / folder).rmdir()

    # -- reading ------------------------------------------------------------------------

    @property
    def manifest(self) -> dict[str, Any]:
        """A copy of the manifest."""
        copy: dict[str, Any] = json.loads(json.dumps(self._manifest))
        return copy

    @property
    def model(self) -> RigModel:
        """The model the session was started with (stored in the manifest)."""
        return model_from_dict(self._manifest["model"]["data"],
                               f"{self.path / MANIFEST}: model")

    @property
    def settings(self) -> IterationSettings:
        """The iteration settings."""
        return IterationSettings.from_dict(self._manifest["settings"])

    @property
    def state(self) -> str:
        """``awaiting_identification``, ``awaiting_response``, ``converged`` or ``stopped``."""
        return str(self._manifest["state"])

    @property
    def verdict(self) -> str | None:
        """The final verdict, once the session stopped."""
        verdict = self._manifest["verdict"]
        return None if verdict is None else str(verdict)

    @property
    def entries(self) -> list[IterationEntry]:
        """Every iteration, first to last."""
        return [IterationEntry(**e) for e in self._manifest["iterations"]]

    @property
    def current(self) -> IterationEntry:
        """The last iteration (awaiting its response unless the session stopped).

        Raises
        ------
        SessionError
            If the session still awaits its identification run (no iteration yet).
        """
        if not self._manifest["iterations"]:
            raise SessionError(f"{self.path}: the session awaits its identification run "
                               f"({self.next_drive_name}); no iteration yet")
        return self.entries[-1]

    @property
    def runs_made(self) -> int:
        """Iterations whose drive was played and measured (the identification run aside)."""
        return sum(e.get("response") is not None for e in self._manifest["iterations"])

    @property
    def identification(self) -> dict[str, Any] | None:
        """The identification run as the manifest holds it (drive, response, checksum), where
        the method has one."""
        entry = self._manifest.get("identification")
        return None if entry is None else dict(entry)

    @property
    def next_drive_name(self) -> str | None:
        """The drive to play next, relative to the folder (None once the session stopped)."""
        if self.state == "awaiting_identification":
            return str(self._manifest["identification"]["drive"])
        if self.state != "awaiting_response":
            return None
        return self.entries[-1].drive

    def identification_drive(self) -> TimeHistory:
        """The identification run's drive.

        Raises
        ------
        SessionError
            If the session has none.
        """
        entry = self.identification
        if entry is None:
            raise SessionError(f"{self.path}: the session has no identification run")
        return self._load_drive(entry["drive"])

    def _load_drive(self, name: str) -> TimeHistory:
        """A stored drive, read as every drive is (:func:`load_drive`)."""
        drive, _ = load_drive(self._file(name))
        return self._on_time_base(drive)

    def _read(self, name: str) -> TimeHistory:
        """A stored target or response."""
        return self._on_time_base(drivefiles.read(self._file(name)))

    def _reading(self, name: str | None) -> Callable[[], TimeHistory] | None:
        """A response the loop reads at its first use (None where the run has none yet)."""
        if not name:
            return None
        return lambda: self._read(name)

    def _stored_channels(self, run: IterationRecord | IdentificationRun, name: str | None
                         ) -> Callable[[Sequence[str]], npt.NDArray[np.float64] | None]:
        """The values of some channels of ``run``'s response (stored at ``name``), None if
        it lacks one: from memory where the loop has read it, else only those channels
        from the file."""
        def channels(names: Sequence[str]) -> npt.NDArray[np.float64] | None:
            if name is None or isinstance(run.measurement, TimeHistory):
                response = run.response
                if response is None or not all(n in response.names for n in names):
                    return None
                return response.select(names).values
            try:
                return drivefiles.read(self._file(name), channels=names).values
            except drivefiles.ChannelNotFoundError:
                return None

        return channels

    def _on_time_base(self, history: TimeHistory) -> TimeHistory:
        """``history`` on the target's exact time base (RPC III keeps ``1 / fs``)."""
        fs = float(self._manifest["target"]["fs"])
        if history.fs != fs and math.isclose(history.fs, fs, rel_tol=1e-9):
            history = TimeHistory(history.values, fs, history.names, history.units,
                                  history.meta, copy=False)
        return history

    def target(self) -> TimeHistory:
        """The prepared target."""
        return self._read(self._manifest["target"]["file"])

    def drive(self, iteration: int) -> TimeHistory:
        """The drive of one iteration, read as every drive is (:func:`load_drive`).

        Parameters
        ----------
        iteration
            Number of the iteration.
        """
        return self._load_drive(self.entries[iteration].drive)

    def response(self, iteration: int) -> TimeHistory | None:
        """The response of one iteration, if recorded.

        Parameters
        ----------
        iteration
            Number of the iteration.
        """
        entry = self.entries[iteration]
        return self._read(entry.response) if entry.response else None

    @property
    def kept_response(self) -> Path | None:
        """A response to the current drive that was measured but not committed (a run or
        step interrupted while it computed the next drive), if there is one."""
        if self.state == "awaiting_identification":
            file = self.path / IDENTIFY_FOLDER / RESPONSE_FILE
            return file if file.is_file() else None
        current = self.current
        if self.state != "awaiting_response" or current.response is not None:
            return None
        file = self.path / iteration_folder(current.iteration) / RESPONSE_FILE
        return file if file.is_file() else None

    @property
    def best_iteration(self) -> int | None:
        """The measured iteration with the smallest max control-channel RMS error."""
        best = self._manifest["best_iteration"]
        return None if best is None else int(best)

    def status(self) -> list[dict[str, Any]]:
        """Per measured iteration, the object ``session step --json`` printed for it."""
        entries = self.entries
        out = []
        identification = self.identification
        if identification is not None and identification.get("response"):
            out.append(self._identification_json(entries[0].drive if entries else None))
        for i, entry in enumerate(entries):
            if entry.response is None:
                continue
            following = entries[i + 1].drive if i + 1 < len(entries) else None
            out.append(entry.step_json(self.path, following))
        return out

    def _identification_json(self, next_drive: str | None) -> dict[str, Any]:
        """The object ``session step --json`` prints for the identification step."""
        identification = self._manifest["identification"]
        return {"iteration": None, "identification": True, "converged": False,
                "verdict": identification.get("note", ""), "channels": {},
                "next_drive": str(self.path / next_drive) if next_drive else None}

    # -- stepping -----------------------------------------------------------------------

    def set_max_iterations(self, limit: int) -> None:
        """Change the iteration limit of a session still awaiting a response.

        Parameters
        ----------
        limit
            The new limit of rig runs.

        Raises
        ------
        SessionError
            If the session has stopped, or ``limit`` is below the runs already made.
        """
        with self._writing():
            if self.state not in ("awaiting_response", "awaiting_identification"):
                raise SessionError(f"{self.path}: the session has {self.state}: {self.verdict}")
            if limit <= self.runs_made:
                raise SessionError(f"{self.path}: runs made so far: {self.runs_made}; "
                                   f"the limit must exceed that, got {limit}")
            settings = dict(self._manifest["settings"], max_iterations=limit)
            IterationSettings.from_dict(settings)
            self._manifest["settings"] = settings
            self._commit()

    def _iteration(self) -> DriveIteration:
        """The loop's state rebuilt from the stored runs and what the operator learnt
        (:data:`LEARNED_FILE`: only pairs it does not cover are learnt again)."""
        iteration = DriveIteration(self.model, self.target(), self.settings)
        records = []
        for entry in self.entries:
            metrics = {n: ChannelMetrics(**m) for n, m in (entry.metrics or {}).items()}
            records.append(IterationRecord(entry.iteration, self.drive(entry.iteration),
                                           entry.gain_scale, entry.base,
                                           self._reading(entry.response), metrics))
        identification = None
        stored = self.identification
        if stored is not None:
            identification = IdentificationRun(self.identification_drive(),
                                               self._reading(stored.get("response")))
        state = None
        if LEARNED_FILE in self._manifest["files"]:
            with np.load(self._file(LEARNED_FILE)) as archive:
                state = {name: archive[name] for name in archive.files}
        iteration.restore(records, identification, state)
        return iteration

    def step(self, response: TimeHistory, iteration: int | None = None,
             source: str = "") -> tuple[StepResult, str | None]:
        """Record ``response`` for the current drive and write the next drive.

        The response is stored first (as float32, and the loop works on what is stored),
        then the next drive, then the manifest: a step interrupted after the response was
        stored keeps it (:attr:`kept_response`).

        Parameters
        ----------
        response
            The rig's response to the current drive, on the drive's time base.
        iteration
            Which iteration's drive the response belongs to; checked against the current.
        source
            Where the response came from (kept in the manifest).

        Returns
        -------
        StepResult, str or None
            The loop's decision and the relative path of the next drive (None when stopped).

        Raises
        ------
        SessionError
            If the session has stopped, the response is for another drive, is one the
            session holds already, or is the target itself.
        SessionLockedError
            If another process is writing to the session.
        InputError
            If the response does not fit the drive (rate, length, channels); the session is
            left as it was.
        """
        with self._writing():
            return self._step(response, iteration, source)

    def _step(self, response: TimeHistory, iteration: int | None, source: str,
              loop: DriveIteration | None = None) -> tuple[StepResult, str | None]:
        """One step, on ``loop`` where the caller keeps one alive (:meth:`run`), else on
        the loop rebuilt from the folder."""
        if self.state == "awaiting_identification":
            if iteration is not None:
                raise SessionError(f"{self.path}: the response is for iteration {iteration}, "
                                   "but the session awaits its identification run")
            return self._step_identification(response, source, loop)
        if self.state != "awaiting_response":
            raise SessionError(f"{self.path}: the session has {self.state}: {self.verdict}")
        current = self.current
        if iteration is not None and iteration != current.iteration:
            raise SessionError(
                f"{self.path}: the response is for iteration {iteration}, but the current "
                f"drive is iteration {current.iteration}"
            )
        loop = loop or self._iteration()
        loop.validate_response(response)
        stored = stored_values(response)
        self._check_echo(stored, loop)
        checksum = self._check_new(stored, loop)
        folder = iteration_folder(current.iteration)
        response_name = f"{folder}/{RESPONSE_FILE}"
        self._store(stored, response_name)
        result = loop.record_response(stored)
        self._store_learned(loop)
        entry = IterationEntry(
            current.iteration, current.drive, current.gain_scale, current.base, current.note,
            response_name, {n: m.as_dict() for n, m in result.metrics.items()},
            result.converged, result.stopped, result.verdict, result.operator, source,
            checksum,
        )
        self._manifest["iterations"][-1] = entry.as_dict()
        self._manifest["best_iteration"] = result.best_iteration
        next_name = None
        if result.next_drive is not None:
            next_entry = IterationEntry(current.iteration + 1, "", result.next_gain_scale,
                                        result.next_base, result.verdict)
            next_name = self._write_drive(next_entry, result.next_drive)
            _keep_stored_drive(loop)
        else:
            self._manifest["state"] = "converged" if result.converged else "stopped"
            self._manifest["verdict"] = result.verdict
        self._commit()
        return result, next_name

    def _step_identification(self, response: TimeHistory, source: str,
                             loop: DriveIteration | None) -> tuple[StepResult, str]:
        """Record the identification run's response and write the first drive."""
        loop = loop or self._iteration()
        assert loop.identification is not None
        drive = loop.identification.drive
        if (abs(response.fs - drive.fs) > 1e-9 * drive.fs
                or response.n_samples != drive.n_samples):
            raise InputError(
                f"the identification response has {response.n_samples} samples at "
                f"{response.fs:g} Hz; its drive has {drive.n_samples} at {drive.fs:g} Hz: a "
                "response must cover its drive sample by sample")
        loop.control_values(response)  # channels and units, as of any response
        stored = stored_values(response)
        _check_follows(stored, drive, self.model, self.path, "the identification run")
        checksum = control_checksum(stored)
        if checksum == self._manifest["target"].get("checksum"):
            raise SessionError(f"{self.path}: the response's control channels are the "
                               "target's: hand in what the rig measured")
        response_name = f"{IDENTIFY_FOLDER}/{RESPONSE_FILE}"
        self._store(stored, response_name)
        loop.record_identification(stored)
        given = self._manifest["identification"].get("first_drive")
        first, note = loop.first_drive(None if given is None else self._load_drive(given))
        identification = dict(self._manifest["identification"], response=response_name,
                              checksum=checksum, source=source)
        self._manifest["identification"] = identification
        next_name = self._write_drive(IterationEntry(0, "", 1.0, None, note), first)
        _keep_stored_drive(loop)
        self._store_learned(loop)
        self._manifest["state"] = "awaiting_response"
        self._commit()
        verdict = f"identification run recorded ({source or 'response'}); {note}"
        result = StepResult(-1, {}, False, False, verdict, first, 1.0, None, -1,
                            loop.operator.describe())
        return result, next_name

    def _store_learned(self, loop: DriveIteration) -> None:
        """Write what the operator learnt (atomically, registered with its checksum)."""
        state = loop.operator.state()
        if not state:
            return
        with atomic_path(self.path / LEARNED_FILE) as temporary:
            with open(temporary, "wb") as handle:
                np.savez(handle, **state)  # type: ignore[arg-type]  # numpy's stub: kwds
        self._register(LEARNED_FILE)

    def _check_echo(self, response: TimeHistory, loop: DriveIteration) -> None:
        """A response that carries the drive it was made with (pan or drive channels) must
        carry the current drive, not an earlier one."""
        *runs, current = loop.records
        earlier = [(f"iteration {r.iteration}", r.drive,
                    self._stored_channels(r, self.entries[r.iteration].response))
                   for r in runs if r.measured]
        identification = loop.identification
        if identification is not None and identification.measured:
            stored = self.identification or {}
            earlier.insert(0, ("the identification run", identification.drive,
                               self._stored_channels(identification, stored.get("response"))))
        _check_follows(response, current.drive, self.model, self.path,
                       f"iteration {current.iteration}", earlier)

    def _check_new(self, response: TimeHistory, loop: DriveIteration) -> str:
        """Refuse a response that says nothing new: one the session holds already (by the
        checksum of its control channels, whatever else it carries), the identification
        run's included, or the target itself.

        Returns the response's checksum.
        """
        checksum = control_checksum(response)
        target = loop.target.select(CONTROL_CHANNELS).values
        difference = response.select(CONTROL_CHANNELS).values - target
        if (checksum == self._manifest["target"].get("checksum")
                or np.sqrt(np.mean(difference**2)) <= SAME_AS_TARGET * np.sqrt(np.mean(target**2))):
            raise SessionError(
                f"{self.path}: the response's control channels are the target's: hand in "
                "what the rig measured (no rig reproduces the target exactly)")
        for what, known in self._measured_checksums(loop):
            if known == checksum:
                raise SessionError(
                    f"{self.path}: the response is {what} again (same control channels, sha256 "
                    f"{checksum[:12]}...): every rig run gives a new response")
        return checksum

    def _measured_checksums(self, loop: DriveIteration) -> Iterator[tuple[str, str]]:
        """The checksum of the control channels of every response the session holds, with
        what it was the response to; computed where a response was stored before checksums
        were kept (a response is read only then)."""
        def computed(run: IterationRecord | IdentificationRun) -> str:
            assert run.response is not None
            return control_checksum(run.response)

        identification = loop.identification
        if identification is not None and identification.measured:
            yield ("the identification run's",
                   (self.identification or {}).get("checksum") or computed(identification))
        for entry, record in zip(self.entries, loop.records, strict=True):
            if record.measured:
                yield (f"the one of iteration {entry.iteration}",
                       entry.response_checksum or computed(record))

    def run(self, rig: RigBackend,
            on_step: Callable[[IterationEntry, StepResult], None] | None = None) -> StepResult:
        """Play the current drive on ``rig`` and step, until the session stops.

        The response goes through the same file and the same :meth:`step` as a response
        handed in by hand, so a run and a hand-stepped session give the same drives. A
        response that the rig measured is never thrown away: if the step fails, it is kept
        at ``iter_NNN/response.rsp`` (the message says so), and the next run steps it
        instead of playing the drive again (:attr:`kept_response`).

        Parameters
        ----------
        rig
            The rig backend that plays the drives (the caller closes it).
        on_step
            Called after each step with the new entry and the step's result.
        """
        with self._writing():
            if self.state not in ("awaiting_response", "awaiting_identification"):
                raise SessionError(f"{self.path}: the session has {self.state}: "
                                   f"{self.verdict}")
            loop = self._iteration()  # one loop for the whole run: nothing is read twice
            while True:
                identifying = self.state == "awaiting_identification"
                k = None if identifying else self.current.iteration
                kept = self.kept_response
                if kept is not None:
                    logger.warning("stepping the response to %s measured before an "
                                   "interruption: %s", _run_name(k), kept)
                    result = self._step_kept(kept, k, loop)
                else:
                    drive = self.identification_drive() if k is None else self.drive(k)
                    response = rig.play(drive)
                    try:
                        result, _ = self._step(response, None, f"rig {rig.name}", loop)
                    except BaseException as error:
                        self._keep(response, k, error)
                        raise
                if identifying:
                    logger.info(result.verdict)
                    continue
                if on_step is not None:
                    on_step(self.entries[result.iteration], result)
                if result.stopped:
                    return result

    def _step_kept(self, kept: Path, iteration: int | None,
                   loop: DriveIteration) -> StepResult:
        try:
            response = drivefiles.read(kept)
            result, _ = self._step(response, iteration, f"{kept.name} kept from an "
                                                        "interrupted run", loop)
        except RigdriveError as error:
            raise SessionError(
                f"{kept}: the response kept from an interrupted run cannot be stepped "
                f"({error}); delete it to play the drive of {_run_name(iteration)} again"
            ) from error
        return result

    def _keep(self, response: TimeHistory, iteration: int | None,
              error: BaseException) -> None:
        """After a failed step: keep the rig's response where the next run finds it, and say
        so (in the error for input errors, in the log for the rest). ``iteration`` None: the
        identification run."""
        folder = IDENTIFY_FOLDER if iteration is None else iteration_folder(iteration)
        name = f"{folder}/{RESPONSE_FILE}"
        kept = self.path / name
        if not kept.is_file():
            try:
                self._write_file(stored_values(response), name)
            except (OSError, DriveFileError) as failure:
                logger.error("the rig's response to %s could not be kept: %s",
                             _run_name(iteration), failure)
                return
        message = (f"the rig's response to {_run_name(iteration)} is kept in {kept}; the "
                   "next `session run` steps it first")
        if isinstance(error, RigdriveError):
            error.args = (f"{error}; {message}",)
        else:
            logger.warning(message)

    def export(self, path: str | os.PathLike[str], *, rate: float | None = None,
               allow_any_rate: bool = False, unit: str = "m") -> tuple[list[Path], int]:
        """Write the best drive through the one drive writer (:func:`write_drive`: RPC III
        16 bits with full scale = stroke, CSV, DAC one file per channel), checked against the
        limits of the model the session started with, as stored and as the written file
        reads back (resampled, quantised, in its unit).

        Parameters
        ----------
        path
            The drive file (for DAC a folder, a ``{channel}`` pattern or ``x.dac``).
        rate
            Resample to this rate first, Hz.
        allow_any_rate
            Write RPC III at rates an MTS controller does not play.
        unit
            ``"m"`` or ``"mm"``.

        Returns
        -------
        list of Path, int
            The written files and the iteration the drive came from.

        Raises
        ------
        InputError
            If ``path`` lies in a session folder or cannot be written.
        DriveLimitError
            If the drive, or the file as written, leaves the rig's limits (nothing is
            written).
        drivefiles.SampleRateError
            If an RPC III drive's rate is not an MTS rate and ``allow_any_rate`` is false.
        """
        refuse_session_output(path, "the export")
        best = self.best_iteration
        iteration = best if best is not None else self.current.iteration
        drive = self.drive(iteration)
        model = self.model
        violations = check_limits(drive, model)
        if violations:
            raise DriveLimitError(
                f"{self.path}: the drive of iteration {iteration} exceeds the limits of the "
                "rig the session started with (edited since?): "
                + "; ".join(map(str, violations)))
        paths, _ = write_drive(drive, path, model=model, rate=rate,
                               allow_any_rate=allow_any_rate, unit=unit)
        return paths, iteration

    # -- writing ------------------------------------------------------------------------

    @contextlib.contextmanager
    def _writing(self, lock: SessionLock | None = None) -> Iterator[None]:
        """Hold the session's lock (re-entrant); the outermost holder checks that the
        manifest on disk is still the one this object read, and removes stale temporaries.
        ``lock``: one already acquired by the caller, who releases it."""
        owned = None
        if self._lock_depth == 0:
            if lock is None:
                lock = owned = SessionLock(self.path)
                lock.acquire()
            try:
                self._check_unchanged()
                self._remove_stale_temporaries()
            except BaseException:
                if owned is not None:
                    owned.release()
                raise
            self._lock = lock
        self._lock_depth += 1
        try:
            yield
        finally:
            self._lock_depth -= 1
            if self._lock_depth == 0:
                self._lock = None
                if owned is not None:
                    owned.release()

    def _check_unchanged(self) -> None:
        manifest_path = self.path / MANIFEST
        try:
            on_disk: bytes | None = manifest_path.read_bytes()
        except FileNotFoundError:
            on_disk = None
        if on_disk != self._on_disk:
            raise SessionError(f"{self.path}: the session changed on disk since it was opened "
                               "(another process stepped it?); open it again")

    def _remove_stale_temporaries(self) -> None:
        """Temporary files of a writer that was killed (no writer is alive: we hold the
        lock)."""
        for pattern in (".*.part", "*/.*.part"):
            for stale in self.path.glob(pattern):
                with contextlib.suppress(FileNotFoundError):
                    stale.unlink()
                    logger.info("removed %s, left by a writer that was killed", stale)

    def _write_file(self, history: TimeHistory, name: str) -> None:
        """Write ``history`` as float32 RPC III at ``name`` (drives with full scale = stroke)."""
        is_drive = name.endswith(DRIVE_FILE)
        drivefiles.write_rpc3(history, self.path / name, floating_point=True,
                              allow_any_rate=True, time_type="DRIVE" if is_drive else "RESPONSE",
                              full_scale=self.model.rig.stroke if is_drive else None)

    def _store(self, history: TimeHistory, name: str) -> None:
        self._write_file(history, name)
        self._register(name)

    def _write_drive(self, entry: IterationEntry, drive: TimeHistory) -> str:
        name = f"{iteration_folder(entry.iteration)}/{DRIVE_FILE}"
        stored = stored_values(drive)
        violations = check_limits(stored, self.model)
        if violations:  # the loop keeps a margin: float32 rounding cannot get here
            raise DriveLimitError(f"{self.path}: the drive of iteration {entry.iteration} as "
                                  "stored exceeds the rig's limits: "
                                  + "; ".join(map(str, violations)))
        self._store(stored, name)
        stored_entry = IterationEntry(entry.iteration, name, entry.gain_scale, entry.base,
                                      entry.note)
        iterations = self._manifest["iterations"]
        if len(iterations) > entry.iteration:
            iterations[entry.iteration] = stored_entry.as_dict()
        else:
            iterations.append(stored_entry.as_dict())
        return name

    def _write_identification(self, drive: TimeHistory, note: str,
                              first_drive: TimeHistory | None = None) -> None:
        name = f"{IDENTIFY_FOLDER}/{DRIVE_FILE}"
        self._store(stored_values(drive), name)
        self._manifest["identification"] = {"drive": name, "response": None, "checksum": None,
                                            "note": note}
        if first_drive is not None:
            given = f"{IDENTIFY_FOLDER}/{GIVEN_FIRST_DRIVE_FILE}"
            self._store(stored_values(first_drive), given)
            self._manifest["identification"]["first_drive"] = given

    def _register(self, name: str) -> None:
        self._manifest["files"][name] = sha256(self.path / name)

    def _commit(self) -> None:
        self._manifest["updated"] = _now()
        self._manifest["version"] = VERSION
        manifest_path = self.path / MANIFEST
        _check_json(self._manifest, manifest_path)
        text = json.dumps(self._manifest, indent=1, default=_json_default, allow_nan=False)
        with atomic_path(manifest_path) as temporary:
            temporary.write_text(text)
        self._on_disk = text.encode()


def _run_name(iteration: int | None) -> str:
    return "the identification run" if iteration is None else f"iteration {iteration}"


def _keep_stored_drive(loop: DriveIteration) -> None:
    """The loop's newest drive as the session stored it (float32): what the rig plays is what
    the loop works on, whether it goes on in memory or is rebuilt from the folder."""
    record = loop.records[-1]
    loop.records[-1] = dataclasses.replace(record, drive=stored_values(record.drive))


#: A response's echo (pan or drive channels) may differ from the echo the model predicts of
#: its drive by at most this share of its rms.
ECHO_MISMATCH = 0.5
#: Against an earlier run, the response must show more than this share of the change the
#: model predicts from that run's drive to its own (least squares): 1 for a response to its
#: own drive, 0 for a new measurement of the earlier one.
ECHO_CHANGE = 0.5
#: Drives whose predicted echoes differ by less than this share of the echo's rms are the
#: same drive as far as the check can tell: it does not judge between them.
ECHO_SAME = 1e-3


#: An earlier run as the echo check sees it: its name, its drive, and a function that gives
#: the values of some channels of its response (None if it lacks one).
_EarlierRun = tuple[str, TimeHistory,
                    Callable[[Sequence[str]], "npt.NDArray[np.float64] | None"]]


def _check_follows(response: TimeHistory, drive: TimeHistory, model: RigModel, where: Path,
                   what: str, earlier: Sequence[_EarlierRun] = ()) -> None:
    """A response that carries the drive it was made with (pan or drive channels) must carry
    ``drive`` (of ``what``), not the drive of one of the ``earlier`` runs.

    Two tests. The echo must be within :data:`ECHO_MISMATCH` of the echo the model predicts
    of ``drive`` (the pans of the position loop, or the drive itself). And for each earlier
    run (:data:`_EarlierRun`), of the change the model predicts from that run's echo to this
    one's, the change measured from the echo the rig recorded then must show more than
    :data:`ECHO_CHANGE`. Measured against measured, the model's own error cancels but
    for its share of the change: on a rig unlike its model the pans differ from the model's
    by a few per cent, more than the drives of a converging loop differ from each other, so
    the nearest of the model's predictions is often an earlier drive's; the change is not.

    Raises
    ------
    SessionError
        Naming the run whose drive the echo follows.
    """
    if all(n in response.names for n in PAN_CHANNELS):
        channels, kind = PAN_CHANNELS, "pan positions"

        def echo(history: TimeHistory) -> npt.NDArray[np.float64]:
            return predicted_pan(history, model)
    elif all(n in response.names for n in DRIVE_CHANNELS):
        channels, kind = DRIVE_CHANNELS, "drive channels"

        def echo(history: TimeHistory) -> npt.NDArray[np.float64]:
            return history.values
    else:
        return
    measured = response.select(channels).values
    expected = echo(drive)
    size = float(np.sqrt(np.mean(expected**2))) or 1.0
    mismatch = float(np.sqrt(np.mean((measured - expected) ** 2))) / size
    if mismatch > ECHO_MISMATCH:
        raise SessionError(
            f"{where}: the response's {kind} do not follow the drive of {what} (mismatch "
            f"{mismatch:.0%} of its rms, more than {ECHO_MISMATCH:.0%}): it is the response "
            "to another drive")
    for name, earlier_drive, measured_then in earlier:
        predicted_then = echo(earlier_drive)
        if predicted_then.shape != expected.shape:  # an identification run of its own length
            continue
        change = expected - predicted_then
        squared = float(np.vdot(change, change))
        if squared <= (ECHO_SAME * size) ** 2 * change.size:
            continue
        recorded = measured_then(channels)
        then = predicted_then if recorded is None else recorded
        shown = float(np.vdot(measured - then, change)) / squared
        if shown <= ECHO_CHANGE:
            raise SessionError(
                f"{where}: the response's {kind} follow the drive of {name}, not of {what}: "
                f"they show {shown:.0%} of the change the model predicts from {name}'s "
                "drive to this one (a response to its own drive shows about 100 %): it is "
                "the response to another drive")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _check_json(value: Any, where: Path, key: str = "") -> None:
    """Refuse a number strict JSON cannot hold (``Infinity``, ``NaN``), naming its key."""
    if isinstance(value, float | np.floating) and not math.isfinite(value):
        raise SessionError(f"{where}: '{key}' is {value}, which JSON cannot hold")
    if isinstance(value, dict):
        for name, item in value.items():
            _check_json(item, where, f"{key}.{name}" if key else str(name))
    elif isinstance(value, list | tuple):
        for index, item in enumerate(value):
            _check_json(item, where, f"{key}[{index}]")


def _refuse_constant(name: str) -> Any:
    raise SessionError(f"{name} is not a JSON number")


def _parse_manifest(raw: bytes, where: Path) -> dict[str, Any]:
    """The manifest, validated: every key the session uses has the type and range it needs,
    so that a damaged manifest is one named error and never a traceback later."""
    try:
        manifest = json.loads(raw.decode("utf-8"), parse_constant=_refuse_constant)
    except (ValueError, UnicodeDecodeError) as exc:
        raise SessionError(f"{where}: corrupt manifest ({exc})") from exc
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise SessionError(f"{where}: not a rigdrive session manifest")
    if manifest.get("version") not in READABLE_VERSIONS:
        raise SessionError(
            f"{where}: session version {manifest.get('version')!r}, this rigdrive reads "
            f"versions {', '.join(map(str, READABLE_VERSIONS))}")
    required = ("model", "settings", "iterations", "files", "state")
    missing = [key for key in required if key not in manifest]
    if missing:
        raise SessionError(f"{where}: corrupt manifest, missing {missing}")

    def corrupt(what: str) -> SessionError:
        return SessionError(f"{where}: corrupt manifest, {what}")

    files = manifest["files"]
    if not isinstance(files, dict):
        raise corrupt("'files' must map file names to sha256 checksums")
    for name, digest in files.items():
        if not _relative_name(name):
            raise corrupt(f"'files' names {name!r}, which lies outside the session folder")
        if not isinstance(digest, str) or not _SHA256.fullmatch(digest):
            raise corrupt(f"'files.{name}' is no sha256 checksum")
    _check_model(manifest["model"], where, corrupt)
    try:
        IterationSettings.from_dict(manifest["settings"])
    except (KeyError, TypeError, ValueError) as exc:
        raise corrupt(f"'settings' are invalid ({exc})") from None
    target = manifest.get("target")
    if (not isinstance(target, dict) or target.get("file") not in files
            or not _positive_number(target.get("fs"))):
        raise corrupt("'target' must name a registered file and its sample rate")
    if not isinstance(target.get("editing", {}), dict):
        raise corrupt("'target.editing' must be an editing summary (an object)")
    state = manifest["state"]
    if state not in STATES:
        raise corrupt(f"'state' is {state!r}, not one of {', '.join(STATES)}")
    _check_identification(manifest.get("identification"), files, state, corrupt)
    iterations = manifest["iterations"]
    if state == "awaiting_identification":
        if iterations:
            raise corrupt("'iterations' must be empty while the identification run is awaited")
    else:
        _check_iterations(iterations, files, corrupt)
        if (state == "awaiting_response") != (iterations[-1].get("response") is None):
            raise corrupt(f"'state' {state!r} does not fit the last iteration")
    best = manifest.get("best_iteration")
    measured = [e["iteration"] for e in iterations if e.get("response") is not None]
    if best is None and measured:
        raise corrupt("'best_iteration' is missing although iterations were measured")
    if best is not None and (not _integer(best) or best not in measured):
        raise corrupt(f"'best_iteration' is {best!r}, which is no measured iteration "
                      f"(measured: {measured})")
    verdict = manifest.get("verdict")
    if verdict is not None and not isinstance(verdict, str):
        raise corrupt("'verdict' must be text")
    return manifest


def _check_model(model: Any, where: Path,
                 corrupt: Callable[[str], SessionError]) -> None:
    if not isinstance(model, dict) or not isinstance(model.get("data"), dict):
        raise corrupt("'model' must hold the model's 'data'")
    digest = model.get("data_sha256")
    if digest is not None and digest != model_digest(model["data"]):
        raise SessionError(
            f"{where}: the model in the manifest is not the one the session started with (its "
            "sha256 differs): the manifest was edited, so its limits cannot be trusted")
    model_from_dict(model["data"], f"{where}: model")


def _check_identification(entry: Any, files: dict[str, Any], state: str,
                          corrupt: Callable[[str], SessionError]) -> None:
    if entry is None:
        if state == "awaiting_identification":
            raise corrupt("'identification' is missing although it is awaited")
        return
    if not isinstance(entry, dict) or entry.get("drive") not in files:
        raise corrupt("'identification' must name its registered drive")
    response = entry.get("response")
    if (response is None) != (state == "awaiting_identification"):
        raise corrupt(f"'identification.response' does not fit the state {state!r}")
    if response is not None and response not in files:
        raise corrupt("'identification.response' names no registered file")
    if "first_drive" in entry and entry["first_drive"] not in files:
        raise corrupt("'identification.first_drive' names no registered file")


def _check_iterations(iterations: Any, files: dict[str, Any],
                      corrupt: Callable[[str], SessionError]) -> None:
    if not isinstance(iterations, list) or not iterations:
        raise corrupt("'iterations' must be a non-empty list")
    for index, entry in enumerate(iterations):
        where = f"'iterations[{index}]'"
        if not isinstance(entry, dict):
            raise corrupt(f"{where} must be an object")
        unknown = sorted(set(entry) - _ENTRY_KEYS)
        missing = [key for key in _ENTRY_REQUIRED if key not in entry]
        if unknown or missing:
            raise corrupt(f"{where} has unknown keys {unknown} or misses {missing}")
        if not _integer(entry["iteration"]) or entry["iteration"] != index:
            raise corrupt(f"{where}.iteration must be {index}")
        if entry["drive"] not in files:
            raise corrupt(f"{where}.drive names no registered file")
        response = entry.get("response")
        if response is not None and response not in files:
            raise corrupt(f"{where}.response names no registered file")
        if response is None and index < len(iterations) - 1:
            raise corrupt(f"{where} has no response, but later iterations exist")
        if not _positive_number(entry["gain_scale"]):
            raise corrupt(f"{where}.gain_scale must be a positive number")
        base = entry["base"]
        if base is not None and not (_integer(base) and 0 <= base < index):
            raise corrupt(f"{where}.base must be an earlier iteration")
        metrics = entry.get("metrics")
        if response is not None and not _metrics_valid(metrics):
            raise corrupt(f"{where}.metrics must hold rms_error and damage_ratio per channel")


def _metrics_valid(metrics: Any) -> bool:
    if not isinstance(metrics, dict) or not all(c in metrics for c in CONTROL_CHANNELS):
        return False
    return all(isinstance(m, dict) and set(m) == {"rms_error", "damage_ratio"}
               and all(_finite_number(v) for v in m.values()) for m in metrics.values())


def _relative_name(name: Any) -> bool:
    if not isinstance(name, str) or not name or "\\" in name:
        return False
    path = PurePosixPath(name)
    return not path.is_absolute() and ".." not in path.parts


def _integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _finite_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _positive_number(value: Any) -> bool:
    return _finite_number(value) and value > 0
