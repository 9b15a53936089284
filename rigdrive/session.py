"""Iteration sessions: a folder that keeps everything of every iteration (DESIGN.md
"Sessions").

Layout::

    DIR/manifest.json        model, target, settings, per-iteration metrics, sha256 of files
    DIR/target.csv           the target as prepared (SI units, the rig's rate)
    DIR/iter_000/drive.csv   the first drive
    DIR/iter_000/response.csv
    DIR/iter_001/drive.csv   ...

Every file is written to a temporary name and renamed; the manifest is written last, so it
is the commit point of each step. A step killed half-way leaves the manifest as it was, and
the same step can simply be run again: nothing is lost and nothing is repeated.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

import drivefiles
from drivefiles import TimeHistory, atomic_path
from rig_models import RigModel, model_from_dict, model_to_dict
from rigdrive.errors import SessionError
from rigdrive.inverse import DRIVE_CHANNELS, predicted_pan
from rigdrive.iteration import DriveIteration, IterationRecord, IterationSettings, StepResult
from rigdrive.metrics import ChannelMetrics
from rigdrive.rigs import RigBackend

MANIFEST = "manifest.json"
TARGET_FILE = "target.csv"
FORMAT = "rigdrive-session"
VERSION = 1


def sha256(path: Path) -> str:
    """Hex sha256 of a file."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def iteration_folder(iteration: int) -> str:
    """``iter_NNN`` for an iteration number."""
    return f"iter_{iteration:03d}"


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

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)

    def step_json(self, session: Path, next_drive: str | None) -> dict[str, Any]:
        """The object ``session step --json`` prints for this iteration."""
        return {
            "iteration": self.iteration, "converged": self.converged,
            "verdict": self.verdict or "", "channels": self.metrics or {},
            "next_drive": str(session / next_drive) if next_drive else None,
        }


