"""RPC III time histories (MTS): ``.rsp``, ``.drv``, ``.tim``, ``.rpc``.

Layout (MTS "RPC III file format", confirmed on nCode- and MTS-written files): a header of
128-byte records (32-byte key, 96-byte value, NUL padded) in 512-byte blocks, the first three
records being ``FORMAT``, ``NUM_HEADER_BLOCKS`` and ``NUM_PARAMS``; then the data, from byte
``512 * NUM_HEADER_BLOCKS``, group by group and inside a group channel by channel, each channel
holding ``PTS_PER_GROUP`` points; the last group is padded.

The header is hand-parsed rather than read with the ``rpc3-file`` package because every
malformed key must raise a named error (that package raises ``OSError`` and warns on
partial groups), and because it only reads little-endian files.
"""

from __future__ import annotations

import datetime
import math
import os
import re
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt

from drivefiles._atomic import atomic_path
from drivefiles._errors import DriveFileError, FileFormatError, UnsupportedFormatError
from drivefiles._inventory import ChannelInfo, FileInventory, Raster
from drivefiles._timehistory import COMMON_RATES, TimeHistory

FloatArray = npt.NDArray[np.float64]

RECORD_BYTES = 128
KEY_BYTES = 32
VALUE_BYTES = RECORD_BYTES - KEY_BYTES
BLOCK_BYTES = 512
RECORDS_PER_BLOCK = BLOCK_BYTES // RECORD_BYTES

#: Default of the optional ``INT_FULL_SCALE`` key (MTS); nCode omits the key.
DEFAULT_INT_FULL_SCALE = 32752

#: Rates an MTS controller plays at a 1024 Hz system rate, in Hz.
MTS_SAMPLE_RATES = (1024.0, 512.0, 409.6, 256.0, 204.8, 128.0, 102.4)

#: Sample rates a file may declare, Hz; outside, DELTA_T is taken as damaged.
MIN_SAMPLE_RATE = 1e-3
MAX_SAMPLE_RATE = 1e7

_DECIMAL_TEXT = re.compile(
    r"^[+-]?(?P<whole>\d*)(?:\.(?P<fraction>\d*))?(?:[eEdD](?P<exponent>[+-]?\d+))?$")

#: What ``write_rpc3`` uses: frames of 1024 points, two frames per group.
WRITE_PTS_PER_FRAME = 1024
WRITE_PTS_PER_GROUP = 2048

_BYTE_ORDERS = {"BINARY": "<", "BINARY_IEEE_LITTLE_END": "<", "BINARY_IEEE_BIG_END": ">"}
_DATA_TYPES = {"SHORT_INTEGER": "i2", "FLOATING_POINT": "f4"}
_TIME_TYPES = ("DRIVE", "RESPONSE", "MULT_DRIVE", "MULT_RESP", "CONFIG_DRIVE", "CONFIG_RESP")
_NICE_MANTISSAS = (1.0, 1.2, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)


class HeaderError(FileFormatError):
    """A header key is missing, cannot be parsed, or disagrees with the file size."""


class TruncatedFileError(FileFormatError):
    """The file ends before the data its header announces."""


class SampleRateError(DriveFileError):
    """The sample rate is not one a rig controller can play."""


class FullScaleError(DriveFileError):
    """A value lies beyond the full scale it is to be written with."""


