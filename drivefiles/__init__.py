"""Time histories and the file formats that carry them (RPC III, DAC, CSV, MDF4/MDF3, TDMS).

Imports only numpy and pandas; nothing of ``rigdrive``.
"""

from drivefiles._atomic import atomic_path
from drivefiles._csv import inventory_csv, read_csv, write_csv
from drivefiles._dac import dac_paths, inventory_dac, read_dac, write_dac, write_dac_channels
from drivefiles._errors import (
    DriveFileError,
    FileAccessError,
    FileFormatError,
    RigdriveError,
    UnsupportedFormatError,
)
from drivefiles._inventory import (
    ChannelInfo,
    ChannelNotFoundError,
    FileInventory,
    GroupInfo,
    Raster,
    RasterError,
)
from drivefiles._io import (
    INVENTORIES,
    MDF_EXTENSIONS,
    READERS,
    RPC3_EXTENSIONS,
    WRITERS,
    inventory,
    read,
    write,
)
from drivefiles._optional import inventory_mdf, inventory_tdms, read_mdf, read_tdms
from drivefiles._rpc3 import (
    MTS_SAMPLE_RATES,
    FullScaleError,
    HeaderError,
    SampleRateError,
    TruncatedFileError,
    inventory_rpc3,
    nice_full_scale,
    read_rpc3,
    read_rpc3_header,
    write_rpc3,
)
from drivefiles._timehistory import (
    TIME_UNITS,
    TimeHistory,
    printed_resolution,
    sample_rate_from_time,
    time_unit_factor,
)

__all__ = [
    "INVENTORIES",
    "MDF_EXTENSIONS",
    "MTS_SAMPLE_RATES",
    "READERS",
    "RPC3_EXTENSIONS",
    "TIME_UNITS",
    "WRITERS",
    "ChannelInfo",
    "ChannelNotFoundError",
    "DriveFileError",
    "FileAccessError",
    "FileFormatError",
    "FileInventory",
    "FullScaleError",
    "GroupInfo",
    "HeaderError",
    "Raster",
    "RasterError",
    "RigdriveError",
    "SampleRateError",
    "TimeHistory",
    "TruncatedFileError",
    "UnsupportedFormatError",
    "atomic_path",
    "dac_paths",
    "inventory",
    "inventory_csv",
    "inventory_dac",
    "inventory_mdf",
    "inventory_rpc3",
    "inventory_tdms",
    "nice_full_scale",
    "printed_resolution",
    "read",
    "read_csv",
    "read_dac",
    "read_mdf",
    "read_rpc3",
    "read_rpc3_header",
    "read_tdms",
    "sample_rate_from_time",
    "time_unit_factor",
    "write",
    "write_csv",
    "write_dac",
    "write_dac_channels",
    "write_rpc3",
]
