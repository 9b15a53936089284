"""CSV as labs export it: a time column, then one column per channel, a header row of names.

Read: the time column is named ``time``, ``Time``, ``t`` or ``Zeit`` (any case), with an
optional unit (``time [ms]``, ``Zeit (s)``; s, ms, us, ns); channel units follow the name in
brackets or parentheses (``acc [g]``, ``acc (m/s^2)``) or stand in a units row under the header.
Separator (``,``, ``;``, tab) and decimal mark (point or comma) are sniffed unless given; the
text is UTF-8 (with or without BOM) or else Windows-1252, as spreadsheets save it. A time column
rounded to a few decimals is judged against its rounding
(:func:`drivefiles.sample_rate_from_time`). Write: ``time`` in seconds, ``name [unit]`` headers,
full precision.
"""

from __future__ import annotations

import codecs
import csv
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivefiles._atomic import atomic_path
from drivefiles._errors import DriveFileError, FileFormatError
from drivefiles._inventory import ChannelInfo, FileInventory, Raster
from drivefiles._timehistory import (
    TimeHistory,
    printed_resolution,
    sample_rate_from_time,
    time_unit_factor,
)

TIME_COLUMN = "time"
#: Names of the time column (compared in lower case).
TIME_NAMES = ("time", "t", "zeit")
SEPARATORS = (";", "\t", ",")
#: Lines looked at to sniff the separator and the decimal mark.
SNIFF_LINES = 50

_UNIT = re.compile(r"^(?P<name>.*?)\s*(?:\[(?P<bracket>[^\]]*)\]|\((?P<paren>[^)]*)\))\s*$")
_DECIMAL_COMMA = re.compile(r"^[+-]?\d*,\d+(?:[eE][+-]?\d+)?$")


def read_csv(path: str | os.PathLike[str], channels: Sequence[str] | None = None, *,
             delimiter: str | None = None, decimal: str | None = None,
             encoding: str | None = None) -> TimeHistory:
    """Read a CSV time history.

    Parameters
    ----------
    path
        The file.
    channels
        Columns to read, in this order; only these are read and checked (a text column
        beside them does no harm). None: every column but the time column.
    delimiter, decimal
        Field separator and decimal mark (``";"`` and ``","`` for German spreadsheets);
        None: sniffed from the first lines.
    encoding
        Text encoding; None: UTF-8 (a BOM is skipped), else Windows-1252.

    Returns
    -------
    TimeHistory
        The channels; ``fs`` is the shortest decimal rate the time column gives within its
        rounding (files written by :func:`write_csv` round-trip exactly); ``meta`` holds
        ``source``, ``format``, ``start_offset`` (the first time, s), ``delimiter``,
        ``decimal`` and ``encoding`` (``utf-8-sig`` reads UTF-8 with or without a BOM).

    Raises
    ------
    FileFormatError
        If the file is empty or cannot be decoded, has no time column, the time unit is not
        s, ms, us or ns, a value is not a number (naming channel and row), or time is not
        uniform (naming the time of the gap); the message names the file.
    ChannelNotFoundError
        If a requested column is missing.
    DriveFileError
        If a value is missing or not finite (naming channel, sample and time).
    """
    path = Path(path)
    layout = _Layout.parse(path, delimiter, decimal, encoding)
    inventory = layout.inventory()
    chosen = inventory.select(channels)
    names = [layout.time_name] + [c.name for c in chosen]
    time, *values = layout.numbers([layout.time_index] + [c.index for c in chosen], names)
    try:
        start, fs = layout.time_base(time)
        return TimeHistory(
            np.vstack(values) if values else np.empty((0, time.size)), fs,
            inventory.history_names(chosen, channels), tuple(c.unit for c in chosen),
            {"source": str(path), "format": "CSV", "start_offset": start,
             "delimiter": layout.delimiter, "decimal": layout.decimal,
             "encoding": layout.encoding},
        )
    except DriveFileError as exc:
        raise FileFormatError(f"{path}: {exc}") from exc


