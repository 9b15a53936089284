"""Checks between a command and the disk or the rig: run before anything is written or
played, so that bad input costs nothing (DESIGN.md "Errors", issue 11).

- :func:`refuse_overwrite`: an output must not be one of the command's inputs;
- :func:`check_output_path`: an output can be written (its folder, its format), checked
  before a long computation or a rig run rather than after it;
- :func:`refuse_session_output`: exports and reports never go into a session folder;
- :func:`check_output`: the three above for one output, as every verb checks its outputs;
- :func:`check_target_span`: a target long enough for its fades and for the metrics;
- :func:`check_first_drive`: a first drive given from outside fits the target and the rig.

Drives are written by :func:`rigdrive.preprocess.write_drive`, which checks the limits on
the file as it reads back.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from drivefiles import TimeHistory
from rigdrive._session_marks import FORMAT, MANIFEST
from rigdrive.errors import DriveLimitError, InputError

if TYPE_CHECKING:
    from rig_models import RigModel

__all__ = [
    "MINIMUM_INNER_SECONDS", "check_first_drive", "check_output", "check_output_path",
    "check_target_span", "enclosing_session", "minimum_target_seconds", "refuse_overwrite",
    "refuse_session_output",
]

#: Shortest stretch (s) between the fades: the metrics need a few periods of the band's
#: lowest frequency, and at least this much whatever the band.
MINIMUM_INNER_SECONDS = 4.0


def _same_file(first: Path, second: Path) -> bool:
    if first.exists() and second.exists():
        return os.path.samefile(first, second)
    return first.resolve() == second.resolve()


def refuse_overwrite(output: str | os.PathLike[str],
                     inputs: Iterable[str | os.PathLike[str] | None], what: str = "the output"
                     ) -> None:
    """Refuse an ``output`` that is one of ``inputs`` (same path, link or hard link).

    Parameters
    ----------
    output
        The file to write.
    inputs
        The files read (None entries are skipped).
    what
        Names the output in the message.

    Raises
    ------
    InputError
        Naming the file.
    """
    target = Path(output)
    for given in inputs:
        if given is not None and _same_file(target, Path(given)):
            raise InputError(f"{target}: {what} would overwrite the input {given}; "
                             "write it to another file")


def check_output_path(path: str | os.PathLike[str], *, what: str = "the output",
                      extensions: Iterable[str] | None = None) -> Path:
    """Check, before the work starts, that ``path`` can be written.

    Parameters
    ----------
    path
        The file to be written.
    what
        Its role, named in messages (``"--record"``).
    extensions
        Extensions that can be written (lower case); ``None``: any.

    Raises
    ------
    InputError
        If the extension is not one of ``extensions``, ``path`` is a folder, a parent is a
        file, or the folder it goes in (or the nearest existing parent) is not writable.
    """
    target = Path(path)
    allowed = None if extensions is None else tuple(extensions)
    if allowed is not None and target.suffix.lower() not in allowed:
        kind = repr(target.suffix) if target.suffix else "a file without extension"
        raise InputError(f"{target}: {what} cannot be written as {kind}; writable: "
                         f"{', '.join(sorted(allowed))}")
    if target.is_dir():
        raise InputError(f"{target}: {what} is a folder, not a file")
    parent = target.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{target}: {what} cannot be written: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{target}: {what} cannot be written: no permission to write in "
                         f"{parent}")
    return target


def enclosing_session(path: str | os.PathLike[str]) -> Path | None:
    """The session folder that ``path`` lies in (at any depth), if any.

    Parameters
    ----------
    path
        A file or folder.
    """
    folder = Path(path).resolve().parent
    for candidate in (folder, *folder.parents):
        manifest = candidate / MANIFEST
        try:
            with open(manifest, "rb") as handle:
                head = handle.read(4096)
        except OSError:
            continue
        if f'"{FORMAT}"'.encode() in head:
            return candidate
    return None


def refuse_session_output(path: str | os.PathLike[str], what: str = "the output") -> None:
    """Refuse to write ``path`` into a session folder: only the session writes there (a
    file in it would break the session, or be taken for one of its own).

    Parameters
    ----------
    path
        The file to write.
    what
        Names the output in the message.

    Raises
    ------
    InputError
        Naming the session.
    """
    session = enclosing_session(path)
    if session is not None:
        raise InputError(f"{path}: {what} would go into the session folder {session}; only "
                         "the session writes there, write it elsewhere")


def check_output(path: str | os.PathLike[str],
                 inputs: Iterable[str | os.PathLike[str] | None] = (), *,
                 what: str = "the output", extensions: Iterable[str] | None = None) -> Path:
    """Check an output before the work starts: it is none of the command's ``inputs``
    (:func:`refuse_overwrite`), it can be written (:func:`check_output_path`) and it does not
    go into a session folder (:func:`refuse_session_output`).

    Parameters
    ----------
    path
        The file to be written.
    inputs
        Files the command reads (None entries are skipped).
    what
        Its role, named in messages.
    extensions
        Extensions that can be written (lower case); ``None``: any.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InputError
        Naming the file and what is wrong with it.
    """
    refuse_overwrite(path, inputs, what)
    target = check_output_path(path, what=what, extensions=extensions)
    refuse_session_output(target, what)
    return target


def minimum_target_seconds(band: tuple[float, float], taper: float) -> float:
    """Shortest target (s) for a band and fades: both fades plus the stretch between them
    that the metrics judge (at least :data:`MINIMUM_INNER_SECONDS`, or two periods of the
    band's lowest frequency).

    Parameters
    ----------
    band
        Control band, Hz.
    taper
        Length of each fade, s.
    """
    return 2 * taper + max(MINIMUM_INNER_SECONDS, 2.0 / band[0])


def check_target_span(target: TimeHistory, band: tuple[float, float], taper: float) -> None:
    """Refuse a target too short for its fades and the metrics.

    Parameters
    ----------
    target
        The target.
    band
        Control band, Hz.
    taper
        Length of each fade, s.

    Raises
    ------
    InputError
        Naming the target's length and what it needs.
    """
    needed = minimum_target_seconds(band, taper)
    if target.duration < needed:
        raise InputError(
            f"the target lasts {target.duration:.4g} s ({target.n_samples} samples); with fades "
            f"of {taper:g} s at either end it needs at least {needed:.4g} s (the stretch between "
            f"the fades must hold {needed - 2 * taper:.4g} s: two periods of the band's "
            f"{band[0]:g} Hz, at least {MINIMUM_INNER_SECONDS:g} s)")


def check_first_drive(drive: TimeHistory, target: TimeHistory, model: RigModel) -> TimeHistory:
    """A first drive given from outside (``session start --first-drive``, a retargeted
    drive) checked against the target and the model's rig before the rig plays it.

    Parameters
    ----------
    drive
        ``drive_FL`` ... ``drive_RR`` in m (other channels are left out).
    target
        The target it is to reproduce: the drive covers it sample by sample.
    model
        The rig whose limits it must keep.

    Returns
    -------
    TimeHistory
        The four drive channels on the target's exact time base.

    Raises
    ------
    InputError
        If a drive channel is missing or not in m, or the rate or length differs from the
        target's (named with the drive's source).
    DriveLimitError
        If the drive leaves the rig's stroke, velocity or acceleration.
    """
    import math

    from rig_models import DRIVE_CHANNELS, LENGTH_UNIT
    from rigdrive.inverse import check_limits

    source = drive.meta.get("source") or "the first drive"
    missing = [name for name in DRIVE_CHANNELS if name not in drive.names]
    if missing:
        raise InputError(f"{source}: not a drive: missing channels {', '.join(missing)}; "
                         f"it holds {', '.join(drive.names)}")
    selected = drive.select(DRIVE_CHANNELS)
    if any(unit != LENGTH_UNIT for unit in selected.units):
        raise InputError(f"{source}: drive channels in {', '.join(selected.units)}, "
                         f"expected {LENGTH_UNIT}")
    if not math.isclose(drive.fs, target.fs, rel_tol=1e-9):
        raise InputError(f"{source}: the drive is at {drive.fs:g} Hz, the target and the rig "
                         f"at {target.fs:g} Hz")
    if drive.n_samples != target.n_samples:
        raise InputError(f"{source}: the drive has {drive.n_samples} samples "
                         f"({drive.duration:g} s), the target {target.n_samples} "
                         f"({target.duration:g} s): a first drive covers the target sample "
                         "by sample")
    first = TimeHistory(selected.values, target.fs, selected.names, selected.units,
                        selected.meta)
    violations = check_limits(first, model)
    if violations:
        raise DriveLimitError(f"{source}: the first drive exceeds the rig's limits: "
                              + "; ".join(map(str, violations)))
    return first
