"""Butterworth and bilinear second-order sections, designed without importing scipy.signal.

Importing ``scipy.signal`` costs a process 0.7-1.3 s more than ``scipy.fft`` on the 2-core
machine (scipy parses its functions' docstrings at import to add array-API notes, and
``scipy.signal`` imports ``scipy.stats``). That is half the budget of a CLI step, for
designs that take a millisecond. The designs rigdrive needs are written here the way
scipy.signal makes them:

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
    if not isinstance(order, (int, np.integer)) or order < 1:
        raise InputError(f"a Butterworth filter needs a whole order of 1 or more, got {order!r}")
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
        If ``btype`` is none of the three, the rate is not positive, a corner is not between
        0 Hz and the Nyquist frequency, or a band-pass's corners are not two increasing
        values.
    """
    if btype not in ("lowpass", "highpass", "bandpass"):
        raise InputError(f"btype must be 'lowpass', 'highpass' or 'bandpass', got {btype!r}")
    if not fs > 0.0:
        raise InputError(f"the sample rate must be positive, got {fs!r} Hz")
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
    zeros = np.zeros(0 if btype == "lowpass" else order)  # at the origin
    if btype == "lowpass":
        poles, gain = warped[0] * prototype, warped[0] ** order
    elif btype == "highpass":
        poles, gain = warped[0] / prototype, float(np.real(1.0 / np.prod(-prototype)))
    else:
        centre, width = np.sqrt(warped[0] * warped[1]), warped[1] - warped[0]
        scaled = prototype * width / 2.0
        offset = np.sqrt(scaled**2 - centre**2)
        poles, gain = np.concatenate((scaled + offset, scaled - offset)), width**order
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
        If there are more zeros than poles, a complex one has no conjugate, or the rate is
        not positive.
    """
    if not fs > 0.0:
        raise InputError(f"the sample rate must be positive, got {fs!r} Hz")
    analog_zeros, analog_poles = _roots(zeros), _roots(poles)
    if analog_zeros.size > analog_poles.size:
        raise InputError(f"{analog_zeros.size} zeros and {analog_poles.size} poles: the filter "
                         f"must have no more zeros than poles")
    twice_fs = 2.0 * fs
    digital_zeros = np.concatenate(((twice_fs + analog_zeros) / (twice_fs - analog_zeros),
                                    -np.ones(analog_poles.size - analog_zeros.size)))
    digital_poles = (twice_fs + analog_poles) / (twice_fs - analog_poles)
    digital_gain = gain * float(np.real(np.prod(twice_fs - analog_zeros)
                                        / np.prod(twice_fs - analog_poles)))
    return _paired_sections([complex(z) for z in digital_zeros],
                            [complex(p) for p in digital_poles], digital_gain)


def _roots(values: npt.ArrayLike) -> FloatArray | ComplexArray:
    """Zeros or poles as a float array where all are real, else complex: numpy divides
    complex numbers by multiplying by the reciprocal, so a real pole transformed as a
    complex one can come out an ulp off (scipy keeps real roots real, too)."""
    array = np.atleast_1d(np.asarray(values))
    if np.iscomplexobj(array):
        return np.asarray(array, dtype=np.complex128)
    return np.asarray(array, dtype=np.float64)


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

    Raises
    ------
    InputError
        If ``sections`` is not ``(n_sections, 6)`` or a section's ``a0`` is zero.
    """
    sections = np.asarray(sections, dtype=np.float64)
    if sections.ndim != 2 or sections.shape[1] != 6 or not np.all(sections[:, 3] != 0.0):
        raise InputError(f"second-order sections are rows of six with a0 != 0, got an array "
                         f"of shape {sections.shape}")
    states = np.empty((len(sections), 2))
    scale = 1.0
    for row, (b0, b1, b2, a0, a1, a2) in enumerate(sections):
        b0, b1, b2, a1, a2 = b0 / a0, b1 / a0, b2 / a0, a1 / a0, a2 / a0
        # Transposed direct form II at rest on a unit input: (I - A^T) z = b[1:] - a[1:] b0,
        # with A the companion matrix of a.
        states[row] = scale * np.linalg.solve(np.array([[1.0 + a1, -1.0], [a2, 1.0]]),
                                              np.array([b1 - a1 * b0, b2 - a2 * b0]))
        scale *= (b0 + b1 + b2) / (1.0 + a1 + a2)
    return states


