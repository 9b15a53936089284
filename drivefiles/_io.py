"""Read and write any supported format, chosen by the file's extension."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from drivefiles._csv import inventory_csv, read_csv, write_csv
from drivefiles._dac import inventory_dac, read_dac, write_dac
from drivefiles._errors import FileAccessError, UnsupportedFormatError
from drivefiles._inventory import FileInventory
from drivefiles._optional import inventory_mdf, inventory_tdms, read_mdf, read_tdms
from drivefiles._rpc3 import inventory_rpc3, read_rpc3, write_rpc3
from drivefiles._timehistory import TimeHistory

Reader = Callable[..., TimeHistory]
Writer = Callable[..., Path]
Inventory = Callable[..., FileInventory]

#: RPC III extensions: responses, drives, time histories, generic.
RPC3_EXTENSIONS = (".rsp", ".drv", ".tim", ".rpc")
#: MDF extensions: MDF4 and MDF3 (asammdf reads both).
MDF_EXTENSIONS = (".mf4", ".mdf")

READERS: dict[str, Reader] = {
    ".csv": read_csv, ".dac": read_dac, ".tdms": read_tdms,
    **dict.fromkeys(MDF_EXTENSIONS, read_mdf), **dict.fromkeys(RPC3_EXTENSIONS, read_rpc3),
}
INVENTORIES: dict[str, Inventory] = {
    ".csv": inventory_csv, ".dac": inventory_dac, ".tdms": inventory_tdms,
    **dict.fromkeys(MDF_EXTENSIONS, inventory_mdf),
    **dict.fromkeys(RPC3_EXTENSIONS, inventory_rpc3),
}
WRITERS: dict[str, Writer] = {
    ".csv": write_csv, ".dac": write_dac, **dict.fromkeys(RPC3_EXTENSIONS, write_rpc3),
}
#: Options only the CSV reader takes (separator, decimal mark, text encoding).
CSV_OPTIONS = ("delimiter", "decimal", "encoding")


def read(path: str | os.PathLike[str], channels: Sequence[str] | None = None,
         **options: Any) -> TimeHistory:
    """Read a time history, the format chosen by extension.

    Parameters
    ----------
    path
        The file.
    channels
        Channel names (or ``"Group/Channel"``) to read, in this order; only these are read
        and checked. None: every channel.
    **options
        CSV only: ``delimiter``, ``decimal``, ``encoding`` (None: sniffed).

    Raises
    ------
    UnsupportedFormatError
        If no reader handles the extension, or CSV options are given for another format.
    FileNotFoundError
        If the file does not exist.
    FileAccessError
        If the file cannot be opened (permissions, a folder).
    """
    path, reader = _lookup(path, READERS)
    history: TimeHistory = _access(path, lambda: reader(path, channels,
                                                        **_options(path, options)))
    return history


def inventory(path: str | os.PathLike[str], **options: Any) -> FileInventory:
    """List a file's channels with group, raster, unit and whether they hold numbers.

    Reads headers and time bases, not data where the format allows (RPC III, DAC, MDF, TDMS).

    Parameters
    ----------
    path
        The file.
    **options
        CSV only: ``delimiter``, ``decimal``, ``encoding``, as for :func:`read`.

    Raises
    ------
    UnsupportedFormatError, FileNotFoundError, FileAccessError
        As :func:`read`.
    """
    path, lister = _lookup(path, INVENTORIES)
    listed: FileInventory = _access(path, lambda: lister(path, **_options(path, options)))
    return listed


def write(history: TimeHistory, path: str | os.PathLike[str], **options: Any) -> Path:
    """Write a time history atomically, the format chosen by extension.

    Parameters
    ----------
    history
        The channels to write.
    path
        The file; its extension chooses the writer (:data:`WRITERS`).
    **options
        Passed to the writer: ``full_scale``, ``time_type``, ``floating_point``, ``allow_any_rate``
        for RPC III (:func:`write_rpc3`), ``delimiter`` and ``decimal`` for CSV.

    Raises
    ------
    UnsupportedFormatError
        If no writer handles the extension.
    FileAccessError
        If the folder cannot be written.
    """
    path = Path(path)
    writer = WRITERS.get(path.suffix.lower())
    if writer is None:
        raise UnsupportedFormatError(
            f"{path}: cannot write {path.suffix!r} files; writable: {', '.join(sorted(WRITERS))}"
        )
    return writer(history, path, **options)


def _lookup(path: str | os.PathLike[str], table: dict[str, Any]) -> tuple[Path, Any]:
    path = Path(path)
    function = table.get(path.suffix.lower())
    if function is None:
        raise UnsupportedFormatError(
            f"{path}: cannot read {path.suffix!r} files; readable: {', '.join(sorted(table))}"
        )
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    return path, function


def _options(path: Path, options: dict[str, Any]) -> dict[str, Any]:
    given = {k: v for k, v in options.items() if v is not None}
    unknown = sorted(set(given) - set(CSV_OPTIONS))
    if unknown:
        raise TypeError(f"unknown reader options {unknown}")
    if given and path.suffix.lower() != ".csv":
        raise UnsupportedFormatError(
            f"{path}: {', '.join(sorted(given))} only apply to CSV files"
        )
    return given


def _access(path: Path, action: Callable[[], Any]) -> Any:
    try:
        return action()
    except (PermissionError, IsADirectoryError, NotADirectoryError) as exc:
        raise FileAccessError(f"{path}: cannot read: {exc.strerror or exc}") from exc
