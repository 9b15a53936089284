"""Butterworth and bilinear second-order sections, designed without importing scipy.signal.

Importing ``scipy.signal`` takes 0.6-1.2 s per process on the 2-core machine (scipy parses
its functions' docstrings at import to add array-API notes, and ``scipy.signal`` imports
``scipy.stats``). That is half the budget of a CLI step, for designs that take a
millisecond. The designs rigdrive needs are written here the way scipy.signal makes them:

- :func:`butterworth_sections` is ``butter(order, corner, btype, fs=fs, output="sos")``;
- :func:`bilinear_sections` is ``zpk2sos(*bilinear_zpk(zeros, poles, gain, fs))``;
- :func:`steady_states` is ``sosfilt_zi``.

The tests check each against scipy.signal. Sections are rows ``b0, b1, b2, a0, a1, a2`` with
``a0 = 1``, the gain in the first section and the poles nearest the unit circle last.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt

from rigdrive.errors import InputError

__all__ = ["bilinear_sections", "butterworth_poles", "butterworth_sections", "steady_states"]

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]
BandType = Literal["lowpass", "highpass", "bandpass"]


def butterworth_poles(order: int) -> ComplexArray:
    """The poles of the analog Butterworth low-pass with its corner at 1 rad/s
    (``scipy.signal.buttap``; no zeros, unit gain).

    Parameters
    ----------
    order
        Number of poles.
    """
    if order < 1:
        raise InputError(f"a Butterworth filter needs an order of 1 or more, got {order}")
    m = np.arange(-order + 1, order, 2)
    return np.asarray(-np.exp(1j * np.pi * m / (2 * order)), dtype=np.complex128)


def butterworth_sections(order: int, corner: float | Sequence[float], fs: float,
                         btype: BandType = "lowpass") -> FloatArray:
    """A digital Butterworth filter as second-order sections.

    Parameters
    ----------
    order
        Order of the analog prototype (a band-pass has twice as many poles).
    corner
        Corner frequency in Hz; ``(low, high)`` for a band-pass.
    fs
        Sample rate in Hz.
    btype
        ``"lowpass"``, ``"highpass"`` or ``"bandpass"``.

    Returns
    -------
    numpy.ndarray
        ``(n_sections, 6)``, as ``scipy.signal.butter(..., output="sos")``.

    Raises
    ------
    InputError
        If a corner is not between 0 Hz and the Nyquist frequency, or a band-pass's corners
        are not two increasing values.
    """
    corners = np.atleast_1d(np.asarray(corner, dtype=np.float64))
    expected = 2 if btype == "bandpass" else 1
    if corners.shape != (expected,) or (expected == 2 and not corners[0] < corners[1]):
        wanted = "two increasing corners" if expected == 2 else "one corner"
        raise InputError(f"a {btype} takes {wanted}, got {corner!r}")
    if not (np.all(corners > 0.0) and np.all(corners < fs / 2.0)):
        raise InputError(f"corners must lie between 0 Hz and the Nyquist frequency "
                         f"{fs / 2.0:g} Hz, got {corner!r}")
    # Pre-warped for the bilinear transform at a rate of 2 (frequencies in half-cycles per
    # sample), as scipy.signal.iirfilter does.
    warped = 4.0 * np.tan(np.pi * (2.0 * corners / fs) / 2.0)
    prototype = butterworth_poles(order)
    zeros: ComplexArray
    if btype == "lowpass":
        zeros, poles, gain = np.zeros(0, np.complex128), warped[0] * prototype, warped[0] ** order
    elif btype == "highpass":
        zeros, poles = np.zeros(order, np.complex128), warped[0] / prototype
        gain = float(np.real(1.0 / np.prod(-prototype)))
    elif btype == "bandpass":
        centre, width = np.sqrt(warped[0] * warped[1]), warped[1] - warped[0]
        scaled = prototype * width / 2.0
        offset = np.sqrt(scaled**2 - centre**2)
        zeros, poles = np.zeros(order, np.complex128), np.concatenate((scaled + offset,
                                                                        scaled - offset))
        gain = width**order
    else:
        raise InputError(f"btype must be 'lowpass', 'highpass' or 'bandpass', got {btype!r}")
    return bilinear_sections(zeros, poles, gain, 2.0)


def bilinear_sections(zeros: npt.ArrayLike, poles: npt.ArrayLike, gain: float,
                      fs: float) -> FloatArray:
    """The bilinear transform of an analog filter, as second-order sections.

    Parameters
    ----------
    zeros, poles
        The analog filter's zeros and poles, rad/s. Complex ones come in conjugate pairs,
        and there are no more zeros than poles; the zeros at infinity go to the Nyquist
        frequency (``z = -1``).
    gain
        The analog filter's gain.
    fs
        Sample rate in Hz.

    Returns
    -------
    numpy.ndarray
        ``(n_sections, 6)``, as ``scipy.signal.zpk2sos(*bilinear_zpk(...))``.

    Raises
    ------
    InputError
        If there are more zeros than poles, or a complex one has no conjugate.
    """
    analog_zeros = np.atleast_1d(np.asarray(zeros, dtype=np.complex128))
    analog_poles = np.atleast_1d(np.asarray(poles, dtype=np.complex128))
    if analog_zeros.size > analog_poles.size:
        raise InputError(f"{analog_zeros.size} zeros and {analog_poles.size} poles: the filter "
                         f"must have no more zeros than poles")
    twice_fs = 2.0 * fs
    digital_zeros = np.concatenate(((twice_fs + analog_zeros) / (twice_fs - analog_zeros),
                                    -np.ones(analog_poles.size - analog_zeros.size)))
    digital_poles = (twice_fs + analog_poles) / (twice_fs - analog_poles)
    digital_gain = gain * float(np.real(np.prod(twice_fs - analog_zeros)
                                        / np.prod(twice_fs - analog_poles)))
    return _paired_sections(list(digital_zeros), list(digital_poles), digital_gain)


def steady_states(sections: FloatArray) -> FloatArray:
    """The state of each section of a cascade at rest on a unit constant input
    (``scipy.signal.sosfilt_zi``: multiply by the first sample to start at rest).

    Parameters
    ----------
    sections
        ``(n_sections, 6)`` second-order sections.

    Returns
    -------
    numpy.ndarray
        ``(n_sections, 2)``, each section's two states.
    """
    states = np.empty((len(sections), 2))
    scale = 1.0
    for row, (b0, b1, b2, a0, a1, a2) in enumerate(np.asarray(sections, dtype=np.float64)):
        b0, b1, b2, a1, a2 = b0 / a0, b1 / a0, b2 / a0, a1 / a0, a2 / a0
        # Transposed direct form II at rest on a unit input: (I - A^T) z = b[1:] - a[1:] b0,
        # with A the companion matrix of a.
        states[row] = scale * np.linalg.solve(np.array([[1.0 + a1, -1.0], [a2, 1.0]]),
                                              np.array([b1 - a1 * b0, b2 - a2 * b0]))
        scale *= (b0 + b1 + b2) / (1.0 + a1 + a2)
    return states


def _paired_sections(zeros: list[complex], poles: list[complex], gain: float) -> FloatArray:
    """Digital zeros and poles grouped two by two into sections, as ``zpk2sos`` pairs them
    ("nearest"): the pole nearest the unit circle with its conjugate (or the real pole
    nearest it) and the zeros nearest it; those sections go last."""
    if len(poles) % 2:
        poles.append(0j)
        zeros.append(0j)
    zeros.extend([0j] * (len(poles) - len(zeros)))
    poles.extend([0j] * (len(zeros) - len(poles)))
    sections: list[list[float]] = []
    while poles:
        pole = min(poles, key=lambda p: abs(1.0 - abs(p)))
        pole_pair = _take_pair(poles, pole)
        zero_pair = _take_pair(zeros, min(zeros, key=lambda z: abs(z - pole)), near=pole)
        sections.append([*_quadratic(zero_pair), *_quadratic(pole_pair)])
    sos = np.array(sections[::-1], dtype=np.float64)
    sos[0, :3] *= gain
    return sos


def _take_pair(values: list[complex], first: complex, near: complex | None = None
               ) -> tuple[complex, complex]:
    """Remove ``first`` and its partner from ``values``: its conjugate if it is complex, else
    the real value nearest ``near`` (by default ``first``)."""
    values.remove(first)
    if first.imag != 0.0:
        partner = min(values, key=lambda v: abs(v - first.conjugate()), default=first)
        if abs(partner - first.conjugate()) > 1e-9 * abs(first):
            raise InputError(f"{first} has no conjugate: complex zeros and poles must come "
                             f"in conjugate pairs")
    else:
        reals = [v for v in values if v.imag == 0.0]
        if not reals:
            raise InputError("complex zeros and poles must come in conjugate pairs")
        partner = min(reals, key=lambda v: abs(v - (first if near is None else near)))
    values.remove(partner)
    return first, partner


def _quadratic(roots: tuple[complex, complex]) -> tuple[float, float, float]:
    """``(x - r0)(x - r1)`` as its three real coefficients."""
    r0, r1 = roots
    return 1.0, float(-(r0 + r1).real), float((r0 * r1).real)