def read_rpc3_header(path: str | os.PathLike[str]) -> dict[str, str]:
    """Return the header of an RPC III file as key -> value text, in file order.

    Parameters
    ----------
    path
        The file.

    Raises
    ------
    TruncatedFileError
        If the file is shorter than its header.
    HeaderError
        If the first three keys are not ``FORMAT``, ``NUM_HEADER_BLOCKS``, ``NUM_PARAMS``,
        a count cannot be parsed, or a key is repeated.
    """
    path = Path(path)
    with open(path, "rb") as stream:
        first_block = stream.read(BLOCK_BYTES)
        if len(first_block) < BLOCK_BYTES:
            raise TruncatedFileError(
                f"{path}: {len(first_block)} bytes, shorter than one {BLOCK_BYTES}-byte header "
                f"block"
            )
        records = [_record(first_block, i) for i in range(3)]
        for number, ((key, _), expected) in enumerate(
            zip(records, ("FORMAT", "NUM_HEADER_BLOCKS", "NUM_PARAMS"), strict=True), 1
        ):
            if key != expected:
                raise HeaderError(
                    f"{path}: header record {number} must be {expected}, got {key!r} "
                    f"(not an RPC III file?)"
                )
        blocks = _parse_int(path, "NUM_HEADER_BLOCKS", records[1][1], minimum=1)
        n_params = _parse_int(path, "NUM_PARAMS", records[2][1], minimum=3)
        if n_params > blocks * RECORDS_PER_BLOCK:
            raise HeaderError(
                f"{path}: NUM_PARAMS = {n_params} does not fit in NUM_HEADER_BLOCKS = {blocks} "
                f"({blocks * RECORDS_PER_BLOCK} records)"
            )
        size = os.fstat(stream.fileno()).st_size
        if n_params * RECORD_BYTES > size:
            raise TruncatedFileError(
                f"{path}: the file ends inside the header ({size} bytes; NUM_PARAMS = "
                f"{n_params} needs {n_params * RECORD_BYTES})"
            )
        rest = stream.read(n_params * RECORD_BYTES - BLOCK_BYTES) if n_params > 4 else b""
    raw = first_block + rest
    if len(raw) < n_params * RECORD_BYTES:
        raise TruncatedFileError(
            f"{path}: the file ends inside the header ({len(raw)} bytes; NUM_PARAMS = "
            f"{n_params} needs {n_params * RECORD_BYTES})"
        )
    header: dict[str, str] = {}
    for index in range(n_params):
        key, value = _record(raw, index)
        if not key:
            raise HeaderError(f"{path}: header record {index + 1} of NUM_PARAMS = {n_params} is "
                              f"empty")
        if key in header:
            raise HeaderError(f"{path}: header key {key} appears twice")
        header[key] = value
    return header


def read_rpc3(path: str | os.PathLike[str],
              channels: Sequence[str] | None = None) -> TimeHistory:
    """Read an RPC III time history.

    Reads ``FORMAT`` ``BINARY`` (little-endian), ``BINARY_IEEE_LITTLE_END`` and
    ``BINARY_IEEE_BIG_END``; ``DATA_TYPE`` ``SHORT_INTEGER`` (value = int16 * ``SCALE.CHAN_n``)
    and ``FLOATING_POINT`` (float32 in engineering units; ``SCALE`` is not applied). The number
    of points is ``FRAMES * PTS_PER_FRAME`` (plus half a frame per ``HALF_FRAMES``), or
    ``SAMPLES`` when the writer recorded the true length. The rate is ``1 / DELTA_T``, snapped
    to the MTS (or other common) rate within the precision ``DELTA_T`` is printed with:
    ``2.441406E-03`` is 409.6 Hz.

    Parameters
    ----------
    path
        The file.
    channels
        ``DESC.CHAN_n`` names to read, in this order; None: every channel.

    Returns
    -------
    TimeHistory
        Names from ``DESC.CHAN_n`` (``channel_n`` if absent), units from ``UNITS.CHAN_n`` as
        written, ``meta`` with ``source``, ``format``, ``header`` (every key as text),
        ``time_type`` and, for integer data, ``full_scale`` per channel
        (``INT_FULL_SCALE * SCALE``).

    Raises
    ------
    HeaderError
        If a required key is missing or unparsable, or the counts disagree with the file size
        (checked before anything is allocated).
    TruncatedFileError
        If the file ends before its data.
    UnsupportedFormatError
        If the file is ASCII or not a time history.
    ChannelNotFoundError
        If a requested channel is missing.
    DriveFileError
        If the data hold non-finite samples (naming channel, sample and time).
    """
    path = Path(path)
    header = read_rpc3_header(path)
    layout = _Layout.from_header(path, header)
    inventory = layout.inventory(path)
    chosen = inventory.select(channels)
    rows = [info.index for info in chosen]
    scales = layout.scales[rows] if layout.scales is not None else None
    values = _channel_rows(path, layout, rows, scales)
    names = inventory.history_names(chosen, channels)
    meta: dict[str, Any] = {
        "source": str(path), "format": "RPC III", "header": dict(header),
        "time_type": header.get("TIME_TYPE", ""), "start_offset": 0.0,
    }
    if scales is not None:
        meta["full_scale"] = dict(
            zip(names, (float(s) * layout.int_full_scale for s in scales), strict=True)
        )
    try:
        return TimeHistory(values, layout.fs, names, tuple(c.unit for c in chosen), meta,
                           copy=False)
    except DriveFileError as exc:
        raise type(exc)(f"{path}: {exc}") from exc


