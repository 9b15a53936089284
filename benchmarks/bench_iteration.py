"""Time per iteration of the drive iteration on a ten-minute merry-go-round target.

Runs four iterations of each method on the simulated rig, in memory, and splits each
iteration's wall time into the rig run and everything rigdrive does (metrics, the operator's
learning from the new pair, its increment, the limit guard). The identification run, made once
before the first drive, is not part of a step and is left out. The in-run baseline is the
paper's fixed model inverse ("model"), which learns nothing.

Run: ``.venv/bin/python benchmarks/bench_iteration.py [minutes]``
"""

from __future__ import annotations

import itertools
import statistics
import sys
import time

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
    """Median total, rig and rigdrive seconds per iteration for ``method`` (the first
    iteration, which holds the first drive's inversion, left out)."""
    model = load_model("mid_size_tractor")
    target, _ = make_target(model, 60.0 * minutes)
    rig = TimedRig(demo_rig_model(model), seed=3)
    stamps: list[float] = []
    settings = IterationSettings(method=method, max_iterations=4, rms_tolerance=1e-4)
    run_iteration(model, target, rig, settings, lambda *_: stamps.append(time.perf_counter()))
    totals = [b - a for a, b in itertools.pairwise(stamps)]
    total = statistics.median(totals)
    rig_time = statistics.median(rig.run_times[-len(totals):])
    return total, rig_time, total - rig_time


def main() -> None:
    minutes = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    print(f"drive iteration on a {minutes:g}-minute target at 1024 Hz, median of 3 iterations")
    for method, label in (("adaptive", "rigdrive (adaptive)"), ("frf", "textbook RPC (frf)"),
                          ("model", "paper (fixed model)")):
        total, rig_time, ours = per_iteration(method, minutes)
        print(f"  {label:22s}: {total:6.2f} s per iteration  (rig run {rig_time:5.2f} s, "
              f"rigdrive {ours:5.2f} s = {ours / (60 * minutes):.4f} s per s of target)")


if __name__ == "__main__":
    main()
