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


class RigError(RigdriveError):
    """A rig backend failed or aborted (fault, lost heartbeat, underrun, bus error)."""


#: Everything the CLI reports as one line and exit code 2 instead of a traceback.
USER_ERRORS: tuple[type[Exception], ...] = (
    RigdriveError, DriveFileError, ModelFileError, FileNotFoundError,
)