def inventory_csv(path: str | os.PathLike[str], *, delimiter: str | None = None,
                  decimal: str | None = None, encoding: str | None = None) -> FileInventory:
    """List the columns of a CSV file: name, unit, raster of the time column, numbers or text.

    Parameters
    ----------
    path
        The file.
    delimiter, decimal
        Field separator and decimal mark; None: sniffed, as :func:`read_csv` does.
    encoding
        Text encoding; None: UTF-8 (a BOM is skipped), else Windows-1252.

    Raises
    ------
    FileFormatError
        As :func:`read_csv` for the header and the time column.
    """
    path = Path(path)
    layout = _Layout.parse(path, delimiter, decimal, encoding)
    inventory = layout.inventory()
    (time,) = layout.numbers([layout.time_index], [layout.time_name])
    try:
        raster = Raster(time.size, *layout.time_base(time))
    except DriveFileError as exc:
        raster = Raster(time.size, float(time[0]) if time.size else 0.0, problem=str(exc))
    head = layout.text_columns([c.index for c in inventory.channels], rows=SNIFF_LINES)
    infos = tuple(
        ChannelInfo(c.name, c.group, c.unit, raster,
                    all(_to_number(x, layout.decimal) is not None for x in cells if x), c.index)
        for c, cells in zip(inventory.channels, head, strict=True)
    )
    return FileInventory(path, "CSV", infos, dict(inventory.meta))


def write_csv(history: TimeHistory, path: str | os.PathLike[str], delimiter: str = ",",
              decimal: str = ".") -> Path:
    """Write a history as CSV, atomically (temporary name, then rename).

    Units are written after the name in brackets when set. Values and time are written with
    the shortest text that reads back as the same float64, so a round trip is exact.

    Parameters
    ----------
    history
        The channels.
    path
        The file.
    delimiter, decimal
        Field separator and decimal mark; they must differ.

    Returns
    -------
    Path
        The written file.
    """
    path = Path(path)
    _check_separators(path, delimiter, decimal)
    frame = history.to_dataframe()
    frame.columns = [f"{n} [{u}]" if u else n
                     for n, u in zip(history.names, history.units, strict=True)]
    with atomic_path(path) as temporary:
        # No float_format: pandas then writes repr precision, which reads back exactly.
        frame.to_csv(temporary, sep=delimiter, decimal=decimal, index_label=TIME_COLUMN)
    return path


@dataclass(frozen=True)
class _Column:
    index: int
    name: str
    unit: str


