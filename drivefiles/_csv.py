"""CSV: first column ``time`` in seconds, then one column per channel, a header row of names."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from drivefiles._atomic import atomic_path
from drivefiles._errors import FileFormatError
from drivefiles._timehistory import TimeHistory, sample_rate_from_time

TIME_COLUMN = "time"


def read_csv(path: str | os.PathLike[str], delimiter: str = ",", decimal: str = ".") -> TimeHistory:
    """Read a CSV time history.

    A unit may follow a channel name in square brackets (``acc_z_FL [m/s^2]``).

    Parameters
    ----------
    path
        The file.
    delimiter, decimal
        Field separator and decimal mark (``";"`` and ``","`` for German spreadsheets).

    Returns
    -------
    TimeHistory
        The channels; ``fs`` is the shortest decimal rate that reproduces the time column
        exactly, when there is one (so files written by :func:`write_csv` round-trip exactly).

    Raises
    ------
    FileFormatError
        If the file is empty, the first column is not ``time``, a value is not a number,
        a value is missing or not finite (naming channel, sample and time), or time is not
        uniform (naming the time of the gap); the message names the file.
    """
    import pandas as pd

    path = Path(path)
    _check_separators(delimiter, decimal)
    try:
        frame = pd.read_csv(path, sep=delimiter, decimal=decimal, skipinitialspace=True)
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{path}: not a readable CSV file ({exc})") from exc
    if frame.shape[1] < 2 or str(frame.columns[0]).strip().split(" [")[0] != TIME_COLUMN:
        raise FileFormatError(
            f"{path}: the first column must be {TIME_COLUMN!r} and at least one channel must "
            f"follow, got columns {list(frame.columns)}"
        )
    names, units = [], []
    for column in frame.columns[1:]:
        name, _, unit = str(column).strip().partition(" [")
        names.append(name.strip())
        units.append(unit.rstrip("]").strip())
    try:
        numbers = frame.apply(pd.to_numeric, errors="raise").to_numpy(dtype=np.float64)
    except (ValueError, TypeError) as exc:
        raise FileFormatError(f"{path}: a value is not a number ({exc})") from exc
    if numbers.shape[0] < 2:
        raise FileFormatError(f"{path}: needs at least two rows of samples")
    try:
        fs = _exact_rate(numbers[:, 0], sample_rate_from_time(numbers[:, 0]))
        return TimeHistory(numbers[:, 1:].T, fs, tuple(names), tuple(units), {"source": str(path)})
    except ValueError as exc:
        raise FileFormatError(f"{path}: {exc}") from exc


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
    import pandas as pd

    path = Path(path)
    _check_separators(delimiter, decimal)
    header = [TIME_COLUMN] + [
        f"{n} [{u}]" if u else n for n, u in zip(history.names, history.units, strict=True)
    ]
    frame = pd.DataFrame(
        np.vstack([history.time, history.values]).T, columns=header
    )
    with atomic_path(path) as temporary:
        # No float_format: pandas then writes repr precision, which reads back exactly.
        frame.to_csv(temporary, sep=delimiter, decimal=decimal, index=False)
    return path


def _check_separators(delimiter: str, decimal: str) -> None:
    if len(decimal) != 1 or not delimiter or delimiter == decimal:
        raise FileFormatError(
            f"CSV needs a one-character decimal mark different from the delimiter, got "
            f"delimiter {delimiter!r} and decimal {decimal!r}"
        )


def _exact_rate(time: np.ndarray, estimate: float) -> float:
    """Return the shortest decimal rate whose sample times are ``time`` exactly, else ``estimate``.

    ``1 / mean step`` of a written time column is off by a few ulps (1000 Hz comes back as
    999.9999999999999); the writer computed ``arange(n) / fs``, so the rate that reproduces
    the column bit for bit is the one that was meant.
    """
    offsets = time - time[0]
    steps = np.arange(time.size, dtype=np.float64)
    for digits in range(1, 18):
        candidate = float(f"{estimate:.{digits}g}")
        if abs(candidate - estimate) > 1e-6 * estimate:
            continue
        if offsets[-1] == steps[-1] / candidate and np.array_equal(offsets, steps / candidate):
            return candidate
    return estimate