#: Bytes of stored data read at a time: whole groups into one buffer, used again for each.
READ_BLOCK_BYTES = 1 << 22


def _channel_rows(path: Path, layout: _Layout, rows: Sequence[int],
                  scales: FloatArray | None) -> FloatArray:
    """The channels ``rows`` of the file's data, stored as ``(groups, channels, points per
    group)``, as ``(rows, points)`` float64, each times its scale (float data: none).

    The data are read a block of groups at a time into one buffer, and each row's part goes
    straight into the array returned: no copy of the whole file is made (a fresh page costs
    a fault; 30 MB of 12 channels read 0.019 s so, 0.014 s by blocks, and 4 of them 0.008 s
    against 0.005 s).
    """
    per_group = layout.pts_per_group
    group_items = layout.channels * per_group
    block_groups = max(1, READ_BLOCK_BYTES // (group_items * layout.dtype.itemsize))
    buffer = np.empty(min(block_groups, layout.groups) * group_items, dtype=layout.dtype)
    values = np.empty((len(rows), layout.points))
    with open(path, "rb", buffering=0) as handle, np.errstate(invalid="ignore"):
        # (a signalling NaN warns; TimeHistory names it)
        handle.seek(layout.data_offset)
        for count, start, whole, rest in _group_blocks(layout.groups, block_groups, per_group,
                                                       layout.points):
            block = buffer[: count * group_items]
            if handle.readinto(block.data.cast("B")) != block.nbytes:
                raise TruncatedFileError(f"{path}: the file ended before its data (it "
                                         "changed while it was read)")
            groups = block.reshape(count, layout.channels, per_group)
            for i, row in enumerate(rows):
                scale = 1.0 if scales is None else float(scales[i])
                out = values[i, start:start + whole * per_group + rest]
                np.multiply(groups[:whole, row], scale,
                            out=out[: whole * per_group].reshape(whole, per_group))
                if rest:
                    np.multiply(groups[whole, row, :rest], scale, out=out[whole * per_group:])
    return values


def _group_blocks(groups: int, block_groups: int, per_group: int, points: int
                  ) -> Iterator[tuple[int, int, int, int]]:
    """For each block of up to ``block_groups`` groups of ``per_group`` points: how many
    groups it holds, its first point, and how many whole groups and points more of the
    ``points`` of the signal it holds (the last block may be short, its last group
    part-filled, or past the signal's end)."""
    for first_group in range(0, groups, block_groups):
        count = min(block_groups, groups - first_group)
        start = first_group * per_group
        yield (count, start,
               *divmod(max(0, min(count * per_group, points - start)), per_group))


def inventory_rpc3(path: str | os.PathLike[str]) -> FileInventory:
    """List the channels of an RPC III file from its header (no data is read).

    Parameters
    ----------
    path
        The file.

    Raises
    ------
    HeaderError, TruncatedFileError, UnsupportedFormatError
        As :func:`read_rpc3`.
    """
    path = Path(path)
    header = read_rpc3_header(path)
    return _Layout.from_header(path, header).inventory(path)


def write_rpc3(history: TimeHistory, path: str | os.PathLike[str], *,
               full_scale: float | Sequence[float] | None = None,
               time_type: str = "RESPONSE", floating_point: bool = False,
               allow_any_rate: bool = False) -> Path:
    """Write an RPC III file an MTS controller accepts, atomically.

    ``BINARY_IEEE_LITTLE_END``, frames of 1024 points, groups of 2048; the last group is
    padded with each channel's last value, and the true length is kept in ``SAMPLES`` (which
    :func:`read_rpc3` and the ``rpc3-file`` package honour; MTS plays whole frames).

    Parameters
    ----------
    history
        The channels; names go to ``DESC.CHAN_n``, units to ``UNITS.CHAN_n``.
    path
        The file.
    full_scale
        Full scale per channel (or one for all), written as ``UPPER_LIMIT``/``LOWER_LIMIT``
        = +-full scale and, for integer data, ``SCALE.CHAN_n`` = full scale / 32752. Pass the
        rig stroke for drives. ``None``: each channel's peak rounded up to a nice number.
    time_type
        ``"DRIVE"`` or ``"RESPONSE"`` (also ``MULT_DRIVE``, ``MULT_RESP``, ``CONFIG_DRIVE``,
        ``CONFIG_RESP``).
    floating_point
        Write float32 instead of 16-bit integers.
    allow_any_rate
        Write rates other than those in :data:`MTS_SAMPLE_RATES`.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    SampleRateError
        If the rate is not an MTS rate and ``allow_any_rate`` is false; the message lists them.
    FullScaleError
        If a value lies beyond its full scale (naming channel, time and value), or a full
        scale is not positive.
    FileFormatError
        If a name or unit does not fit its 96-byte header field or is not Latin-1, or
        ``time_type`` is unknown.
    """
    path = Path(path)
    fs = history.fs
    if not allow_any_rate and not any(math.isclose(fs, r, rel_tol=1e-9) for r in MTS_SAMPLE_RATES):
        # Ten digits: 409.6000419 Hz must not print as 409.6, one of the rates listed.
        raise SampleRateError(
            f"{path}: {fs:.10g} Hz is not a rate an MTS controller plays; use one of "
            f"{', '.join(f'{r:g}' for r in MTS_SAMPLE_RATES)} Hz (resample first: --rate) or "
            f"allow any rate (--allow-any-rate, allow_any_rate=True)"
        )
    time_type = time_type.upper()
    if time_type not in _TIME_TYPES:
        raise FileFormatError(f"{path}: TIME_TYPE must be one of {', '.join(_TIME_TYPES)}, "
                              f"got {time_type!r}")
    # Each channel's largest magnitude, without an array of magnitudes.
    peaks = np.maximum(history.values.max(axis=1), -history.values.min(axis=1))
    scales = _full_scales(history, full_scale, peaks, path)
    for row in np.flatnonzero(peaks > scales):
        sample = int(np.argmax(np.abs(history.values[row]) > scales[row]))
        raise FullScaleError(
            f"{path}: channel {history.names[row]!r} is {history.values[row, sample]:.6g} "
            f"{history.units[row]} at t = {sample / fs:.6g} s, beyond its full scale "
            f"+-{scales[row]:.6g}"
        )
    n = history.n_samples
    frames = -(-n // WRITE_PTS_PER_FRAME)
    step = (np.ones(history.n_channels) if floating_point
            else scales / DEFAULT_INT_FULL_SCALE)
    params: dict[str, str] = {
        "FILE_TYPE": "TIME_HISTORY",
        "TIME_TYPE": time_type,
        "DELTA_T": repr(1.0 / fs),
        "CHANNELS": str(history.n_channels),
        "DATE": datetime.datetime.now(tz=datetime.UTC).strftime("%H:%M:%S %d-%b-%y").upper(),
        "OPERATION": "rigdrive drivefiles",
        "PTS_PER_FRAME": str(WRITE_PTS_PER_FRAME),
        "PTS_PER_GROUP": str(WRITE_PTS_PER_GROUP),
        "FRAMES": str(frames),
        "HALF_FRAMES": "0",
        "SAMPLES": str(n),
        "DATA_TYPE": "FLOATING_POINT" if floating_point else "SHORT_INTEGER",
        "INT_FULL_SCALE": str(DEFAULT_INT_FULL_SCALE),
        "BYPASS_FILTER": "0",
        "REPEATS": "1",
        "PARTITIONS": "1",
        "PART.CHAN_1": "1",
        "PART.NCHAN_1": str(history.n_channels),
    }
    for number, (name, unit) in enumerate(zip(history.names, history.units, strict=True), 1):
        params[f"DESC.CHAN_{number}"] = name
        params[f"UNITS.CHAN_{number}"] = unit
        params[f"SCALE.CHAN_{number}"] = repr(float(step[number - 1]))
        params[f"UPPER_LIMIT.CHAN_{number}"] = repr(float(scales[number - 1]))
        params[f"LOWER_LIMIT.CHAN_{number}"] = repr(-float(scales[number - 1]))
        params[f"MAP.CHAN_{number}"] = str(number)
    header = _encode_header(params, path)
    with atomic_path(path) as temporary, open(temporary, "wb") as stream:
        stream.write(header)
        _write_groups(stream, history.values, None if floating_point else step)
    return path


#: Bytes of float64 stored at a time: whole groups in one buffer, used again for each.
WRITE_BLOCK_BYTES = 1 << 22


def _write_groups(stream: BinaryIO, values: FloatArray, step: FloatArray | None) -> None:
    """Write ``values`` ``(channels, n)`` as groups of :data:`WRITE_PTS_PER_GROUP` points,
    channel after channel in each, the last group padded with each channel's last value:
    float32 where ``step`` is None, else 16-bit counts of ``step`` (``|value| <= 32752
    step``).

    A block of groups at a time, through one buffer: no copy of the whole history is made
    (a fresh page costs a fault).
    """
    channels, n = values.shape
    per_group = WRITE_PTS_PER_GROUP
    groups = -(-n // per_group)
    block_groups = max(1, WRITE_BLOCK_BYTES // (channels * per_group * 8))
    buffer = np.empty((min(block_groups, groups), channels, per_group))
    for count, start, whole, rest in _group_blocks(groups, block_groups, per_group, n):
        block = buffer[:count]
        for row in range(channels):
            samples = values[row, start:start + whole * per_group + rest]
            block[:whole, row] = samples[: whole * per_group].reshape(whole, per_group)
            if rest:
                block[whole, row, :rest] = samples[whole * per_group:]
                block[whole, row, rest:] = values[row, -1]
        if step is None:
            block.astype("<f4").tofile(stream)
        else:
            np.divide(block, step[np.newaxis, :, np.newaxis], out=block)
            np.rint(block, out=block).astype("<i2").tofile(stream)


def nice_full_scale(peak: float) -> float:
    """Return the smallest of 1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8 times a power of ten >= peak.

    A zero peak gives 1.

    Parameters
    ----------
    peak
        The largest absolute value to represent, >= 0.
    """
    if not peak > 0:
        return 1.0
    # A subnormal peak would give a decade of 0.0: no full scale is finer than the float's.
    peak = max(peak, sys.float_info.min)
    decade = 10.0 ** math.floor(math.log10(peak))
    # The last mantissa is 10, so a candidate always exists.
    return next(m * decade for m in _NICE_MANTISSAS if m * decade >= peak)


class _Layout:
    """What the header says about the data, checked."""

    def __init__(self, *, dtype: np.dtype[Any], channels: int, pts_per_group: int, points: int,
                 stored_points: int, data_offset: int, fs: float, names: tuple[str, ...],
                 units: tuple[str, ...], scales: npt.NDArray[np.float64] | None,
                 int_full_scale: int) -> None:
        self.dtype = dtype
        self.channels = channels
        self.pts_per_group = pts_per_group
        self.points = points
        self.groups = -(-stored_points // pts_per_group)
        self.data_offset = data_offset
        self.data_bytes = self.groups * pts_per_group * channels * dtype.itemsize
        self.fs = fs
        self.names = names
        self.units = units
        self.scales = scales
        self.int_full_scale = int_full_scale

    def inventory(self, path: Path) -> FileInventory:
        raster = Raster(self.points, 0.0, self.fs)
        return FileInventory(path, "RPC III", tuple(
            ChannelInfo(name, "", unit, raster, True, index)
            for index, (name, unit) in enumerate(zip(self.names, self.units, strict=True))
        ))

    @classmethod
    def from_header(cls, path: Path, header: Mapping[str, str]) -> _Layout:
        fmt = header["FORMAT"].upper()
        if fmt == "ASCII":
            raise UnsupportedFormatError(f"{path}: ASCII RPC III files are not supported")
        if fmt not in _BYTE_ORDERS:
            raise HeaderError(f"{path}: FORMAT must be one of {', '.join(_BYTE_ORDERS)}, got "
                              f"{header['FORMAT']!r}")
        file_type = header.get("FILE_TYPE", "TIME_HISTORY").upper()
        if file_type != "TIME_HISTORY":
            raise UnsupportedFormatError(
                f"{path}: FILE_TYPE {header['FILE_TYPE']!r} is not supported (only "
                "TIME_HISTORY)"
            )
        data_type = header.get("DATA_TYPE", "SHORT_INTEGER").upper()
        if data_type not in _DATA_TYPES:
            raise HeaderError(f"{path}: DATA_TYPE must be SHORT_INTEGER or FLOATING_POINT, got "
                              f"{data_type!r}")
        dtype = np.dtype(_BYTE_ORDERS[fmt] + _DATA_TYPES[data_type])
        channels = _required_int(path, header, "CHANNELS", minimum=1)
        pts_per_frame = _required_int(path, header, "PTS_PER_FRAME", minimum=1)
        pts_per_group = _required_int(path, header, "PTS_PER_GROUP", minimum=1)
        if pts_per_group % pts_per_frame:
            raise HeaderError(f"{path}: PTS_PER_GROUP = {pts_per_group} is not a multiple of "
                              f"PTS_PER_FRAME = {pts_per_frame}")
        frames = _required_int(path, header, "FRAMES", minimum=0)
        half_frames = _parse_int(path, "HALF_FRAMES", header.get("HALF_FRAMES", "0"), minimum=0)
        stored_points = frames * pts_per_frame + half_frames * (pts_per_frame // 2)
        if stored_points < 1:
            raise HeaderError(f"{path}: FRAMES = {frames} and HALF_FRAMES = {half_frames} hold "
                              f"no samples")
        points = stored_points
        if "SAMPLES" in header:
            points = _parse_int(path, "SAMPLES", header["SAMPLES"], minimum=1)
            if points > stored_points:
                raise HeaderError(
                    f"{path}: SAMPLES = {points} exceeds the {stored_points} points of FRAMES = "
                    f"{frames} x PTS_PER_FRAME = {pts_per_frame}"
                )
        delta_t = _parse_float(path, "DELTA_T", _required(path, header, "DELTA_T"))
        if delta_t <= 0:
            raise HeaderError(f"{path}: DELTA_T must be positive, got {header['DELTA_T']!r}")
        fs = _rate_from_delta_t(header["DELTA_T"], delta_t)
        if not MIN_SAMPLE_RATE <= fs <= MAX_SAMPLE_RATE:
            raise HeaderError(
                f"{path}: DELTA_T = {header['DELTA_T']!r} gives {fs:.3g} Hz, not a sample rate "
                f"between {MIN_SAMPLE_RATE:g} and {MAX_SAMPLE_RATE:g} Hz"
            )
        int_full_scale = _parse_int(
            path, "INT_FULL_SCALE", header.get("INT_FULL_SCALE", str(DEFAULT_INT_FULL_SCALE)),
            minimum=1,
        )
        blocks = _parse_int(path, "NUM_HEADER_BLOCKS", header["NUM_HEADER_BLOCKS"], minimum=1)
        # A damaged count must not allocate anything: check the size the header announces
        # against the file before building a name or a scale per channel.
        groups = -(-stored_points // pts_per_group)
        data_offset = blocks * BLOCK_BYTES
        expected = data_offset + groups * pts_per_group * channels * dtype.itemsize
        described = (f"{data_offset} header bytes + {groups} groups x {channels} channels x "
                     f"{pts_per_group} points x {dtype.itemsize} bytes")
        size = path.stat().st_size
        if size < expected:
            raise TruncatedFileError(
                f"{path}: {size} bytes, but the header needs {expected} ({described}); the "
                f"file is truncated or a count in the header is wrong"
            )
        if size > expected:
            raise HeaderError(
                f"{path}: {size} bytes, {size - expected} more than the header announces "
                f"({described} = {expected} bytes)"
            )
        names = tuple(header.get(f"DESC.CHAN_{c}", f"channel_{c}") for c in range(1, channels + 1))
        units = tuple(header.get(f"UNITS.CHAN_{c}", "") for c in range(1, channels + 1))
        scales = None
        if data_type == "SHORT_INTEGER":
            scales = np.array([
                _parse_float(path, f"SCALE.CHAN_{c}", _required(path, header, f"SCALE.CHAN_{c}"))
                for c in range(1, channels + 1)
            ])
        return cls(
            dtype=dtype, channels=channels, pts_per_group=pts_per_group, points=points,
            stored_points=stored_points, data_offset=data_offset, fs=fs,
            names=names, units=units, scales=scales, int_full_scale=int_full_scale,
        )


def _rate_from_delta_t(text: str, delta_t: float) -> float:
    """The rate ``DELTA_T`` was written for: the shortest decimal rate whose period it is
    exactly, else the first MTS rate, other common rate, or shortest decimal rate whose period
    lies within half a unit of the last digit printed.

    MTS writes E8.6: ``2.441406E-03`` is 1/409.6 to its seven digits but 409.6000419 Hz taken
    literally, a rate no controller plays.
    """
    match = _DECIMAL_TEXT.match(text.strip())
    if match is None:
        return 1.0 / delta_t
    decimals = len(match.group("fraction") or "")
    exponent = int(match.group("exponent") or 0)
    try:
        half_unit = 0.5 * 10.0 ** (exponent - decimals) * (1 + 1e-9)
    except OverflowError:
        return 1.0 / delta_t
    estimate = 1.0 / delta_t
    # Exact first: "0.004" (written by repr) is 250 Hz, though 1/256 rounds to it too.
    for digits in range(1, 13):
        candidate = float(f"{estimate:.{digits}g}")
        if 1.0 / candidate == delta_t:
            return candidate
    shortest = (float(f"{estimate:.{digits}g}") for digits in range(1, 18))
    for candidate in (*MTS_SAMPLE_RATES, *COMMON_RATES, *shortest):
        if abs(1.0 / candidate - delta_t) <= half_unit:
            return candidate
    return estimate


def _record(raw: bytes, index: int) -> tuple[str, str]:
    record = raw[index * RECORD_BYTES:(index + 1) * RECORD_BYTES]
    key = record[:KEY_BYTES].split(b"\0", 1)[0].decode("latin-1").strip()
    value = record[KEY_BYTES:].split(b"\0", 1)[0].decode("latin-1").strip()
    return key, value


def _required(path: Path, header: Mapping[str, str], key: str) -> str:
    try:
        return header[key]
    except KeyError:
        raise HeaderError(f"{path}: the header has no {key} key") from None


def _required_int(path: Path, header: Mapping[str, str], key: str, minimum: int) -> int:
    return _parse_int(path, key, _required(path, header, key), minimum=minimum)


def _parse_int(path: Path, key: str, text: str, minimum: int) -> int:
    try:
        number = int(text)
    except ValueError:
        try:
            real = float(text)
        except ValueError:
            raise HeaderError(f"{path}: {key} = {text!r} is not an integer") from None
        if not real.is_integer():
            raise HeaderError(f"{path}: {key} = {text!r} is not an integer") from None
        number = int(real)
    if number < minimum:
        raise HeaderError(f"{path}: {key} = {text!r} must be at least {minimum}")
    return number


def _parse_float(path: Path, key: str, text: str) -> float:
    try:
        number = float(text)  # any exponent width: 3.906250E-003
    except ValueError:
        raise HeaderError(f"{path}: {key} = {text!r} is not a number") from None
    if not math.isfinite(number):
        raise HeaderError(f"{path}: {key} = {text!r} is not finite")
    return number


def _full_scales(history: TimeHistory, full_scale: float | Sequence[float] | None,
                 peaks: FloatArray, path: Path) -> FloatArray:
    """The full scale of each channel: ``full_scale`` checked, or each channel's peak
    (``peaks``) rounded up to a nice number."""
    if full_scale is None:
        return np.array([nice_full_scale(float(p)) for p in peaks])
    scales = np.broadcast_to(np.asarray(full_scale, dtype=np.float64), (history.n_channels,)) \
        if np.ndim(full_scale) == 0 else np.asarray(full_scale, dtype=np.float64)
    if scales.shape != (history.n_channels,):
        raise FullScaleError(
            f"{path}: {scales.size} full scales for {history.n_channels} channels"
        )
    bad = ~(np.isfinite(scales) & (scales > 0))
    if bad.any():
        row = int(np.argmax(bad))
        raise FullScaleError(
            f"{path}: full scale of channel {history.names[row]!r} must be positive and finite, "
            f"got {scales[row]!r}"
        )
    return np.array(scales)


def _encode_header(params: Mapping[str, str], path: Path) -> bytes:
    """Return the header blocks: FORMAT, NUM_HEADER_BLOCKS, NUM_PARAMS first, then ``params``."""
    n_params = len(params) + 3
    blocks = -(-n_params // RECORDS_PER_BLOCK)
    records = [
        ("FORMAT", "BINARY_IEEE_LITTLE_END"), ("NUM_HEADER_BLOCKS", str(blocks)),
        ("NUM_PARAMS", str(n_params)), *params.items(),
    ]
    encoded = bytearray()
    for key, value in records:
        try:
            key_bytes, value_bytes = key.encode("latin-1"), value.encode("latin-1")
        except UnicodeEncodeError:
            raise FileFormatError(
                f"{path}: header {key} = {value!r} is not Latin-1 text"
            ) from None
        if len(key_bytes) > KEY_BYTES or len(value_bytes) > VALUE_BYTES or b"\0" in value_bytes:
            raise FileFormatError(
                f"{path}: header {key} = {value!r} does not fit a {VALUE_BYTES}-byte value "
                f"field without NUL characters"
            )
        encoded += key_bytes.ljust(KEY_BYTES, b"\0") + value_bytes.ljust(VALUE_BYTES, b"\0")
    return bytes(encoded.ljust(blocks * BLOCK_BYTES, b"\0"))