#: Values this close to the real axis, relative to their magnitude, are real (scipy's
#: tolerance): round-off leaves a real pole or zero a few ulp of imaginary part.
_REAL_TOLERANCE = 100 * np.finfo(np.float64).eps


def _paired_sections(zeros: list[complex], poles: list[complex], gain: float) -> FloatArray:
    """Digital zeros and poles grouped into second-order sections as ``zpk2sos`` groups them
    ("nearest"), built from the last section back.

    The pole nearest the unit circle goes with its conjugate (a real one with the remaining
    real pole nearest the circle), and with the zero nearest it and that zero's conjugate
    (a real zero with the real zero next nearest the pole). An odd count gets a pole and a
    zero at the origin.
    """
    if not zeros and not poles:
        return np.array([[gain, 0.0, 0.0, 1.0, 0.0, 0.0]])
    count = max(len(zeros), len(poles))
    count += count % 2
    zeros = _conjugate_halves(zeros + [0j] * (count - len(zeros)))
    poles = _conjugate_halves(poles + [0j] * (count - len(poles)))
    sections: list[list[float]] = []
    while poles:
        pole = poles.pop(_nearest_circle(poles))
        if pole.imag == 0.0:
            reals = [i for i, p in enumerate(poles) if p.imag == 0.0]
            partner = poles.pop(reals[_nearest_circle([poles[i] for i in reals])])
        else:
            partner = pole.conjugate()
        by_distance = sorted(range(len(zeros)), key=lambda i: abs(zeros[i] - pole))
        zero = zeros[by_distance[0]]
        if zero.imag == 0.0:
            second = next(zeros[i] for i in by_distance[1:] if zeros[i].imag == 0.0)
            zeros.remove(second)
        else:
            second = zero.conjugate()
        zeros.remove(zero)
        sections.append([*_quadratic(zero, second), *_quadratic(pole, partner)])
    sos = np.array(sections[::-1], dtype=np.float64)
    sos[0, :3] *= gain
    return sos


def _conjugate_halves(values: list[complex]) -> list[complex]:
    """Each complex pair once (the half above the real axis, the pair's mean), then the real
    values, each group sorted by real part.

    Raises
    ------
    InputError
        If a complex value has no conjugate.
    """
    ordered = sorted(values, key=lambda v: (v.real, abs(v.imag)))
    real = [complex(v.real) for v in ordered if abs(v.imag) <= _REAL_TOLERANCE * abs(v)]
    upper = [v for v in ordered if v.imag > _REAL_TOLERANCE * abs(v)]
    lower = [v for v in ordered if -v.imag > _REAL_TOLERANCE * abs(v)]
    halves = []
    for value in upper:
        match = min(lower, key=lambda v: abs(v - value.conjugate()), default=None)
        if match is None or abs(match - value.conjugate()) > _REAL_TOLERANCE * abs(match):
            raise InputError(f"{value} has no conjugate: complex zeros and poles must come in "
                             f"conjugate pairs")
        lower.remove(match)
        halves.append((value + match.conjugate()) / 2)
    if lower:
        raise InputError(f"{lower[0]} has no conjugate: complex zeros and poles must come in "
                         f"conjugate pairs")
    return halves + real


def _nearest_circle(values: list[complex]) -> int:
    """Index of the value nearest the unit circle (the first of equals)."""
    distances = [abs(1.0 - abs(v)) for v in values]
    return distances.index(min(distances))


def _quadratic(first: complex, second: complex) -> tuple[float, float, float]:
    """``(x - first)(x - second)`` as its three real coefficients, as ``numpy.poly`` forms
    them."""
    return 1.0, float((-first - second).real), float((first * second).real)
