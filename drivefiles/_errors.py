"""Errors raised by the file layer."""

from __future__ import annotations


class DriveFileError(ValueError):
    """A time history or a file holding one is invalid; the message names what and where."""


class FileFormatError(DriveFileError):
    """A file does not follow its format (damaged header, truncated data, unparsable key)."""


class UnsupportedFormatError(DriveFileError):
    """No reader or writer exists for a file extension, or an optional extra is missing."""


class FileAccessError(DriveFileError):
    """A file or folder cannot be read or written (permissions, a folder where a file is meant,
    a file where a folder is meant)."""
