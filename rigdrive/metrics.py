"""How close a rig response is to its target: RMS error, pseudo-damage ratio, PSD comparison.

Every metric is computed per channel on band-limited signals (the control band, by default
0.5-50 Hz), so that a DC offset, a slow drift or noise outside the band that the rig is not asked
to reproduce does not count as error.

* :func:`relative_rms_error` -- ``rms(t - r) / rms(t)``.
* :func:`damage_ratio` -- ``D(r) / D(t)``, pseudo-damage from rainflow ranges (ASTM E1049, residual
  half cycles counted) with a Basquin slope ``k``: ``D = sum(count * range**k)``.
* :func:`psd_ratio_db` -- ``10 log10(PSD_r / PSD_t)`` inside the band (Welch).

:func:`compare` does the first two for the channels two histories share;
:class:`BandLimitedTarget` does them against one target filtered once, as the iteration does
after every rig run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from drivefiles import TimeHistory
from rigdrive.errors import InputError, UnitError
from rigdrive.filter_design import butterworth_sections

__all__ = [
    "BAND_FILTER_ORDER", "DEFAULT_BAND", "BandLimitedTarget", "ChannelMetrics", "band_limit",
    "compare",
    "damage_ratio", "psd", "psd_ratio_db", "pseudo_damage", "pseudo_damage_by_window",
    "relative_rms_error", "remove_linear_trend", "rms",
]

FloatArray = npt.NDArray[np.float64]

#: The control band in Hz: what the rig is asked to reproduce.
DEFAULT_BAND: tuple[float, float] = (0.5, 50.0)

#: Butterworth order of the band-pass (per edge; the band-pass has twice as many poles, in
#: the four second-order sections its compiled filter takes).
BAND_FILTER_ORDER = 4

#: The upper band edge is clipped to this fraction of the Nyquist frequency.
_NYQUIST_FRACTION = 0.95

#: Default Welch segment length, seconds.
_PSD_SEGMENT_SECONDS = 4.0

#: A band-limited target channel with an RMS below this fraction of its raw RMS is empty.
_SILENT_FRACTION = 1e-9

#: Length of the odd-extension padding of the zero-phase filter, in periods of the low band edge.
_PAD_PERIODS = 3.0


@dataclass(frozen=True)
class ChannelMetrics:
    """Agreement of one response channel with its target, both band-limited.

    Attributes
    ----------
    rms_error
        Relative RMS error ``rms(t - r) / rms(t)``; 0 is a perfect match.
    damage_ratio
        Pseudo-damage ratio ``D(r) / D(t)`` from rainflow ranges; 1 is a perfect match.
    """

    rms_error: float
    damage_ratio: float

    def as_dict(self) -> dict[str, float]:
        """Return ``{"rms_error": ..., "damage_ratio": ...}`` (for manifests and reports)."""
        return {"rms_error": self.rms_error, "damage_ratio": self.damage_ratio}


def _checked_band(band: tuple[float, float], fs: float) -> tuple[float, float]:
    """Validate ``band`` for sample rate ``fs``; return it with the upper edge below Nyquist."""
    try:
        low, high = (float(edge) for edge in band)
    except (TypeError, ValueError):
        raise InputError(f"band must be two frequencies (low, high) in Hz, got {band!r}") from None
    if not (math.isfinite(low) and math.isfinite(high)) or not 0.0 < low < high:
        raise InputError(f"band must satisfy 0 < low < high (Hz), got {band!r}")
    if not math.isfinite(fs) or fs <= 0:
        raise InputError(f"sample rate must be positive and finite, got {fs!r}")
    high = min(high, _NYQUIST_FRACTION * fs / 2.0)
    if low >= high:
        raise InputError(
            f"band {band!r} Hz has its low edge at or above {high:.6g} Hz, the highest usable "
            f"frequency at fs = {fs:.6g} Hz"
        )
    return low, high


def band_limit(values: npt.ArrayLike, fs: float, band: tuple[float, float] = DEFAULT_BAND,
               axis: int = -1) -> FloatArray:
    """Zero-phase band-pass filter: Butterworth, order 4, second-order sections.

    The linear trend is removed first and the ends are padded by mirroring three periods of the
    low band edge, which keeps edge transients small on signals that do not start and end at
    rest.

    Parameters
    ----------
    values
        Signals, time along ``axis`` (channels first, ``(n_channels, n_samples)``, by default).
    fs
        Sample rate in Hz.
    band
        ``(low, high)`` pass band in Hz. The upper edge is clipped to 95 % of the Nyquist
        frequency, so ``(0.5, 50)`` also works at low sample rates.
    axis
        The time axis.

    Returns
    -------
    numpy.ndarray
        The filtered signals, same shape as ``values``.

    Raises
    ------
    InputError
        If the band is not ``0 < low < high``, lies above the Nyquist frequency, the signals
        are not finite, or have fewer than two samples.
    """
    low, high = _checked_band(band, fs)
    samples = np.asarray(values, dtype=np.float64)
    if not -samples.ndim <= axis < samples.ndim:
        raise InputError(f"axis {axis} does not exist on an array of shape {samples.shape}")
    n_samples = samples.shape[axis]
    if n_samples < 2:
        raise InputError(f"band_limit needs at least 2 samples along axis {axis}, got {n_samples}")
    if not np.isfinite(samples).all():
        raise InputError("band_limit needs finite samples; the signal has NaN or inf")
    sos = butterworth_sections(BAND_FILTER_ORDER, (low, high), fs, "bandpass")
    # Edge handling, measured on 60-s segments cut from a long in-band random signal: scipy's
    # default odd extension of 27 samples shifts the padding by twice the end value, a step whose
    # low-edge transient changed the segment by 5-14 % RMS. A mirror (even) extension over a few
    # periods of the low edge changes it by 0.5-0.8 %. A mirror turns a ramp into a kink, so the
    # linear trend (below the band anyway) is removed first; both steps are linear in the signal.
    padlen = min(n_samples - 1, math.ceil(_PAD_PERIODS * fs / low))
    # The filter is scipy's sosfiltfilt(sos, x, padtype="even", padlen=padlen) run by the
    # inversion's compiled kernel, four signals side by side in one pass each way: scipy's
    # makes a pass through memory per section and signal. On (8, 600k): 0.07-0.09 s, against
    # 0.12-0.15 s for scipy's row by row and 0.32-0.46 s for one call on the whole array.
    from rigdrive import _inverse_kernels as kernels
    from rigdrive.inverse import _cascade_constants

    sections, steady = _cascade_constants(sos)
    rows = np.moveaxis(samples, axis, -1)
    flat = rows.reshape(-1, n_samples)
    limited = np.empty(flat.shape)
    block = np.zeros((4, n_samples))  # a rest of fewer than four signals: zero lanes
    lanes = np.empty((n_samples + 2 * padlen, 4))
    for first in range(0, flat.shape[0], 4):
        count = min(4, flat.shape[0] - first)
        block[:count] = flat[first:first + count]
        block[count:] = 0.0
        kernels.mirrored_lanes(block, padlen, lanes)  # remove_linear_trend, then the mirror
        kernels.zero_phase_four_sections(lanes, sections, steady)
        limited[first:first + count] = lanes[padlen:padlen + n_samples, :count].T
    return np.moveaxis(limited.reshape(rows.shape), -1, axis)


def remove_linear_trend(values: FloatArray, axis: int = -1) -> FloatArray:
    """Subtract the least-squares straight line along ``axis``.

    Same result as ``scipy.signal.detrend(type="linear")``, which solves a least-squares problem
    on a transposed copy: 1.3 s on 16 x 600k samples against 0.03 s for this closed form.

    Parameters
    ----------
    values
        The signals.
    axis
        The time axis.
    """
    moved = np.moveaxis(values, axis, -1)
    n_samples = moved.shape[-1]
    centred_time = np.arange(n_samples, dtype=np.float64) - (n_samples - 1) / 2.0
    mean = moved.mean(axis=-1, keepdims=True)
    spread = float(centred_time @ centred_time) or 1.0   # 0 for one sample: no slope to fit
    slope = (moved @ centred_time)[..., np.newaxis] / spread
    detrended: FloatArray = np.moveaxis(moved - mean - slope * centred_time, -1, axis)
    return detrended


def rms(values: FloatArray, axis: int = -1) -> FloatArray:
    """Root mean square along ``axis``, without a squared copy of ``values``.

    Parameters
    ----------
    values
        The signals.
    axis
        The axis of time.
    """
    moved = np.moveaxis(values, axis, -1)
    return np.asarray(np.sqrt(np.einsum("...i,...i->...", moved, moved) / moved.shape[-1]))


def relative_rms_error(target: npt.ArrayLike, response: npt.ArrayLike,
                       axis: int = -1) -> FloatArray:
    """Relative RMS error ``rms(target - response) / rms(target)`` along ``axis``.

    Parameters
    ----------
    target, response
        Signals of the same shape, time along ``axis``. Band-limit them first
        (:func:`band_limit`) unless they already are.
    axis
        The time axis.

    Returns
    -------
    numpy.ndarray
        One error per channel: shape of the inputs without ``axis`` (0-d for 1-D signals).

    Raises
    ------
    InputError
        If the shapes differ, a signal is empty, or a target channel has zero RMS (the relative
        error is undefined there).
    """
    target_values = np.asarray(target, dtype=np.float64)
    response_values = np.asarray(response, dtype=np.float64)
    if target_values.shape != response_values.shape:
        raise InputError(
            f"target and response must have the same shape, got {target_values.shape} and "
            f"{response_values.shape}"
        )
    if not -target_values.ndim <= axis < target_values.ndim or target_values.shape[axis] == 0:
        raise InputError(
            f"relative_rms_error needs samples along axis {axis}, got shape {target_values.shape}"
        )
    target_rms = rms(target_values, axis)
    silent = np.flatnonzero(target_rms == 0.0)
    if silent.size:
        raise InputError(
            f"target has zero RMS on channel index {silent.tolist()}: relative error undefined"
        )
    return np.asarray(rms(target_values - response_values, axis) / target_rms)


def _checked_slope(slope: float) -> float:
    slope = float(slope)
    if not math.isfinite(slope) or slope <= 0:
        raise InputError(f"Basquin slope must be positive and finite, got {slope!r}")
    return slope


def _rainflow_cycles(signal_1d: FloatArray) -> tuple[FloatArray, FloatArray,
                                                     npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Rainflow cycles of one signal (pyLife's four-point detector): range, weight (1 for a
    closed cycle, 0.5 for a residual half cycle) and the sample index of both turning points."""
    from pylife.stress.rainflow import FourPointDetector
    from pylife.stress.rainflow.recorders import FullRecorder

    detector = FourPointDetector(recorder=FullRecorder())
    # flush=True makes the last sample a turning point, so the final half cycle is not lost.
    detector.process(signal_1d, flush=True)
    recorder = detector.recorder
    # pyLife records each closed loop as its from/to values: the range is their distance
    # (not an amplitude, which would be half of it and a factor 2**k off).
    full_ranges = np.abs(recorder.values_to - recorder.values_from)
    # pyLife leaves unclosed loops uncounted; ASTM E1049 counts each range between consecutive
    # residual turning points (first and last sample included) as a half cycle.
    # The residue can repeat its last point; that range is 0 and adds nothing.
    residual_ranges = np.abs(np.diff(detector.residuals))
    residual_index = detector.residual_index.astype(np.intp)  # pyLife returns it as float
    return (
        np.concatenate((full_ranges, residual_ranges)),
        np.concatenate((np.ones(full_ranges.size), np.full(residual_ranges.size, 0.5))),
        np.concatenate((recorder.index_from.astype(np.intp), residual_index[:-1])),
        np.concatenate((recorder.index_to.astype(np.intp), residual_index[1:])),
    )


