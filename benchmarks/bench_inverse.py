"""Speed and memory of the time-domain inversion: one hour of four channels at 1024 Hz.

Baseline in the same run: a frame-wise FFT inversion of the same signal, overlap-add through
the inverted frequency response of the same model (frames of 16 s; scipy.fft on every core,
the 4 x 4 inverse applied in place, 0.5 s where numpy's FFTs and an einsum took 0.9 s).

Prints the median wall time of three runs of each (after a warm-up, which also loads the
compiled kernels), the CPU time of the same runs (the machine may be shared: CPU time is what
the work costs), their ratios, and the peak traced memory of one run of each. Then the limit
checks on ten minutes of drive, against the same computation in numpy (the usage arrays,
then argmax and count), and the cut-back step against the same passes with
np.convolve for the smoothing. Last, ``rigdrive invert`` of an hour of 8 channels as an RPC III
file, the whole process, against the process start-up (``rigdrive --version``) and a process
that only imports the libraries it loads, and the process's peak resident memory.

Run: ``.venv/bin/python benchmarks/bench_inverse.py [hours]``
"""

from __future__ import annotations

import sys
import tracemalloc
from collections.abc import Callable

import numpy as np
from _timing import (
    INVERT_LIBRARIES,
    REPEATS,
    median_wall_and_cpu,
    peak_resident_mib,
    process_seconds,
    start_up_seconds,
)
from scipy import fft, signal

from drivefiles import TimeHistory
from rig_models import (
    CONTROL_CHANNELS,
    DRIVE_CHANNELS,
    RigModel,
    drive_frequency_response,
    load_model,
)
from rigdrive.inverse import (
    Inverter,
    check_limits,
    limit_usage,
    step_within_limits,
)

OVER = 0.02  # share of the samples over the margin in the limit checks


def target_accelerations(fs: float, duration: float) -> np.ndarray:
    """Four channels of band-limited random hub acceleration, 3 m/s^2 rms."""
    rng = np.random.default_rng(7)
    sos = signal.butter(4, [0.5, 50.0], btype="bandpass", fs=fs, output="sos")
    values = signal.sosfilt(sos, rng.standard_normal((4, int(duration * fs))), axis=-1)
    scaled: np.ndarray = 3.0 * values / values.std(axis=-1, keepdims=True)
    return scaled


