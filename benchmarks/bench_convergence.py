"""Convergence on reference rigs the model does not describe, counted in rig runs.

Rigs drawn from seeds (:func:`rigdrive.rigs.draw_reference_rig`: a chassis of three bodies, the
front axle on bushings, power-law tyres with friction-limited lateral forces, servo-valves and
oil columns per corner, bar bushings), each iterated from the model file an engineer would write
for it, on four targets: a smooth road (ISO 8608 class C), the merry-go-round with 80 mm
obstacles (lift-off), a rough road (class E x 1.5, lift-off) and the Belgian-block recording of
``../shared/interop`` (x 0.12, vertical only; skipped without ``../shared``). Every method gets
the same rig, the same seeds, the same budget of rig runs (an identification run counts) and
the same limit guard (no drive ever leaves the model's limits):

- ``adaptive``: rigdrive's default;
- ``frf``: the classic method as its textbook has it (120 s pink noise, Welch H1 8 s,
  Tikhonov 1e-3, FIR, gain 0.7);
- ``model``: the paper's loop (the model file's inverse, gain 0.7).

Printed per case: rig runs to 5 % and to 2 % (max control-channel RMS error), the best error
in the budget and its damage ratios, and the operator's time per step (rig excluded); then a
summary of where the default wins, ties and loses against ``frf``. Draws 0-3 are the ones the
method was developed on; the rest were kept out of its tuning.

    python benchmarks/bench_convergence.py [--draws 12] [--seconds 120] [--runs 10] [--jobs 2]
"""

from __future__ import annotations

import argparse
import multiprocessing
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from drivefiles import TimeHistory
    from rig_models import RigModel

BELGIAN = (Path(__file__).resolve().parents[1].parent / "shared" / "interop"
           / "kevin0jung_acc_Belgium_road_half_20Kph_Pass02_DATA7.rsp")
METHODS = ("adaptive", "frf", "model")
TARGETS = ("smooth", "merry_go_round", "rough", "belgian")
TUNED_DRAWS = range(4)
#: Every loop stops once it is accepted at this RMS error (damage ratios in 0.95-1.05).
TOLERANCE = 0.01


@dataclass
class Outcome:
    draw: int
    target: str
    method: str
    errors: list[float | None]  # max RMS error per rig run (None for an identification run)
    damage: list[float]  # damage ratios of the best run
    step_seconds: float
    lift_off: float

    def runs_to(self, level: float) -> int | None:
        for run, error in enumerate(self.errors, start=1):
            if error is not None and error <= level:
                return run
        return None

    @property
    def best(self) -> float:
        return min(e for e in self.errors if e is not None)


def belgian_target(model: RigModel, duration: float, draw: int) -> TimeHistory:
    """The Belgian-block recording as a target: four vertical wheels, x 0.12, at the rig's
    rate, a stretch of ``duration`` chosen by the draw, faded."""
    import drivefiles
    from drivefiles import TimeHistory
    from rigdrive.inverse import CONTROL_CHANNELS, cosine_taper
    from rigdrive.preprocess import prepare_field_data

    raw = drivefiles.read(BELGIAN)
    names = {raw.names[0]: "acc_z_FL", raw.names[1]: "acc_z_FR", raw.names[4]: "acc_z_RL",
             raw.names[5]: "acc_z_RR"}
    selected = raw.select(list(names))
    selected = selected.with_values(selected.values * 0.12)
    history, _ = prepare_field_data(selected, fs=model.rig.sample_rate, channel_map=names,
                                    required=CONTROL_CHANNELS)
    fs = history.fs
    start = (37 * draw) % max(1, int(history.duration - duration))
    values = history.values[:, int(start * fs):int((start + duration) * fs)]
    values = values * cosine_taper(values.shape[1], fs, 1.0)
    return TimeHistory(values, fs, history.names, history.units,
                       {"source": f"Belgian block x 0.12 from {start} s"})


