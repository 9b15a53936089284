"""Retargeting (issue 13): measure tractor A, make the first drive for tractor B.

A merry-go-round at 7.5 km/h (6 cm obstacles, 1 m long: on 0.5 m ones the rigid discs'
corners ask the pans for about 120 m/s^2, twice the rig's limit). Tractor A is the shipped
``mid_size_tractor``; B has a 0.25 m longer wheelbase, 0.08 m smaller tyre diameters (radii
-0.04 m), 5 % softer tyres and 200 kg more. Each really is what its model file says with the
conftest's errors (masses +15 %, inertias +12 %, tyre stiffness -15 %, damping +20 %,
actuator bandwidth -15 %): the "truth", on its rig and in its field run.

1. A's field run (field simulator, A's truth, sensor noise) is A's target.
2. A session iterates A's model file on A's truth rig until it converges.
3. Roads: from the session's best pans; open loop from the target with A's model file
   (as the paper, with and without its virtual iteration); for reference, open loop with A's
   exact model.
4. Drives for B on B's truth rig, each judged against B's field run (max control-channel RMS
   error between the fades): A's drive replayed; B's true road through the actuator inverse
   (the floor); each identified road retargeted, with the paths alone and with virtual rig
   runs on B's model file.

Run: ``.venv/bin/python benchmarks/bench_retarget.py [seconds]`` (default 60 s of target).
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import time
from pathlib import Path

from drivefiles import TimeHistory
from rig_models import (
    ACCELERATION_CHANNELS,
    CONTROL_CHANNELS,
    RigModel,
    load_model,
    scale_parameters,
)
from rigdrive.fieldpath import ProfileSettings, profile_from_session, profile_from_target
from rigdrive.iteration import DriveIteration, IterationSettings
from rigdrive.retarget import retarget
from rigdrive.rigs import FieldSimulator, SimulatedRig
from rigdrive.session import Session
from rigdrive.tracks import Road, merry_go_round_road

SPEED = 7.5 / 3.6
TRUTH = {"mass": 1.15, "inertia": 1.12, "tyre_stiffness": 0.85, "tyre_damping": 1.2,
         "actuator_frequency": 0.85}
RIG_RUNS = 3


def longer_smaller(model: RigModel) -> RigModel:
    """Tractor B: wheelbase +0.25 m (front +0.15, rear -0.10), radii -0.04 m, tyres -5 %."""
    wheels = {}
    for name, wheel in model.wheels.items():
        dx = 0.15 if name.startswith("F") else -0.10
        x, y, z = wheel.position
        wheels[name] = dataclasses.replace(wheel, position=(x + dx, y, z),
                                           radius=(wheel.radius or 0.0) - 0.04,
                                           stiffness=0.95 * wheel.stiffness)
    px, py, pz = model.front_axle.pivot
    ixx, iyy, izz = model.chassis.inertia
    return dataclasses.replace(
        model, name="tractor B: longer wheelbase, smaller tyres", wheels=wheels,
        front_axle=dataclasses.replace(model.front_axle, pivot=(px + 0.15, py, pz)),
        chassis=dataclasses.replace(model.chassis, mass=model.chassis.mass + 200.0,
                                    inertia=(ixx + 50.0, iyy + 900.0, izz + 900.0)))


def accelerations(history: TimeHistory) -> TimeHistory:
    return history.select(ACCELERATION_CHANNELS)


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    n = round(seconds * 1024)
    a_file = load_model("mid_size_tractor")
    b_file = longer_smaller(a_file)
    a_truth = scale_parameters(a_file, name="A truth", **TRUTH)
    b_truth = scale_parameters(b_file, name="B truth", **TRUTH)
    road = merry_go_round_road(seconds * SPEED + 10.0, obstacle_height=0.06,
                               obstacle_length=1.0)
    start = time.perf_counter()
    target = accelerations(FieldSimulator(a_truth, seed=1).run(road, SPEED, n))
    field_seconds = time.perf_counter() - start
    b_run = FieldSimulator(b_truth, seed=2).run(road, SPEED, n)
    judge = DriveIteration(b_file, accelerations(b_run), IterationSettings())
    b_rig = SimulatedRig(b_truth, seed=5)

    def error(drive: TimeHistory, against: DriveIteration = judge) -> float:
        metrics = against.metrics(b_rig.play(drive))
        return max(metrics[c].rms_error for c in CONTROL_CHANNELS)

    # What the floor would be if the field held B as its rig does (with the rig's bars).
    barred_run = FieldSimulator(b_truth, seed=2, rig_bars=True).run(road, SPEED, n)
    barred_field = DriveIteration(b_file, accelerations(barred_run), IterationSettings())

    print(f"retargeting on a {seconds:g} s merry-go-round at 7.5 km/h; errors are the max "
          "control-channel RMS error on B's truth rig against B's field run")
    print(f"  field simulator: {seconds / field_seconds:.0f}x real time")
    with tempfile.TemporaryDirectory() as folder:
        session_folder = Path(folder) / "session"
        session = Session.create(session_folder, a_file, target,
                                 IterationSettings(max_iterations=8))
        session.run(SimulatedRig(a_truth, seed=3))
        print(f"  A's session on A's truth rig: {session.verdict}")
        replay = error(session.drive(session.best_iteration or 0))
        roads: list[tuple[str, Road, float]] = []
        start = time.perf_counter()
        identified = profile_from_session(session_folder, a_file, SPEED)
        roads.append(("session pans", identified.road, identified.max_rms_error))
        profile_seconds = time.perf_counter() - start
    for label, model, iterations in (("open loop, A's file", a_file, 1),
                                     ("open loop, A's file, 5 virtual it.", a_file, 5),
                                     ("open loop, A's exact model, 5 virtual it.", a_truth, 5)):
        result = profile_from_target(target, model, SPEED,
                                     ProfileSettings(max_iterations=iterations))
        roads.append((label, result.road, result.max_rms_error))
    rows: list[tuple[str, float, float | None]] = [("A's best drive replayed on B", replay,
                                                    None)]
    start = time.perf_counter()
    floor = error(retarget(road, b_file, SPEED, n_samples=n).drive)
    retarget_seconds = time.perf_counter() - start
    rows.append(("B's true road, actuator inverse (floor)", floor, None))
    barred = error(retarget(road, b_file, SPEED, n_samples=n).drive, barred_field)
    print(f"  the floor against a field that held B as its rig does (with its bars): "
          f"{barred:.1%}")
    rows.append((f"B's true road, + {RIG_RUNS} virtual rig runs",
                 error(retarget(road, b_file, SPEED, n_samples=n, rig_runs=RIG_RUNS).drive),
                 None))
    for label, identified_road, fit in roads:
        for runs in (0, RIG_RUNS):
            drive = retarget(identified_road, b_file, SPEED, n_samples=n, rig_runs=runs).drive
            suffix = f", + {runs} rig runs" if runs else ""
            rows.append((f"road from {label}{suffix}", error(drive), fit))
    print(f"  {'drive for B':62s} {'RMS error':>9s} {'x floor':>8s} {'replay /':>8s} "
          f"{'road fit':>8s}")
    for label, value, row_fit in rows:
        fit_text = f"{row_fit:8.1%}" if row_fit is not None else ""
        print(f"  {label:62s} {value:9.1%} {value / floor:8.2f} {replay / value:8.1f} "
              f"{fit_text}")
    print("  (road fit: the identifying model rolling over the road against its source)")
    print(f"  profile from the session: {profile_seconds:.1f} s; retarget with the field "
          f"prediction: {retarget_seconds:.1f} s, for {seconds:g} s of drive")


if __name__ == "__main__":
    main()
