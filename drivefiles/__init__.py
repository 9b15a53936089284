"""Time histories and the file formats that carry them (RPC III, DAC, CSV, MDF4, TDMS).

Imports only numpy and pandas; nothing of ``rigdrive``.
"""

from drivefiles._atomic import atomic_path
from drivefiles._csv import read_csv, write_csv
from drivefiles._errors import DriveFileError, FileFormatError, UnsupportedFormatError
from drivefiles._io import read, write
from drivefiles._timehistory import TimeHistory, sample_rate_from_time

__all__ = [
    "DriveFileError",
    "FileFormatError",
    "TimeHistory",
    "UnsupportedFormatError",
    "atomic_path",
    "read",
    "read_csv",
    "sample_rate_from_time",
    "write",
    "write_csv",
]
