"""Metrics: band limit, relative RMS error, rainflow pseudo-damage, compare, PSD."""

from __future__ import annotations

import numpy as np
import pytest
import rainflow
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from drivefiles import TimeHistory
from rig_models import CONTROL_CHANNELS
from rigdrive.errors import InputError, UnitError
from rigdrive.metrics import (
    DEFAULT_BAND,
    BandLimitedTarget,
    ChannelMetrics,
    band_limit,
    compare,
    damage_ratio,
    psd,
    psd_ratio_db,
    pseudo_damage,
    relative_rms_error,
)

FS = 256.0
CHANNELS = CONTROL_CHANNELS


def reference_damage(signal: np.ndarray, slope: float) -> float:
    """Pseudo-damage by the independent ``rainflow`` package (ranges, count 0.5 or 1)."""
    return float(sum(count * rng**slope for rng, _, count, _, _ in
                     rainflow.extract_cycles(signal)))


def in_band_noise(n_channels: int, n_samples: int, seed: int, fs: float = FS) -> np.ndarray:
    """Random signals with content only well inside the default band (2-30 Hz)."""
    from scipy import signal

    rng = np.random.default_rng(seed)
    sos = signal.butter(4, [2.0, 30.0], btype="bandpass", fs=fs, output="sos")
    return np.asarray(signal.sosfiltfilt(sos, rng.standard_normal((n_channels, n_samples))))


def history(values: np.ndarray, fs: float = FS, names: tuple[str, ...] = CHANNELS,
            units: tuple[str, ...] = ()) -> TimeHistory:
    return TimeHistory(values, fs, names[: len(values)], units)


# --- pseudo-damage against the independent rainflow package -----------------------------------

@settings(max_examples=300, deadline=None)
@given(
    # Samples on a fine grid, as from any converter: steps are 0 or at least one grid step.
    # (pyLife misses turning points whose neighbouring steps multiply to below the smallest
    # float, ~1e-324; see pseudo_damage's Notes.)
    counts=arrays(np.int64, st.integers(3, 300), elements=st.integers(-10**6, 10**6)),
    scale=st.sampled_from([1e-6, 1.0, 1e3]),
    slope=st.sampled_from([1.0, 2.0, 3.0, 3.5, 5.0, 8.0]),
)
def test_pseudo_damage_agrees_with_rainflow_package(
        counts: np.ndarray, scale: float, slope: float) -> None:
    signal = counts * (scale / 1024.0)
    expected = reference_damage(signal, slope)
    assert float(pseudo_damage(signal, slope)) == pytest.approx(expected, rel=1e-9, abs=1e-300)


