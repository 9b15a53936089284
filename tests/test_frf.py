"""Frequency responses measured on the rig: the local fit, the Welch H1, inverses, filters,
identification drives and the projection into the rig's limits.

Every estimate is checked against an exact answer: the linear rig model's own frequency
response (``rig_models.drive_frequency_response``), a known FIR system, a pure gain or delay.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from scipy import signal

from drivefiles import TimeHistory
from rig_models import RigModel, drive_frequency_response, scale_parameters
from rigdrive.errors import InputError
from rigdrive.frf import (
    IDENTIFICATION_KNEE,
    IDENTIFICATION_LIMIT_SHARE,
    IDENTIFICATION_RMS,
    LOCAL_HALF_WIDTH,
    LOCAL_ORDER,
    TIKHONOV,
    CrossSpectra,
    FirFilterBank,
    FrequencyFilter,
    LocalFrf,
    band_weight,
    identification_noise,
    pink_noise_drive,
    tikhonov_inverse,
)
from rigdrive.inverse import DRIVE_CHANNELS, limit_usage, predicted_pan, project_into_limits

FS = 1024.0
#: Band the local fit estimates in; the random drives cover (0.5, 50) Hz, so every local
#: window (a few hundredths of a Hz wide on long records) is excited.
BAND = (1.0, 40.0)
DRIVE_BAND = (0.5, 50.0)
#: Long enough that the body modes (2.4-2.6 Hz, zeta ~0.09) are resolved by the local
#: quadratic over 2 R + 1 bins; rest at the end so that the record ends at rest.
LONG_SECONDS, REST_SECONDS = 120.0, 4.0

DrivePair = tuple[np.ndarray, np.ndarray]


def _relative(estimate: np.ndarray, exact: np.ndarray) -> np.ndarray:
    """Per frequency, ``||estimate - exact|| / ||exact||`` (Frobenius over the matrix)."""
    return np.asarray(np.linalg.norm(estimate - exact, axis=(1, 2))
                      / np.linalg.norm(exact, axis=(1, 2)))


def _history(values: np.ndarray) -> TimeHistory:
    return TimeHistory(values, FS, DRIVE_CHANNELS, ("m",) * 4)


@pytest.fixture(scope="module")
def make_pair(random_drive: Callable[..., np.ndarray],
              play_linear: Callable[[RigModel, np.ndarray], np.ndarray],
              truth: RigModel) -> Callable[..., DrivePair]:
    """``make_pair(seconds, seed, common=False) -> (drive, response)`` on the linear truth rig:
    random drives faded in, then ``REST_SECONDS`` of rest so that the record starts and ends
    at rest; ``common`` plays one channel's drive on all four (fully correlated drives)."""
    def make(seconds: float, seed: int, common: bool = False) -> DrivePair:
        drive = random_drive(FS, seconds, band=DRIVE_BAND, seed=seed, taper=1.0)
        if common:
            drive = np.repeat(drive[:1], 4, axis=0)
        drive = np.concatenate([drive, np.zeros((4, round(REST_SECONDS * FS)))], axis=1)
        return drive, play_linear(truth, drive)

    return make


@pytest.fixture(scope="module")
def long_pair(make_pair: Callable[..., DrivePair]) -> DrivePair:
    return make_pair(LONG_SECONDS, 11)


@pytest.fixture(scope="module")
def short_pairs(make_pair: Callable[..., DrivePair]) -> list[DrivePair]:
    return [make_pair(16.0, seed) for seed in (21, 22, 23)]


def _fitted(pairs: list[DrivePair], prior: RigModel) -> LocalFrf:
    estimate = LocalFrf.for_record(pairs[0][0].shape[1], FS, BAND, prior)
    for drive, response in pairs:
        estimate.add(drive, response)
    return estimate


# -- LocalFrf ------------------------------------------------------------------------------

def test_local_frf_recovers_the_linear_rigs_response_not_its_prior(
        long_pair: DrivePair, nominal: RigModel, truth: RigModel) -> None:
    estimate = _fitted([long_pair], nominal)
    h, coherence = estimate.solve()
    f = estimate.frequencies
    assert estimate.half_width == pytest.approx(LOCAL_HALF_WIDTH * FS / long_pair[0].shape[1])
    assert f[0] == pytest.approx(BAND[0]) and f[-1] <= BAND[1] + estimate.half_width
    assert np.allclose(np.diff(f), estimate.half_width) and f.size > 100
    exact = drive_frequency_response(truth, f)
    error = _relative(h, exact)
    # Measured 0.5 % at the body modes (the local quadratic's bias), 2e-4 above 4 Hz.
    assert error.max() < 0.01, f"{error.max():.3%} at {f[error.argmax()]:.2f} Hz"
    assert error[f > 4.0].max() < 1e-3
    # The prior (the model file) is far off: the estimate comes from the data.
    assert _relative(estimate.prior, exact).max() > 0.5
    assert coherence.shape == (f.size, 4)
    assert coherence.min() > 0.999


