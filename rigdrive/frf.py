"""Frequency responses measured on the rig, their inverses, and the drives that measure them.

Two estimators of the rig's drive-to-acceleration frequency response ``H`` (``n_f, 4, 4``):

- :class:`CrossSpectra` -- Welch's H1, ``S_rd S_dd^-1`` from Hann segments with 50 % overlap:
  the textbook estimate of the classic drive iteration (RPC) from an identification run of
  uncorrelated pink noise. Applied as a bank of zero-phase FIR filters by overlap-add
  (:class:`FirFilterBank`), as RPC does.
- :class:`LocalFrf` -- a local least-squares fit on whole-record DFTs (Pintelon and Schoukens'
  local polynomial method without its transient term): around each frequency ``H`` is a
  quadratic in frequency over a window of fixed width, fitted to every drive/response pair of
  the iteration (records of any length). Welch segments cut the long transients of lightly
  damped modes, which biases H1 for the deterministic, non-stationary drives of a field
  target; whole records that start and end at rest do not, so the iteration's own pairs can
  be pooled with the identification run.
  The fit's residual gives the multiple coherence per output, the model file's response its
  prior where the data says little.

:func:`tikhonov_inverse` inverts per frequency; :class:`FrequencyFilter` applies a MIMO
frequency response to whole signals in one FFT (no frames, no per-sample loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import fft

from rig_models import RigModel, drive_frequency_response
from rigdrive.errors import InputError

__all__ = [
    "IDENTIFICATION_LIMIT_SHARE", "CrossSpectra", "FirFilterBank", "FrequencyFilter", "LocalFrf",
    "band_weight", "identification_noise", "pink_noise_drive", "tikhonov_inverse",
]

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

#: Welch segment length (s) of the textbook estimate: 0.125 Hz resolution.
SEGMENT_SECONDS = 8.0
#: Tikhonov term of the textbook inverse, relative to the largest singular value squared.
TIKHONOV = 1e-3
#: Half width (bins of the record a fit is made for) and polynomial order of the local fit.
LOCAL_HALF_WIDTH = 12
LOCAL_ORDER = 2
#: Relative standard deviation of the model file's response as the local fit's prior: the file
#: is taken as right to within its own size (it is often 50-100 % off near a resonance).
PRIOR_RELATIVE_SIGMA = 1.0


def _next_fft_length(n: int) -> int:
    return int(2 ** np.ceil(np.log2(max(n, 2))))


def band_weight(frequencies: FloatArray, band: tuple[float, float],
                roll_off: float) -> FloatArray:
    """1 inside ``band``, falling to 0 by half-cosines over ``low / (1 + roll_off) .. low`` and
    ``high .. high (1 + roll_off)``.

    Parameters
    ----------
    frequencies
        Hz.
    band
        ``(low, high)`` Hz.
    roll_off
        Relative width of the edges (0: sharp).
    """
    f = np.asarray(frequencies, dtype=np.float64)
    low, high = band
    weight = ((f >= low) & (f <= high)).astype(np.float64)
    if roll_off > 0:
        below, above = low / (1.0 + roll_off), high * (1.0 + roll_off)
        lower = (f > below) & (f < low)
        upper = (f > high) & (f < above)
        weight[lower] = 0.5 - 0.5 * np.cos(np.pi * (f[lower] - below) / (low - below))
        weight[upper] = 0.5 + 0.5 * np.cos(np.pi * (f[upper] - high) / (above - high))
    return weight


def pink_noise_drive(n_samples: int, fs: float, rms: float, band: tuple[float, float],
                     seed: int = 0) -> FloatArray:
    """Four independent pink (1/f) noise drives, band-limited, tapered, of a given rms (m).

    Parameters
    ----------
    n_samples, fs
        Length and sample rate.
    rms
        RMS of each drive (m).
    band
        Frequencies (Hz) the noise covers.
    seed
        Random seed.
    """
    from rigdrive.inverse import cosine_taper

    rng = np.random.default_rng(seed)
    n_fft = _next_fft_length(n_samples)
    f = np.fft.rfftfreq(n_fft, 1.0 / fs)
    shape = np.zeros_like(f)
    inside = (f >= band[0]) & (f <= band[1])
    shape[inside] = 1.0 / np.sqrt(f[inside])
    spectrum = (rng.standard_normal((4, f.size)) + 1j * rng.standard_normal((4, f.size))) * shape
    noise = np.fft.irfft(spectrum, n_fft, axis=-1)[:, :n_samples]
    noise *= cosine_taper(n_samples, fs, 1.0)
    scaled: FloatArray = noise * (rms / noise.std(axis=-1, keepdims=True))
    return scaled


#: Identification noise: pink below this frequency (Hz), constant acceleration density above.
IDENTIFICATION_KNEE = 5.0
#: ... scaled so that the pans use at most this share of their velocity and acceleration limits
IDENTIFICATION_LIMIT_SHARE = 0.5
#: ... and at most this rms (m): the classic identification level.
IDENTIFICATION_RMS = 0.003


def identification_noise(n_samples: int, model: RigModel, band: tuple[float, float],
                         seed: int = 0) -> FloatArray:
    """Uncorrelated random drives that measure the rig's frequency response inside its limits.

    Pink up to :data:`IDENTIFICATION_KNEE` (displacement density ``1/f``), falling as ``f^-3``
    above it, so that the pan acceleration density grows only as ``f`` instead of ``f^3``
    (pink noise of the classic 3 mm puts 5x the acceleration limit into the top of the
    band); scaled to at most :data:`IDENTIFICATION_LIMIT_SHARE` of the pans' velocity and
    acceleration limits and :data:`IDENTIFICATION_RMS`, faded in and out.

    Parameters
    ----------
    n_samples
        Length at the rig's rate.
    model
        The rig (rate, limits and the position loop that turns drives into pan motion).
    band
        Frequencies (Hz) to excite.
    seed
        Random seed.
    """
    from drivefiles import TimeHistory
    from rig_models import DRIVE_CHANNELS
    from rigdrive.inverse import cosine_taper, limit_usage

    fs = model.rig.sample_rate
    rng = np.random.default_rng(seed)
    n_fft = _next_fft_length(n_samples)
    f = np.fft.rfftfreq(n_fft, 1.0 / fs)
    shape = np.zeros_like(f)
    inside = (f >= band[0]) & (f <= band[1])
    shape[inside] = 1.0 / np.sqrt(f[inside] * (1.0 + (f[inside] / IDENTIFICATION_KNEE) ** 2))
    spectrum = (rng.standard_normal((4, f.size)) + 1j * rng.standard_normal((4, f.size))) * shape
    noise = np.fft.irfft(spectrum, n_fft, axis=-1)[:, :n_samples]
    noise *= cosine_taper(n_samples, fs, 1.0)
    noise *= IDENTIFICATION_RMS / np.maximum(noise.std(axis=-1, keepdims=True), 1e-300)
    usage = limit_usage(TimeHistory(noise, fs, DRIVE_CHANNELS, ("m",) * 4), model)
    peak = max(float(usage["velocity"].max()), float(usage["acceleration"].max()))
    scaled: FloatArray = noise * min(1.0, IDENTIFICATION_LIMIT_SHARE / peak)
    return scaled


@dataclass(frozen=True)
class CrossSpectra:
    """Welch auto- and cross-spectra of drive/response pairs on one frequency grid.

    Sums, not means, over the segments.

    Attributes
    ----------
    frequencies
        ``(n_f,)`` Hz, the rfft grid of the segment length.
    drive
        ``S_dd = sum d d^H``, ``(n_f, n_in, n_in)``.
    cross
        ``S_rd = sum r d^H``, ``(n_f, n_out, n_in)``.
    segments
        How many segments were summed.
    """

    frequencies: FloatArray
    drive: ComplexArray
    cross: ComplexArray
    segments: int

    @classmethod
    def from_pair(cls, drive: FloatArray, response: FloatArray, fs: float,
                  segment_seconds: float = SEGMENT_SECONDS) -> CrossSpectra:
        """Spectra of one pair of ``(n_in, n)`` and ``(n_out, n)`` arrays.

        Parameters
        ----------
        drive, response
            The drive played and the response measured, sample by sample.
        fs
            Sample rate (Hz).
        segment_seconds
            Hann segment length (50 % overlap).

        Raises
        ------
        InputError
            If the two differ in length or are shorter than one segment.
        """
        drive = np.asarray(drive, dtype=np.float64)
        response = np.asarray(response, dtype=np.float64)
        n = drive.shape[-1]
        nperseg = round(segment_seconds * fs)
        if response.shape[-1] != n:
            raise InputError(f"drive has {n} samples, response {response.shape[-1]}")
        if n < nperseg:
            raise InputError(f"{n / fs:g} s of data are shorter than one {segment_seconds:g} s "
                             "segment of the frequency response estimate")
        from scipy import signal  # imported where used: it costs ~1 s a process

        starts = np.arange(0, n - nperseg + 1, nperseg // 2)
        window = signal.get_window("hann", nperseg)
        index = starts[:, None] + np.arange(nperseg)[None, :]
        d = np.fft.rfft(drive[:, index] * window, axis=-1)  # (n_in, n_seg, n_f)
        r = np.fft.rfft(response[:, index] * window, axis=-1)
        return cls(np.asarray(np.fft.rfftfreq(nperseg, 1.0 / fs), dtype=np.float64),
                   np.einsum("isf,jsf->fij", d, d.conj()),
                   np.einsum("isf,jsf->fij", r, d.conj()), int(starts.size))

    def h1(self) -> ComplexArray:
        """The H1 estimate ``S_rd S_dd^-1`` ``(n_f, n_out, n_in)``.

        Raises
        ------
        InputError
            If the drive spectrum is singular (drives not independent enough).
        """
        try:
            h = np.asarray(np.linalg.solve(self.drive.transpose(0, 2, 1),
                                           self.cross.transpose(0, 2, 1)).transpose(0, 2, 1),
                           dtype=np.complex128)
        except np.linalg.LinAlgError as exc:
            raise InputError("the drives are not independent: their cross-spectral matrix is "
                             "singular, no H1 estimate") from exc
        return h


class LocalFrf:
    """The rig's frequency response fitted locally on whole-record DFTs of every pair so far.

    Around each evaluation frequency ``f0``, ``R(f) = (H + H1 x + H2 x^2) D(f)`` with
    ``x = (f - f0) / W`` for every DFT bin of every pair within ``W`` of ``f0``; pairs may be of
    different lengths (an identification run and target-length drives), and are added one at a
    time (their normal equations summed), so a resumed iteration adds only its new pair.

    Parameters
    ----------
    fs
        Sample rate of every pair.
    band
        Frequencies (Hz) to estimate the response in (every ``W`` inside).
    model
        The model file's rig: its response is the prior where the pairs say little.
    half_width
        ``W``, Hz: :data:`LOCAL_HALF_WIDTH` bins of the record it is made for.
    """

    def __init__(self, fs: float, band: tuple[float, float], model: RigModel,
                 half_width: float) -> None:
        self.fs, self.half_width = float(fs), float(half_width)
        low = band[0]
        if not 1.5 * half_width <= low < band[1] < 0.5 * fs:
            raise InputError(f"records too short to measure the rig's frequency response in "
                             f"{band[0]:g}-{band[1]:g} Hz (a window of {half_width:g} Hz needs "
                             f"the band to start at {1.5 * half_width:g} Hz at least)")
        self.frequencies: FloatArray = np.arange(low, band[1] + 0.5 * half_width, half_width)
        size = 4 * (LOCAL_ORDER + 1)
        n_f = self.frequencies.size
        self.normal = np.zeros((n_f, size, size), dtype=np.complex128)
        self.right = np.zeros((n_f, size, 4), dtype=np.complex128)
        self.response_power = np.zeros((n_f, 4))
        self.bins_seen = np.zeros(n_f)
        self.pairs = 0
        self.prior: ComplexArray = drive_frequency_response(model, self.frequencies)

    @classmethod
    def for_record(cls, n_samples: int, fs: float, band: tuple[float, float],
                   model: RigModel) -> LocalFrf:
        """A fit whose window holds :data:`LOCAL_HALF_WIDTH` bins of a record of
        ``n_samples`` either side.

        Parameters
        ----------
        n_samples, fs
            The record.
        band, model
            As the constructor.
        """
        return cls(fs, band, model, LOCAL_HALF_WIDTH * fs / n_samples)

    def add(self, drive: FloatArray, response: FloatArray) -> None:
        """Add one pair.

        Parameters
        ----------
        drive
            The drive played (4, n).
        response
            Its control-channel response (4, n).

        Raises
        ------
        InputError
            If the shapes differ or the record is shorter than a window.
        """
        if drive.shape != response.shape or drive.shape[0] != 4:
            raise InputError(f"pairs of (4, n) arrays, got {drive.shape} and {response.shape}")
        n = drive.shape[1]
        df = self.fs / n
        reach = int(self.half_width / df)
        if reach < 1:
            raise InputError(f"a record of {n / self.fs:g} s is too short for a "
                             f"{self.half_width:g} Hz window")
        centre = np.rint(self.frequencies / df).astype(np.int64)
        index = centre[:, None] + np.arange(-reach, reach + 1)[None, :]
        x = (index * df - self.frequencies[:, None]) / self.half_width  # (n_f, 2r+1)
        basis = np.stack([x**p for p in range(LOCAL_ORDER + 1)])  # (P, n_f, 2r+1)
        d = fft.rfft(drive, axis=-1, workers=-1)[:, index]  # (4, n_f, 2r+1)
        r = fft.rfft(response, axis=-1, workers=-1)[:, index]
        phi = (d[:, None] * basis[None]).reshape(4 * basis.shape[0], *d.shape[1:])
        self.normal += np.einsum("akr,bkr->kab", phi.conj(), phi)
        self.right += np.einsum("akr,okr->kao", phi.conj(), r)
        self.response_power += (np.abs(r) ** 2).sum(axis=-1).T
        self.bins_seen += index.shape[1]
        self.pairs += 1

    def solve(self) -> tuple[ComplexArray, FloatArray]:
        """``(H, coherence)``: the response ``(n_f, 4, 4)`` at :attr:`frequencies` and each
        output's multiple coherence ``(n_f, 4)`` (the share of its power the fit explains).

        Raises
        ------
        InputError
            If no pair was added.
        """
        if self.pairs == 0:
            raise InputError("no drive/response pair to estimate the frequency response from")
        p = LOCAL_ORDER + 1
        scale = np.real(np.einsum("kaa->k", self.normal)) / self.normal.shape[1]
        normal = self.normal + 1e-9 * scale[:, None, None] * np.eye(self.normal.shape[1])
        # A first pass without the prior gives the noise level the prior is weighed against.
        theta = np.asarray(np.linalg.solve(normal, self.right), dtype=np.complex128)
        dof = np.maximum(1.0, self.bins_seen - 4 * p)
        noise = self._residual(theta).sum(axis=1) / (4 * dof)
        prior_var = (PRIOR_RELATIVE_SIGMA * np.linalg.norm(self.prior, axis=(1, 2)) / 2) ** 2
        # Clean (noise-free) data still leave directions no pair excites to the prior.
        weight = np.maximum(noise / np.maximum(prior_var, 1e-300), 1e-6 * scale)
        constant = np.arange(4) * p  # rows of each input's constant term
        normal[:, constant, constant] += weight[:, None]
        right = self.right.copy()
        right[:, constant, :] += weight[:, None, None] * self.prior.transpose(0, 2, 1)
        theta = np.asarray(np.linalg.solve(normal, right), dtype=np.complex128)
        coherence = np.clip(1.0 - self._residual(theta) / np.maximum(self.response_power,
                                                                      1e-300), 0.0, 1.0)
        h: ComplexArray = theta[:, constant, :].transpose(0, 2, 1)
        return h, np.asarray(coherence, dtype=np.float64)

    def _residual(self, theta: ComplexArray) -> FloatArray:
        """``sum |r - phi^T theta|^2`` per frequency and output, from the normal equations."""
        explained = np.einsum("kao,kab,kbo->ko", theta.conj(), self.normal, theta).real
        cross = np.einsum("kao,kao->ko", theta.conj(), self.right).real
        return np.asarray(np.maximum(self.response_power - 2 * cross + explained, 0.0),
                          dtype=np.float64)


def tikhonov_inverse(response: ComplexArray, relative: float = TIKHONOV) -> ComplexArray:
    """``(H^H H + lambda I)^-1 H^H`` per frequency, ``lambda = relative * sigma_max^2``.

    Parameters
    ----------
    response
        ``(n_f, n_out, n_in)`` frequency response.
    relative
        Regularisation relative to the largest singular value squared.
    """
    h_h = np.conj(np.transpose(response, (0, 2, 1)))
    normal = h_h @ response
    load = relative * np.linalg.norm(response, ord=2, axis=(1, 2)) ** 2
    n_in = response.shape[2]
    # Where the response is zero (DC of an acceleration), so is the inverse.
    load = np.where(load > 0, load, 1.0)
    inverse = np.asarray(np.linalg.solve(normal + load[:, None, None] * np.eye(n_in), h_h),
                         dtype=np.complex128)
    return inverse


#: :meth:`FrequencyFilter.apply` pads by at least this many periods ``1 / df`` of the
#: response's frequency step: the response interpolated linearly between its frequencies
#: reaches that far in time, its tails falling as ``1 / t^2`` beyond. Measured with a 0.1 Hz
#: step and the adaptive operator's band roll-off, against a 32-fold padding: within 7e-4 on
#: 5-120 s of signal (padding by the length alone: 6e-2 on 5 s, 2e-3 on 20 s).
WRAP_PERIODS = 3.0


class FrequencyFilter:
    """A MIMO frequency response applied to whole signals in one FFT.

    Parameters
    ----------
    frequencies
        ``(n_f,)`` increasing, Hz.
    response
        ``(n_f, n_out, n_in)``, interpolated linearly (real and imaginary parts) in between and
        zero outside.
    band, roll_off
        The response is weighted by :func:`band_weight`.
    """

    def __init__(self, frequencies: FloatArray, response: ComplexArray,
                 band: tuple[float, float], roll_off: float = 0.0) -> None:
        self.frequencies = np.asarray(frequencies, dtype=np.float64)
        self.response = np.asarray(response, dtype=np.complex128)
        self.band, self.roll_off = band, roll_off

    def apply(self, values: FloatArray, fs: float) -> FloatArray:
        """Filter signals, zero-padded so that next to nothing wraps around: by their own
        length or by :data:`WRAP_PERIODS` periods of the response's finest frequency step
        (how far in time the interpolated response reaches), whichever is longer.

        Parameters
        ----------
        values
            ``(n_in, n)``.
        fs
            Their sample rate (Hz).
        """
        values = np.asarray(values, dtype=np.float64)
        n = values.shape[-1]
        step = np.diff(self.frequencies)
        reach = math.ceil(WRAP_PERIODS * fs / step.min()) if step.size else 0
        n_fft = fft.next_fast_len(n + max(n, reach), real=True)
        spectrum = fft.rfft(values, n_fft, axis=-1, workers=-1)
        f = np.asarray(np.fft.rfftfreq(n_fft, 1.0 / fs), dtype=np.float64)
        weight = band_weight(f, self.band, self.roll_off)
        weight[(f < self.frequencies[0]) | (f > self.frequencies[-1])] = 0.0
        keep = np.nonzero(weight)[0]
        out = np.zeros((self.response.shape[1], f.size), dtype=np.complex128)
        for i in range(self.response.shape[1]):
            for j in range(self.response.shape[2]):
                h = self.response[:, i, j]
                gain = (np.interp(f[keep], self.frequencies, h.real)
                        + 1j * np.interp(f[keep], self.frequencies, h.imag))
                out[i, keep] += gain * weight[keep] * spectrum[j, keep]
        filtered: FloatArray = fft.irfft(out, n_fft, axis=-1, workers=-1)[:, :n]
        return filtered


class FirFilterBank:
    """A MIMO zero-phase FIR filter from a frequency response on an rfft grid (textbook RPC).

    Parameters
    ----------
    frequencies
        ``(n_f,)`` the rfft grid of an even length ``L = 2 (n_f - 1)``.
    response
        ``(n_f, n_out, n_in)`` the filter's frequency response (non-causal allowed).
    band
        Outside ``(low, high)`` Hz the response is taken to zero, with half-cosine edges one
        grid step wide.
    """

    def __init__(self, frequencies: FloatArray, response: ComplexArray,
                 band: tuple[float, float]) -> None:
        from scipy import signal  # imported where used: it costs ~1 s a process

        f = np.asarray(frequencies, dtype=np.float64)
        length = 2 * (f.size - 1)
        step = f[1] - f[0]
        low, high = band
        edge = np.clip(np.minimum((f - low + step) / step, (high + step - f) / step), 0.0, 1.0)
        shaped = response * (0.5 - 0.5 * np.cos(np.pi * edge))[:, None, None]
        taps = np.fft.irfft(shaped, length, axis=0)  # (L, n_out, n_in), time 0 first
        taps = np.roll(taps, length // 2, axis=0) * signal.get_window("hann", length)[:, None,
                                                                                         None]
        self.taps: FloatArray = np.ascontiguousarray(np.transpose(taps, (1, 2, 0)))
        self.centre = length // 2

    def apply(self, values: FloatArray) -> FloatArray:
        """Filter signals, zero-phase (the centre removed).

        Parameters
        ----------
        values
            ``(n_in, n)`` into ``(n_out, n)``.
        """
        from scipy import signal  # imported where used: it costs ~1 s a process

        values = np.asarray(values, dtype=np.float64)
        n = values.shape[-1]
        out = np.zeros((self.taps.shape[0], n))
        for i in range(self.taps.shape[0]):
            full = signal.oaconvolve(self.taps[i], values, axes=-1, mode="full")
            out[i] = full.sum(axis=0)[self.centre:self.centre + n]
        return out
