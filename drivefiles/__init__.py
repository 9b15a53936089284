"""Time histories and the file formats that carry them (RPC III, DAC, CSV, MDF4, TDMS).

Imports only numpy and pandas; nothing of ``rigdrive``.
"""

from drivefiles._atomic import atomic_path
from drivefiles._csv import read_csv, write_csv
from drivefiles._dac import read_dac, write_dac, write_dac_channels
from drivefiles._errors import DriveFileError, FileFormatError, UnsupportedFormatError
from drivefiles._io import READERS, WRITERS, read, write
from drivefiles._optional import RasterError, read_mdf, read_tdms
from drivefiles._rpc3 import (
    MTS_SAMPLE_RATES,
    FullScaleError,
    HeaderError,
    SampleRateError,
    TruncatedFileError,
    nice_full_scale,
    read_rpc3,
    read_rpc3_header,
    write_rpc3,
)
from drivefiles._timehistory import TimeHistory, sample_rate_from_time

__all__ = [
    "MTS_SAMPLE_RATES",
    "READERS",
    "WRITERS",
    "DriveFileError",
    "FileFormatError",
    "FullScaleError",
    "HeaderError",
    "RasterError",
    "SampleRateError",
    "TimeHistory",
    "TruncatedFileError",
    "UnsupportedFormatError",
    "atomic_path",
    "nice_full_scale",
    "read",
    "read_csv",
    "read_dac",
    "read_mdf",
    "read_rpc3",
    "read_rpc3_header",
    "read_tdms",
    "sample_rate_from_time",
    "write",
    "write_csv",
    "write_dac",
    "write_dac_channels",
    "write_rpc3",
]