@dataclass(frozen=True)
class _Layout:
    """Where the header, units and data of a CSV file are, and how its numbers are written."""

    path: Path
    encoding: str
    delimiter: str
    decimal: str
    columns: tuple[_Column, ...]  # every named column, time included
    time_index: int
    skip_rows: int  # lines before the data (blank lines, header, units row)

    @property
    def time_name(self) -> str:
        return next(c.name for c in self.columns if c.index == self.time_index)

    @classmethod
    def parse(cls, path: Path, delimiter: str | None, decimal: str | None,
              encoding: str | None) -> _Layout:
        try:
            return cls._parse(path, delimiter, decimal, encoding)
        except csv.Error as exc:  # a NUL byte, a quote left open
            raise FileFormatError(f"{path}: not a readable CSV header ({exc})") from exc

    @classmethod
    def _parse(cls, path: Path, delimiter: str | None, decimal: str | None,
               encoding: str | None) -> _Layout:
        encoding = _encoding(path, encoding)
        # Universal newlines: \r, \r\n and \n end lines, as they do for pandas.
        with open(path, encoding=encoding, newline=None, errors="strict") as stream:
            lines = [line.rstrip("\n") for line, _ in zip(stream, range(SNIFF_LINES),
                                                            strict=False)]
        blank = next((i for i, line in enumerate(lines) if line.strip()), None)
        if blank is None:
            raise FileFormatError(f"{path}: not a readable CSV file (it is empty)")
        lines = lines[blank:]
        delimiter = delimiter if delimiter is not None else _sniff_separator(lines)
        header = _split(lines[0], delimiter)
        rest = [_split(line, delimiter) for line in lines[1:] if line.strip()]
        decimal = decimal if decimal is not None else _sniff_decimal(delimiter, rest)
        _check_separators(path, delimiter, decimal)
        units_row = rest[0] if rest and _is_units_row(rest[0], decimal) else None
        columns = []
        for index, cell in enumerate(header):
            name, unit = _name_and_unit(cell)
            if units_row is not None and not unit and index < len(units_row):
                unit = units_row[index].strip().strip("[]()").strip()
            if name:
                columns.append(_Column(index, name, unit))
        time_index = next((c.index for c in columns if c.name.lower() in TIME_NAMES), None)
        if time_index is None or len(columns) < 2:
            raise FileFormatError(
                f"{path}: needs a time column ({', '.join(TIME_NAMES)} in any case, with an "
                f"optional [unit]) and at least one channel, got columns "
                f"{[c.name for c in columns]} (separator {delimiter!r})"
            )
        names = [c.name for c in columns]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise FileFormatError(f"{path}: column {', '.join(map(repr, repeated))} appears "
                                  f"more than once in the header")
        skip = blank + 1 + (units_row is not None)
        return cls(path, encoding, delimiter, decimal, tuple(columns), time_index, skip)

    def inventory(self) -> FileInventory:
        channels = tuple(ChannelInfo(c.name, "", c.unit, None, True, c.index)
                         for c in self.columns if c.index != self.time_index)
        return FileInventory(self.path, "CSV", channels, {"encoding": self.encoding,
                                                          "delimiter": self.delimiter,
                                                          "decimal": self.decimal})

    def numbers(self, indices: Sequence[int], names: Sequence[str]) -> list[np.ndarray]:
        """The columns ``indices`` as float64 (``names`` for messages)."""
        # A few columns are picked by pandas' usecols; many are faster parsed all (usecols
        # then halves pandas' speed). Each column's type is inferred: a text column beside
        # the ones asked for does no harm.
        wanted = sorted(set(indices))
        frame = self._frame(usecols=wanted if 2 * len(wanted) < len(self.columns) else None)
        columns = []
        for index, name in zip(indices, names, strict=True):
            if index not in frame.columns:
                raise FileFormatError(f"{self.path}: channel {name!r} has no values (the rows "
                                      f"are shorter than the header)")
            column = frame[index]
            if column.dtype.kind not in "fiub":
                _diagnose(self.path, name, column.astype(str).str.strip().to_numpy(),
                          self.decimal)
                raise FileFormatError(f"{self.path}: channel {name!r} does not hold numbers "
                                      f"with the decimal mark {self.decimal!r}")
            columns.append(column.to_numpy(dtype=np.float64))
        return columns

    def text_columns(self, indices: Sequence[int], rows: int) -> list[np.ndarray]:
        """The first ``rows`` of the columns ``indices`` as stripped text."""
        frame = self._frame(rows=rows, dtype=str, keep_default_na=False)
        return [frame[i].str.strip().to_numpy() if i in frame.columns else np.array([], str)
                for i in indices]

    def _frame(self, rows: int | None = None, **options: object) -> Any:
        import pandas as pd

        try:
            return pd.read_csv(
                self.path, encoding=self.encoding, sep=self.delimiter, decimal=self.decimal,
                header=None, skiprows=self.skip_rows, nrows=rows, skip_blank_lines=True,
                engine="c", index_col=False, **options,
            )
        except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError) as exc:
            raise FileFormatError(f"{self.path}: not a readable CSV file ({exc})") from exc

    def time_base(self, time: np.ndarray) -> tuple[float, float]:
        """``(start in s, fs)`` of the time column's values (in the column's unit)."""
        unit = next(c.unit for c in self.columns if c.index == self.time_index)
        factor = time_unit_factor(unit)
        if factor is None:
            raise DriveFileError(
                f"the time column {self.time_name!r} has the unit {unit!r}; expected s, ms, us "
                f"or ns"
            )
        if time.size < 2:
            raise DriveFileError("needs at least two rows of samples")
        resolution = printed_resolution(time) * factor
        return float(time[0] * factor), sample_rate_from_time(time * factor, resolution)


