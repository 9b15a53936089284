"""CSV reading: 10 min x 12 channels at 1024 Hz, rigdrive's reader against plain pandas.

rigdrive sniffs the dialect, checks the encoding, judges the time column against its rounding
and refuses text and gaps; the baseline is ``pandas.read_csv`` of the same file, run in the
same process.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from _timing import median_seconds

import drivefiles

CHANNELS, SECONDS, FS = 12, 600, 1024.0


def main() -> None:
    rng = np.random.default_rng(0)
    history = drivefiles.TimeHistory(rng.normal(size=(CHANNELS, int(SECONDS * FS))), FS,
                                     tuple(f"acc_{i}" for i in range(CHANNELS)),
                                     ("m/s^2",) * CHANNELS)
    with tempfile.TemporaryDirectory() as folder:
        path = drivefiles.write_csv(history, Path(folder) / "field.csv")
        size = path.stat().st_size / 2**20
        ours = median_seconds(lambda: drivefiles.read_csv(path))
        mapped = median_seconds(lambda: drivefiles.read(path, ["acc_0", "acc_1"]))
        baseline = median_seconds(lambda: pd.read_csv(path))
    print(f"CSV {CHANNELS} channels x {SECONDS} s at {FS:g} Hz ({size:.0f} MiB):")
    print(f"  drivefiles.read_csv, every channel   {ours:6.2f} s  ({ours / baseline:.2f}x "
          f"pandas.read_csv {baseline:.2f} s)")
    print(f"  drivefiles.read, two channels        {mapped:6.2f} s  ({mapped / baseline:.2f}x)")


if __name__ == "__main__":
    main()