def _rainflow_damage(signal_1d: FloatArray, slope: float) -> float:
    """Pseudo-damage of one signal: ``sum(weight * range**k)`` over its rainflow cycles."""
    ranges, weights, _, _ = _rainflow_cycles(signal_1d)
    return float(np.sum(weights * ranges**slope))


def pseudo_damage(values: npt.ArrayLike, slope: float = 5.0) -> FloatArray:
    """Pseudo-damage ``sum(count * range**k)`` over rainflow cycles, per channel.

    Cycles are counted by ASTM E1049 rainflow (pyLife's four-point detector): closed cycles
    weigh 1, the ranges of the residue (the unclosed half cycles) weigh 0.5. The first and the
    last sample count as turning points, so a lone ramp is half a cycle.

    Parameters
    ----------
    values
        One signal (1-D) or one channel per row (2-D, ``(n_channels, n_samples)``).
    slope
        Basquin exponent ``k`` of the S-N curve (3 is usual for welds, 5 for notched parts).

    Returns
    -------
    numpy.ndarray
        Damage per channel, in (signal unit)**k: shape ``(n_channels,)``, or 0-d for a 1-D
        signal.

    Raises
    ------
    InputError
        If the values are not 1-D or 2-D, are empty or not finite, or the slope is not positive.

    Notes
    -----
    pyLife finds turning points from the sign of the product of successive differences, so
    sample-to-sample changes below about 1e-160 (signal units) underflow and confuse the count.
    Physical signals in SI units are many orders of magnitude away from that.
    """
    slope = _checked_slope(slope)
    samples = np.asarray(values, dtype=np.float64)
    if samples.ndim not in (1, 2):
        raise InputError(
            f"pseudo_damage needs a 1-D signal or a 2-D (channels, samples) array, got shape "
            f"{samples.shape}"
        )
    if samples.shape[-1] == 0:
        raise InputError("pseudo_damage needs at least one sample")
    if not np.isfinite(samples).all():
        raise InputError("pseudo_damage needs finite samples; the signal has NaN or inf")
    rows = samples.reshape(-1, samples.shape[-1])
    damage = np.array([_rainflow_damage(np.ascontiguousarray(row), slope) for row in rows])
    return damage.reshape(samples.shape[:-1])


