"""Measured frequency response matrices and their inverses as zero-phase FIR filters.

The classic drive iteration (RPC) in its textbook form: the rig's drive-to-response frequency
response ``H`` is estimated by Welch's H1 from a broadband drive and its response
(``H1 = S_rd S_dd^-1``, Hann segments with 50 % overlap), inverted per frequency with Tikhonov
regularisation, ``H+ = (H^H H + lambda I)^-1 H^H`` with ``lambda`` a fraction of the largest
singular value squared, and applied in the time domain as a bank of zero-phase FIR filters
(the inverse's impulse responses, centred, windowed) by overlap-add convolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import signal

from rigdrive.errors import InputError

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

#: Welch segment length (s) of the textbook estimate: 0.125 Hz resolution.
SEGMENT_SECONDS = 8.0
#: Tikhonov term of the textbook inverse, relative to the largest singular value squared.
TIKHONOV = 1e-3


@dataclass(frozen=True)
class CrossSpectra:
    """Welch auto- and cross-spectra of drive/response pairs on one frequency grid.

    Sums, not means, over segments (and over pairs, when pooled with ``+``), so that pooling
    weighs every segment alike.

    Attributes
    ----------
    frequencies
        ``(n_f,)`` Hz, the rfft grid of the segment length.
    drive
        ``S_dd = sum d d^H``, ``(n_f, n_in, n_in)``.
    cross
        ``S_rd = sum r d^H``, ``(n_f, n_out, n_in)``.
    response
        ``S_rr = sum r r^H``, ``(n_f, n_out, n_out)``.
    segments
        How many segments were summed.
    """

    frequencies: FloatArray
    drive: ComplexArray
    cross: ComplexArray
    response: ComplexArray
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
        step = nperseg // 2
        starts = np.arange(0, n - nperseg + 1, step)
        window = signal.get_window("hann", nperseg)
        index = starts[:, None] + np.arange(nperseg)[None, :]
        d = np.fft.rfft(drive[:, index] * window, axis=-1)  # (n_in, n_seg, n_f)
        r = np.fft.rfft(response[:, index] * window, axis=-1)
        s_dd = np.einsum("isf,jsf->fij", d, d.conj())
        s_rd = np.einsum("isf,jsf->fij", r, d.conj())
        s_rr = np.einsum("isf,jsf->fij", r, r.conj())
        f = np.fft.rfftfreq(nperseg, 1.0 / fs)
        return cls(f, s_dd, s_rd, s_rr, int(starts.size))

    def __add__(self, other: CrossSpectra) -> CrossSpectra:
        """Pooled spectra of two sets of pairs (same grid)."""
        if self.frequencies.shape != other.frequencies.shape or not np.allclose(
                self.frequencies, other.frequencies):
            raise InputError("cross spectra on different frequency grids cannot be pooled")
        return CrossSpectra(self.frequencies, self.drive + other.drive,
                            self.cross + other.cross, self.response + other.response,
                            self.segments + other.segments)

    def h1(self) -> ComplexArray:
        """The H1 estimate ``S_rd S_dd^-1`` ``(n_f, n_out, n_in)``.

        Raises
        ------
        InputError
            If the drive spectrum is singular (drives not independent enough).
        """
        try:
            return np.linalg.solve(self.drive.transpose(0, 2, 1),
                                   self.cross.transpose(0, 2, 1)).transpose(0, 2, 1)
        except np.linalg.LinAlgError as exc:
            raise InputError("the drives are not independent: their cross-spectral matrix is "
                             "singular, no H1 estimate") from exc

    def coherence(self, response_model: ComplexArray) -> FloatArray:
        """Multiple coherence per output, ``1 - residual power / response power``."""
        residual = self.residual(response_model)
        power = np.real(np.einsum("fii->fi", self.response))
        return np.asarray(1.0 - residual / np.maximum(power, 1e-300), dtype=np.float64)

    def residual(self, response_model: ComplexArray) -> FloatArray:
        """Per frequency and output, ``sum |r - G d|^2`` for a response model ``G``."""
        g = response_model
        g_sdd_gh = np.einsum("fij,fjk,fik->fi", g, self.drive, g.conj()).real
        g_sdr = np.einsum("fij,fij->fi", g, self.cross.conj()).real
        power = np.real(np.einsum("fii->fi", self.response))
        return np.asarray(np.maximum(power - 2 * g_sdr + g_sdd_gh, 0.0), dtype=np.float64)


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
    inverse: ComplexArray = np.linalg.solve(normal + load[:, None, None] * np.eye(n_in), h_h)
    return inverse


class FirFilterBank:
    """A MIMO zero-phase FIR filter from a frequency response on an rfft grid.

    Parameters
    ----------
    frequencies
        ``(n_f,)`` the rfft grid of an even length ``L = 2 (n_f - 1)``.
    response
        ``(n_f, n_out, n_in)`` the filter's frequency response (non-causal allowed).
    band
        Outside ``(low, high)`` Hz the response is taken to zero, with half-cosine edges one
        grid step wide.
    roll_off
        Relative width of half-cosine edges outside the band instead: the response falls to
        zero between ``low / (1 + roll_off)`` and ``low``, and between ``high`` and
        ``high (1 + roll_off)`` (0: edges one grid step wide).
    """

    def __init__(self, frequencies: FloatArray, response: ComplexArray,
                 band: tuple[float, float], roll_off: float = 0.0) -> None:
        f = np.asarray(frequencies, dtype=np.float64)
        length = 2 * (f.size - 1)
        step = f[1] - f[0]
        low, high = band
        below = max(step, low - low / (1.0 + roll_off))
        above = max(step, high * roll_off)
        edge = np.clip(np.minimum((f - low + below) / below, (high + above - f) / above),
                       0.0, 1.0)
        shaped = response * (0.5 - 0.5 * np.cos(np.pi * edge))[:, None, None]
        taps = np.fft.irfft(shaped, length, axis=0)  # (L, n_out, n_in), time 0 first
        taps = np.roll(taps, length // 2, axis=0) * signal.get_window("hann", length)[:, None,
                                                                                         None]
        self.taps: FloatArray = np.ascontiguousarray(np.transpose(taps, (1, 2, 0)))
        self.centre = length // 2

    def apply(self, values: FloatArray) -> FloatArray:
        """Filter ``(n_in, n)`` signals into ``(n_out, n)``, zero-phase (the centre removed)."""
        values = np.asarray(values, dtype=np.float64)
        n = values.shape[-1]
        out = np.zeros((self.taps.shape[0], n))
        for i in range(self.taps.shape[0]):
            full = signal.oaconvolve(self.taps[i], values, axes=-1, mode="full")
            out[i] = full.sum(axis=0)[self.centre:self.centre + n]
        return out
