"""Time per iteration of the drive iteration on a ten-minute merry-go-round target.

Runs four iterations of each method on the simulated rig, in memory, and splits each
iteration's wall time into the rig run and everything rigdrive does (metrics, the operator's
learning from the new pair, its increment, the limit guard). The identification run, made once
before the first drive, is not part of a step and is left out. The in-run baseline is the
paper's fixed model inverse ("model"), which learns nothing.

Then the same step through the command line, as a lab runs it with an external rig:
``rigdrive session step DIR --response FILE`` on a session of the default method, once for the
identification run's response, once for the first drive's, and once at iteration 5 (the runs
between stepped in process), which holds five runs more a step could read; the in-run
baselines are the process start-up (``rigdrive --version``) and a process that only imports
the libraries a step loads (rigdrive's modules, scipy.fft, numba, pylife).

Run: ``.venv/bin/python benchmarks/bench_iteration.py [minutes]``
"""

from __future__ import annotations

import itertools
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _timing import REPEATS, STEP_LIBRARIES, start_up_seconds

import drivefiles
from drivefiles import TimeHistory
from rig_models import load_model
from rigdrive.demo import demo_rig_model, make_target
from rigdrive.iteration import IterationSettings, run_iteration
from rigdrive.preprocess import load_drive
from rigdrive.rigs import SimulatedRig
from rigdrive.session import Session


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
    iteration, which holds the first drive's inversion, left out); rigdrive's is the median
    of each iteration's total less its own rig run."""
    model = load_model("mid_size_tractor")
    target, _ = make_target(model, 60.0 * minutes)
    rig = TimedRig(demo_rig_model(model), seed=3)
    stamps: list[float] = []
    settings = IterationSettings(method=method, max_iterations=4, rms_tolerance=1e-4)
    run_iteration(model, target, rig, settings, lambda *_: stamps.append(time.perf_counter()))
    totals = [b - a for a, b in itertools.pairwise(stamps)]
    rig_times = rig.run_times[-len(totals):]  # the run each interval holds
    ours = [total - run for total, run in zip(totals, rig_times, strict=True)]
    return statistics.median(totals), statistics.median(rig_times), statistics.median(ours)


#: The later step timed through the CLI: the runs before it are stepped in process.
LATER_STEP = 5


def cli_step(minutes: float) -> tuple[float, float, float]:
    """Median wall time, through the CLI, of the step that takes the identification run's
    response, of the one that takes the first drive's, and of the one at iteration
    :data:`LATER_STEP` (whose session holds that many runs more)."""
    model = load_model("mid_size_tractor")
    target, _ = make_target(model, 60.0 * minutes)
    rig = SimulatedRig(demo_rig_model(model), seed=3)
    rigdrive = str(Path(sys.executable).with_name("rigdrive"))
    times: list[list[float]] = [[], [], []]

    def timed_step(session: Session, attempt: int) -> float:
        """Play the drive the session awaits; the wall time of the CLI step of its response."""
        drive, _ = load_drive(session.path / str(session.next_drive_name))
        response = session.path.parent / f"response{attempt}.rsp"
        drivefiles.write(rig.play(drive), response)
        start = time.perf_counter()
        subprocess.run([rigdrive, "session", "step", str(session.path), "--response",
                        str(response)], check=True, capture_output=True)
        return time.perf_counter() - start

    with tempfile.TemporaryDirectory() as folder:
        for attempt in range(REPEATS):
            session = Session.create(Path(folder) / f"s{attempt}", model, target,
                                     IterationSettings(rms_tolerance=1e-4))
            times[0].append(timed_step(session, attempt))
            times[1].append(timed_step(Session.open(session.path), attempt))
            session = Session.open(session.path)
            while session.current.iteration < LATER_STEP:
                session.step(rig.play(session.drive(session.current.iteration)))
            times[2].append(timed_step(session, attempt))
    identification, first, later = (statistics.median(t) for t in times)
    return identification, first, later


def main() -> None:
    minutes = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    print(f"drive iteration on a {minutes:g}-minute target at 1024 Hz, median of 3 iterations")
    for method, label in (("adaptive", "rigdrive (adaptive)"), ("frf", "textbook RPC (frf)"),
                          ("model", "paper (fixed model)")):
        total, rig_time, ours = per_iteration(method, minutes)
        print(f"  {label:22s}: {total:6.2f} s per iteration  (rig run {rig_time:5.2f} s, "
              f"rigdrive {ours:5.2f} s = {ours / (60 * minutes):.4f} s per s of target)")
    identification, first, later = cli_step(minutes)
    startup, libraries = start_up_seconds(STEP_LIBRARIES)
    print(f"`rigdrive session step` (adaptive), median of {REPEATS} sessions: identification "
          f"response {identification:.2f} s, first drive's response {first:.2f} s, "
          f"iteration {LATER_STEP}'s {later:.2f} s")
    print(f"  baselines: `rigdrive --version` {startup:.2f} s; importing the libraries a step "
          f"loads {libraries:.2f} s; so {first - startup:.2f} s after start-up, "
          f"{first - libraries:.2f} s after the imports")


if __name__ == "__main__":
    main()