def pseudo_damage_by_window(values: npt.ArrayLike, window: int,
                            slope: float = 5.0) -> FloatArray:
    """Pseudo-damage of each window of ``window`` samples, per channel, from one rainflow count
    of the whole signal.

    Each cycle's damage ``weight * range**k`` goes half to the window of each of its two turning
    points, so a cycle that spans windows is counted once, and the windows of a channel add up
    to its :func:`pseudo_damage`.

    Parameters
    ----------
    values
        One signal (1-D) or one channel per row (2-D, ``(n_channels, n_samples)``).
    window
        Window length in samples; the last window holds the remainder.
    slope
        Basquin exponent ``k``.

    Returns
    -------
    numpy.ndarray
        Shape ``(n_channels, n_windows)`` (``(n_windows,)`` for a 1-D signal),
        ``n_windows = ceil(n_samples / window)``.

    Raises
    ------
    InputError
        As :func:`pseudo_damage`, or if ``window`` is not a positive whole number of samples.
    """
    slope = _checked_slope(slope)
    samples = np.asarray(values, dtype=np.float64)
    if samples.ndim not in (1, 2) or samples.shape[-1] == 0 or not np.isfinite(samples).all():
        raise InputError(
            f"pseudo_damage_by_window needs finite samples, 1-D or (channels, samples), got "
            f"shape {samples.shape}"
        )
    if int(window) != window or window < 1:
        raise InputError(f"window must be a positive whole number of samples, got {window!r}")
    window = int(window)
    rows = samples.reshape(-1, samples.shape[-1])
    n_windows = -(-rows.shape[1] // window)
    damage = np.zeros((rows.shape[0], n_windows))
    for row, signal_1d in enumerate(rows):
        ranges, weights, index_from, index_to = _rainflow_cycles(np.ascontiguousarray(signal_1d))
        half = 0.5 * weights * ranges**slope
        damage[row] = (np.bincount(index_from // window, half, n_windows)
                       + np.bincount(index_to // window, half, n_windows))
    return damage.reshape((*samples.shape[:-1], n_windows))


def damage_ratio(target: npt.ArrayLike, response: npt.ArrayLike,
                 slope: float = 5.0) -> FloatArray:
    """Pseudo-damage ratio ``D(response) / D(target)`` per channel.

    Parameters
    ----------
    target, response
        Signals of the same shape (see :func:`pseudo_damage`); band-limit them first.
    slope
        Basquin exponent ``k``.

    Returns
    -------
    numpy.ndarray
        One ratio per channel (0-d for 1-D signals); 1 means the same damage.

    Raises
    ------
    InputError
        If the shapes differ, the values are unusable (see :func:`pseudo_damage`), or a target
        channel has zero damage (a constant signal: the ratio is undefined).
    """
    target_values = np.asarray(target, dtype=np.float64)
    response_values = np.asarray(response, dtype=np.float64)
    if target_values.shape != response_values.shape:
        raise InputError(
            f"target and response must have the same shape, got {target_values.shape} and "
            f"{response_values.shape}"
        )
    target_damage = pseudo_damage(target_values, slope)
    silent = np.flatnonzero(target_damage == 0.0)
    if silent.size:
        raise InputError(
            f"target has zero pseudo-damage on channel index {silent.tolist()}: ratio undefined"
        )
    return np.asarray(pseudo_damage(response_values, slope) / target_damage)


def _paired_channels(target: TimeHistory, response: TimeHistory,
                     channels: Sequence[str] | None) -> tuple[str, ...]:
    """Check that two histories can be compared; return the names compared."""
    if target.fs != response.fs:
        raise InputError(
            f"target is sampled at {target.fs:.6g} Hz but the response at {response.fs:.6g} Hz; "
            "resample one of them first"
        )
    if target.n_samples != response.n_samples:
        raise InputError(
            f"target has {target.n_samples} samples ({target.duration:.6g} s) but the response "
            f"{response.n_samples} ({response.duration:.6g} s)"
        )
    if channels is None:
        names = tuple(name for name in target.names if name in response.names)
        if not names:
            raise InputError(
                f"target and response share no channel: target has {', '.join(target.names)}; "
                f"response has {', '.join(response.names)}"
            )
    else:
        names = tuple(channels)
        if not names:
            raise InputError("no channels asked for")
        twice = sorted({name for name in names if names.count(name) > 1})
        if twice:
            raise InputError(f"channel(s) {', '.join(twice)} asked for more than once")
        for history, role in ((target, "target"), (response, "response")):
            missing = [name for name in names if name not in history.names]
            if missing:
                raise InputError(
                    f"channel(s) {', '.join(missing)} missing from the {role}; it has "
                    f"{', '.join(history.names)}"
                )
    for name in names:
        target_unit, response_unit = target.unit(name), response.unit(name)
        if target_unit and response_unit and target_unit != response_unit:
            raise UnitError(
                f"channel {name!r} is in {target_unit!r} in the target but in {response_unit!r} "
                "in the response"
            )
    return names


def _rows(history: TimeHistory, names: Sequence[str]) -> FloatArray:
    """The values of ``names``, in that order (no copy when they are all, in order)."""
    if tuple(names) == history.names:
        return history.values
    return history.values[[history.index(name) for name in names]]


class BandLimitedTarget:
    """A target band-limited once, to compare response after response against (the
    iteration's every rig run): :meth:`compare` filters only the response.

    Parameters
    ----------
    target
        The target history.
    channels
        Channels to compare; by default every channel of the target.
    band
        ``(low, high)`` band in Hz.
    slope
        Basquin exponent ``k`` of the pseudo-damage.

    Raises
    ------
    InputError
        If a channel is missing or asked for twice (named), the band or slope is invalid, or
        a band-limited target channel is zero.
    """

    def __init__(self, target: TimeHistory, channels: Sequence[str] | None = None, *,
                 band: tuple[float, float] = DEFAULT_BAND, slope: float = 5.0) -> None:
        self.names = _paired_channels(target, target, channels)
        values = _rows(target, self.names)
        self.slope = _checked_slope(slope)
        self.band = band
        self.target = target  # what a response is checked against (rate, length, units)
        self.limited = band_limit(values, target.fs, band)
        self.damage = pseudo_damage(self.limited, self.slope)
        # Named here: relative_rms_error and damage_ratio only know row numbers. A constant
        # target does not filter to exact zeros but to round-off, hence the threshold
        # relative to the raw RMS.
        limited_rms = rms(self.limited, axis=-1)
        raw_rms = rms(values, axis=-1)
        silent = [name for name, rms, raw, damage
                  in zip(self.names, limited_rms, raw_rms, self.damage, strict=True)
                  if rms <= _SILENT_FRACTION * raw or damage == 0.0]
        if silent:
            raise InputError(
                f"target channel(s) {', '.join(silent)} have no content in the band {band} Hz: "
                "relative error and damage ratio are undefined"
            )

    def compare(self, response: TimeHistory) -> dict[str, ChannelMetrics]:
        """RMS error and pseudo-damage ratio of each of the target's channels in ``response``.

        Parameters
        ----------
        response
            A history with the target's sample rate and length, holding its channels.

        Raises
        ------
        InputError
            If the sample rate or length differs or a channel is missing (named).
        UnitError
            If a channel has different (non-empty) units in target and response.
        """
        _paired_channels(self.target, response, self.names)
        response_limited = band_limit(_rows(response, self.names), response.fs, self.band)
        errors = relative_rms_error(self.limited, response_limited)
        ratios = pseudo_damage(response_limited, self.slope) / self.damage
        return {
            name: ChannelMetrics(rms_error=float(error), damage_ratio=float(ratio))
            for name, error, ratio in zip(self.names, errors, ratios, strict=True)
        }


def compare(target: TimeHistory, response: TimeHistory, channels: Sequence[str] | None = None,
            *, band: tuple[float, float] = DEFAULT_BAND,
            slope: float = 5.0) -> dict[str, ChannelMetrics]:
    """RMS error and pseudo-damage ratio of each response channel against its target.

    Both histories are band-limited (:func:`band_limit`) first. Against one target many
    times, :class:`BandLimitedTarget` filters it once.

    Parameters
    ----------
    target, response
        Histories with the same sample rate and length.
    channels
        Channels to compare; by default every channel of the target that the response also has,
        in the target's order.
    band
        ``(low, high)`` band in Hz.
    slope
        Basquin exponent ``k`` of the pseudo-damage.

    Returns
    -------
    dict of str to ChannelMetrics
        One entry per compared channel, in order.

    Raises
    ------
    InputError
        If sample rates or lengths differ, a requested channel is missing or asked for twice
        (named), no channel is shared, the band or slope is invalid, or a band-limited target
        channel is zero.
    UnitError
        If a channel has different (non-empty) units in target and response.
    """
    names = _paired_channels(target, response, channels)
    return BandLimitedTarget(target, names, band=band, slope=slope).compare(response)


def _welch(values: FloatArray, fs: float, nperseg: int | None) -> tuple[FloatArray, FloatArray]:
    from scipy import signal

    n_samples = values.shape[-1]
    if n_samples < 2:
        raise InputError(f"a PSD needs at least 2 samples, got {n_samples}")
    if nperseg is None:
        segment = max(2, min(n_samples, round(_PSD_SEGMENT_SECONDS * fs)))
    else:
        segment = int(nperseg)
        if segment != nperseg or not 2 <= segment <= n_samples:
            raise InputError(
                f"nperseg must be an integer from 2 to the {n_samples} samples, got {nperseg!r}"
            )
    frequencies, density = signal.welch(values, fs=fs, nperseg=segment, axis=-1)
    return np.asarray(frequencies), np.asarray(density)


def psd(history: TimeHistory, channels: Sequence[str] | None = None, *,
        nperseg: int | None = None) -> tuple[FloatArray, FloatArray]:
    """One-sided power spectral density per channel (Welch, Hann window, half overlap).

    Parameters
    ----------
    history
        The signals.
    channels
        Channels to use, in order; by default all.
    nperseg
        Welch segment length in samples; by default 4 s of data, at most the whole signal.
        Longer segments resolve finer, shorter ones average more.

    Returns
    -------
    frequencies : numpy.ndarray
        Shape ``(n_f,)``, Hz.
    density : numpy.ndarray
        Shape ``(n_channels, n_f)``, (channel unit)**2 / Hz; its integral over frequency is the
        variance of the channel.

    Raises
    ------
    InputError
        If a channel is missing (named), the history has fewer than 2 samples, or ``nperseg`` is
        not an integer from 2 to the number of samples.
    """
    if channels is None:
        values = history.values
    else:
        missing = [name for name in channels if name not in history.names]
        if missing or not channels:
            raise InputError(
                f"channel(s) {', '.join(missing) or '(none asked for)'} not in the history; it "
                f"has {', '.join(history.names)}"
            )
        values = history.values[[history.index(name) for name in channels]]
    return _welch(values, history.fs, nperseg)


def psd_ratio_db(target: TimeHistory, response: TimeHistory,
                 channels: Sequence[str] | None = None, *,
                 band: tuple[float, float] = DEFAULT_BAND,
                 nperseg: int | None = None) -> tuple[FloatArray, FloatArray]:
    """PSD of the response over the PSD of the target, in dB, inside the band.

    Parameters
    ----------
    target, response
        Histories with the same sample rate and length.
    channels
        As in :func:`compare`.
    band
        ``(low, high)`` band in Hz (upper edge clipped below Nyquist); frequencies outside it
        are dropped.
    nperseg
        Welch segment length, as in :func:`psd`.

    Returns
    -------
    frequencies : numpy.ndarray
        Shape ``(n_f,)``, the Welch frequencies inside the band, Hz.
    ratio_db : numpy.ndarray
        Shape ``(n_channels, n_f)``, ``10 log10(PSD_r / PSD_t)``; 0 dB is a match. Where the
        target's PSD is exactly zero the ratio is ``inf`` (``nan`` if both are zero).

    Raises
    ------
    InputError
        As :func:`compare` and :func:`psd`, or if no Welch frequency falls inside the band.
    """
    low, high = _checked_band(band, target.fs)
    names = _paired_channels(target, response, channels)
    frequencies, density = _welch(
        np.concatenate((_rows(target, names), _rows(response, names))), target.fs, nperseg
    )
    inside = (frequencies >= low) & (frequencies <= high)
    if not inside.any():
        raise InputError(
            f"no PSD frequency inside the band {band} Hz at a resolution of "
            f"{frequencies[1]:.6g} Hz; use a longer nperseg"
        )
    n_channels = len(names)
    target_density = density[:n_channels, inside]
    response_density = density[n_channels:, inside]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio_db = 10.0 * np.log10(response_density / target_density)
    return frequencies[inside], np.asarray(ratio_db)
