"""Speed and memory of the time-domain inversion: one hour of four channels at 1024 Hz.

Baseline in the same run: a frame-wise FFT inversion of the same signal, overlap-add through
the inverted frequency response of the same model (frames of 16 s, batched numpy FFTs).

Prints the median of three runs of each (after a warm-up), their ratio, and the peak traced
memory of one run of each.

Run: ``.venv/bin/python benchmarks/bench_inverse.py [hours]``
"""

from __future__ import annotations

import statistics
import sys
import time
import tracemalloc
from collections.abc import Callable

import numpy as np
from scipy import signal

from rig_models import drive_frequency_response, load_model
from rigdrive.inverse import Inverter

RUNS = 3


def target_accelerations(fs: float, duration: float) -> np.ndarray:
    """Four channels of band-limited random hub acceleration, 3 m/s^2 rms."""
    rng = np.random.default_rng(7)
    sos = signal.butter(4, [0.5, 50.0], btype="bandpass", fs=fs, output="sos")
    values = signal.sosfilt(sos, rng.standard_normal((4, int(duration * fs))), axis=-1)
    return 3.0 * values / values.std(axis=-1, keepdims=True)


class FrameFftInverse:
    """Overlap-add through ``G(f)^-1`` of the model: the frame-wise frequency-domain method."""

    def __init__(self, model, fs: float, frame: int = 1 << 14) -> None:
        self.frame = frame
        f = np.fft.rfftfreq(2 * frame, 1.0 / fs)
        response = drive_frequency_response(model, np.maximum(f, 1e-3))
        inside = (f >= 0.5) & (f <= 50.0)
        inverse = np.zeros_like(response)
        inverse[inside] = np.linalg.inv(response[inside])
        # Make the non-causal inverse causal with half a frame of delay, undone at the end.
        shift = np.exp(-2j * np.pi * f * (frame / 2) / fs)
        self.inverse = inverse * shift[:, None, None]

    def __call__(self, accelerations: np.ndarray) -> np.ndarray:
        n = accelerations.shape[1]
        frame = self.frame
        n_frames = -(-n // frame)
        padded = np.zeros((4, n_frames * frame))
        padded[:, :n] = accelerations
        frames = padded.reshape(4, n_frames, frame)
        spectra = np.fft.rfft(frames, 2 * frame, axis=-1)  # (4, frames, f)
        drives = np.fft.irfft(np.einsum("fij,jkf->ikf", self.inverse, spectra), 2 * frame,
                              axis=-1)
        out = np.zeros((4, (n_frames + 1) * frame))
        out[:, : n_frames * frame] += drives[:, :, :frame].reshape(4, -1)
        out[:, frame:] += drives[:, :, frame:].reshape(4, -1)
        delay = frame // 2
        return out[:, delay:delay + n]


def timed(function: Callable[[], object]) -> tuple[float, float]:
    """Median wall time of RUNS calls and the peak traced memory of one, in s and MiB."""
    function()
    times = []
    for _ in range(RUNS):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    tracemalloc.start()
    function()
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return statistics.median(times), peak


def main() -> None:
    hours = float(sys.argv[1]) if len(sys.argv) > 1 else 1.0
    model = load_model("mid_size_tractor")
    fs = model.rig.sample_rate
    accelerations = target_accelerations(fs, 3600.0 * hours)
    inverter = Inverter(model)
    baseline = FrameFftInverse(model, fs)
    print(f"inversion of {hours:g} h x 4 channels at {fs:g} Hz "
          f"({accelerations.shape[1]} samples), median of {RUNS}")
    ours, ours_memory = timed(lambda: inverter.inverse(accelerations))
    linear, linear_memory = timed(lambda: inverter.inverse(accelerations, unilateral=False))
    fft, fft_memory = timed(lambda: baseline(accelerations))
    print(f"  rigdrive inverse (flight-aware)  : {ours:7.3f} s   peak {ours_memory:7.1f} MiB "
          f"(input itself {accelerations.nbytes / 2**20:.0f} MiB)")
    print(f"  rigdrive inverse (linear, paper) : {linear:7.3f} s   peak {linear_memory:7.1f} MiB")
    print(f"  frame-wise FFT inverse (linear)  : {fft:7.3f} s   peak {fft_memory:7.1f} MiB")
    print(f"  time ratio rigdrive linear / FFT : {linear / fft:7.2f}")
    print(f"  real-time factor (flight-aware)  : {3600.0 * hours / ours:7.0f}x")


if __name__ == "__main__":
    main()
