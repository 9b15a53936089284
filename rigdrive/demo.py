"""The embedded demo: a merry-go-round target made on a rig the model gets wrong, inverted with
the shipped model and iterated on that rig until it reproduces the target.

The demo's rig is the shipped model with scaled parameters (masses and inertias +15 %/+12 %,
tyre stiffness -15 %, tyre damping +20 %, actuator bandwidth -15 %), driven over pan motion made
from a synthetic merry-go-round track at 7.5 km/h (Fuchs et al. 2025, section 3.1); lift-off,
progressive tyres, servo lag and sensor noise are all in it. A rig made from the model flatters
every model-based method: convergence on rigs the model does not describe is what
``benchmarks/bench_convergence.py`` measures. Optionally the same loop runs with the classic
method (RPC: an identification run, then the measured FRF's inverse) and with the paper's fixed
model inverse on the same rig, side by side, counted in rig runs.
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import drivefiles
from drivefiles import TimeHistory
from rig_models import (
    ACCELERATION_CHANNELS,
    CONTROL_CHANNELS,
    RigModel,
    load_model,
    scale_parameters,
)
from rigdrive.errors import InputError
from rigdrive.iteration import IterationSettings, StepResult, run_iteration
from rigdrive.rigs import SimulatedRig
from rigdrive.session import IterationEntry, Session
from rigdrive.tracks import track_drive

__all__ = [
    "DEFAULT_OUT", "MARKER", "RIG_ERRORS", "RIG_SEED", "DemoResult", "demo_rig_model",
    "make_target", "run_demo",
]

logger = logging.getLogger(__name__)

DEFAULT_OUT = Path(__file__).resolve().parent.parent / "drivefiles" / "demo"
MARKER = ".rigdrive-demo"
RIG_SEED = 3

#: How the demo's "real" rig differs from the shipped model.
RIG_ERRORS: dict[str, float] = {
    "mass": 1.15, "inertia": 1.12, "tyre_stiffness": 0.85, "tyre_damping": 1.20,
    "actuator_frequency": 0.85,
}


@dataclass
class DemoResult:
    """What the demo did and measured."""

    out: Path
    session: Session
    lift_off: dict[str, float]
    #: method -> max control-channel RMS error per rig run (None: an identification run)
    history: dict[str, list[float | None]] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)

    def first_below(self, method: str, level: float) -> int | None:
        """The rig run (1 for the first, identification runs counted) whose max
        control-channel RMS error is at most ``level`` first.

        Parameters
        ----------
        method
            The loop: ``"rigdrive"``, ``"frf"`` or ``"model"`` (a key of :attr:`history`).
        level
            Relative RMS error, e.g. 0.05.
        """
        for run, error in enumerate(self.history.get(method, []), start=1):
            if error is not None and error <= level:
                return run
        return None


def demo_rig_model(model: RigModel) -> RigModel:
    """The demo's "real" rig: the shipped model with :data:`RIG_ERRORS` applied.

    Parameters
    ----------
    model
        The shipped model.
    """
    return scale_parameters(model, name=f"{model.name} (the demo's real rig)", **RIG_ERRORS)


def make_target(model: RigModel, duration: float,
                seed: int = 1) -> tuple[TimeHistory, dict[str, float]]:
    """The demo's field target: the merry-go-round played on the demo's real rig.

    Parameters
    ----------
    model
        The model of the demo's real rig (:func:`demo_rig_model`).
    duration
        Length of the target, s.
    seed
        Seed of the track's obstacles and of the sensor noise.

    Returns
    -------
    TimeHistory, dict
        Hub accelerations (acc_z_*, acc_y_*) and the share of time each wheel was off its pan.
    """
    truth = demo_rig_model(model)
    response = SimulatedRig(truth, seed=seed).play(track_drive(truth, duration, seed=seed,
                                                               obstacle_height=0.06))
    target = response.select(ACCELERATION_CHANNELS)
    return (TimeHistory(target.values, target.fs, target.names, target.units,
                        {"source": "rigdrive demo: merry-go-round at 7.5 km/h"}),
            dict(response.meta["lift_off_fraction"]))


def _fresh(out: Path) -> None:
    """Empty the demo's output folder, refusing a folder the demo did not make."""
    if out.exists() and any(out.iterdir()):
        if not (out / MARKER).exists():
            raise InputError(f"{out} exists and was not written by the demo: choose --out")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by rigdrive demo; emptied at each run\n")


