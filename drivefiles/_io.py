"""Read and write any supported format, chosen by the file's extension."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drivefiles._csv import read_csv, write_csv
from drivefiles._dac import read_dac, write_dac
from drivefiles._errors import UnsupportedFormatError
from drivefiles._optional import read_mdf, read_tdms
from drivefiles._rpc3 import read_rpc3, write_rpc3
from drivefiles._timehistory import TimeHistory

Reader = Callable[..., TimeHistory]
Writer = Callable[..., Path]

#: RPC III extensions: responses, drives, time histories, generic.
RPC3_EXTENSIONS = (".rsp", ".drv", ".tim", ".rpc")

READERS: dict[str, Reader] = {
    ".csv": read_csv, ".dac": read_dac, ".mf4": read_mdf, ".tdms": read_tdms,
    **dict.fromkeys(RPC3_EXTENSIONS, read_rpc3),
}
WRITERS: dict[str, Writer] = {
    ".csv": write_csv, ".dac": write_dac, **dict.fromkeys(RPC3_EXTENSIONS, write_rpc3),
}


def _extension(path: Path) -> str:
    return path.suffix.lower()


def read(path: str | os.PathLike[str], **options: Any) -> TimeHistory:
    """Read a time history, the format chosen by extension.

    Parameters
    ----------
    path
        The file.
    **options
        Passed to the format's reader.

    Raises
    ------
    UnsupportedFormatError
        If no reader handles the extension.
    FileNotFoundError
        If the file does not exist.
    """
    path = Path(path)
    reader = READERS.get(_extension(path))
    if reader is None:
        raise UnsupportedFormatError(
            f"{path}: cannot read {path.suffix!r} files; readable: {', '.join(sorted(READERS))}"
        )
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    return reader(path, **options)


def write(history: TimeHistory, path: str | os.PathLike[str], **options: Any) -> Path:
    """Write a time history atomically, the format chosen by extension.

    Raises
    ------
    UnsupportedFormatError
        If no writer handles the extension.
    """
    path = Path(path)
    writer = WRITERS.get(_extension(path))
    if writer is None:
        raise UnsupportedFormatError(
            f"{path}: cannot write {path.suffix!r} files; writable: {', '.join(sorted(WRITERS))}"
        )
    return writer(history, path, **options)
