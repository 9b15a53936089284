"""RPC III read/write speed: one hour of 12 channels at 1024 Hz, against numpy.save/load.

Prints MB/s (of float64 samples handled, 12 x 3,686,400 x 8 bytes = 354 MB) for each
operation, the median of three runs, and the ratio to a plain ``numpy.save``/``numpy.load`` of
the same array measured in the same run.

Run: ``.venv/bin/python benchmarks/bench_rpc3.py``
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import numpy as np
from _timing import REPEATS, median_seconds

from drivefiles import TimeHistory, read_rpc3, write_rpc3

FS = 1024.0
SECONDS = 3600
CHANNELS = 12


def main() -> None:
    rng = np.random.default_rng(0)
    values = 0.05 * rng.standard_normal((CHANNELS, int(FS * SECONDS)))
    history = TimeHistory(values, FS, tuple(f"ch{i:02d}" for i in range(CHANNELS)),
                          ("m",) * CHANNELS)
    megabytes = values.nbytes / 1e6
    with tempfile.TemporaryDirectory() as folder:
        npy = Path(folder) / "baseline.npy"
        rsp = Path(folder) / "bench.rsp"
        baseline_write = median_seconds(lambda: np.save(npy, values))
        baseline_read = median_seconds(lambda: np.load(npy))
        print(f"{CHANNELS} channels x {SECONDS} s at {FS:g} Hz = {megabytes:.0f} MB of float64, "
              f"median of {REPEATS}")
        print(f"{'operation':<28} {'s':>7} {'MB/s':>8} {'x numpy':>8}")
        print(f"{'numpy.save (baseline)':<28} {baseline_write:7.3f} "
              f"{megabytes / baseline_write:8.0f} {1.0:8.2f}")
        print(f"{'numpy.load (baseline)':<28} {baseline_read:7.3f} "
              f"{megabytes / baseline_read:8.0f} {1.0:8.2f}")
        for label, floating_point in (("SHORT_INTEGER", False), ("FLOATING_POINT", True)):
            write_time = median_seconds(
                functools.partial(write_rpc3, history, rsp, full_scale=1.0,
                                  floating_point=floating_point))
            read_time = median_seconds(lambda: read_rpc3(rsp))
            print(f"{'write_rpc3 ' + label:<28} {write_time:7.3f} "
                  f"{megabytes / write_time:8.0f} {write_time / baseline_write:8.2f}")
            print(f"{'read_rpc3 ' + label:<28} {read_time:7.3f} "
                  f"{megabytes / read_time:8.0f} {read_time / baseline_read:8.2f}")


if __name__ == "__main__":
    main()