def run_demo(out: Path = DEFAULT_OUT, *, duration: float = 60.0, compare: bool = True,
             max_iterations: int = 10, rms_tolerance: float = 0.02,
             on_step: Callable[[str, int, float], None] | None = None) -> DemoResult:
    """Run the demo end to end and write session, final drive and plots into ``out``.

    Parameters
    ----------
    out
        Output folder (emptied first if the demo wrote it before).
    duration
        Length of the merry-go-round target in s.
    compare
        Also run the classic FRF method and the paper's loop on the same rig.
    max_iterations, rms_tolerance
        Stop rule of the session (the demo aims at 2 %).
    on_step
        Called with (method, iteration, max RMS error) after every rig run.
    """
    model = load_model("mid_size_tractor")
    truth = demo_rig_model(model)
    _fresh(out)
    target, lift_off = make_target(model, duration)
    drivefiles.write_csv(target, out / "target.csv")
    settings = IterationSettings(max_iterations=max_iterations, rms_tolerance=rms_tolerance)
    session = Session.create(out / "session", model, target, settings,
                             target_source="rigdrive demo: merry-go-round at 7.5 km/h")
    result = DemoResult(out, session, lift_off)
    errors: list[float | None] = [None] if session.state == "awaiting_identification" else []

    def session_step(entry: IterationEntry, _: StepResult) -> None:
        assert entry.metrics is not None
        error = max(entry.metrics[c]["rms_error"] for c in CONTROL_CHANNELS)
        errors.append(error)
        if on_step is not None:
            on_step("rigdrive", entry.iteration, error)

    session.run(SimulatedRig(truth, seed=RIG_SEED), session_step)
    result.history["rigdrive"] = errors
    csv_files, _ = session.export(out / "final_drive.csv")
    rpc_files, _ = session.export(out / "final_drive.drv")
    result.files += [out / "target.csv", *csv_files, *rpc_files]
    if compare:
        for method in ("frf", "model"):
            result.history[method] = _compare(model, truth, target, settings, method, on_step)
    result.files += _plots(result, out)
    return result


def _compare(model: RigModel, truth: RigModel, target: TimeHistory,
             settings: IterationSettings, method: str,
             on_step: Callable[[str, int, float], None] | None) -> list[float | None]:
    """The same loop with another learning operator, on the same rig and seed, in memory."""
    from dataclasses import replace

    label = {"frf": "classic FRF", "model": "paper"}[method]
    method_settings = replace(settings, method=method)
    errors: list[float] = []

    def step(record: Any, _: StepResult) -> None:
        errors.append(record.max_rms_error)
        if on_step is not None:
            on_step(label, record.iteration, errors[-1])

    loop, _ = run_iteration(model, target, SimulatedRig(truth, seed=RIG_SEED),
                            method_settings, step)
    return ([None] if loop.identification is not None else []) + list(errors)


def _plots(result: DemoResult, out: Path) -> list[Path]:
    """Target against response (best iteration) and convergence, as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    session = result.session
    best = session.best_iteration if session.best_iteration is not None else 0
    target = session.target()
    response = session.response(best)
    assert response is not None
    first = session.response(0)
    assert first is not None
    time = target.time
    files = []
    figure, axes = plt.subplots(4, 1, figsize=(12, 10), sharex=True)
    # Show the eight seconds around the strongest obstacle of the rear left wheel.
    peak = int(np.argmax(np.abs(target.channel("acc_z_RL"))))
    window = slice(max(0, peak - int(4 * target.fs)), peak + int(4 * target.fs))
    for axis, name in zip(axes, CONTROL_CHANNELS, strict=True):
        axis.plot(time[window], target.channel(name)[window], color="black", lw=1.2,
                  label="target")
        axis.plot(time[window], first.channel(name)[window], color="tab:orange", lw=0.8,
                  alpha=0.8, label="iteration 0")
        axis.plot(time[window], response.channel(name)[window], color="tab:blue", lw=0.9,
                  label=f"iteration {best}")
        axis.set_ylabel(f"{name}\nm/s²")
        axis.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncol=3)
    axes[-1].set_xlabel("time s")
    figure.suptitle("Target against the rig's response (merry-go-round, 7.5 km/h)")
    figure.tight_layout()
    files.append(out / "target_vs_response.png")
    figure.savefig(files[-1], dpi=110)
    plt.close(figure)

    figure, (left, right) = plt.subplots(1, 2, figsize=(13, 5))
    offset = 1 + int(session.identification is not None)  # the rig run of iteration 0
    measured = [(e.iteration + offset, e.metrics) for e in session.entries if e.metrics]
    for name in CONTROL_CHANNELS:
        left.semilogy([k for k, _ in measured],
                      [100 * m[name]["rms_error"] for _, m in measured], "o-", label=name)
        right.plot([k for k, _ in measured],
                   [m[name]["damage_ratio"] for _, m in measured], "o-", label=name)
    labels = {"rigdrive": "rigdrive (max channel)", "frf": "classic FRF (max channel)",
              "model": "paper's loop (max channel)"}
    styles = {"rigdrive": "k-", "frf": "r--", "model": "m:"}
    for method, errors in result.history.items():
        runs = [(k, 100 * e) for k, e in enumerate(errors, start=1) if e is not None]
        left.semilogy([k for k, _ in runs], [e for _, e in runs], styles[method], lw=2,
                      label=labels[method] + (" after its identification run"
                                              if errors and errors[0] is None else ""))
    for level in (5, 2):
        left.axhline(level, color="grey", lw=0.8, ls="--")
    low, high = session.settings.damage_band
    right.axhspan(low, high, color="green", alpha=0.1, label="acceptance band")
    left.set_xlabel("rig run (identification runs counted)")
    left.set_ylabel("RMS error %")
    left.legend(fontsize=8)
    left.grid(alpha=0.3, which="both")
    right.set_xlabel("rig run")
    right.set_ylabel("pseudo-damage ratio (k = 5)")
    right.legend(fontsize=8)
    right.grid(alpha=0.3)
    figure.suptitle("Convergence")
    figure.tight_layout()
    files.append(out / "convergence.png")
    figure.savefig(files[-1], dpi=110)
    plt.close(figure)
    return files
