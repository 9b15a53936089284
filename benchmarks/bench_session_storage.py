"""Session storage: one 10-min, 12-channel response at 1024 Hz written and read as the
session stores it (float32 RPC III, ``iter_NNN/response.rsp``) against CSV (what sessions
stored before, and what ``session export -o x.csv`` still writes).

Prints seconds (median of three runs), file size, and the ratio CSV / RPC III measured in
the same run. Then one whole ``Session.step`` on a 10-min target, the rig excluded, split
into storing the response and the rest (the response's file is what the change made fast).

Run: ``.venv/bin/python benchmarks/bench_session_storage.py`` (``--no-step`` skips the step)
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _timing import REPEATS, median_seconds

from drivefiles import TimeHistory, read_csv, read_rpc3, write_csv, write_rpc3
from rig_models import ACCELERATION_CHANNELS

FS = 1024.0
SECONDS = 600
CHANNELS = 12


def response_like(seconds: float) -> TimeHistory:
    """12 channels as a rig records them: 8 hub accelerations and 4 pan positions."""
    rng = np.random.default_rng(0)
    n = int(FS * seconds)
    names = tuple(f"acc_{axis}_{w}" for axis in "zy" for w in ("FL", "FR", "RL", "RR"))
    names += tuple(f"pan_{w}" for w in ("FL", "FR", "RL", "RR"))
    values = np.vstack([2.0 * rng.standard_normal((8, n)), 0.02 * rng.standard_normal((4, n))])
    return TimeHistory(values, FS, names, ("m/s^2",) * 8 + ("m",) * 4)


def storage(folder: Path) -> None:
    history = response_like(SECONDS)
    csv, rsp = folder / "response.csv", folder / "response.rsp"
    rows = []
    for label, write, read, path in (
        ("CSV (before)", lambda: write_csv(history, csv), lambda: read_csv(csv), csv),
        ("RPC III float32 (now)",
         lambda: write_rpc3(history, rsp, floating_point=True, allow_any_rate=True),
         lambda: read_rpc3(rsp), rsp),
    ):
        write_time = median_seconds(write)
        read_time = median_seconds(read)
        rows.append((label, write_time, read_time, path.stat().st_size / 1e6))
    print(f"one response, {CHANNELS} channels x {SECONDS} s at {FS:g} Hz, median of {REPEATS}")
    print(f"{'format':<24} {'write s':>8} {'read s':>8} {'MB':>7}")
    for label, write_time, read_time, size in rows:
        print(f"{label:<24} {write_time:8.3f} {read_time:8.3f} {size:7.1f}")
    (_, csv_write, csv_read, csv_size), (_, rsp_write, rsp_read, rsp_size) = rows
    print(f"{'CSV / RPC III':<24} {csv_write / rsp_write:7.0f}x {csv_read / rsp_read:7.0f}x "
          f"{csv_size / rsp_size:6.1f}x")


def one_step(folder: Path) -> None:
    """A session step on a 10-min target (the simulated rig's response handed in)."""
    from rig_models import load_model
    from rigdrive.iteration import IterationSettings
    from rigdrive.rigs import SimulatedRig
    from rigdrive.session import Session
    from rigdrive.tracks import track_drive

    model = load_model("mid_size_tractor")
    played = SimulatedRig(model, seed=1).play(track_drive(model, SECONDS))
    target = played.select(ACCELERATION_CHANNELS)
    start = time.perf_counter()
    session = Session.create(folder / "session", model, target,
                             IterationSettings(max_iterations=3))
    created = time.perf_counter() - start
    rig = SimulatedRig(model, seed=3)
    if session.state == "awaiting_identification":  # the default method measures the rig first
        session.step(rig.play(session.identification_drive()))
    response = rig.play(session.drive(0))
    copy = folder / "copy"
    shutil.copytree(folder / "session", copy)
    store = median_seconds(lambda: write_rpc3(response, copy / "probe.rsp",
                                              floating_point=True, allow_any_rate=True))
    start = time.perf_counter()
    session.step(response, iteration=0)
    stepped = time.perf_counter() - start
    print(f"\nsession on a {SECONDS} s target ({response.n_channels} response channels), "
          "rig excluded, one run")
    print(f"{'session create (first drive)':<32} {created:7.2f} s")
    print(f"{'session step':<32} {stepped:7.2f} s, of which the response file "
          f"{store:.2f} s ({100 * store / stepped:.0f} %)")


def main() -> None:
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        storage(folder)
        if "--no-step" not in sys.argv:
            one_step(folder)


if __name__ == "__main__":
    main()
