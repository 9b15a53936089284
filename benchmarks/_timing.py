"""Timing shared by the benchmark scripts (each runs as ``python benchmarks/bench_x.py``, so
this folder is on its import path)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

#: Runs of each timed action; the median is reported (the machine is shared and noisy).
REPEATS = 3


def median_run(action: Callable[[], T], repeats: int = REPEATS) -> tuple[float, T]:
    """The median wall time (s) of ``repeats`` runs of ``action``, and the last run's result."""
    wall, _cpu, result = _runs(action, repeats)
    return wall, result


def median_seconds(action: Callable[[], object], repeats: int = REPEATS) -> float:
    """The median wall time (s) of ``repeats`` runs of ``action``."""
    return median_run(action, repeats)[0]


def median_wall_and_cpu(action: Callable[[], object],
                        repeats: int = REPEATS) -> tuple[float, float]:
    """The median wall and CPU time (s) of ``repeats`` runs of ``action`` (CPU time is what
    the work costs when the machine is shared)."""
    wall, cpu, _result = _runs(action, repeats)
    return wall, cpu


def _runs(action: Callable[[], T], repeats: int) -> tuple[float, float, T]:
    times, cpu_times = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        result = action()
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - start_cpu)
    return statistics.median(times), statistics.median(cpu_times), result


#: What ``rigdrive invert`` loads before it does any work (``python -X importtime``):
#: rigdrive's modules for it, numba and the compiled kernels. Not scipy.signal, whose import
#: alone took 0.6-1.2 s (:mod:`rigdrive.filter_design` designs the filters without it), nor
#: the session and its loop.
INVERT_LIBRARIES = ("rigdrive.cli", "rigdrive.cli._invert", "rigdrive.inverse",
                    "rigdrive.preprocess", "rigdrive.guards", "rigdrive._inverse_kernels")
#: What ``rigdrive session step`` loads: the same, the session with its loop and operators
#: (scipy.fft), and pylife (which brings pandas) for the cycle counts of the metrics.
STEP_LIBRARIES = (*INVERT_LIBRARIES, "rigdrive.cli._session", "rigdrive.session",
                  "pylife.stress.rainflow")


def process_seconds(command: list[str], repeats: int = REPEATS) -> float:
    """The median wall time (s) of ``repeats`` runs of ``command`` as a new process (its
    output captured; a failure raises)."""
    import subprocess

    return median_seconds(
        lambda: subprocess.run(command, check=True, capture_output=True), repeats)


def peak_resident_mib(command: list[str]) -> float:
    """The largest resident memory (MiB) of one run of ``command`` as a new process: what it
    took from the system, memory maps included (``tracemalloc`` sees numpy's allocations
    only). Linux and macOS report it; elsewhere NaN."""
    import importlib.util
    import subprocess
    import sys

    if importlib.util.find_spec("resource") is None:  # Windows
        return float("nan")
    probe = ("import resource, subprocess, sys; "
             "subprocess.run(sys.argv[1:], check=True, capture_output=True); "
             "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
    run = subprocess.run([sys.executable, "-c", probe, *command], check=True,
                         capture_output=True, text=True)
    # ru_maxrss is in KiB on Linux, in bytes on macOS.
    return int(run.stdout) / (2**20 if sys.platform == "darwin" else 2**10)


def start_up_seconds(libraries: tuple[str, ...],
                     repeats: int = REPEATS) -> tuple[float, float]:
    """The median wall time (s) of ``rigdrive --version`` (the interpreter, click, rigdrive's
    CLI) and of a process that only imports ``libraries`` (what the command timed loads) and
    exits as rigdrive does:
    the two baselines a CLI figure is reported against."""
    import sys
    from pathlib import Path

    rigdrive = str(Path(sys.executable).with_name("rigdrive"))
    # Ended as rigdrive ends (rigdrive.cli.run): without the interpreter's teardown.
    imports = "; ".join(f"import {name}" for name in (*libraries, "os")) + "; os._exit(0)"
    return (process_seconds([rigdrive, "--version"], repeats),
            process_seconds([sys.executable, "-c", imports], repeats))