def run_case(job: tuple[int, str, str, float, int]) -> Outcome:
    draw_seed, target_kind, method, seconds, runs = job
    from rigdrive.iteration import DriveIteration, IterationSettings, run_iteration
    from rigdrive.rigs import ReferenceRig, draw_reference_rig, reference_target

    draw = draw_reference_rig(draw_seed)
    if target_kind == "belgian":
        target = belgian_target(draw.model, seconds, draw_seed)
        lift = 0.0
    else:
        target = reference_target(draw, target_kind, seconds, seed=draw_seed)
        lift = max(target.meta["lift_off_fraction"].values())
    rig = ReferenceRig(draw.tractor, seed=2000 + draw_seed)
    settings = IterationSettings(method=method, rms_tolerance=TOLERANCE,
                                 damage_band=(0.95, 1.05))
    identification = int(DriveIteration(draw.model, target, settings).needs_identification)
    settings = replace(settings, max_iterations=runs - identification)
    play_seconds = 0.0
    original_play = rig.play

    def timed_play(drive: TimeHistory) -> TimeHistory:
        nonlocal play_seconds
        start = time.perf_counter()
        response = original_play(drive)
        play_seconds += time.perf_counter() - start
        return response

    rig.play = timed_play  # type: ignore[method-assign]
    errors: list[float | None] = [None] * identification
    start = time.perf_counter()
    loop, _ = run_iteration(draw.model, target, rig, settings,
                            lambda record, _: errors.append(record.max_rms_error))
    elapsed = time.perf_counter() - start - play_seconds
    best = loop.best
    damage = [best.metrics[c].damage_ratio for c in sorted(best.metrics)
              if c.startswith("acc_z")]
    measured = [e for e in errors if e is not None]
    return Outcome(draw_seed, target_kind, method, errors, damage,
                   elapsed / max(1, len(measured)), lift)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=12)
    parser.add_argument("--seconds", type=float, default=120.0)
    parser.add_argument("--runs", type=int, default=10, help="rig runs per method and case")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--targets", default=",".join(TARGETS))
    parser.add_argument("--methods", default=",".join(METHODS))
    args = parser.parse_args()
    targets = [t for t in args.targets.split(",") if t != "belgian" or BELGIAN.is_file()]
    if "belgian" in args.targets and not BELGIAN.is_file():
        print(f"(no {BELGIAN}: the Belgian-block target is left out)")
    jobs = [(d, t, m, args.seconds, args.runs) for d in range(args.draws) for t in targets
            for m in args.methods.split(",")]
    print(f"{len(jobs)} loops ({args.seconds:g} s targets, {args.runs} rig runs each), "
          f"a line as each ends\n")
    print(f"{'draw':>4} {'target':<15} {'method':<9} {'lift':>5} {'to 5%':>5} {'to 2%':>5} "
          f"{'best %':>7} {'damage':>12} {'s/step':>6}  errors % per rig run", flush=True)
    start = time.perf_counter()
    outcomes = []
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        for o in pool.imap(run_case, jobs, chunksize=1):
            outcomes.append(o)
            to5, to2 = o.runs_to(0.05), o.runs_to(0.02)
            errors = " ".join("id" if e is None else f"{100 * e:.1f}" for e in o.errors)
            print(f"{o.draw:>4} {o.target:<15} {o.method:<9} {100 * o.lift_off:>4.1f}% "
                  f"{to5 or '-':>5} {to2 or '-':>5} {100 * o.best:>7.2f} "
                  f"{min(o.damage):>5.3f}-{max(o.damage):<5.3f} {o.step_seconds:>6.2f}  "
                  f"{errors}", flush=True)
    print(f"\n{len(jobs)} loops in {time.perf_counter() - start:.0f} s")
    summary(outcomes, args.runs)


def summary(outcomes: list[Outcome], runs: int) -> None:
    by_case: dict[tuple[int, str], dict[str, Outcome]] = {}
    for o in outcomes:
        by_case.setdefault((o.draw, o.target), {})[o.method] = o
    print("\nadaptive against frf (textbook RPC), per target: cases where adaptive needs "
          "fewer / as many / more rig runs, or ends lower / within 0.1 pt / higher (both "
          f"at or below the {100 * TOLERANCE:g} % acceptance counts as within)")
    never = runs + 1
    for group, draws in (("tuned draws", set(TUNED_DRAWS)), ("held-out draws", None)):
        print(f"  {group}:")
        for target in TARGETS:
            cases = [c for (d, t), c in by_case.items() if t == target
                     and "adaptive" in c and "frf" in c
                     and ((d in draws) if draws is not None else (d not in TUNED_DRAWS))]
            if not cases:
                continue
            line = [f"    {target:<15} {len(cases):>2} cases:"]
            for level in (0.05, 0.02):
                a = [c["adaptive"].runs_to(level) or never for c in cases]
                f = [c["frf"].runs_to(level) or never for c in cases]
                line.append(f"to {100 * level:g}% {sum(x < y for x, y in zip(a, f, strict=True))}"
                            f"/{sum(x == y for x, y in zip(a, f, strict=True))}"
                            f"/{sum(x > y for x, y in zip(a, f, strict=True))}")
            diff = [max(c["adaptive"].best, TOLERANCE) - max(c["frf"].best, TOLERANCE)
                    for c in cases]
            line.append(f"best {sum(d < -0.001 for d in diff)}/"
                        f"{sum(abs(d) <= 0.001 for d in diff)}/{sum(d > 0.001 for d in diff)}")
            damage = [max(abs(x - 1) for x in c["adaptive"].damage) for c in cases]
            line.append(f"damage within 0.95-1.05: {sum(d <= 0.05 for d in damage)}/{len(cases)}")
            line.append(f"median best {100 * np.median([c['adaptive'].best for c in cases]):.2f}"
                        f" vs {100 * np.median([c['frf'].best for c in cases]):.2f} %")
            print("  ".join(line))


if __name__ == "__main__":
    main()
