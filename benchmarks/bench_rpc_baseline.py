"""The textbook RPC loop checked against known figures before anything is compared with it.

On the demo's rig and target (``rigdrive.demo``), the classic method as its textbook has it
(:class:`rigdrive.learning.FrfInverse`: 120 s of 3 mm RMS uncorrelated pink noise, Welch H1
8 s, Tikhonov 1e-3, zero-phase FIR, the full inverse first, gain 0.7), run twice:

- *unguarded*, ``d(k+1) = d(k) + 0.7 FRF^-1 e(k)`` exactly as the textbook writes it, the
  noise not taken into the limits either: its errors are compared with the figures
  ``../shared/DESIGN.md`` gives for it (13.1, 4.2, 1.8, 0.86, 0.50, 0.38 % at iterations 0-5);
  the largest use of the rig's acceleration limit is printed per run;
- *as rigdrive runs it* (``method="frf"`` through :func:`rigdrive.iteration.run_iteration`):
  every drive inside the model file's limits.

    python benchmarks/bench_rpc_baseline.py [iterations]
"""

from __future__ import annotations

import sys

import numpy as np

from drivefiles import TimeHistory
from rig_models import CONTROL_CHANNELS, DRIVE_CHANNELS, load_model
from rigdrive.demo import RIG_SEED, demo_rig_model, make_target
from rigdrive.frf import pink_noise_drive
from rigdrive.inverse import limit_usage
from rigdrive.iteration import DriveIteration, IterationSettings, run_iteration
from rigdrive.learning import TEXTBOOK_IDENTIFICATION_RMS, FrfInverse
from rigdrive.rigs import SimulatedRig

#: Max control-channel RMS error (%) of the textbook loop on the demo, iterations 0-5
#: (``../shared/DESIGN.md``, "What we already measured about convergence").
KNOWN_FIGURES = (13.1, 4.2, 1.8, 0.86, 0.50, 0.38)
TEXTBOOK_GAIN = 0.7


def unguarded(iterations: int) -> list[tuple[float, float]]:
    """(max RMS error, largest acceleration-limit use) per iteration of the textbook loop."""
    model = load_model("mid_size_tractor")
    target, _ = make_target(model, 60.0)
    rig = SimulatedRig(demo_rig_model(model), seed=RIG_SEED)
    settings = IterationSettings(method="frf")
    judge = DriveIteration(model, target, settings)
    operator = FrfInverse(model, settings.inversion)
    fs = model.rig.sample_rate
    noise = pink_noise_drive(round(operator.identification_seconds * fs), fs,
                             TEXTBOOK_IDENTIFICATION_RMS, settings.band)
    response = rig.play(TimeHistory(noise, fs, DRIVE_CHANNELS, ("m",) * 4))
    operator.identify(noise, judge.control_values(response))
    goal = judge.control_values(target)
    drive = operator.first_drive(goal)
    figures = []
    for _ in range(iterations):
        history = TimeHistory(drive, fs, DRIVE_CHANNELS, ("m",) * 4)
        response = rig.play(history)
        metrics = judge.metrics(response)
        usage = float(np.max(limit_usage(history, model)["acceleration"]))
        figures.append((max(metrics[c].rms_error for c in CONTROL_CHANNELS), usage))
        drive = drive + operator.increment(goal - judge.control_values(response),
                                           TEXTBOOK_GAIN)
    return figures


def guarded(iterations: int) -> list[float]:
    """Max RMS error per iteration of ``method="frf"`` as rigdrive runs it."""
    model = load_model("mid_size_tractor")
    target, _ = make_target(model, 60.0)
    rig = SimulatedRig(demo_rig_model(model), seed=RIG_SEED)
    settings = IterationSettings(method="frf", max_iterations=iterations, rms_tolerance=1e-4)
    errors: list[float] = []
    run_iteration(model, target, rig, settings,
                  lambda record, _: errors.append(record.max_rms_error))
    return errors


def main() -> None:
    iterations = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    free = unguarded(iterations)
    inside = guarded(iterations)
    print("textbook RPC on the demo's rig and target: max control-channel RMS error, %")
    print(f"{'iteration':>9} {'DESIGN.md':>9} {'unguarded':>9} {'acc limit':>9} "
          f"{'guarded':>8}")
    for k, (error, usage) in enumerate(free):
        known = f"{KNOWN_FIGURES[k]:.2f}" if k < len(KNOWN_FIGURES) else "-"
        kept = f"{100 * inside[k]:.2f}" if k < len(inside) else "-"
        print(f"{k:>9} {known:>9} {100 * error:>9.2f} {usage:>8.1f}x {kept:>8}")


if __name__ == "__main__":
    main()
