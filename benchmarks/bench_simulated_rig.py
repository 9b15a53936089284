"""Speed and memory of the simulated rig on ten minutes of random drive at 1024 Hz.

Prints the real-time factor (median of three runs after a warm-up that compiles the kernel),
the peak memory of one ``play``, and, as the in-run baseline, the time of the linear model's
prediction of the same drive in the frequency domain (pure numpy, vectorised).

Run: ``.venv/bin/python benchmarks/bench_simulated_rig.py``
"""

from __future__ import annotations

import resource
import time
import tracemalloc

import numpy as np
from _timing import REPEATS, median_wall_and_cpu
from scipy import signal

from drivefiles import TimeHistory
from rig_models import DRIVE_CHANNELS, drive_frequency_response, load_model
from rigdrive.rigs import SimulatedRig

DURATION = 600.0  # s


def random_drive(fs: float, duration: float, rms: float = 5e-3) -> TimeHistory:
    """Band-limited (0.5-40 Hz) random drive on the four actuators."""
    rng = np.random.default_rng(1)
    sos = signal.butter(4, (0.5, 40.0), btype="bandpass", fs=fs, output="sos")
    values = signal.sosfilt(sos, rng.standard_normal((4, int(duration * fs))), axis=-1)
    values *= rms / np.sqrt(np.mean(values**2))
    return TimeHistory(values, fs, DRIVE_CHANNELS, ("m",) * 4)


def linear_prediction(drive: TimeHistory) -> np.ndarray:
    """The baseline: hub accelerations of the linear model, rfft -> FRF -> irfft."""
    model = load_model("mid_size_tractor")
    n = drive.n_samples
    frequencies = np.fft.rfftfreq(n, 1.0 / drive.fs)
    response = drive_frequency_response(model, frequencies, "zy")
    spectrum = np.einsum("fij,jf->if", response, np.fft.rfft(drive.values, axis=-1))
    return np.fft.irfft(spectrum, n, axis=-1)


def main() -> None:
    model = load_model("mid_size_tractor")
    drive = random_drive(model.rig.sample_rate, DURATION)

    start = time.perf_counter()
    rig = SimulatedRig(model)
    rig.play(TimeHistory(drive.values[:, :1024], drive.fs, drive.names))
    warm_up = time.perf_counter() - start

    tracemalloc.start()
    response = rig.play(drive)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    simulated, simulated_cpu = median_wall_and_cpu(lambda: rig.play(drive))
    max_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux
    baseline, _baseline_cpu = median_wall_and_cpu(lambda: linear_prediction(drive))

    samples = drive.n_samples
    print(f"simulated rig, {DURATION / 60:g} min at {drive.fs:g} Hz ({samples} samples, "
          f"{model.simulation.substeps} substeps)")
    print(f"  warm-up (compile or load cache): {warm_up:.2f} s")
    print(f"  play, median of {REPEATS}:            {simulated:.3f} s")
    print(f"  real-time factor:                {DURATION / simulated:.0f}x "
          f"(by CPU time {DURATION / simulated_cpu:.0f}x; goal 450x)")
    print(f"  per controller sample:           {1e9 * simulated / samples:.0f} ns")
    print(f"  peak traced memory of one play:  {peak / 2**20:.0f} MiB "
          f"(response alone {response.values.nbytes / 2**20:.0f} MiB)")
    print(f"  max resident set, before baseline:{max_rss:.0f} MiB")
    print(f"  lift-off fraction:               {response.meta['lift_off_fraction']}")
    print(f"baseline, linear prediction in the frequency domain (numpy): {baseline:.3f} s")
    print(f"  simulated rig / linear prediction: {simulated / baseline:.1f}x the time")


if __name__ == "__main__":
    main()
