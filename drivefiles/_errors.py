"""Errors raised by the file layer, and the base of every error of the three packages.

:class:`RigdriveError` lives here, in the package every other one may import, so that
``drivefiles``, ``rig_models`` and ``rigdrive`` share one base (``rigdrive.errors``
re-exports it); each error also derives from the built-in exception that fits.
"""

from __future__ import annotations


class RigdriveError(Exception):
    """Base of every error rigdrive, drivefiles and rig_models raise for bad input, a damaged
    file or an unsafe request; the message names what and where. Catch this one to catch
    them all; each subclass is also the fitting built-in (``ValueError``, ``RuntimeError``)."""


class DriveFileError(RigdriveError, ValueError):
    """A time history or a file holding one is invalid; the message names what and where."""


class FileFormatError(DriveFileError):
    """A file does not follow its format (damaged header, truncated data, unparsable key)."""


class UnsupportedFormatError(DriveFileError):
    """No reader or writer exists for a file extension, or an optional extra is missing."""


class FileAccessError(DriveFileError):
    """A file or folder cannot be read or written (permissions, a folder where a file is meant,
    a file where a folder is meant)."""
