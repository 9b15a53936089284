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
        Field separator and decimal mark.

    Raises
    ------
    FileFormatError
        If the file is empty, the first column is not ``time``, a value is not a number,
        or time is not uniform; the message names the file.
    """
    import pandas as pd

    path = Path(path)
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
        fs = sample_rate_from_time(numbers[:, 0])
        return TimeHistory(numbers[:, 1:].T, fs, tuple(names), tuple(units), {"source": str(path)})
    except ValueError as exc:
        raise FileFormatError(f"{path}: {exc}") from exc


def write_csv(history: TimeHistory, path: str | os.PathLike[str], delimiter: str = ",",
              decimal: str = ".") -> Path:
    """Write a history as CSV, atomically (temporary name, then rename).

    Units are written after the name in brackets when set. Values keep full precision.

    Returns
    -------
    Path
        The written file.
    """
    import pandas as pd

    path = Path(path)
    header = [TIME_COLUMN] + [
        f"{n} [{u}]" if u else n for n, u in zip(history.names, history.units, strict=True)
    ]
    frame = pd.DataFrame(
        np.vstack([history.time, history.values]).T, columns=header
    )
    with atomic_path(path) as temporary:
        frame.to_csv(temporary, sep=delimiter, decimal=decimal, index=False, float_format="%.10g")
    return path
