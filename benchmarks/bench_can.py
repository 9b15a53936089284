"""Ten minutes of drive at 1024 Hz streamed to the simulated rig node over the virtual bus.

Prints underruns, frames per second of CPU time, CPU time per second of drive, for classic CAN
and CAN FD, and the ratio against the baseline: the same drive played offline on SimulatedRig.
Run: ``.venv/bin/python benchmarks/bench_can.py [minutes]``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from drivefiles import TimeHistory
from rig_models import DRIVE_CHANNELS, load_model
from rigdrive.can import CLASSIC, FD, POSITION_SCALE, CanRig, bus_load
from rigdrive.rigs import SimulatedRig


def main() -> None:
    minutes = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    model = load_model(Path(__file__).resolve().parents[1] / "rig_models" / "mid_size_tractor.toml")
    fs = model.rig.sample_rate
    n = int(minutes * 60 * fs)
    rng = np.random.default_rng(0)
    t = np.arange(n) / fs
    taper = np.minimum(1.0, np.minimum(t, t[-1] - t) / 2.0)
    values = np.stack([0.01 * np.sin(2 * np.pi * (1.3 + k) * t) + 0.002 * np.sin(
        2 * np.pi * rng.uniform(5, 15) * t) for k in range(4)]) * taper
    values = np.round(values / POSITION_SCALE) * POSITION_SCALE
    drive = TimeHistory(values, fs, DRIVE_CHANNELS)
    SimulatedRig(model, seed=0)  # compile the kernel outside the timings

    start = time.process_time()
    offline = SimulatedRig(model, seed=0).play(drive)
    baseline = time.process_time() - start
    print(f"drive: {minutes:g} min at {fs:g} Hz ({n} samples)")
    print(f"baseline SimulatedRig.play: {baseline:.2f} s CPU")
    for name, fd, profile in (("classic", False, CLASSIC), ("fd", True, FD)):
        load = bus_load(profile, fs, bitrate=1e6, data_bitrate=2e6 if fd else None)
        rig = CanRig(model, interface="virtual", channel=f"bench-{name}", fd=fd, seed=0)
        start = time.process_time()
        response = rig.play(drive)
        cpu = time.process_time() - start
        result = rig.last_result
        assert result is not None
        rig_frames = n * (len(profile.feedback_messages) + 2 / profile.status_divider)
        frames = result.frames_sent + rig_frames
        error = np.abs(response.values - offline.values).max(axis=1)
        print(f"{name:8s} underruns {result.underruns}, aborted {result.aborted}, "
              f"host frames {result.frames_sent}, all frames {frames:.0f}, "
              f"{frames / cpu:,.0f} frames/s CPU, {cpu / (n / fs) * 1e3:.1f} ms CPU per s of drive "
              f"({cpu:.1f} s, {cpu / baseline:.1f} x baseline), worst lateness "
              f"{result.worst_lateness * 1e3:.1f} ms, min buffer {result.min_buffer_fill}, "
              f"bus load {100 * load.playing:.1f} % (idle {100 * load.idle:.1f} %), "
              f"max |CAN - offline| acc {error[:8].max():.4f} m/s^2, pan {error[8:].max():.2e} m")


if __name__ == "__main__":
    main()
