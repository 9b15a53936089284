"""rigdrive's errors: one base, specific subclasses, messages that name what and where."""

from __future__ import annotations

from drivefiles import DriveFileError
from rig_models import ModelFileError


class RigdriveError(ValueError):
    """Base of every error rigdrive raises for bad input or an unsafe request."""


class InputError(RigdriveError):
    """A target, response or option is unusable (wrong channels, rate, length, units)."""


class UnitError(InputError):
    """A channel's unit is unknown or does not fit the quantity."""


class DriveLimitError(RigdriveError):
    """A drive would leave the rig's stroke, velocity or acceleration limits."""


class SessionError(RigdriveError):
    """A session folder is missing, damaged, or asked for something out of turn."""


class SessionLockedError(SessionError):
    """Another process is writing to the session (it holds the session's lock)."""


class RigError(RigdriveError):
    """A rig backend failed or aborted (fault, lost heartbeat, underrun, bus error)."""


#: Everything the CLI reports as one line and exit code 2 instead of a traceback: bad input,
#: and what the file system refuses (no permission, a folder where a file is to go, a full
#: disk), which is the user's to fix just as much.
USER_ERRORS: tuple[type[Exception], ...] = (
    RigdriveError, DriveFileError, ModelFileError, OSError,
)


def describe_error(error: BaseException) -> str:
    """The one line the CLI prints for a user error: the message, or for an ``OSError`` the
    file and what the system said (``out/x.csv: Permission denied``)."""
    if isinstance(error, OSError) and error.strerror:
        names = [str(n) for n in (error.filename, error.filename2) if n is not None]
        return ": ".join([*names, error.strerror]) if names else error.strerror
    return str(error)
