"""Synthetic field tracks: the pan motion a tractor's wheels would see, for demos and tests.

The merry-go-round of Fuchs et al. 2025 (section 3.1): a circuit driven at constant speed,
with obstacles that the left and right wheels meet at different places, over a rough
background (ISO 8608 spectrum, waviness 2). The rear wheels meet what the front wheels met one
wheelbase later. The tyre's contact patch smooths what is shorter than it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy import signal

from drivefiles import TimeHistory
from rig_models import WHEELS, RigModel
from rigdrive.errors import InputError
from rigdrive.inverse import DRIVE_CHANNELS, cosine_taper

FloatArray = npt.NDArray[np.float64]


def merry_go_round_profile(length: float, *, obstacle_height: float = 0.08,
                           obstacle_length: float = 0.5, obstacle_spacing: float = 9.0,
                           roughness: float = 16e-6, spatial_step: float = 0.01,
                           seed: int = 0) -> tuple[FloatArray, FloatArray]:
    """Left and right track profiles of a merry-go-round circuit.

    Parameters
    ----------
    length
        Track length in m.
    obstacle_height, obstacle_length
        Half-cosine obstacles (m); heights vary by +-25 %.
    obstacle_spacing
        Mean distance between obstacles on one side (m); the other side is offset by half.
    roughness
        ISO 8608 ``Gd(n0)`` in m^3 at 0.1 cycles/m (16e-6 is class A/B: a worn field road).
    spatial_step
        Profile resolution in m.
    seed
        Random seed (roughness, obstacle heights and positions).

    Returns
    -------
    x, profiles
        Positions (n,) and the left and right profiles (2, n), in m.
    """
    rng = np.random.default_rng(seed)
    n = int(length / spatial_step)
    x: FloatArray = np.arange(n, dtype=np.float64) * spatial_step
    # Roughness: ISO 8608 displacement PSD Gd(n) = Gd(n0) (n / n0)^-2, drawn in frequency.
    wavenumber = np.fft.rfftfreq(n, spatial_step)
    density = np.zeros_like(wavenumber)
    band = (wavenumber > 0.01) & (wavenumber < 10.0)
    density[band] = roughness * (wavenumber[band] / 0.1) ** -2
    amplitude = np.sqrt(density * n / (2 * spatial_step))
    phases = np.exp(2j * np.pi * rng.random((2, wavenumber.size)))
    profiles = np.fft.irfft(amplitude * phases, n, axis=-1)
    for side in range(2):
        offset = obstacle_spacing * (0.25 + 0.5 * side)
        positions = np.arange(offset, length - obstacle_length, obstacle_spacing)
        positions += rng.uniform(-0.2, 0.2, positions.size) * obstacle_spacing
        for start in positions:
            height = obstacle_height * rng.uniform(0.75, 1.25)
            inside = (x >= start) & (x < start + obstacle_length)
            phase = (x[inside] - start) / obstacle_length
            profiles[side, inside] += height * 0.5 * (1 - np.cos(2 * np.pi * phase))
    return x, profiles


def track_drive(model: RigModel, duration: float, *, speed: float = 7.5 / 3.6,
                contact_length: float = 0.25, band: tuple[float, float] = (0.5, 50.0),
                seed: int = 0, **profile_options: float) -> TimeHistory:
    """Pan commands that reproduce driving over a merry-go-round track.

    Each wheel sees its side's profile at its own longitudinal position (the rear ones a
    wheelbase later), smoothed over the tyre's contact length, band-limited and faded in
    and out like any drive.

    Raises
    ------
    InputError
        If the duration is not positive or the speed is not positive.
    """
    if duration <= 0 or speed <= 0:
        raise InputError(f"duration and speed must be positive, got {duration:g} s, {speed:g} m/s")
    fs = model.rig.sample_rate
    wheelbase = max(w.position[0] for w in model.wheels.values()) - min(
        w.position[0] for w in model.wheels.values())
    step = 0.01
    x, profiles = merry_go_round_profile(duration * speed + wheelbase + 1.0,
                                         spatial_step=step, seed=seed, **profile_options)
    window = max(1, round(contact_length / step))
    profiles = signal.convolve(profiles, np.ones((1, window)) / window, mode="same")
    t = np.arange(int(duration * fs)) / fs
    front_x = max(w.position[0] for w in model.wheels.values())
    drive = np.empty((len(WHEELS), t.size))
    for row, name in enumerate(WHEELS):
        side = 0 if name.endswith("L") else 1
        travelled = speed * t + wheelbase - (front_x - model.wheels[name].position[0])
        drive[row] = np.interp(travelled, x, profiles[side])
    sos = signal.butter(4, band, btype="bandpass", fs=fs, output="sos")
    drive = signal.sosfiltfilt(sos, drive - drive.mean(axis=-1, keepdims=True), axis=-1)
    drive *= cosine_taper(t.size, fs, 2.0)
    return TimeHistory(drive, fs, DRIVE_CHANNELS, ("m",) * len(WHEELS),
                       {"kind": "track drive", "speed": speed, "seed": seed})