@settings(max_examples=300, deadline=None)
@given(
    signal=arrays(np.float64, st.integers(3, 60), elements=st.integers(-3, 3).map(float)),
    slope=st.sampled_from([3.0, 5.0]),
)
def test_pseudo_damage_agrees_with_rainflow_package_on_plateaus_and_ties(
        signal: np.ndarray, slope: float) -> None:
    # Few levels: repeated samples, equal ranges and equal extremes everywhere.
    assert float(pseudo_damage(signal, slope)) == pytest.approx(
        reference_damage(signal, slope), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("slope", [3.0, 5.0, 7.0])
def test_pseudo_damage_of_long_random_signals_agrees_per_channel(seed: int, slope: float) -> None:
    rng = np.random.default_rng(seed)
    values = np.vstack([rng.standard_normal(20_000), in_band_noise(1, 20_000, seed)[0]])
    expected = [reference_damage(row, slope) for row in values]
    np.testing.assert_allclose(pseudo_damage(values, slope), expected, rtol=1e-9)


@pytest.mark.parametrize("slope", [3.0, 5.0])
@pytest.mark.parametrize("periods", [1, 4, 25])
def test_pseudo_damage_of_cosine_is_one_full_cycle_per_period(slope: float, periods: int) -> None:
    # A cos over N whole periods, both ends at a peak: turning points A, -A, A, ..., A give
    # N-1 closed cycles of range 2A plus a residue A, -A, A of two half cycles: N (2A)^k.
    amplitude, samples_per_period = 2.5, 64
    phase = 2 * np.pi * np.arange(periods * samples_per_period + 1) / samples_per_period
    damage = float(pseudo_damage(amplitude * np.cos(phase), slope))
    assert damage == pytest.approx(periods * (2 * amplitude) ** slope, rel=1e-12)


@pytest.mark.parametrize("slope", [3.0, 5.0])
@pytest.mark.parametrize("periods", [1, 4, 25])
def test_pseudo_damage_of_sine_counts_the_rise_from_zero_as_residue(
        slope: float, periods: int) -> None:
    # A sin over N whole periods starts and ends at 0: turning points 0, A, -A, ..., A, -A, 0.
    # N-1 closed cycles of range 2A; residue 0, A, -A, 0 = half cycles of A, 2A and A:
    # D = (N - 1/2) (2A)^k + A^k, not N (2A)^k.
    amplitude, samples_per_period = 2.5, 64
    phase = 2 * np.pi * np.arange(periods * samples_per_period + 1) / samples_per_period
    damage = float(pseudo_damage(amplitude * np.sin(phase), slope))
    expected = (periods - 0.5) * (2 * amplitude) ** slope + amplitude**slope
    assert damage == pytest.approx(expected, rel=1e-12)


def test_pseudo_damage_counts_a_single_ramp_as_half_a_cycle() -> None:
    # ASTM E1049: a lone reversal pair is a half cycle. (rainflow.extract_cycles yields
    # nothing for two samples, which is why the property tests start at three.)
    assert float(pseudo_damage(np.array([1.0, 3.0]), 5.0)) == pytest.approx(0.5 * 2.0**5)
    assert float(pseudo_damage(np.array([4.0]), 5.0)) == 0.0
    assert float(pseudo_damage(np.full(50, 7.0), 5.0)) == 0.0


def test_pseudo_damage_shapes() -> None:
    values = in_band_noise(3, 2000, seed=5)
    per_channel = pseudo_damage(values)
    assert per_channel.shape == (3,)
    assert pseudo_damage(values[1]).shape == ()
    assert float(pseudo_damage(values[1])) == pytest.approx(per_channel[1], rel=1e-15)


@pytest.mark.parametrize(
    ("values", "slope"),
    [(np.zeros((2, 2, 10)), 5.0), (np.zeros((2, 0)), 5.0), (np.array([0.0, np.nan, 1.0]), 5.0),
     (np.arange(10.0), 0.0), (np.arange(10.0), -3.0), (np.arange(10.0), float("nan"))],
)
def test_pseudo_damage_rejects_bad_input(values: np.ndarray, slope: float) -> None:
    with pytest.raises(InputError):
        pseudo_damage(values, slope)


# --- damage ratio and RMS error ----------------------------------------------------------------

@pytest.mark.parametrize("scale", [0.5, 0.9, 1.0, 1.3])
@pytest.mark.parametrize("slope", [3.0, 5.0])
def test_damage_ratio_of_scaled_signal_is_scale_to_the_slope(scale: float, slope: float) -> None:
    target = in_band_noise(2, 5000, seed=7)
    np.testing.assert_allclose(damage_ratio(target, scale * target, slope), scale**slope,
                               rtol=1e-12)


def test_damage_ratio_rejects_target_without_damage_and_shape_mismatch() -> None:
    response = in_band_noise(2, 100, seed=1)
    target = response.copy()
    target[1] = 3.0
    with pytest.raises(InputError, match=r"channel index \[1\]"):
        damage_ratio(target, response)
    with pytest.raises(InputError, match="same shape"):
        damage_ratio(target, response[:, :50])


def test_relative_rms_error_of_exact_zero_and_scaled_response() -> None:
    target = in_band_noise(3, 4000, seed=2)
    np.testing.assert_array_equal(relative_rms_error(target, target), 0.0)
    np.testing.assert_allclose(relative_rms_error(target, np.zeros_like(target)), 1.0,
                               rtol=1e-14)
    np.testing.assert_allclose(relative_rms_error(target, 1.1 * target), 0.1, rtol=1e-12)
    assert relative_rms_error(target[0], 0.8 * target[0]).shape == ()


def test_relative_rms_error_along_another_axis() -> None:
    target = in_band_noise(2, 1000, seed=3)
    errors = relative_rms_error(target.T, 1.25 * target.T, axis=0)
    np.testing.assert_allclose(errors, 0.25, rtol=1e-12)


def test_relative_rms_error_rejects_silent_target_and_shape_mismatch() -> None:
    target = in_band_noise(2, 100, seed=4)
    target[0] = 0.0
    with pytest.raises(InputError, match=r"channel index \[0\]"):
        relative_rms_error(target, target + 1.0)
    with pytest.raises(InputError, match="same shape"):
        relative_rms_error(target, target[:1])
    with pytest.raises(InputError, match="axis 2"):
        relative_rms_error(target, target, axis=2)


# --- band limit -------------------------------------------------------------------------------

def test_band_limit_passes_in_band_sine_without_lag_and_removes_out_of_band() -> None:
    time = np.arange(round(60 * FS)) / FS
    in_band = np.sin(2 * np.pi * 8.0 * time)
    below = 2.0 + 0.3 * time + np.sin(2 * np.pi * 0.02 * time)
    above = np.sin(2 * np.pi * 110.0 * time)
    limited = band_limit(in_band + below + above, FS)
    core = slice(round(5 * FS), -round(5 * FS))   # away from the ends
    # Zero phase: the in-band sine comes through in place, at full amplitude.
    np.testing.assert_allclose(limited[core], in_band[core], atol=2e-3)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_band_limit_keeps_an_in_band_segment_that_does_not_end_at_rest(seed: int) -> None:
    # 60 s cut from the middle of a longer in-band random signal: it starts and ends anywhere.
    # The band limit must leave it nearly unchanged, edges included (scipy's default odd
    # padding changes such segments by 5-14 % RMS).
    segment = in_band_noise(1, round(180 * FS), seed)[0, round(60 * FS):round(120 * FS)]
    change = relative_rms_error(segment, band_limit(segment, FS))
    assert change < 0.015


def test_band_limit_filters_rows_and_clips_the_upper_edge_below_nyquist() -> None:
    fs = 64.0   # Nyquist 32 Hz: the default 50 Hz edge must be clipped, not rejected
    time = np.arange(round(40 * fs)) / fs
    values = np.vstack([np.sin(2 * np.pi * 5.0 * time), 1.0 + np.cos(2 * np.pi * 3.0 * time)])
    limited = band_limit(values, fs, DEFAULT_BAND)
    core = slice(round(5 * fs), -round(5 * fs))
    np.testing.assert_allclose(limited[:, core], values[:, core] - [[0.0], [1.0]], atol=2e-3)
    np.testing.assert_allclose(band_limit(values.T, fs, axis=0), limited.T, atol=1e-12)


@pytest.mark.parametrize(("shape", "axis"), [((9, 20000), -1), ((3000, 2), 0), ((2, 2, 700), 2)])
def test_band_limit_is_scipys_zero_phase_filter_of_the_detrended_mirrored_signal(
        shape: tuple[int, ...], axis: int) -> None:
    """The compiled filter is scipy's: ``sosfiltfilt`` of the detrended signal with an even
    extension of three periods of the low edge (rows in blocks of four lanes, and a rest)."""
    from scipy import signal

    from rigdrive.metrics import remove_linear_trend

    rng = np.random.default_rng(31)
    ramp = np.arange(shape[axis], dtype=float).reshape(
        [-1 if i == axis % len(shape) else 1 for i in range(len(shape))])
    values = rng.standard_normal(shape) + 1e-3 * ramp + 2.0
    band = (1.0, 40.0)
    sos = signal.butter(4, band, btype="bandpass", fs=FS, output="sos")
    rows = remove_linear_trend(np.moveaxis(values, axis, -1))
    padlen = min(shape[axis] - 1, round(3 * FS / band[0]))
    expected = np.moveaxis(signal.sosfiltfilt(sos, rows, padtype="even", padlen=padlen), -1, axis)
    limited = band_limit(values, FS, band, axis=axis)
    assert np.abs(limited - expected).max() < 1e-10 * np.abs(expected).max()


@pytest.mark.parametrize("band", [(5.0, 2.0), (0.0, 50.0), (-1.0, 50.0), (float("nan"), 50.0),
                                  (40.0, 60.0), (1.0,), "low-high"])
def test_band_limit_rejects_bad_band(band: tuple[float, float]) -> None:
    with pytest.raises(InputError, match="band"):
        band_limit(np.zeros(1000), 64.0, band)


@pytest.mark.parametrize("shape_and_axis", [((3, 500), -1), ((500,), 0), ((2, 400, 3), 1),
                                            ((2, 1), -1), ((1, 2), -1), ((4, 3), -1)])
def test_linear_trend_removal_matches_scipy_detrend(
        shape_and_axis: tuple[tuple[int, ...], int]) -> None:
    from scipy import signal

    from rigdrive.metrics import remove_linear_trend

    shape, axis = shape_and_axis
    values = np.random.default_rng(8).standard_normal(shape) + 5.0
    values += 0.1 * np.arange(shape[axis]).reshape([-1 if i == axis % len(shape) else 1
                                                    for i in range(len(shape))])
    np.testing.assert_allclose(remove_linear_trend(values, axis),
                               signal.detrend(values, axis=axis, type="linear"), atol=1e-10)


def test_band_limit_rejects_too_short_and_non_finite() -> None:
    with pytest.raises(InputError, match="at least 2 samples"):
        band_limit(np.zeros(1), FS)
    with pytest.raises(InputError, match="finite"):
        band_limit(np.array([0.0, np.inf, 1.0]), FS)
    with pytest.raises(InputError, match="axis 2"):
        band_limit(np.zeros((2, 100)), FS, axis=2)
    with pytest.raises(InputError, match="axis"):
        band_limit(np.float64(1.0), FS)


# --- compare ----------------------------------------------------------------------------------

def test_compare_ignores_offset_and_drift_of_the_response() -> None:
    target_values = in_band_noise(4, round(120 * FS), seed=11)
    time = np.arange(target_values.shape[1]) / FS
    offset_and_drift = np.array([[3.0], [-1.0], [0.5], [10.0]]) + 0.05 * time
    response = history(target_values + offset_and_drift)
    # Without the band limit the offset alone would be a huge error.
    assert relative_rms_error(target_values, response.values).min() > 1.0
    metrics = compare(history(target_values), response)
    assert list(metrics) == list(CHANNELS)
    for channel_metrics in metrics.values():
        assert channel_metrics.rms_error < 1e-3
        assert channel_metrics.damage_ratio == pytest.approx(1.0, abs=1e-3)


def test_compare_of_scaled_response_is_exact_after_band_limit() -> None:
    target_values = in_band_noise(2, round(30 * FS), seed=12)
    metrics = compare(history(target_values), history(1.1 * target_values), slope=3.0)
    for channel_metrics in metrics.values():
        assert channel_metrics.rms_error == pytest.approx(0.1, rel=1e-9)
        assert channel_metrics.damage_ratio == pytest.approx(1.1**3, rel=1e-9)
    assert metrics["acc_z_FL"].as_dict() == {
        "rms_error": metrics["acc_z_FL"].rms_error,
        "damage_ratio": metrics["acc_z_FL"].damage_ratio,
    }
    assert isinstance(metrics["acc_z_FL"], ChannelMetrics)


def test_compare_defaults_to_shared_channels_in_target_order() -> None:
    values = in_band_noise(4, round(20 * FS), seed=13)
    target = TimeHistory(values[:3], FS, ("acc_z_RR", "acc_z_FL", "acc_z_FR"))
    response = TimeHistory(values[[1, 2, 3]], FS, ("acc_z_FL", "acc_y_FL", "acc_z_RR"))
    metrics = compare(target, response)
    assert list(metrics) == ["acc_z_RR", "acc_z_FL"]
    # Channels are paired by name, not by row: acc_z_FL is row 1 of the target and row 0 of
    # the response, the same samples.
    assert metrics["acc_z_FL"].rms_error == 0.0
    assert metrics["acc_z_RR"].rms_error > 0.5
    only = compare(target, response, ["acc_z_FL"])
    assert list(only) == ["acc_z_FL"]


def test_band_limited_target_judges_every_response_as_compare_does() -> None:
    values = in_band_noise(4, round(30 * FS), seed=21)
    target = history(values)
    judged = BandLimitedTarget(target, band=(1.0, 40.0), slope=3.0)
    for seed, scale in ((22, 0.1), (23, 0.5)):
        response = history(values + scale * in_band_noise(4, values.shape[1], seed=seed))
        assert judged.compare(response) == compare(target, response, band=(1.0, 40.0),
                                                   slope=3.0)
    reordered = TimeHistory(values[::-1], FS, CHANNELS[::-1])
    assert all(m.rms_error == 0.0 for m in judged.compare(reordered).values())
    with pytest.raises(InputError, match="acc_z_RR"):
        judged.compare(TimeHistory(values[:3], FS, CHANNELS[:3]))
    with pytest.raises(InputError, match="samples"):
        judged.compare(history(values[:, :-1]))
    with pytest.raises(InputError, match="no content"):
        BandLimitedTarget(history(np.ones_like(values)))
    with pytest.raises(InputError, match="acc_z_FL asked for more than once"):
        compare(target, target, ["acc_z_FL", "acc_z_FR", "acc_z_FL"])


def test_compare_changes_with_band_and_slope() -> None:
    target_values = in_band_noise(1, round(30 * FS), seed=14)
    time = np.arange(target_values.shape[1]) / FS
    disturbance = 0.3 * np.sin(2 * np.pi * 90.0 * time)
    target, response = history(target_values), history(target_values + disturbance)
    wide = compare(target, response, band=(0.5, 120.0))["acc_z_FL"]
    narrow = compare(target, response)["acc_z_FL"]
    assert wide.rms_error > 0.1
    assert narrow.rms_error < 1e-2
    steep = compare(target, history(1.2 * target_values), slope=8.0)["acc_z_FL"]
    assert steep.damage_ratio == pytest.approx(1.2**8, rel=1e-9)


def test_compare_names_what_does_not_match() -> None:
    values = in_band_noise(2, 2000, seed=15)
    target = history(values)
    with pytest.raises(InputError, match=r"256 Hz.*512 Hz"):
        compare(target, history(values, fs=512.0))
    with pytest.raises(InputError, match=r"2000 samples.*1999"):
        compare(target, history(values[:, :-1]))
    with pytest.raises(InputError, match=r"acc_z_RL.*missing from the target"):
        compare(target, history(in_band_noise(3, 2000, seed=1)), ["acc_z_FL", "acc_z_RL"])
    with pytest.raises(InputError, match=r"acc_z_FR.*missing from the response"):
        compare(target, history(values[:1]), ["acc_z_FR"])
    with pytest.raises(InputError, match="share no channel"):
        compare(target, TimeHistory(values, FS, ("a", "b")))
    with pytest.raises(UnitError, match="acc_z_FR"):
        compare(history(values, units=("m/s^2", "m/s^2")), history(values, units=("m/s^2", "g")))
    silent = values.copy()
    silent[1] = 4.0
    with pytest.raises(InputError, match=r"acc_z_FR.*no content in the band"):
        compare(history(silent), history(values))
    with pytest.raises(InputError, match="slope"):
        compare(target, target, slope=0.0)


# --- PSD --------------------------------------------------------------------------------------

def test_psd_of_sine_peaks_at_its_frequency_and_holds_its_power() -> None:
    time = np.arange(round(64 * FS)) / FS
    amplitude, frequency = 3.0, 12.5
    sine = TimeHistory(amplitude * np.sin(2 * np.pi * frequency * time), FS, ("acc_z_FL",))
    frequencies, density = psd(sine)
    assert density.shape == (1, frequencies.size)
    assert frequencies[1] == pytest.approx(1 / 4.0)   # default segment: 4 s
    assert frequencies[np.argmax(density[0])] == pytest.approx(frequency)
    power = np.sum(density[0]) * frequencies[1]
    assert power == pytest.approx(amplitude**2 / 2, rel=0.02)


def test_psd_parseval_on_noise() -> None:
    rng = np.random.default_rng(21)
    values = np.vstack([rng.standard_normal(round(120 * FS)) * 2.0,
                        in_band_noise(1, round(120 * FS), seed=21)[0]])
    frequencies, density = psd(history(values))
    variance = np.sum(density, axis=1) * (frequencies[1] - frequencies[0])
    np.testing.assert_allclose(variance, values.var(axis=1), rtol=0.03)


def test_psd_channels_segment_length_and_errors() -> None:
    values = in_band_noise(3, round(2 * FS), seed=22)   # 2 s: shorter than the default segment
    signals = history(values)
    frequencies, density = psd(signals, ["acc_z_RL", "acc_z_FL"])
    assert frequencies[1] == pytest.approx(1 / 2.0)
    np.testing.assert_allclose(density, psd(signals)[1][[2, 0]], rtol=1e-12)
    frequencies, _ = psd(signals, nperseg=128)
    assert frequencies[1] == pytest.approx(FS / 128)
    with pytest.raises(InputError, match="acc_z_RR"):
        psd(signals, ["acc_z_RR"])
    for bad in (1, 10_000, 64.5):
        with pytest.raises(InputError, match="nperseg"):
            psd(signals, nperseg=bad)  # type: ignore[arg-type]


def test_psd_ratio_db_of_doubled_response_is_six_db_inside_the_band() -> None:
    values = in_band_noise(2, round(60 * FS), seed=23)
    frequencies, ratio = psd_ratio_db(history(values), history(2.0 * values))
    assert frequencies.min() >= DEFAULT_BAND[0]
    assert frequencies.max() <= DEFAULT_BAND[1]
    assert ratio.shape == (2, frequencies.size)
    np.testing.assert_allclose(ratio, 20 * np.log10(2.0), rtol=1e-9)


def test_psd_ratio_db_locates_a_response_excess() -> None:
    values = in_band_noise(1, round(60 * FS), seed=24)
    time = np.arange(values.shape[1]) / FS
    response = values + 0.5 * np.sin(2 * np.pi * 20.0 * time)
    frequencies, ratio = psd_ratio_db(history(values), history(response), band=(1.0, 40.0))
    assert frequencies.min() >= 1.0
    assert frequencies.max() <= 40.0
    assert frequencies[np.argmax(ratio[0])] == pytest.approx(20.0)
    assert np.median(np.abs(ratio[0])) < 0.5


def test_psd_ratio_db_checks_like_compare() -> None:
    values = in_band_noise(2, 2000, seed=25)
    with pytest.raises(InputError, match="Hz"):
        psd_ratio_db(history(values), history(values, fs=2 * FS))
    with pytest.raises(InputError, match="acc_z_RL"):
        psd_ratio_db(history(values), history(values), ["acc_z_RL"])
    with pytest.raises(InputError, match="band"):
        psd_ratio_db(history(values), history(values), band=(200.0, 300.0))
