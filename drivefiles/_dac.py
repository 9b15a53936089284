"""nCode DAC files: one channel per file, a 512-byte header of 128 four-byte words, float32 data.

No public description of the format was at hand, so the layout below was worked out from the
two interop files (``fedem_kerb_lhfz.dac``, ``fedem_kerb_lhfx.dac``, big-endian, 4001 samples
at 800 Hz) by reading the header words both as float32 and int32 and comparing them with
statistics computed from the data. Word numbers count from 0; only these words are used:

======  =======  ====================================================================
word    type     meaning (how verified on both files)
======  =======  ====================================================================
0       float32  number of samples (4001.0)
1       float32  sample rate in Hz (800.0)
3       float32  time step in s (0.00125 = 1/800)
4       float32  mean of the data (5895.584 / -160.7876, as numpy's mean)
5       float32  sample standard deviation, ddof=1 (2130.26 / 880.778)
8       float32  maximum (42159.0 / 32058.5)
9       float32  minimum (0.0 / -25070.3)
17      float32  root mean square (6268.555 / 895.2255)
28-30   int32    1-based sample index of maximum, minimum, absolute maximum (1454,1,1454 /
                 1455,1453,1455, as argmax + 1)
31      int32    number of samples (4001)
125-127 float32  the indices of words 28-30 again, as floats
bytes   text     356-379 channel title ("001 LHF Wheel Vertic"), 380-403 x-axis title
                 ("Time"), 432-447 unit ("N"), 448-463 x-axis unit ("seconds"); space padded
======  =======  ====================================================================

Words 32-47 hold the same bytes in both files (nCode's file signature, meaning unknown);
the writer copies them so that nCode sees a header like its own. The data follow at byte 512
and fill whole 512-byte blocks (16,896 bytes for 4001 samples; nCode fills the tail of the
last block with further values, which are not samples; the writer pads with zeros). With the
writer's title "Time" and unit "seconds", a DAC rewritten from an interop file matches it
byte for byte in the header. The byte order
is recognised by the sample count agreeing between words 0 (float) and 31 (int).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from drivefiles._atomic import atomic_path
from drivefiles._errors import DriveFileError, FileFormatError
from drivefiles._inventory import ChannelInfo, FileInventory, Raster
from drivefiles._rpc3 import MAX_SAMPLE_RATE, MIN_SAMPLE_RATE, HeaderError, TruncatedFileError
from drivefiles._timehistory import TimeHistory

HEADER_BYTES = 512
BLOCK_BYTES = 512
TITLE = slice(356, 380)
X_TITLE = slice(380, 404)
UNIT = slice(432, 448)
X_UNIT = slice(448, 464)

# Words 32-47 exactly as in both interop files (big-endian), see the module docstring.
_SIGNATURE_WORDS = bytes.fromhex(
    "0001000c0000fffe202020202020202020202020fffe2020"
    "20202020202020202020fffe000000000000000000000000"
    "00000000000100000000000000000002"
)


def read_dac(path: str | os.PathLike[str],
             channels: Sequence[str] | None = None) -> TimeHistory:
    """Read an nCode DAC file (either byte order).

    Parameters
    ----------
    path
        The file.
    channels
        None, or the one channel's name (a DAC file holds one).

    Returns
    -------
    TimeHistory
        One channel, named by the header's title (the file stem if the title is blank),
        unit as written; ``meta`` holds ``source``, ``format``, ``byte_order`` and
        ``header_statistics`` (mean, std, max, min, rms and the 1-based indices of max, min
        and absolute maximum as stored).

    Raises
    ------
    TruncatedFileError
        If the file is shorter than its header or its samples.
    HeaderError
        If neither byte order gives a consistent sample count and rate, the rate is not
        plausible, or the file is longer than its samples padded to a block.
    ChannelNotFoundError
        If ``channels`` names another channel.
    DriveFileError
        If a sample is not finite.
    """
    path = Path(path)
    raw = path.read_bytes()
    inventory = _inventory(path, raw)
    chosen = inventory.select(channels)
    order = _byte_order(path, raw[:HEADER_BYTES])
    floats = np.frombuffer(raw, dtype=order + "f4", count=128)
    ints = np.frombuffer(raw, dtype=order + "i4", count=128)
    n = int(ints[31])
    expected = HEADER_BYTES + 4 * n
    if len(raw) < expected:
        raise TruncatedFileError(
            f"{path}: {len(raw)} bytes, but {n} samples need {expected} (header + 4 bytes each)"
        )
    padded = HEADER_BYTES + -(-4 * n // BLOCK_BYTES) * BLOCK_BYTES
    if len(raw) > padded:
        raise HeaderError(
            f"{path}: {len(raw)} bytes, more than {n} samples padded to a {BLOCK_BYTES}-byte "
            f"block ({padded}); the sample count in the header is wrong"
        )
    values = np.frombuffer(raw, dtype=order + "f4", count=n, offset=HEADER_BYTES)
    meta: dict[str, Any] = {
        "source": str(path), "format": "DAC", "byte_order": "big" if order == ">" else "little",
        "x_title": _text(raw[X_TITLE]), "x_unit": _text(raw[X_UNIT]),
        "header_statistics": {
            "mean": float(floats[4]), "std": float(floats[5]), "max": float(floats[8]),
            "min": float(floats[9]), "rms": float(floats[17]),
            "index_max": int(ints[28]), "index_min": int(ints[29]),
            "index_abs_max": int(ints[30]),
        },
    }
    (info,) = chosen
    assert info.raster is not None and info.raster.fs is not None
    try:
        return TimeHistory(values[np.newaxis, :], info.raster.fs,
                           inventory.history_names(chosen, channels), (info.unit,), meta)
    except DriveFileError as exc:
        raise type(exc)(f"{path}: {exc}") from exc


def inventory_dac(path: str | os.PathLike[str]) -> FileInventory:
    """The one channel of a DAC file: name, unit, raster (from the header alone).

    Parameters
    ----------
    path
        The file.

    Raises
    ------
    TruncatedFileError, HeaderError
        As :func:`read_dac`.
    """
    path = Path(path)
    with open(path, "rb") as stream:
        return _inventory(path, stream.read(HEADER_BYTES))


def _inventory(path: Path, raw: bytes) -> FileInventory:
    if len(raw) < HEADER_BYTES:
        raise TruncatedFileError(f"{path}: {len(raw)} bytes, shorter than the {HEADER_BYTES}-byte "
                                 f"DAC header")
    order = _byte_order(path, raw[:HEADER_BYTES])
    floats = np.frombuffer(raw, dtype=order + "f4", count=128)
    ints = np.frombuffer(raw, dtype=order + "i4", count=128)
    fs = _float32_rate(floats[1])
    if not MIN_SAMPLE_RATE <= fs <= MAX_SAMPLE_RATE:
        raise HeaderError(f"{path}: the DAC header's rate {fs:.3g} Hz is not a sample rate "
                          f"between {MIN_SAMPLE_RATE:g} and {MAX_SAMPLE_RATE:g} Hz")
    name = _text(raw[TITLE]) or path.stem
    raster = Raster(int(ints[31]), 0.0, fs)
    return FileInventory(path, "DAC", (ChannelInfo(name, "", _text(raw[UNIT]), raster),))


def write_dac(history: TimeHistory, path: str | os.PathLike[str]) -> Path:
    """Write a one-channel history as a big-endian nCode DAC file, atomically.

    Samples are stored as float32 (a round trip is exact for float32 values). The header gets
    the title (the channel name), unit, rate and the statistics nCode stores.
    For several channels use :func:`write_dac_channels` (one file per channel).

    Parameters
    ----------
    history
        One channel.
    path
        The file to write.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    FileFormatError
        If the history has more than one channel (naming the count), the name or unit is
        longer than its field (24 and 16 characters) or not ASCII, or a value overflows
        float32.
    """
    path = Path(path)
    if history.n_channels != 1:
        raise FileFormatError(
            f"{path}: a DAC file holds one channel, got {history.n_channels} "
            f"({', '.join(history.names)}); use write_dac_channels for one file per channel"
        )
    samples = history.values[0]
    if np.any(np.abs(samples) > np.finfo(np.float32).max):
        raise FileFormatError(f"{path}: channel {history.names[0]!r} has values beyond float32")
    n = samples.size
    floats = np.zeros(128, dtype=">f4")
    ints = floats.view(">i4")
    floats[0] = n
    floats[1] = history.fs
    floats[3] = 1.0 / history.fs
    floats[4] = samples.mean()
    floats[5] = samples.std(ddof=1) if n > 1 else 0.0
    floats[8] = samples.max()
    floats[9] = samples.min()
    floats[17] = np.sqrt(np.mean(samples**2))
    indices = (int(np.argmax(samples)) + 1, int(np.argmin(samples)) + 1,
               int(np.argmax(np.abs(samples))) + 1)
    ints[28:31] = indices
    ints[31] = n
    floats[125:128] = indices
    header = bytearray(floats.tobytes())
    header[128:192] = _SIGNATURE_WORDS
    header[TITLE] = _field(path, "name", history.names[0], TITLE)
    header[X_TITLE] = _field(path, "x-axis title", "Time", X_TITLE)
    header[UNIT] = _field(path, "unit", history.units[0], UNIT)
    header[X_UNIT] = _field(path, "x-axis unit", "seconds", X_UNIT)
    data = samples.astype(">f4").tobytes()
    data = data.ljust(-(-len(data) // BLOCK_BYTES) * BLOCK_BYTES, b"\0")
    with atomic_path(path) as temporary:
        temporary.write_bytes(bytes(header) + data)
    return path


def write_dac_channels(history: TimeHistory, path: str | os.PathLike[str]) -> list[Path]:
    """Write one DAC file per channel (nCode's convention), each atomically.

    Parameters
    ----------
    history
        The channels.
    path
        A folder (``out/``, an existing folder, or a name without suffix): one
        ``<channel>.dac`` in it; a pattern with ``{channel}`` (``drive_{channel}.dac``); or
        a file name ``x.dac``: ``x_<channel>.dac`` beside it.

    Returns
    -------
    list of Path
        The written files, in channel order.

    Raises
    ------
    FileFormatError
        As :func:`write_dac`, or if the pattern has other fields than ``{channel}``.
    """
    return [write_dac(history.select([name]), target)
            for name, target in zip(history.names, dac_paths(path, history.names), strict=True)]


def dac_paths(path: str | os.PathLike[str], names: Sequence[str]) -> list[Path]:
    """The files :func:`write_dac_channels` writes for channels ``names`` (see there).

    Parameters
    ----------
    path
        A folder, a pattern with ``{channel}`` or a file name, as for :func:`write_dac_channels`.
    names
        The channels, one file each.
    """
    text = os.fspath(path)
    target = Path(text)
    if "{" in text:
        try:
            return [Path(text.format(channel=name)) for name in names]
        except (KeyError, IndexError, ValueError):
            raise FileFormatError(f"{text}: a DAC pattern may only hold {{channel}}") from None
    if text.endswith(("/", os.sep)) or target.is_dir() or not target.suffix:
        return [target / f"{name}.dac" for name in names]
    return [target.with_name(f"{target.stem}_{name}.dac") for name in names]


def _byte_order(path: Path, header: bytes) -> str:
    candidates = []
    for order in (">", "<"):
        floats = np.frombuffer(header, dtype=order + "f4")
        ints = np.frombuffer(header, dtype=order + "i4")
        count, rate = float(floats[0]), float(floats[1])
        if ints[31] >= 1 and count == ints[31] and np.isfinite(rate) and rate > 0:
            candidates.append(order)
    if not candidates:
        raise HeaderError(
            f"{path}: not a DAC file: in neither byte order do header words 0 (float) and 31 "
            f"(int) give the same sample count with a positive rate in word 1"
        )
    return candidates[0]


def _float32_rate(rate: np.float32) -> float:
    # The rate is stored as float32: 409.6 comes back as 409.6000061. The shortest decimal
    # that gives the same float32 is what the writer meant.
    return float(np.format_float_positional(rate, unique=True))


def _text(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("latin-1").strip()


def _field(path: Path, what: str, text: str, where: slice) -> bytes:
    width = where.stop - where.start
    try:
        encoded = text.encode("ascii")
    except UnicodeEncodeError:
        raise FileFormatError(f"{path}: the DAC {what} {text!r} is not ASCII") from None
    if len(encoded) > width:
        raise FileFormatError(
            f"{path}: the DAC {what} {text!r} is longer than its {width}-character field"
        )
    return encoded.ljust(width, b" ")
