"""Files the project writes itself, for the damaged-file and fuzz tests (they run everywhere,
with or without ``../shared/interop``)."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from drivefiles import TimeHistory, write_dac, write_rpc3


def _drop_samples_key(path: Path) -> Path:
    """Remove the SAMPLES record as nCode's files have none (the length is FRAMES x points)."""
    raw = bytearray(path.read_bytes())
    n_params = int(raw[2 * 128 + 32:3 * 128].rstrip(b"\0"))
    for index in range(n_params):
        offset = index * 128
        if raw[offset:offset + 32].rstrip(b"\0") == b"SAMPLES":
            end = n_params * 128
            raw[offset:end] = raw[offset + 128:end] + b"\0" * 128
            raw[2 * 128 + 32:3 * 128] = str(n_params - 1).encode().ljust(96, b"\0")
            path.write_bytes(bytes(raw))
            return path
    raise AssertionError("no SAMPLES record")


@pytest.fixture(scope="session")
def own_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """RPC III and DAC files written by rigdrive.

    ``five.rsp``: 5 channels (N, m/s^2, N, N, mm), 2048 samples at 250 Hz, 16-bit integers,
    no SAMPLES key (laid out as nCode's test1.rsp); ``partial.rsp``: 3 float channels,
    3000 samples at 1024 Hz (the last group half filled); ``kerb.dac``: 4001 samples at
    800 Hz in N; ``lab.csv``: a lab's export (``;``, decimal commas, a units row, four
    decimals of time at 1024 Hz, a text column).
    """
    folder = tmp_path_factory.mktemp("own_files")
    rng = np.random.default_rng(11)
    five = TimeHistory(rng.normal(size=(5, 2048)) * [[100.0], [9.0], [50.0], [20.0], [2.0]],
                       250.0, ("FDO", "ACC", "FFG", "FAD", "D_mag"),
                       ("N", "m/s^2", "N", "N", "mm"))
    partial = TimeHistory(rng.normal(size=(3, 3000)), 1024.0, ("a", "b", "c"), ("g",) * 3)
    kerb = TimeHistory(np.cumsum(rng.normal(size=4001)).astype(np.float32), 800.0,
                       ("001 LHF Wheel Vertic",), ("N",))
    return {
        "five.rsp": _drop_samples_key(write_rpc3(five, folder / "five.rsp",
                                                 allow_any_rate=True)),
        "partial.rsp": write_rpc3(partial, folder / "partial.rsp", floating_point=True),
        "kerb.dac": write_dac(kerb, folder / "kerb.dac"),
        "lab.csv": _lab_csv(folder / "lab.csv", rng.normal(size=(2, 600))),
    }


def _agrees_with_rpc3_file(path: Path, ours: TimeHistory) -> None:
    """rpc3-file, a reader independent of ours, reads ``path`` as we read it: names, units,
    rate, and every sample (it returns float32 of the numbers stored)."""
    import rpc3

    rpc3.rpc3.progressbar = False
    with warnings.catch_warnings():
        # rpc3-file warns on a partly filled last group, which the format allows.
        warnings.filterwarnings("ignore", "Partially filled last group", UserWarning)
        channels, _ = rpc3.read(str(path))
    assert [c.name for c in channels] == list(ours.names)
    assert [c.unit for c in channels] == list(ours.units)
    for channel, values in zip(channels, ours.values, strict=True):
        assert 1.0 / channel.dt == pytest.approx(ours.fs, rel=1e-12)
        assert channel.data.size == ours.n_samples
        np.testing.assert_array_equal(channel.data, values.astype(np.float32))


@pytest.fixture(scope="session")
def agrees_with_rpc3_file() -> Callable[[Path, TimeHistory], None]:
    """``agrees_with_rpc3_file(path, ours)``: rpc3-file reads the file as ``ours``."""
    return _agrees_with_rpc3_file


def _lab_csv(path: Path, values: np.ndarray) -> Path:
    rows = [f"{i / 1024:.4f};{a:.5f};{b:.5f};OK".replace(".", ",")
            for i, (a, b) in enumerate(values.T)]
    path.write_text("Zeit;LF;RF;Status\ns;g;g;\n" + "\n".join(rows) + "\n", encoding="cp1252")
    return path