class FrameFftInverse:
    """Overlap-add through ``G(f)^-1`` of the model: the frame-wise frequency-domain method."""

    def __init__(self, model: RigModel, fs: float, frame: int = 1 << 14) -> None:
        self.frame = frame
        f = np.fft.rfftfreq(2 * frame, 1.0 / fs)
        response = drive_frequency_response(model, np.maximum(f, 1e-3))
        inside = (f >= 0.5) & (f <= 50.0)
        inverse = np.zeros_like(response)
        inverse[inside] = np.linalg.inv(response[inside])
        # Make the non-causal inverse causal with half a frame of delay, undone at the end.
        shift = np.exp(-2j * np.pi * f * (frame / 2) / fs)
        self.inverse = np.ascontiguousarray((inverse * shift[:, None, None]).transpose(1, 2, 0))

    def __call__(self, accelerations: np.ndarray) -> np.ndarray:
        n = accelerations.shape[1]
        frame = self.frame
        n_frames = -(-n // frame)
        padded = np.zeros((4, n_frames * frame))
        padded[:, :n] = accelerations
        spectra = fft.rfft(padded.reshape(4, n_frames, frame), 2 * frame, axis=-1,
                           workers=-1)  # (4, frames, f)
        products = np.empty_like(spectra)
        term = np.empty_like(spectra[0])
        for i in range(4):  # products[i] = sum_j inverse[i, j] spectra[j], no temporaries
            np.multiply(self.inverse[i, 0], spectra[0], out=products[i])
            for j in range(1, 4):
                products[i] += np.multiply(self.inverse[i, j], spectra[j], out=term)
        drives = fft.irfft(products, 2 * frame, axis=-1, workers=-1)
        out = np.zeros((4, (n_frames + 1) * frame))
        out[:, : n_frames * frame] += drives[:, :, :frame].reshape(4, -1)
        out[:, frame:] += drives[:, :, frame:].reshape(4, -1)
        delay = frame // 2
        return out[:, delay:delay + n]


def timed(function: Callable[[], object]) -> tuple[float, float, float]:
    """Median wall and CPU time of REPEATS calls and the peak traced memory of one, in s, s and
    MiB."""
    function()
    wall, cpu = median_wall_and_cpu(function)
    tracemalloc.start()
    function()
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return wall, cpu, peak


def numpy_check_limits(drive: TimeHistory, model: RigModel) -> list[tuple[str, str, int, int]]:
    """The baseline for check_limits: the usage arrays, then each row's worst sample and
    count over one, in numpy."""
    found = []
    for quantity, usage in limit_usage(drive, model).items():
        over = usage > 1.0
        for row in np.nonzero(over.any(axis=-1))[0]:
            found.append((drive.names[row], quantity, int(np.argmax(usage[row])),
                          int(over[row].sum())))
    return found


def numpy_step_within_limits(base: TimeHistory, step: np.ndarray, model: RigModel,
                             window: float = 0.5,
                             passes: int = 12, margin: float = 0.97) -> TimeHistory:
    """The baseline for step_within_limits: the same cut-back with the usage arrays and a
    cosine bump by np.convolve, per pass."""
    alpha = np.ones_like(step)
    half = max(1, round(window * base.fs / 2))
    bump = np.hanning(2 * half + 1)
    drive = base.with_values(base.values + step)
    for attempt in range(passes):
        over = np.zeros(step.shape, dtype=bool)
        for usage in limit_usage(drive, model).values():
            over |= usage > margin
        if not over.any():
            break
        cut = np.clip(np.vstack([np.convolve(row, bump, mode="same") for row in over]), 0, 1)
        alpha *= 1.0 - (1.0 if attempt == passes - 1 else 0.5) * cut
        drive = base.with_values(base.values + alpha * step)
    return drive


def main() -> None:
    hours = float(sys.argv[1]) if len(sys.argv) > 1 else 1.0
    model = load_model("mid_size_tractor")
    fs = model.rig.sample_rate
    accelerations = target_accelerations(fs, 3600.0 * hours)
    inverter = Inverter(model)
    baseline = FrameFftInverse(model, fs)
    flights = inverter.flights(accelerations)
    print(f"inversion of {hours:g} h x 4 channels at {fs:g} Hz "
          f"({accelerations.shape[1]} samples, wheels in flight "
          f"{100 * flights.mean():.3f} % of the time), median of {REPEATS}, "
          f"{inverter.workers} workers")
    ours, ours_cpu, ours_memory = timed(lambda: inverter.inverse(accelerations))
    linear, linear_cpu, linear_memory = timed(
        lambda: inverter.inverse(accelerations, unilateral=False))
    fft, fft_cpu, fft_memory = timed(lambda: baseline(accelerations))
    print(f"  rigdrive inverse (flight-aware)  : {ours:7.3f} s  CPU {ours_cpu:6.3f} s   "
          f"peak {ours_memory:7.1f} MiB (input itself {accelerations.nbytes / 2**20:.0f} MiB; "
          "the pans' sparse maps around flights are not traced)")
    print(f"  rigdrive inverse (linear, paper) : {linear:7.3f} s  CPU {linear_cpu:6.3f} s   "
          f"peak {linear_memory:7.1f} MiB")
    print(f"  frame-wise FFT inverse (linear)  : {fft:7.3f} s  CPU {fft_cpu:6.3f} s   "
          f"peak {fft_memory:7.1f} MiB")
    print(f"  FFT / rigdrive, wall (CPU)       : linear {fft / linear:5.2f}x "
          f"({fft_cpu / linear_cpu:.2f}x), flight-aware {fft / ours:5.2f}x "
          f"({fft_cpu / ours_cpu:.2f}x)")
    print(f"  real-time factor (flight-aware)  : {3600.0 * hours / ours:7.0f}x")

    n = min(int(600 * fs), accelerations.shape[1])
    minutes = n / fs / 60
    target = TimeHistory(accelerations[:, :n], fs, CONTROL_CHANNELS, ("m/s^2",) * 4)
    drive = inverter.invert(target).drive
    # Scaled so that a few per cent of the samples ask more acceleration than the margin.
    scale = 0.97 / np.quantile(limit_usage(drive, model)["acceleration"], 1 - OVER)
    big = drive.with_values(scale * drive.values)
    ours_check = timed(lambda: check_limits(big, model))
    numpy_check = timed(lambda: numpy_check_limits(big, model))
    zero = TimeHistory(np.zeros((4, n)), fs, DRIVE_CHANNELS, ("m",) * 4)
    ours_step = timed(lambda: step_within_limits(zero, big.values, model))
    numpy_step = timed(lambda: numpy_step_within_limits(zero, big.values, model))
    share = 100 * np.mean(limit_usage(big, model)["acceleration"] > 0.97)
    print(f"limits of a {minutes:g} min drive "
          f"({share:.1f} % of samples over the acceleration margin), median of {REPEATS}")
    print(f"  check_limits                     : {ours_check[0]:7.3f} s   in numpy "
          f"{numpy_check[0]:7.3f} s   ({numpy_check[0] / ours_check[0]:.1f}x)")
    print(f"  step_within_limits (all passes)  : {ours_step[0]:7.3f} s   in numpy "
          f"{numpy_step[0]:7.3f} s   ({numpy_step[0] / ours_step[0]:.1f}x)")

    cli_invert(hours)


def cli_invert(hours: float) -> None:
    """``rigdrive invert`` of the demo's target as an RPC III file of 8 channels, the whole
    process, against the process start-up and the imports of the libraries it loads."""
    import tempfile
    from pathlib import Path

    import drivefiles
    from rigdrive.demo import make_target

    target, _ = make_target(load_model("mid_size_tractor"), 3600.0 * hours)
    rigdrive = str(Path(sys.executable).with_name("rigdrive"))
    with tempfile.TemporaryDirectory() as folder:
        source = Path(folder) / "hour.rsp"
        drivefiles.write(target, source)
        size = source.stat().st_size / 2**20
        command = [rigdrive, "invert", str(source), "--model", "mid_size_tractor", "-o",
                   str(Path(folder) / "drive.drv")]
        whole = process_seconds(command)
        resident = peak_resident_mib(command)
    startup, libraries = start_up_seconds(INVERT_LIBRARIES)
    print(f"`rigdrive invert` of {hours:g} h x {target.n_channels} channels (RPC III, "
          f"{size:.0f} MiB), median of "
          f"{REPEATS}: {whole:.2f} s, peak resident memory {resident:.0f} MiB")
    print(f"  baselines: `rigdrive --version` {startup:.2f} s; importing the libraries it loads "
          f"{libraries:.2f} s; so {whole - startup:.2f} s after start-up, "
          f"{whole - libraries:.2f} s after the imports")


if __name__ == "__main__":
    main()