def _encoding(path: Path, encoding: str | None) -> str:
    """The text encoding: as given (checked), else UTF-8 (a BOM skipped), else Windows-1252,
    else Latin-1 (which maps every byte). Checked chunk by chunk, the file is not held."""
    candidates = [encoding] if encoding is not None else ["utf-8-sig", "cp1252", "latin-1"]
    for candidate in candidates:
        try:
            decoder = codecs.getincrementaldecoder(candidate)()
            with open(path, "rb") as stream:
                while chunk := stream.read(1 << 24):
                    decoder.decode(chunk)
                decoder.decode(b"", final=True)
            return candidate
        except UnicodeDecodeError as exc:
            if encoding is not None:
                raise FileFormatError(f"{path}: cannot decode the file as {encoding} ({exc})") \
                    from exc
        except LookupError as exc:
            raise FileFormatError(f"{path}: unknown encoding {encoding!r}") from exc
    return "latin-1"


def _split(line: str, delimiter: str) -> list[str]:
    return next(csv.reader([line], delimiter=delimiter, skipinitialspace=True), [])


def _sniff_separator(lines: Sequence[str]) -> str:
    """The separator that splits the header into the most fields, consistently with the data.

    ``csv.Sniffer`` is not used: with decimal commas it takes the comma for the separator.
    """
    best, best_fields = ",", 1
    for separator in SEPARATORS:
        counts = [len(_split(line, separator)) for line in lines if line.strip()]
        fields = counts[0]
        consistent = all(c == fields for c in counts[1:]) or all(
            c in (fields, fields + 1) for c in counts[1:])  # a trailing separator on data rows
        if fields > best_fields and consistent:
            best, best_fields = separator, fields
    return best


def _sniff_decimal(delimiter: str, rows: Sequence[Sequence[str]]) -> str:
    if delimiter == ",":
        return "."
    for row in rows:
        if any(_DECIMAL_COMMA.match(cell.strip()) for cell in row):
            return ","
    return "."


def _check_separators(path: Path, delimiter: str, decimal: str) -> None:
    if len(decimal) != 1 or len(delimiter) != 1 or delimiter == decimal:
        raise FileFormatError(
            f"{path}: CSV needs a one-character separator and a one-character decimal mark "
            f"different from it, got separator {delimiter!r} and decimal {decimal!r}"
        )


def _name_and_unit(cell: str) -> tuple[str, str]:
    text = cell.strip()
    match = _UNIT.match(text)
    if match is None:
        return text, ""
    unit = match.group("bracket") if match.group("bracket") is not None else match.group("paren")
    return match.group("name").strip(), unit.strip()


def _to_number(cell: str, decimal: str) -> float | None:
    text = cell.strip()
    if decimal != ".":
        if "." in text:  # a point is no decimal mark in this dialect
            return None
        text = text.replace(decimal, ".")
    try:
        return float(text)
    except ValueError:
        return None


def _is_units_row(row: Sequence[str], decimal: str) -> bool:
    cells = [c.strip() for c in row]
    return any(cells) and all(_to_number(c, decimal) is None for c in cells if c)


def _diagnose(path: Path, name: str, cells: np.ndarray, decimal: str) -> None:
    for row, cell in enumerate(cells):
        if cell and cell.lower() not in ("nan", "inf", "-inf") and \
                _to_number(cell, decimal) is None:
            raise FileFormatError(
                f"{path}: channel {name!r} does not hold numbers: data row {row + 1} holds "
                f"{cell!r}"
            )