def test_local_frf_coherence_falls_with_measurement_noise_as_least_squares_predicts(
        long_pair: DrivePair, nominal: RigModel, truth: RigModel) -> None:
    drive, response = long_pair
    sigma = 0.5  # m/s^2, white; the response is ~5 m/s^2 rms, mostly at high frequency
    noisy = response + sigma * np.random.default_rng(5).standard_normal(response.shape)
    estimate = _fitted([(drive, noisy)], nominal)
    h, coherence = estimate.solve()
    clean_coherence = _fitted([long_pair], nominal).solve()[1]
    assert coherence.min() < 0.8 < clean_coherence.min()
    assert np.all(coherence <= clean_coherence + 1e-9)
    # Least squares with p parameters over N bins leaves sigma^2 n (N - p) of noise per
    # output and frequency: the coherence deficit is that share of the measured power.
    bins, parameters = 2 * LOCAL_HALF_WIDTH + 1, 4 * (LOCAL_ORDER + 1)
    deficit = sigma**2 * drive.shape[1] * (bins - parameters) / estimate.response_power
    assert np.mean(1.0 - coherence) == pytest.approx(np.mean(deficit), rel=0.2)
    # Noise costs accuracy, but the estimate stays close where the response is strong.
    exact = drive_frequency_response(truth, estimate.frequencies)
    assert np.median(_relative(h, exact)) < 0.05


def test_local_frf_normal_equations_are_sums_over_pairs(short_pairs: list[DrivePair],
                                                        nominal: RigModel) -> None:
    forward = _fitted(short_pairs, nominal)
    backward = _fitted(short_pairs[::-1], nominal)
    alone = [_fitted([pair], nominal) for pair in short_pairs]
    assert forward.pairs == backward.pairs == 3
    for name in ("normal", "right", "response_power"):
        summed = sum(getattr(a, name) for a in alone)
        scale = np.abs(getattr(forward, name)).max()
        assert np.allclose(getattr(forward, name), getattr(backward, name), rtol=0,
                           atol=1e-12 * scale), name
        assert np.allclose(getattr(forward, name), summed, rtol=0, atol=1e-12 * scale), name
    h_forward, c_forward = forward.solve()
    h_backward, c_backward = backward.solve()
    assert np.allclose(h_forward, h_backward, rtol=1e-9, atol=0)
    assert np.allclose(c_forward, c_backward, rtol=0, atol=1e-9)


def test_local_frf_prior_does_not_matter_where_the_drives_excite(
        long_pair: DrivePair, nominal: RigModel) -> None:
    other = scale_parameters(nominal, name="far off", mass=1.6, tyre_stiffness=0.6,
                             actuator_frequency=0.6)
    fit_nominal, fit_other = _fitted([long_pair], nominal), _fitted([long_pair], other)
    assert _relative(fit_other.prior, fit_nominal.prior).max() > 0.5
    h_nominal, h_other_prior = fit_nominal.solve()[0], fit_other.solve()[0]
    # Measured 2e-5 (at the body modes, where the local quadratic's bias reads as noise).
    assert _relative(h_other_prior, h_nominal).max() < 1e-3


def test_local_frf_correlated_drives_give_the_response_in_the_excited_direction(
        make_pair: Callable[..., DrivePair], nominal: RigModel, truth: RigModel) -> None:
    drive, response = make_pair(LONG_SECONDS, 12, common=True)
    estimate = _fitted([(drive, response)], nominal)
    h, _ = estimate.solve()
    together = np.ones(4)  # the only direction this pair moves the pans in
    exact = drive_frequency_response(truth, estimate.frequencies) @ together
    error = np.linalg.norm(h @ together - exact, axis=1) / np.linalg.norm(exact, axis=1)
    assert error.max() < 0.01
    assert np.all(np.isfinite(h))


def test_local_frf_takes_the_prior_where_no_pair_excites(
        make_pair: Callable[..., DrivePair], nominal: RigModel) -> None:
    """Fully correlated drives say nothing about a difference between the pans: there the
    estimate is the model file's response (its prior), whatever the noise of the pair.

    The pair here is noise free, as on a simulated rig without sensor noise."""
    drive, response = make_pair(20.0, 13, common=True)
    estimate = _fitted([(drive, response)], nominal)
    h, _ = estimate.solve()
    for difference in (np.array([1.0, -1.0, 0.0, 0.0]), np.array([1.0, 1.0, -1.0, -1.0])):
        prior = estimate.prior @ difference
        ratio = np.linalg.norm(h @ difference, axis=1) / np.linalg.norm(prior, axis=1)
        error = np.linalg.norm(h @ difference - prior, axis=1) / np.linalg.norm(prior, axis=1)
        assert error.max() < 0.01, (
            f"H {difference} is {np.median(ratio):.3g} of the prior's (median over "
            f"frequency), off it by up to {error.max():.0%}")


