"""Time per iteration of the drive iteration on a ten-minute merry-go-round target.

Runs three iterations of the default ("calibrated") loop on the simulated rig, in memory,
and splits each iteration's wall time into the rig run and everything rigdrive does
(metrics, calibration, the two inversions of the secant step, limit checks). As the in-run
baseline, the same three iterations with the paper's fixed model inverse (no calibration).

Run: ``.venv/bin/python benchmarks/bench_iteration.py [minutes]``
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import replace

from drivefiles import TimeHistory
from rig_models import load_model
from rigdrive.demo import demo_rig_model, make_target
from rigdrive.iteration import IterationSettings, run_iteration
from rigdrive.rigs import SimulatedRig


class TimedRig(SimulatedRig):
    """The simulated rig, keeping the wall time of each run."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.run_times: list[float] = []

    def play(self, drive: TimeHistory) -> TimeHistory:
        start = time.perf_counter()
        response = super().play(drive)
        self.run_times.append(time.perf_counter() - start)
        return response


def per_iteration(method: str, minutes: float) -> tuple[float, float, float]:
    """Median total, rig and rigdrive seconds per iteration for ``method``."""
    model = load_model("mid_size_tractor")
    target, _ = make_target(model, 60.0 * minutes)
    rig = TimedRig(demo_rig_model(model), seed=3)
    stamps: list[float] = []
    settings = replace(IterationSettings(max_iterations=3, rms_tolerance=1e-3), method=method)
    start = time.perf_counter()
    run_iteration(model, target, rig, settings, lambda *_: stamps.append(time.perf_counter()))
    totals = [b - a for a, b in zip([start, *stamps[:-1]], stamps, strict=True)]
    total = statistics.median(totals)
    rig_time = statistics.median(rig.run_times)
    return total, rig_time, total - rig_time


def main() -> None:
    minutes = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    print(f"drive iteration on a {minutes:g}-minute target at 1024 Hz, median of 3 iterations")
    for method, label in (("calibrated", "rigdrive (calibrated)"), ("model", "paper (fixed)")):
        total, rig_time, ours = per_iteration(method, minutes)
        print(f"  {label:22s}: {total:6.2f} s per iteration  (rig run {rig_time:5.2f} s, "
              f"rigdrive {ours:5.2f} s = {ours / (60 * minutes):.4f} s per s of target)")


if __name__ == "__main__":
    main()