class Session:
    """An iteration session folder: open, start, step, run, export.

    Use :meth:`create` for a new session and :meth:`open` for an existing one.
    """

    def __init__(self, path: Path, manifest: dict[str, Any]) -> None:
        self.path = path
        self._manifest = manifest

    # -- opening ------------------------------------------------------------------------

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> Session:
        """Open a session folder and verify every file against its checksum.

        Raises
        ------
        SessionError
            If the folder or manifest is missing, the manifest is not a session manifest,
            or a file is missing or differs from its checksum.
        """
        folder = Path(path)
        manifest_path = folder / MANIFEST
        if not manifest_path.is_file():
            raise SessionError(f"{folder}: not a session (no {MANIFEST})")
        try:
            manifest = json.loads(manifest_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise SessionError(f"{manifest_path}: corrupt manifest ({exc})") from exc
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            raise SessionError(f"{manifest_path}: not a rigdrive session manifest")
        if manifest.get("version") != VERSION:
            raise SessionError(
                f"{manifest_path}: session version {manifest.get('version')!r}, this rigdrive "
                f"reads version {VERSION}"
            )
        required = ("model", "settings", "iterations", "files", "state")
        missing = [key for key in required if key not in manifest]
        if missing:
            raise SessionError(f"{manifest_path}: corrupt manifest, missing {missing}")
        session = cls(folder, manifest)
        session.verify()
        return session

    def verify(self) -> None:
        """Check every file the manifest names against its sha256.

        Raises
        ------
        SessionError
            Naming the first missing or changed file.
        """
        for name, digest in self._manifest["files"].items():
            file = self.path / name
            if not file.is_file():
                raise SessionError(f"{self.path}: {name} is missing")
            if sha256(file) != digest:
                raise SessionError(f"{self.path}: {name} differs from its checksum (changed "
                                   "or damaged since it was written)")

    @classmethod
    def create(cls, path: str | os.PathLike[str], model: RigModel, target: TimeHistory,
               settings: IterationSettings, *, target_source: str = "",
               target_report: dict[str, list[str]] | None = None,
               model_file: str | os.PathLike[str] | None = None) -> Session:
        """Create a session and write its first drive ``iter_000/drive.csv``.

        Raises
        ------
        SessionError
            If ``path`` already holds a session.
        DriveLimitError
            If the first drive cannot be kept inside the rig's limits (nothing is written).
        """
        folder = Path(path)
        if (folder / MANIFEST).exists():
            raise SessionError(f"{folder}: a session exists already")
        iteration = DriveIteration(model, target, settings)
        drive, note = iteration.first_drive()
        folder.mkdir(parents=True, exist_ok=True)
        drivefiles.write_csv(target, folder / TARGET_FILE)
        manifest: dict[str, Any] = {
            "format": FORMAT, "version": VERSION, "created": _now(), "updated": _now(),
            "model": {
                "name": model.name, "source": str(model_file or model.source),
                "sha256": sha256(Path(model_file)) if model_file else None,
                "data": model_to_dict(model),
            },
            "target": {"file": TARGET_FILE, "source": target_source,
                       "report": target_report or {"notes": [], "warnings": []},
                       "channels": list(target.names), "fs": target.fs,
                       "samples": target.n_samples},
            "settings": settings.as_dict(),
            "iterations": [], "files": {}, "state": "awaiting_response",
            "verdict": None, "best_iteration": None,
        }
        session = cls(folder, manifest)
        session._write_drive(IterationEntry(0, "", 1.0, None, note), drive)
        session._register(TARGET_FILE)
        session._commit()
        return session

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
        """``awaiting_response``, ``converged`` or ``stopped``."""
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
        """The last iteration (awaiting its response unless the session stopped)."""
        return self.entries[-1]

    def target(self) -> TimeHistory:
        """The prepared target."""
        return drivefiles.read_csv(self.path / TARGET_FILE)

    def drive(self, iteration: int) -> TimeHistory:
        """The drive of one iteration."""
        return drivefiles.read_csv(self.path / self.entries[iteration].drive)

    def response(self, iteration: int) -> TimeHistory | None:
        """The response of one iteration, if recorded."""
        entry = self.entries[iteration]
        return drivefiles.read_csv(self.path / entry.response) if entry.response else None

    @property
    def best_iteration(self) -> int | None:
        """The measured iteration with the smallest max control-channel RMS error."""
        best = self._manifest["best_iteration"]
        return None if best is None else int(best)

    def status(self) -> list[dict[str, Any]]:
        """Per measured iteration, the object ``session step --json`` printed for it."""
        entries = self.entries
        out = []
        for i, entry in enumerate(entries):
            if entry.response is None:
                continue
            following = entries[i + 1].drive if i + 1 < len(entries) else None
            out.append(entry.step_json(self.path, following))
        return out

    # -- stepping -----------------------------------------------------------------------

    def set_max_iterations(self, limit: int) -> None:
        """Change the iteration limit of a session still awaiting a response.

        Raises
        ------
        SessionError
            If the session has stopped, or ``limit`` is below the runs already made.
        """
        if self.state != "awaiting_response":
            raise SessionError(f"{self.path}: the session has {self.state}: {self.verdict}")
        if limit <= self.current.iteration:
            raise SessionError(f"{self.path}: {self.current.iteration} runs are made already; "
                               f"the limit must exceed that, got {limit}")
        settings = dict(self._manifest["settings"], max_iterations=limit)
        IterationSettings.from_dict(settings)
        self._manifest["settings"] = settings
        self._commit()

    def _iteration(self) -> DriveIteration:
        """The loop's state rebuilt from the stored runs."""
        iteration = DriveIteration(self.model, self.target(), self.settings)
        records = []
        operator_state = None
        for entry in self.entries:
            if entry.operator:
                operator_state = entry.operator
            response = self.response(entry.iteration)
            metrics = {n: ChannelMetrics(**m) for n, m in (entry.metrics or {}).items()}
            records.append(IterationRecord(entry.iteration, self.drive(entry.iteration),
                                           entry.gain_scale, entry.base, response, metrics))
        iteration.restore(records, operator_state)
        return iteration

    def step(self, response: TimeHistory, iteration: int | None = None,
             source: str = "") -> tuple[StepResult, str | None]:
        """Record ``response`` for the current drive and write the next drive.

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
            If the session has stopped, or the response is for another drive.
        InputError
            If the response does not fit the drive (rate, length, channels); the session is
            left as it was.
        """
        if self.state != "awaiting_response":
            raise SessionError(f"{self.path}: the session has {self.state}: {self.verdict}")
        current = self.current
        if iteration is not None and iteration != current.iteration:
            raise SessionError(
                f"{self.path}: the response is for iteration {iteration}, but the current "
                f"drive is iteration {current.iteration}"
            )
        loop = self._iteration()
        loop.validate_response(response)
        self._check_echo(response, loop)
        result = loop.record_response(response)
        folder = iteration_folder(current.iteration)
        response_name = f"{folder}/response.csv"
        drivefiles.write_csv(response, self.path / response_name)
        self._register(response_name)
        entry = IterationEntry(
            current.iteration, current.drive, current.gain_scale, current.base, current.note,
            response_name, {n: m.as_dict() for n, m in result.metrics.items()},
            result.converged, result.stopped, result.verdict, result.operator, source,
        )
        self._manifest["iterations"][-1] = entry.as_dict()
        self._manifest["best_iteration"] = result.best_iteration
        next_name = None
        if result.next_drive is not None:
            next_entry = IterationEntry(current.iteration + 1, "", result.next_gain_scale,
                                        result.next_base, result.verdict)
            next_name = self._write_drive(next_entry, result.next_drive)
        else:
            self._manifest["state"] = "converged" if result.converged else "stopped"
            self._manifest["verdict"] = result.verdict
        self._commit()
        return result, next_name

    def _check_echo(self, response: TimeHistory, loop: DriveIteration) -> None:
        """A response that carries the drive it was made with (pan or drive channels) must
        carry the current drive, not an earlier one."""
        if all(f"pan_{w[-2:]}" in response.names for w in DRIVE_CHANNELS):
            measured = response.select([f"pan_{w[-2:]}" for w in DRIVE_CHANNELS]).values
            expected = [predicted_pan(r.drive, self.model) for r in loop.records]
        elif all(n in response.names for n in DRIVE_CHANNELS):
            measured = response.select(DRIVE_CHANNELS).values
            expected = [r.drive.values for r in loop.records]
        else:
            return
        mismatch = [float(np.sqrt(np.mean((measured - e) ** 2)))
                    / (float(np.sqrt(np.mean(e**2))) or 1.0) for e in expected]
        current = len(expected) - 1
        closest = int(np.argmin(mismatch))
        if mismatch[current] > 0.5 or closest != current:
            raise SessionError(
                f"{self.path}: the response's pan positions do not follow the drive of "
                f"iteration {current} (mismatch {mismatch[current]:.0%} of its rms; "
                f"iteration {closest}'s drive fits best): it is the response to another drive"
            )

    def run(self, rig: RigBackend,
            on_step: Callable[[IterationEntry, StepResult], None] | None = None) -> StepResult:
        """Play the current drive on ``rig`` and step, until the session stops.

        The response goes through the same file and the same :meth:`step` as a response
        handed in by hand, so a run and a hand-stepped session give the same drives.
        """
        if self.state != "awaiting_response":
            raise SessionError(f"{self.path}: the session has {self.state}: {self.verdict}")
        while True:
            drive = self.drive(self.current.iteration)
            response = rig.play(drive)
            result, _ = self.step(response, source=f"rig {rig.name}")
            if on_step is not None:
                on_step(self.entries[result.iteration], result)
            if result.stopped:
                return result

    def export(self, path: str | os.PathLike[str]) -> tuple[Path, int]:
        """Write the best drive (RPC III for ``.rsp .drv .tim .rpc``, full scale = stroke).

        Returns
        -------
        Path, int
            The written file and the iteration it came from.
        """
        best = self.best_iteration
        iteration = best if best is not None else self.current.iteration
        drive = self.drive(iteration)
        target = Path(path)
        if target.suffix.lower() in (".rsp", ".drv", ".tim", ".rpc"):
            written = drivefiles.write(drive, target, full_scale=self.model.rig.stroke,
                                       time_type="DRIVE")
        else:
            written = drivefiles.write(drive, target)
        return written, iteration

    # -- writing ------------------------------------------------------------------------

    def _write_drive(self, entry: IterationEntry, drive: TimeHistory) -> str:
        name = f"{iteration_folder(entry.iteration)}/drive.csv"
        drivefiles.write_csv(drive, self.path / name)
        self._register(name)
        stored = IterationEntry(entry.iteration, name, entry.gain_scale, entry.base, entry.note)
        iterations = self._manifest["iterations"]
        if len(iterations) > entry.iteration:
            iterations[entry.iteration] = stored.as_dict()
        else:
            iterations.append(stored.as_dict())
        return name

    def _register(self, name: str) -> None:
        self._manifest["files"][name] = sha256(self.path / name)

    def _commit(self) -> None:
        self._manifest["updated"] = _now()
        with atomic_path(self.path / MANIFEST) as temporary:
            temporary.write_text(json.dumps(self._manifest, indent=1, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
