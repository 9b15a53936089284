"""rigdrive's errors: one base, specific subclasses, messages that name what and where.

:class:`RigdriveError` is the base of every error of ``drivefiles`` (:class:`DriveFileError`),
``rig_models`` (:class:`ModelFileError`) and ``rigdrive``; it is defined in ``drivefiles``,
which the other two import, and re-exported here. Each error also derives from the fitting
built-in: bad input and unsafe requests are ``ValueError``, a rig that fails while it runs
is a ``RuntimeError``.
"""

from __future__ import annotations

from drivefiles import DriveFileError, RigdriveError
from rig_models import ModelFileError

__all__ = [
    "USER_ERRORS", "DriveFileError", "DriveLimitError", "InputError", "ModelFileError",
    "RigError", "RigdriveError", "SessionError", "SessionLockedError", "UnitError",
    "describe_error",
]


class InputError(RigdriveError, ValueError):
    """A target, response or option is unusable (wrong channels, rate, length, units)."""


class UnitError(InputError):
    """A channel's unit is unknown or does not fit the quantity."""


class DriveLimitError(RigdriveError, ValueError):
    """A drive would leave the rig's stroke, velocity or acceleration limits."""


class SessionError(RigdriveError, ValueError):
    """A session folder is missing, damaged, or asked for something out of turn."""


class SessionLockedError(SessionError):
    """Another process is writing to the session (it holds the session's lock)."""


class RigError(RigdriveError, RuntimeError):
    """A rig backend failed or aborted while it ran (fault, lost heartbeat, underrun, bus
    error), or cannot be reached (no CAN interface, a bus that does not open)."""


#: Everything the CLI reports as one line and exit code 2 instead of a traceback: bad input,
#: and what the file system refuses (no permission, a folder where a file is to go, a full
#: disk), which is the user's to fix just as much.
USER_ERRORS: tuple[type[Exception], ...] = (RigdriveError, OSError)


def describe_error(error: BaseException) -> str:
    """The one line the CLI prints for a user error.

    Parameters
    ----------
    error
        The error caught.

    Returns
    -------
    str
        The message, or for an ``OSError`` the file and what the system said
        (``out/x.csv: Permission denied``).
    """
    if isinstance(error, OSError) and error.strerror:
        names = [str(n) for n in (error.filename, error.filename2) if n is not None]
        return ": ".join([*names, error.strerror]) if names else error.strerror
    return str(error)