def test_local_frf_pools_pairs_of_different_lengths(
        short_pairs: list[DrivePair], make_pair: Callable[..., DrivePair], nominal: RigModel,
        truth: RigModel) -> None:
    """An identification run and target-length drives: one fit, windows of one width."""
    estimate = _fitted(short_pairs[:1], nominal)
    longer = make_pair(36.0, 24)
    estimate.add(*longer)
    h, coherence = estimate.solve()
    f = estimate.frequencies
    error = _relative(h, drive_frequency_response(truth, f))
    # Windows 0.6 Hz wide either side: a few per cent of bias at the modes below 8 Hz.
    assert error.max() < 0.5
    assert error[f > 8.0].max() < 1e-3
    assert coherence[f > 8.0].min() > 0.999
    alone = _fitted(short_pairs[:1], nominal)
    # The longer record brings twice the bins into each window.
    assert np.all(estimate.bins_seen == pytest.approx(3 * alone.bins_seen, rel=0.1))


def test_local_frf_refuses_short_records_wrong_shapes_and_no_pairs(nominal: RigModel) -> None:
    with pytest.raises(InputError, match="too short"):
        LocalFrf.for_record(40, FS, BAND, nominal)  # windows wider than the band
    n = round(20 * FS)
    estimate = LocalFrf.for_record(n, FS, BAND, nominal)
    with pytest.raises(InputError, match="no drive/response pair"):
        estimate.solve()
    with pytest.raises(InputError, match="too short"):
        estimate.add(np.zeros((4, n // 20)), np.zeros((4, n // 20)))  # shorter than a window
    for drive, response in (((4, n), (4, n - 1)), ((3, n), (3, n)), ((4, n), (8, n)),
                            ((n,), (n,))):
        with pytest.raises(InputError, match="pairs of"):
            estimate.add(np.zeros(drive), np.zeros(response))
    assert estimate.pairs == 0
    assert not estimate.normal.any()


def test_local_frf_refuses_a_record_too_short_for_the_bands_low_edge(nominal: RigModel) -> None:
    """On 2 s the local window (R = 12 bins of 0.5 Hz either side) first fits at 9 Hz: the
    record cannot measure 1-9 Hz, which a 1-40 Hz estimate must not leave out silently."""
    with pytest.raises(InputError, match="too short"):
        LocalFrf.for_record(round(2 * FS), FS, BAND, nominal)


# -- tikhonov_inverse ----------------------------------------------------------------------

def _well_conditioned(n_f: int, n_out: int, n_in: int, seed: int) -> np.ndarray:
    """Random complex matrices with singular values in 1-2 (condition number <= 2)."""
    rng = np.random.default_rng(seed)

    def unitary(n: int) -> np.ndarray:
        q, _ = np.linalg.qr(rng.standard_normal((n_f, n, n))
                            + 1j * rng.standard_normal((n_f, n, n)))
        return q

    singular = rng.uniform(1.0, 2.0, (n_f, n_in))
    left = unitary(n_out)[:, :, :n_in]
    return np.asarray(left * singular[:, None, :] @ np.conj(unitary(n_in).transpose(0, 2, 1)))


def test_tikhonov_inverse_of_a_well_conditioned_response_is_its_inverse() -> None:
    h = _well_conditioned(50, 4, 4, seed=1)
    exact = np.linalg.inv(h)
    inverse = tikhonov_inverse(h, relative=1e-6)
    assert np.all(_relative(inverse, exact) < 1e-3)
    # More outputs than inputs: the least-squares (left) inverse.
    tall = _well_conditioned(20, 6, 4, seed=2)
    assert np.allclose(tikhonov_inverse(tall, relative=1e-6) @ tall, np.eye(4), atol=1e-5)


def test_tikhonov_inverse_shrinks_by_the_regularisation_exactly() -> None:
    """For ``H = c U`` (U unitary) the regularised inverse is ``U^H / (c (1 + relative))``."""
    unitary = _well_conditioned(10, 4, 4, seed=3)
    unitary /= np.linalg.norm(unitary, ord=2, axis=(1, 2))[:, None, None]
    u, _, vh = np.linalg.svd(unitary)
    unitary = u @ vh
    h = 7.5 * unitary
    expected = np.linalg.inv(h) / (1.0 + TIKHONOV)
    assert np.allclose(tikhonov_inverse(h), expected, rtol=1e-10, atol=0)
    assert np.all(_relative(tikhonov_inverse(h), np.linalg.inv(h)) <= 1e-3)


def test_tikhonov_inverse_is_zero_where_the_response_is_zero() -> None:
    h = _well_conditioned(5, 4, 4, seed=4)
    h[0] = 0.0  # DC of an acceleration
    h[3] = 0.0
    inverse = tikhonov_inverse(h)
    assert np.all(np.isfinite(inverse))
    assert not inverse[0].any() and not inverse[3].any()
    assert np.all(_relative(inverse[[1, 2, 4]], np.linalg.inv(h[[1, 2, 4]])) < 0.01)


# -- band_weight and FrequencyFilter -------------------------------------------------------

def test_band_weight_is_one_inside_zero_beyond_the_roll_off_monotone_between() -> None:
    f = np.linspace(0.0, 100.0, 100001)
    band, roll_off = (2.0, 40.0), 0.25
    weight = band_weight(f, band, roll_off)
    inside = (f >= band[0]) & (f <= band[1])
    assert np.all(weight[inside] == 1.0)
    assert np.all(weight[(f <= band[0] / 1.25) | (f >= band[1] * 1.25)] == 0.0)
    lower = (f >= band[0] / 1.25) & (f <= band[0])
    upper = (f >= band[1]) & (f <= band[1] * 1.25)
    assert np.all(np.diff(weight[lower]) >= 0) and np.all(np.diff(weight[upper]) <= 0)
    between = (f > band[0] / 1.25) & (f < band[0]) | (f > band[1]) & (f < band[1] * 1.25)
    assert np.all((weight[between] > 0) & (weight[between] < 1))
    # Continuous: no step anywhere along a fine grid.
    assert np.abs(np.diff(weight)).max() < 0.01
    sharp = band_weight(f, band, 0.0)
    assert np.array_equal(sharp, inside.astype(float))


def _tapered_sines(frequencies: tuple[float, ...], seconds: float) -> np.ndarray:
    t = np.arange(round(seconds * FS)) / FS
    return np.vstack([np.sin(2 * np.pi * f * t) for f in frequencies]) * signal.windows.hann(
        t.size)


FILTER_GRID = np.linspace(0.0, 200.0, 4001)


@pytest.mark.parametrize("roll_off", [0.0, 0.25])
def test_frequency_filter_reproduces_a_gain_per_channel(roll_off: float) -> None:
    gain = np.zeros((FILTER_GRID.size, 2, 2), dtype=complex)
    gain[:, 0, 0], gain[:, 1, 1] = 2.5, -0.5
    values = _tapered_sines((10.0, 7.0), 20.0)
    out = FrequencyFilter(FILTER_GRID, gain, (1.0, 40.0), roll_off).apply(values, FS)
    assert out.shape == values.shape
    assert np.abs(out - np.array([[2.5], [-0.5]]) * values).max() < 1e-3


def test_frequency_filter_reproduces_a_pure_delay() -> None:
    delay = 0.0123  # s, not a whole number of samples
    response = np.exp(-2j * np.pi * FILTER_GRID * delay)[:, None, None]
    seconds = 20.0
    values = _tapered_sines((10.0,), seconds)
    out = FrequencyFilter(FILTER_GRID, response, (1.0, 40.0)).apply(values, FS)
    t = np.arange(values.shape[1]) / FS
    delayed = np.sin(2 * np.pi * 10.0 * (t - delay)) * np.interp(
        t - delay, t, signal.windows.hann(t.size))
    assert np.abs(out[0] - delayed).max() < 1e-3
    # The delay is there: the undelayed sine is far off.
    assert np.abs(out[0] - values[0]).max() > 0.5


def test_frequency_filter_passes_nothing_outside_its_band_or_its_grid() -> None:
    identity = np.ones((FILTER_GRID.size, 1, 1), dtype=complex)
    for frequency, roll_off in ((60.0, 0.25), (0.3, 0.25), (45.0, 0.0), (0.8, 0.0)):
        values = _tapered_sines((frequency,), 40.0)
        out = FrequencyFilter(FILTER_GRID, identity, (1.0, 40.0), roll_off).apply(values, FS)
        assert np.abs(out).max() < 1e-3, frequency
    # Beyond the response's own grid (here up to 30 Hz) the filter is zero too.
    short_grid = np.linspace(0.0, 30.0, 301)
    values = _tapered_sines((35.0,), 20.0)
    out = FrequencyFilter(short_grid, np.ones((301, 1, 1), dtype=complex),
                          (1.0, 40.0)).apply(values, FS)
    assert np.abs(out).max() < 1e-3


# -- FirFilterBank -------------------------------------------------------------------------

FIR_GRID = np.fft.rfftfreq(round(8 * FS), 1.0 / FS)


def test_fir_filter_bank_is_zero_phase() -> None:
    real = (1.0 / (1.0 + (FIR_GRID / 10.0) ** 2))[:, None, None].astype(complex)
    impulse = np.zeros((1, 4001))
    impulse[0, 2000] = 1.0
    out = FirFilterBank(FIR_GRID, real, (1.0, 40.0)).apply(impulse)[0]
    assert np.argmax(np.abs(out)) == 2000
    assert np.abs(out - out[::-1]).max() < 1e-12 * np.abs(out).max()
    # A delay in the response moves the peak and breaks the symmetry (the check can fail).
    delayed = real * np.exp(-2j * np.pi * FIR_GRID * 0.01)[:, None, None]
    shifted = FirFilterBank(FIR_GRID, delayed, (1.0, 40.0)).apply(impulse)[0]
    assert np.argmax(np.abs(shifted)) == 2000 + round(0.01 * FS)


def test_fir_filter_bank_identity_reproduces_in_band_signals_channel_by_channel() -> None:
    identity = np.broadcast_to(np.eye(4), (FIR_GRID.size, 4, 4)).astype(complex)
    t = np.arange(round(20 * FS)) / FS
    values = np.vstack([np.sin(2 * np.pi * f * t + k)
                        for k, f in enumerate((3.3, 10.0, 17.77, 31.0))])
    out = FirFilterBank(FIR_GRID, identity, (1.0, 40.0)).apply(values)
    middle = slice(round(5 * FS), round(15 * FS))  # the taps reach 4 s either way
    assert np.abs(out - values)[:, middle].max() < 1e-3
    # A swap of channels 0 and 1: the bank routes by the response's matrix.
    swap = identity[:, [1, 0, 2, 3], :]
    out = FirFilterBank(FIR_GRID, swap, (1.0, 40.0)).apply(values)
    assert np.abs(out[0] - values[1])[middle].max() < 1e-3
    out_of_band = FirFilterBank(FIR_GRID, identity, (1.0, 40.0)).apply(
        np.vstack([np.sin(2 * np.pi * 60.0 * t)] * 4))
    assert np.abs(out_of_band[:, middle]).max() < 1e-3


# -- CrossSpectra --------------------------------------------------------------------------

FIR_TAPS = {(0, 0): [0.5, 0.3, -0.2], (0, 1): [0.0, 0.0, 1.0, 0.4], (1, 0): [0.1, -0.1],
            (1, 1): [1.0]}


def _fir_system(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    drive = np.random.default_rng(seed).standard_normal((2, n))
    response = np.zeros((2, n))
    for (row, column), taps in FIR_TAPS.items():
        response[row] += signal.lfilter(taps, [1.0], drive[column])
    return drive, response


def test_cross_spectra_h1_recovers_a_known_fir_system() -> None:
    n = round(40 * FS)
    drive, response = _fir_system(n, seed=0)
    spectra = CrossSpectra.from_pair(drive, response, FS)
    nperseg = round(8 * FS)
    assert spectra.segments == (n - nperseg) // (nperseg // 2) + 1
    assert np.allclose(spectra.frequencies, np.fft.rfftfreq(nperseg, 1.0 / FS))
    h = spectra.h1()
    exact = np.zeros_like(h)
    for (row, column), taps in FIR_TAPS.items():
        exact[:, row, column] = signal.freqz(taps, worN=spectra.frequencies, fs=FS)[1]
    assert np.abs(h - exact).max() < 0.01
    # The drive spectrum is Hermitian with a real, positive diagonal.
    assert np.allclose(spectra.drive, np.conj(spectra.drive.transpose(0, 2, 1)))
    assert np.all(np.einsum("fii->fi", spectra.drive).real > 0)


def test_cross_spectra_refuse_dependent_drives_and_bad_lengths() -> None:
    n = round(20 * FS)
    drive, response = _fir_system(n, seed=1)
    for dependent in (np.vstack([drive[0], np.zeros(n)]), np.vstack([drive[0], drive[0]])):
        with pytest.raises(InputError, match="not independent"):
            CrossSpectra.from_pair(dependent, response, FS).h1()
    with pytest.raises(InputError, match="samples"):
        CrossSpectra.from_pair(drive, response[:, :-1], FS)
    with pytest.raises(InputError, match="shorter than one"):
        CrossSpectra.from_pair(drive[:, :round(7 * FS)], response[:, :round(7 * FS)], FS)


# -- identification drives ----------------------------------------------------------------

def _welch(values: np.ndarray, seconds: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    f, density = signal.welch(values, FS, nperseg=round(seconds * FS))
    return f, density


def _slope(f: np.ndarray, density: np.ndarray, low: float, high: float) -> float:
    """Slope of the channels' mean density over ``low..high`` Hz in log-log."""
    inside = (f >= low) & (f <= high)
    return float(np.polyfit(np.log(f[inside]), np.log(density.mean(axis=0)[inside]), 1)[0])


def _correlations(values: np.ndarray) -> np.ndarray:
    return np.asarray(np.corrcoef(values)[np.triu_indices(values.shape[0], 1)])


def test_pink_noise_drive_rms_band_and_independence() -> None:
    n = round(60 * FS)
    noise = pink_noise_drive(n, FS, 0.003, DRIVE_BAND, seed=4)
    assert noise.shape == (4, n)
    assert np.allclose(noise.std(axis=1), 0.003, rtol=1e-12)
    assert np.abs(noise.mean(axis=1)).max() < 0.01 * 0.003
    assert np.all(noise[:, 0] == 0.0) and np.all(noise[:, -1] == 0.0)  # faded in and out
    f, density = _welch(noise, 16.0)
    inside = (f >= DRIVE_BAND[0]) & (f <= DRIVE_BAND[1])
    assert np.all(density[:, ~inside].sum(axis=1) < 0.01 * density.sum(axis=1))
    assert _slope(f, density, 1.0, 40.0) == pytest.approx(-1.0, abs=0.1)  # pink: 1/f
    assert np.abs(_correlations(noise)).max() < 0.15
    assert np.array_equal(noise, pink_noise_drive(n, FS, 0.003, DRIVE_BAND, seed=4))
    assert not np.allclose(noise, pink_noise_drive(n, FS, 0.003, DRIVE_BAND, seed=5))


def test_identification_noise_stays_inside_its_share_of_the_limits(nominal: RigModel) -> None:
    n = round(60 * FS)
    noise = identification_noise(n, nominal, DRIVE_BAND, seed=4)
    assert noise.shape == (4, n)
    usage = limit_usage(_history(noise), nominal)
    peak = max(float(usage["velocity"].max()), float(usage["acceleration"].max()))
    rms = noise.std(axis=1)
    assert peak <= IDENTIFICATION_LIMIT_SHARE * (1 + 1e-9)
    assert np.all(rms <= IDENTIFICATION_RMS * (1 + 1e-9))
    # One of the two bounds binds: the noise is as strong as allowed.
    assert (peak == pytest.approx(IDENTIFICATION_LIMIT_SHARE, rel=1e-9)
            or np.allclose(rms, IDENTIFICATION_RMS, rtol=1e-9))
    assert np.allclose(rms, rms[0], rtol=1e-12)  # one scale for all four
    assert np.all(noise[:, 0] == 0.0) and np.all(noise[:, -1] == 0.0)
    f, density = _welch(noise)
    inside = (f >= DRIVE_BAND[0]) & (f <= DRIVE_BAND[1])
    assert np.all(density[:, ~inside].sum(axis=1) < 0.01 * density.sum(axis=1))
    assert np.abs(_correlations(noise)).max() < 0.15
    assert np.array_equal(noise, identification_noise(n, nominal, DRIVE_BAND, seed=4))
    assert not np.allclose(noise, identification_noise(n, nominal, DRIVE_BAND, seed=5))


def test_identification_noise_is_pink_below_the_knee_and_tamed_above(
        nominal: RigModel) -> None:
    """The documented shape: pink up to ``IDENTIFICATION_KNEE``, then falling as f^-3, so that
    the pan acceleration density grows as f above the knee (pink noise's grows as f^3)."""
    noise = identification_noise(round(240 * FS), nominal, DRIVE_BAND, seed=4)
    f, drive_density = _welch(noise)
    # -1 and (1 + (f / knee)^2)'s first bend: measured -1.11.
    assert _slope(f, drive_density, 0.6, 2.0) == pytest.approx(-1.0, abs=0.35)
    pan = predicted_pan(_history(noise), nominal)
    acceleration = np.gradient(np.gradient(pan, 1.0 / FS, axis=-1), 1.0 / FS, axis=-1)
    _, acceleration_density = _welch(acceleration)
    # f^4 (acceleration) x f^-1 (1 + (f / knee)^2)^-1 -> f^+1 above the knee (measured +1.12
    # over 10-25 Hz); pink noise's would be +3.
    slope = _slope(f, acceleration_density, 2 * IDENTIFICATION_KNEE, 25.0)
    assert slope == pytest.approx(1.0, abs=0.4), (
        f"pan acceleration density rises as f^{slope:.2f} above the knee")


# -- project_into_limits -------------------------------------------------------------------

def test_project_into_limits_leaves_a_drive_inside_the_limits_bit_for_bit(
        nominal: RigModel) -> None:
    inside = _history(identification_noise(round(20 * FS), nominal, DRIVE_BAND, seed=2))
    out = project_into_limits(inside, nominal)
    assert np.array_equal(out.values, inside.values)
    assert out.names == inside.names and out.fs == inside.fs


def test_project_into_limits_takes_pink_noise_inside_the_margin_at_high_frequency(
        nominal: RigModel) -> None:
    drive = _history(pink_noise_drive(round(20 * FS), FS, 0.003, DRIVE_BAND, seed=4))
    before = limit_usage(drive, nominal)
    assert before["acceleration"].max() > 3.0  # several times the limit
    margin = 0.95
    out = project_into_limits(drive, nominal, margin=margin)
    after = limit_usage(out, nominal)
    # The correction approaches the margin from above, geometrically; after its passes it is
    # within 1 % of it (measured 0.9594 for 0.95), below the 0.97 of the cut that follows it.
    for quantity in ("velocity", "acceleration"):
        assert after[quantity].max() <= margin * 1.015, (
            f"{quantity} at {after[quantity].max():.4f} of the limit, margin {margin}")
    assert after["stroke"].max() < 1.0
    low = signal.butter(4, 2.0, fs=FS, output="sos")
    high = signal.butter(4, 10.0, btype="highpass", fs=FS, output="sos")

    def change(sos: np.ndarray) -> np.ndarray:
        original = signal.sosfiltfilt(sos, drive.values, axis=-1)
        projected = signal.sosfiltfilt(sos, out.values, axis=-1)
        return np.asarray(np.linalg.norm(projected - original, axis=1)
                          / np.linalg.norm(original, axis=1))

    assert change(low).max() < 0.02  # measured 0.7 %: the body's frequencies untouched
    assert change(high).min() > 0.2  # the excess was taken out up there


def _burst_drive(nominal: RigModel, seconds: float, at: float) -> TimeHistory:
    """A quiet drive inside the limits with one 0.1 s burst of 40 Hz on FL at ``at`` s,
    which takes FL's pan acceleration to 1.8 times the limit there and nowhere else."""
    values = identification_noise(round(seconds * FS), nominal, DRIVE_BAND, seed=5) * 0.3
    t = np.arange(values.shape[1]) / FS
    burst = np.zeros_like(values)
    burst[0] = np.exp(-0.5 * ((t - at) / 0.02) ** 2) * np.sin(2 * np.pi * 40.0 * t)
    peak = limit_usage(_history(burst), nominal)["acceleration"].max()
    return _history(values + 1.8 / peak * burst)


def test_project_into_limits_changes_a_drive_only_around_its_excess(
        nominal: RigModel) -> None:
    from rigdrive.inverse import PROJECTION_REACH, PROJECTION_TOLERANCE

    drive = _burst_drive(nominal, 30.0, at=15.0)
    before = limit_usage(drive, nominal)["acceleration"]
    assert before[0].max() > 1.5 and before[1:].max() < 0.9
    out = project_into_limits(drive, nominal)
    after = limit_usage(out, nominal)["acceleration"]
    assert after.max() <= 0.95 + PROJECTION_TOLERANCE * 1.01
    changed = np.flatnonzero(np.any(out.values != drive.values, axis=0)) / FS
    first_over = np.flatnonzero(before.max(axis=0) > 0.95)[[0, -1]] / FS
    assert changed[0] >= first_over[0] - PROJECTION_REACH - 1 / FS
    assert changed[-1] <= first_over[1] + PROJECTION_REACH + 1 / FS
    assert changed[-1] - changed[0] < 2 * PROJECTION_REACH + 0.2  # bit for bit elsewhere


def test_project_into_limits_windows_match_the_whole_record_correction(
        nominal: RigModel) -> None:
    """The correction worked out around an excess inside the drive is the one over the whole
    record (scipy's filters and numpy's running sums): what the window leaves out
    is below 1e-7 of it."""
    from rigdrive import _inverse_kernels as kernels
    from rigdrive.inverse import PROJECTION_CORNERS, _actuator_section, _high_pass_section

    drive = _burst_drive(nominal, 30.0, at=15.0)
    section, start = _actuator_section(nominal, FS)
    rig = nominal.rig
    excess_v, excess_a = np.empty((2, drive.n_samples, 4))
    active = np.empty(drive.n_samples, dtype=np.bool_)
    kernels.pan_excess(np.ascontiguousarray(drive.values), section, start, 1 / FS,
                       0.95 * rig.max_velocity, 0.95 * rig.max_acceleration, excess_v,
                       excess_a, active)
    assert active.any()
    # The whole record, in scipy and numpy.
    acc_sos = signal.butter(2, PROJECTION_CORNERS[0], btype="highpass", fs=FS, output="sos")
    vel_sos = signal.butter(2, PROJECTION_CORNERS[1], btype="highpass", fs=FS, output="sos")
    # The acceleration's integrals run to the current sample and to the one before, the
    # velocity's is trapezoidal: each centred on the excess as numpy.gradient sees it.
    rate = signal.sosfiltfilt(acc_sos, np.cumsum(excess_a.T, axis=-1) / FS, axis=-1)
    pan = -signal.sosfiltfilt(acc_sos, (np.cumsum(rate, axis=-1) - rate) / FS, axis=-1)
    velocity = excess_v.T
    pan -= signal.sosfiltfilt(vel_sos, (np.cumsum(velocity, axis=-1) - velocity / 2) / FS,
                              axis=-1)
    actuator = rig.actuator
    assert actuator is not None
    wn = 2 * np.pi * actuator.natural_frequency
    weights = (2 * actuator.damping_ratio / wn, 1 / wn**2)
    pan_rate = np.gradient(pan, 1 / FS, axis=-1)
    whole = pan + weights[0] * pan_rate + weights[1] * np.gradient(pan_rate, 1 / FS, axis=-1)
    # Three seconds either side of the excess, in the kernel.
    over = np.flatnonzero(active)
    window = slice(over[0] - round(3 * FS), over[-1] + round(3 * FS) + 1)
    command = np.empty((window.stop - window.start, 4))
    kernels.limit_correction(excess_v[window].copy(), excess_a[window].copy(), 1 / FS,
                             *_high_pass_section(PROJECTION_CORNERS[1], FS),
                             *_high_pass_section(PROJECTION_CORNERS[0], FS), weights, command)
    scale = np.abs(whole).max()
    assert np.abs(command.T - whole[:, window]).max() < 1e-7 * scale
    outside = np.ones(drive.n_samples, dtype=bool)
    outside[window] = False
    assert np.abs(whole[:, outside]).max() < 1e-7 * scale


@pytest.mark.parametrize("quantity", ["velocity", "acceleration"])
def test_limit_correction_is_centred_on_its_excess(quantity: str) -> None:
    """One sample over: the correction's pan motion, as numpy.gradient measures it (as the
    limit check does), takes out half of it at that very sample and a quarter either side.
    Running integrals to the current sample alone put the half on the sample before, and a
    pass then took out only a third of a short excess."""
    from rigdrive import _inverse_kernels as kernels
    from rigdrive.inverse import PROJECTION_CORNERS, _high_pass_section

    n, at = round(8 * FS), round(4 * FS)
    excess = {q: np.zeros((n, 4)) for q in ("velocity", "acceleration")}
    excess[quantity][at, 1] = 1.0
    command = np.empty((n, 4))
    kernels.limit_correction(excess["velocity"], excess["acceleration"], 1 / FS,
                             *_high_pass_section(PROJECTION_CORNERS[1], FS),
                             *_high_pass_section(PROJECTION_CORNERS[0], FS), (0.0, 0.0), command)
    motion = np.gradient(command[:, 1], 1 / FS)  # no position loop: the pan is the command
    if quantity == "acceleration":
        motion = np.gradient(motion, 1 / FS)
    assert int(np.argmin(motion)) == at
    # (the high-passes take a few per cent of a single sample: 0.484 measured)
    assert motion[at - 1:at + 2] == pytest.approx([-0.25, -0.5, -0.25], rel=0.08)
    assert np.abs(command[:, [0, 2, 3]]).max() == 0.0


@pytest.mark.parametrize("end", [0, -1])
def test_limit_correction_takes_out_an_acceleration_excess_at_an_end(end: int) -> None:
    """numpy.gradient's acceleration at an end sample is half the second difference one
    sample in: the correction moves that, and takes the excess out (0.96-0.99 measured; it
    was left as it was when the correction went where an inner excess goes)."""
    from rigdrive import _inverse_kernels as kernels
    from rigdrive.inverse import PROJECTION_CORNERS, _high_pass_section

    n = round(4 * FS)
    excess_v, excess_a = np.zeros((n, 4)), np.zeros((n, 4))
    excess_a[end, 2] = 1.0
    command = np.empty((n, 4))
    kernels.limit_correction(excess_v, excess_a, 1 / FS,
                             *_high_pass_section(PROJECTION_CORNERS[1], FS),
                             *_high_pass_section(PROJECTION_CORNERS[0], FS), (0.0, 0.0), command)
    acceleration = np.gradient(np.gradient(command[:, 2], 1 / FS), 1 / FS)
    assert acceleration[end] == pytest.approx(-1.0, abs=0.06)


def test_one_projection_pass_takes_a_lone_burst_inside_the_margin(nominal: RigModel) -> None:
    """Each pass takes out 1.3 times the excess where it is, so a lone burst at 1.8 times
    the limit is inside the margin after one (0.93 of the limit measured; 1.09 when the
    correction landed a sample early)."""
    from rigdrive.inverse import PROJECTION_TOLERANCE

    drive = _burst_drive(nominal, 30.0, at=15.0)
    out = project_into_limits(drive, nominal, passes=1)
    assert limit_usage(out, nominal)["acceleration"].max() <= 0.95 + PROJECTION_TOLERANCE


def test_a_single_sample_drive_has_no_motion_to_limit(nominal: RigModel) -> None:
    from rigdrive.inverse import check_limits

    still = _history(np.full((4, 1), 0.5 * nominal.rig.stroke))
    assert not check_limits(still, nominal)
    assert np.array_equal(project_into_limits(still, nominal).values, still.values)


def test_frequency_filter_pads_a_short_record_by_the_reach_of_its_response(
        nominal: RigModel, monkeypatch: pytest.MonkeyPatch) -> None:
    """A record shorter than the response's reach in time (1 / 0.1 Hz here) filtered as if
    padded 32-fold: nothing of the response wraps around onto the record."""
    from scipy import fft

    from rigdrive.inverse import cosine_taper
    from rigdrive.learning import BAND_ROLL_OFF

    f = np.linspace(0.0, 60.0, 601)
    inverse = tikhonov_inverse(drive_frequency_response(nominal, f))
    bank = FrequencyFilter(f, inverse, DRIVE_BAND, BAND_ROLL_OFF)
    n = round(5 * FS)
    values = np.random.default_rng(3).standard_normal((4, n)) * cosine_taper(n, FS, 1.0)
    filtered = bank.apply(values, FS)
    monkeypatch.setattr(fft, "next_fast_len", lambda _n, real=True: 32 * n)
    reference = bank.apply(values, FS)
    assert np.linalg.norm(filtered - reference) < 1e-3 * np.linalg.norm(reference)
