"""The linear inverse of the rig model: round trips, linearity, drift, tapers, limits, errors."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from collections.abc import Callable

import numpy as np
import pytest

from drivefiles import TimeHistory
from rig_models import CONTROL_CHANNELS, DRIVE_CHANNELS, RigModel, actuator_response, load_model
from rigdrive.errors import DriveLimitError, InputError
from rigdrive.inverse import (
    InversionSettings,
    Inverter,
    check_limits,
    invert,
    limit_usage,
    predicted_pan,
    step_within_limits,
)
from rigdrive.metrics import band_limit

BAND = (0.5, 50.0)
DURATION = 60.0
EDGE = 5.0  # s left out at either end when comparing (tapers and filter transients)

Drive = Callable[..., np.ndarray]
Play = Callable[[RigModel, np.ndarray], np.ndarray]


def _without_actuator(model: RigModel) -> RigModel:
    return dataclasses.replace(model, rig=dataclasses.replace(model.rig, actuator=None))


ROUND_TRIP = {"mid_size_tractor": 0.0025, "front_ballast": 0.0025, "no actuator": 0.004,
              "2048 Hz controller": 0.0025}

def _at_rate(model: RigModel, fs: float) -> RigModel:
    return dataclasses.replace(model, rig=dataclasses.replace(model.rig, sample_rate=fs))


MODELS = {
    "mid_size_tractor": load_model("mid_size_tractor"),
    "front_ballast": load_model("mid_size_tractor_front_ballast"),
    "no actuator": _without_actuator(load_model("mid_size_tractor")),
    # Twice the band's need: the core runs decimated by two.
    "2048 Hz controller": _at_rate(load_model("mid_size_tractor"), 2048.0),
}


def relative_band_error(expected: np.ndarray, got: np.ndarray, fs: float) -> np.ndarray:
    """Per channel ``rms(e - g) / rms(e)`` of the band-limited signals, away from the ends."""
    inner = slice(int(EDGE * fs), -int(EDGE * fs))
    e = band_limit(expected, fs, BAND)[:, inner]
    g = band_limit(got, fs, BAND)[:, inner]
    return np.asarray(np.sqrt(np.mean((e - g) ** 2, axis=-1) / np.mean(e**2, axis=-1)))


def accelerations(values: np.ndarray, fs: float, unit: str = "m/s^2") -> TimeHistory:
    return TimeHistory(values, fs, CONTROL_CHANNELS, (unit,) * 4, {})


# -- round trips ----------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(MODELS))
def test_linear_round_trip_recovers_the_drive_inside_the_band(name: str, random_drive: Drive,
                                                              play_linear: Play) -> None:
    model = MODELS[name]
    fs = model.rig.sample_rate
    drive = random_drive(fs, DURATION, rms=0.002, band=BAND, seed=11)
    target = play_linear(model, drive)
    recovered = Inverter(model).inverse(target, unilateral=False)
    assert recovered.shape == drive.shape
    error = relative_band_error(drive, recovered, fs)
    # Measured: 0.15-0.16 % with the position loop (0.13-0.16 % decimated from 2048 Hz),
    # 0.30-0.32 % without.
    assert np.all(error < ROUND_TRIP[name]), f"{name}: relative RMS error per channel {error}"


@pytest.mark.parametrize("name", ["mid_size_tractor", "front_ballast"])
def test_unilateral_inverse_equals_the_linear_one_when_no_tyre_lifts(
        name: str, random_drive: Drive, play_linear: Play) -> None:
    model = MODELS[name]
    fs = model.rig.sample_rate
    target = play_linear(model, random_drive(fs, DURATION, rms=0.002, band=BAND, seed=12))
    inverter = Inverter(model)
    np.testing.assert_array_equal(inverter.inverse(target, unilateral=True),
                                  inverter.inverse(target, unilateral=False))


def test_unilateral_inverse_differs_where_the_target_unloads_a_tyre(
        random_drive: Drive, play_linear: Play) -> None:
    """At 12 mm rms below 10 Hz the linear inverse asks tyres to pull: the unilateral one
    changes the drive there (and keeps the linear one elsewhere, up to the band limit's
    spreading)."""
    model = MODELS["mid_size_tractor"]
    fs = model.rig.sample_rate
    target = play_linear(model, random_drive(fs, 30.0, rms=0.012, band=(0.5, 10.0), seed=13))
    inverter = Inverter(model)
    unilateral = inverter.inverse(target, unilateral=True)
    linear = inverter.inverse(target, unilateral=False)
    changed = np.abs(unilateral - linear) > 1e-3 * np.abs(linear).max()
    assert changed.any()
    assert changed.mean() < 0.5


def test_flights_found_and_flights_given_make_the_same_drive(random_drive: Drive,
                                                            play_linear: Play) -> None:
    """The flight paths of a target come from its own forces; handing the same flights back
    (as the iteration does) changes nothing."""
    model = MODELS["mid_size_tractor"]
    fs = model.rig.sample_rate
    target = play_linear(model, random_drive(fs, 30.0, rms=0.012, band=(0.5, 10.0), seed=13))
    inverter = Inverter(model)
    flights = inverter.flights(target)
    assert 0.001 < flights.mean() < 0.2
    np.testing.assert_array_equal(inverter.inverse(target, flights=flights),
                                  inverter.inverse(target))
    # Told that no wheel flies, the flight-aware inverse is the linear one.
    linear = inverter.inverse(target, unilateral=False)
    none = np.zeros_like(flights)
    np.testing.assert_array_equal(inverter.inverse(target, flights=none), linear)


def test_blocks_and_workers_do_not_show_in_the_drive(random_drive: Drive,
                                                     play_linear: Play) -> None:
    """A long signal cut into blocks (overlap-save, run on several threads) gives the drive
    of one block to the transients' 1e-7."""
    model = MODELS["mid_size_tractor"]
    fs = model.rig.sample_rate
    target = play_linear(model, random_drive(fs, 200.0, rms=0.008, band=(0.5, 20.0), seed=21))
    whole = Inverter(model)
    cut = Inverter(model)
    cut.block_seconds = 35.0
    seconds = target.shape[1] / fs
    assert seconds >= 5 * cut.block_seconds and seconds < whole.block_seconds
    for unilateral in (False, True):
        one, many = whole.inverse(target, unilateral), cut.inverse(target, unilateral)
        np.testing.assert_allclose(many, one, rtol=0, atol=1e-6 * np.abs(one).max())


IDENTITY_SECTION = (1.0, 0.0, 0.0, 1.0, 0.0, 0.0)
IDENTITY_PAIR = (IDENTITY_SECTION, IDENTITY_SECTION)


@pytest.mark.parametrize(("n", "taper"), [(2, 1.0), (3, 1.0), (9, 0.0), (1023, 0.3),
                                         (3000, 4.0), (3001, 4.0), (4097, 1.0)])
def test_the_kernels_fade_with_the_window_of_cosine_taper(n: int, taper: float) -> None:
    """The kernels take only the fade's rise and make the window of ``cosine_taper`` from it,
    sample for sample (a rise of none, of a few samples, of half the signal): where the
    target is faded (``fill_block``), where the drive is (``advance_and_fade`` and
    ``lowpass_advance_and_fade``, through filters that pass it unchanged), where its line is
    taken out (``remove_faded_line``), and in the window's moments."""
    import math

    from rigdrive import _inverse_kernels as kernels
    from rigdrive.inverse import _cosine_rise, cosine_taper

    fs = 1024.0
    window = cosine_taper(n, fs, taper)
    rise = _cosine_rise(n, fs, taper)
    signal = np.random.default_rng(n).standard_normal((4, n + 3))
    expected = window * signal[:, :n]

    block = np.empty((n, 4))
    kernels.fill_block(signal[:, :n].copy(), 0, n, 0, np.zeros(4), np.zeros(4), rise,
                       np.eye(4), block, IDENTITY_PAIR, False)
    np.testing.assert_array_equal(block.T, expected)
    faded = np.empty((4, n))
    # Sample m is advanced from the four at first + m - 1 ...: with taps (0, 1, 0, 0), the
    # second of them.
    ahead = np.ascontiguousarray(np.vstack([np.zeros((1, 4)), signal.T]))
    kernels.advance_and_fade(ahead, 1, (0.0, 1.0, 0.0, 0.0), rise, faded, 0, n)
    np.testing.assert_array_equal(faded, expected)
    faded = np.empty((4, n))
    kernels.lowpass_advance_and_fade(np.ascontiguousarray(signal.T[:n]),
                                     (IDENTITY_PAIR, IDENTITY_PAIR), ((0.0, 0.0),) * 4, 1,
                                     (1.0, 0.0, 0.0, 0.0), rise, faded, 0, n)
    np.testing.assert_array_equal(faded, expected)
    line = np.zeros((4, n))
    kernels.remove_faded_line(line, rise, np.ones(4), np.zeros(4), 0, n)
    np.testing.assert_array_equal(-line, np.tile(window, (4, 1)))

    t = np.arange(n) - (n - 1) / 2
    exact = [math.fsum(window), math.fsum(window * t), math.fsum(window * t * t)]
    scale = [math.fsum(window), math.fsum(np.abs(window * t)), math.fsum(window * t * t)]
    error = np.abs(np.subtract(kernels.window_moments(rise, n), exact))
    assert np.all(error <= 1e-12 * np.array(scale)), (error, scale)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/statm")
def test_sparse_scratch_takes_memory_only_where_it_is_written() -> None:
    """The pans around flights are kept in memory that takes small pages where written: one
    value every 2 MiB of a 256 MiB buffer takes 128 pages, not 128 huge pages."""
    import os

    from rigdrive.inverse import _sparse_empty

    page = os.sysconf("SC_PAGE_SIZE")

    def resident() -> int:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * page

    rows = 256 * 2**20 // 32  # (rows, 4) float64
    before = resident()
    buffer = _sparse_empty((rows, 4), np.float64)
    assert buffer.shape == (rows, 4) and buffer.flags.c_contiguous and buffer.flags.writeable
    buffer[:: 2**16] = 1.0  # one row in each 2 MiB
    grown = resident() - before
    assert grown < 128 * max(page, 64 * 2**10) + 8 * 2**20, (
        f"{grown / 2**20:.0f} MiB resident for 128 writes")
    assert buffer[:: 2**16].sum() == 4 * 128


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_sparse_scratch_is_private_memory() -> None:
    """A forked process that writes into a sparse buffer does not write into its parent's
    (an anonymous map is shared memory unless it is asked to be private)."""
    from rigdrive.inverse import _sparse_empty

    buffer = _sparse_empty((1024, 4), np.float64)
    child = os.fork()
    if child == 0:  # pragma: no cover - the child
        buffer[5, 0] = 42.0
        os._exit(0)
    os.waitpid(child, 0)
    assert buffer[5, 0] == 0.0


def test_importing_the_inverse_does_not_load_numba() -> None:
    code = ("import sys, rigdrive.inverse; from rig_models import load_model; "
            "rigdrive.inverse.Inverter(load_model('mid_size_tractor')); "
            "assert 'numba' not in sys.modules, 'numba imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_fresh_process_inverts_alike_while_the_kernels_are_being_prepared() -> None:
    """``prepare_kernels`` on its thread and the inversion at once, in a new process (where
    numba's set-up is still to be made): the drive is the one the process makes after the
    thread has ended, bit for bit, and the thread is a daemon that ends."""
    code = (
        "import numpy as np; from rig_models import load_model; "
        "from rigdrive.inverse import Inverter, prepare_kernels; "
        "x = np.random.default_rng(5).standard_normal((4, 20000)); "
        "inverter = Inverter(load_model('mid_size_tractor')); "
        "thread = prepare_kernels(); racing = inverter.inverse(x); "
        "assert thread.daemon; thread.join(timeout=60); assert not thread.is_alive(); "
        "assert np.array_equal(racing, inverter.inverse(x)), 'results differ'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_the_inverse_is_linear(random_drive: Drive, play_linear: Play) -> None:
    model = MODELS["mid_size_tractor"]
    fs = model.rig.sample_rate
    x = play_linear(model, random_drive(fs, 30.0, seed=1))
    y = play_linear(model, random_drive(fs, 30.0, seed=2, band=(2.0, 20.0)))
    inverter = Inverter(model)
    combined = inverter.inverse(2.5 * x - 0.7 * y, unilateral=False)
    separate = 2.5 * inverter.inverse(x, unilateral=False) - 0.7 * inverter.inverse(
        y, unilateral=False)
    # Round-off only: the integrators' poles sit close to the unit circle.
    np.testing.assert_allclose(combined, separate, rtol=0, atol=1e-7 * np.abs(separate).max())


def test_the_inverse_is_time_invariant(random_drive: Drive, play_linear: Play) -> None:
    """A target delayed by one second gives the drive delayed by one second (away from the
    tapers): no frames, no block seams."""
    model = MODELS["mid_size_tractor"]
    fs = model.rig.sample_rate
    shift = int(fs)
    target = play_linear(model, random_drive(fs, 40.0, seed=3))
    delayed = np.concatenate([np.zeros((4, shift)), target[:, :-shift]], axis=1)
    inverter = Inverter(model, InversionSettings(BAND, taper=0.0))
    drive = inverter.inverse(target, unilateral=False)
    drive_delayed = inverter.inverse(delayed, unilateral=False)
    inner = slice(int(10 * fs), int(30 * fs))
    # The trend removal sees a different span; compare band-limited.
    a = band_limit(drive, fs, BAND)[:, inner]
    b = band_limit(drive_delayed, fs, BAND)[:, inner.start + shift:inner.stop + shift]
    assert np.sqrt(np.mean((a - b) ** 2)) < 1e-3 * np.sqrt(np.mean(a**2))


# -- drift and tapers -----------------------------------------------------------------------

SENSOR_DRIFT = (0.3, 0.005)  # m/s^2 and m/s^3: an accelerometer offset and a slow ramp


def _drifting_target(play_linear: Play) -> tuple[RigModel, np.ndarray, np.ndarray]:
    model = MODELS["mid_size_tractor"]
    fs = model.rig.sample_rate
    t = np.arange(int(DURATION * fs)) / fs
    clean = play_linear(model, _random_drive_for_drift(fs))
    return model, clean, np.tile(SENSOR_DRIFT[0] + SENSOR_DRIFT[1] * t, (4, 1))


def _random_drive_for_drift(fs: float) -> np.ndarray:
    rng = np.random.default_rng(4)
    n = int(DURATION * fs)
    return band_limit(rng.standard_normal((4, n)) * 0.004, fs, (1.0, 20.0))


def test_an_offset_and_a_slow_ramp_give_a_drive_with_zero_mean_and_no_trend(
        play_linear: Play) -> None:
    model, clean, drift = _drifting_target(play_linear)
    fs = model.rig.sample_rate
    drive = Inverter(model).inverse(clean + drift, unilateral=False)
    rms = np.sqrt(np.mean(drive**2, axis=-1))
    t = np.arange(drive.shape[1]) / fs
    centred = t - t.mean()
    slope = (drive @ centred) / (centred @ centred)
    # A double integration of 0.3 m/s^2 would be 540 m after 60 s.
    assert np.all(np.abs(drive.mean(axis=-1)) < 0.01 * rms), drive.mean(axis=-1) / rms
    assert np.all(np.abs(slope) * DURATION < 0.01 * rms), slope * DURATION / rms


def test_an_offset_and_a_slow_ramp_below_the_band_make_no_drive(play_linear: Play) -> None:
    model, clean, drift = _drifting_target(play_linear)
    fs = model.rig.sample_rate
    inverter = Inverter(model)
    reference = inverter.inverse(clean, unilateral=False)
    drive = inverter.inverse(clean + drift, unilateral=False)
    error = np.sqrt(np.mean((drive - reference) ** 2, axis=-1) / np.mean(reference**2, axis=-1))
    assert np.all(error < 0.01), f"the drift changes the drive by {error} of its rms"
    from_drift = inverter.inverse(drift, unilateral=False)
    assert np.abs(from_drift).max() < 1e-3, (
        f"offset and ramp alone make a drive of {1e3 * np.abs(from_drift).max():.1f} mm peak "
        f"at t = {np.argmax(np.abs(from_drift[0])) / fs:.2f} s")


def test_the_drive_fades_in_and_out(random_drive: Drive, play_linear: Play) -> None:
    model = MODELS["mid_size_tractor"]
    fs = model.rig.sample_rate
    target = play_linear(model, random_drive(fs, 20.0, seed=5))
    drive = invert(accelerations(target, fs), model).drive
    assert drive.names == DRIVE_CHANNELS and drive.units == ("m",) * 4
    np.testing.assert_array_equal(drive.values[:, 0], 0.0)
    np.testing.assert_array_equal(drive.values[:, -1], 0.0)
    peak = np.abs(drive.values).max()
    ends = np.abs(np.concatenate([drive.values[:, :10], drive.values[:, -10:]], axis=1))
    assert ends.max() < 1e-3 * peak
    # Longer tapers fade over longer spans.
    long = Inverter(model, InversionSettings(BAND, taper=4.0)).inverse(target, unilateral=False)
    early = slice(int(1.5 * fs), int(2.0 * fs))
    assert np.abs(long[:, early]).max() < 0.6 * np.abs(drive.values[:, early]).max()


# -- limits ---------------------------------------------------------------------------------

BURSTS = {
    # channel: (quantity, time s, frequency Hz, amplitude m, envelope sigma s)
    "drive_FL": ("stroke", 12.0, 0.8, 0.15, 2.0),
    "drive_RR": ("velocity", 25.0, 4.0, 0.06, 0.3),
    "drive_FR": ("acceleration", 38.0, 20.0, 0.006, 0.1),
}
LIMIT_SECONDS = 50.0


def burst_drive(fs: float) -> np.ndarray:
    """Gaussian-modulated tones, each past one limit of one channel and inside the others."""
    t = np.arange(int(LIMIT_SECONDS * fs)) / fs
    drive = np.zeros((4, t.size))
    for channel, (_, t0, f, amplitude, sigma) in BURSTS.items():
        row = DRIVE_CHANNELS.index(channel)
        drive[row] = amplitude * np.cos(2 * np.pi * f * (t - t0)) * np.exp(
            -0.5 * ((t - t0) / sigma) ** 2)
    return drive


def expected_peak(model: RigModel, quantity: str, f: float, amplitude: float) -> float:
    omega = 2 * np.pi * f
    actuator = abs(actuator_response(model, [f])[0])
    return {"stroke": amplitude, "velocity": amplitude * omega * actuator,
            "acceleration": amplitude * omega**2 * actuator}[quantity]


@pytest.fixture(scope="module")
def over_limit_target(play_linear: Play) -> TimeHistory:
    model = MODELS["mid_size_tractor"]
    fs = model.rig.sample_rate
    return accelerations(play_linear(model, burst_drive(fs)), fs)


def test_violations_name_channel_quantity_time_and_value(over_limit_target: TimeHistory) -> None:
    model = MODELS["mid_size_tractor"]
    result = invert(over_limit_target, model)
    assert not result.within_limits
    found = {(v.channel, v.quantity): v for v in result.violations}
    assert set(found) == {(c, q[0]) for c, q in BURSTS.items()}
    limits = {"stroke": model.rig.stroke, "velocity": model.rig.max_velocity,
              "acceleration": model.rig.max_acceleration}
    for channel, (quantity, t0, f, amplitude, _) in BURSTS.items():
        violation = found[(channel, quantity)]
        assert abs(violation.time - t0) < 0.1, violation
        assert violation.limit == limits[quantity]
        assert abs(violation.value) == pytest.approx(expected_peak(model, quantity, f, amplitude),
                                                     rel=0.08)
        assert violation.samples > 0
        assert channel in str(violation) and quantity in str(violation)
    assert check_limits(result.drive, model) == result.violations


def test_limit_usage_is_the_pan_motion_over_the_limits(over_limit_target: TimeHistory) -> None:
    """Stroke of the command; velocity and acceleration of the pan the position loop makes of
    it (scipy's filter from the first sample's steady state, numpy.gradient twice)."""
    from scipy import signal

    model = MODELS["mid_size_tractor"]
    drive = invert(over_limit_target, model).drive
    actuator = model.rig.actuator
    assert actuator is not None
    wn = 2 * np.pi * actuator.natural_frequency
    sos = signal.zpk2sos(*signal.bilinear_zpk(
        [], np.roots([1.0, 2 * actuator.damping_ratio * wn, wn**2]), wn**2, drive.fs))
    start = signal.sosfilt_zi(sos)[:, None, :] * drive.values[:, 0][None, :, None]
    pan = signal.sosfilt(sos, drive.values, axis=-1, zi=start)[0]
    np.testing.assert_allclose(predicted_pan(drive, model), pan, rtol=0, atol=1e-15)
    velocity = np.gradient(pan, 1.0 / drive.fs, axis=-1)
    acceleration = np.gradient(velocity, 1.0 / drive.fs, axis=-1)
    usage = limit_usage(drive, model)
    expected = {"stroke": np.abs(drive.values) / model.rig.stroke,
                "velocity": np.abs(velocity) / model.rig.max_velocity,
                "acceleration": np.abs(acceleration) / model.rig.max_acceleration}
    assert set(usage) == set(expected)
    for quantity, values in expected.items():
        np.testing.assert_allclose(usage[quantity], values, rtol=1e-9, atol=1e-12)
    # check_limits: every channel and quantity over one, at its worst sample, with its count.
    found = {(v.channel, v.quantity): v for v in check_limits(drive, model)}
    limits = {"stroke": model.rig.stroke, "velocity": model.rig.max_velocity,
              "acceleration": model.rig.max_acceleration}
    for quantity, values in expected.items():
        for row, channel in enumerate(DRIVE_CHANNELS):
            over = int((values[row] > 1.0).sum())
            if not over:
                assert (channel, quantity) not in found
                continue
            violation = found[(channel, quantity)]
            assert violation.samples == over
            assert violation.time == np.argmax(values[row]) / drive.fs
            assert violation.value == pytest.approx(values[row].max() * limits[quantity],
                                                    rel=1e-9)


@pytest.mark.parametrize("n", [3, 4, 5, 6, 9, 4099])
def test_check_limits_of_short_drives_matches_numpy_at_the_edges(n: int) -> None:
    """The check makes each row's pan as it goes, eight samples at a time: at the ends of
    drives of any length it counts and places every excess as numpy.gradient has it."""
    model = MODELS["mid_size_tractor"]
    rng = np.random.default_rng(n)
    drive = TimeHistory(np.cumsum(rng.normal(size=(4, n)), axis=1) * 3e-2, model.rig.sample_rate,
                        DRIVE_CHANNELS, ("m",) * 4)
    usage = limit_usage(drive, model)
    found = {(v.channel, v.quantity): v for v in check_limits(drive, model)}
    assert found, "the random walk is meant to exceed some limit"
    for quantity, values in usage.items():
        for row, channel in enumerate(DRIVE_CHANNELS):
            over = int((values[row] > 1.0).sum())
            assert (over > 0) == ((channel, quantity) in found)
            if over:
                violation = found[(channel, quantity)]
                assert violation.samples == over
                assert violation.time == np.argmax(values[row]) / drive.fs


def test_require_within_limits_raises_listing_every_violation(
        over_limit_target: TimeHistory) -> None:
    result = invert(over_limit_target, MODELS["mid_size_tractor"])
    with pytest.raises(DriveLimitError) as caught:
        result.require_within_limits()
    message = str(caught.value)
    assert len(result.violations) == len(BURSTS)
    for violation in result.violations:
        assert str(violation) in message
    for channel, (quantity, *_rest) in BURSTS.items():
        assert f"{channel}: |{quantity}|" in message


def test_require_within_limits_returns_a_safe_drive(random_drive: Drive,
                                                    play_linear: Play) -> None:
    model = MODELS["mid_size_tractor"]
    fs = model.rig.sample_rate
    quiet = random_drive(fs, 20.0, rms=0.001, band=(0.5, 20.0))
    result = invert(accelerations(play_linear(model, quiet), fs), model)
    assert result.within_limits and result.violations == ()
    assert result.require_within_limits() is result.drive


def test_step_within_limits_cuts_back_only_around_the_excess(
        over_limit_target: TimeHistory, random_drive: Drive) -> None:
    model = MODELS["mid_size_tractor"]
    fs = model.rig.sample_rate
    step = invert(over_limit_target, model).drive.values
    base_values = random_drive(fs, LIMIT_SECONDS, rms=0.0002, seed=7)
    base = TimeHistory(base_values, fs, DRIVE_CHANNELS, ("m",) * 4, {})
    assert check_limits(base, model) == ()
    limited = step_within_limits(base, step, model)
    assert limited.violations == ()
    assert check_limits(limited.drive, model) == ()
    for usage in limit_usage(limited.drive, model).values():
        assert usage.max() <= 1.0
    assert 0 < limited.reduced_fraction < 0.2
    # Two seconds away from every burst the drive is base + step exactly.
    t = np.arange(step.shape[1]) / fs
    near = np.zeros(t.size, dtype=bool)
    for _, t0, _, _, sigma in BURSTS.values():
        near |= np.abs(t - t0) < 2.0 + 3 * sigma
    np.testing.assert_array_equal(limited.drive.values[:, ~near], (base_values + step)[:, ~near])
    # Around a burst the step was cut back, not the base.
    stroke_row = DRIVE_CHANNELS.index("drive_FL")
    at_peak = int(BURSTS["drive_FL"][1] * fs)
    assert abs(limited.drive.values[stroke_row, at_peak]) < model.rig.stroke


# -- bad input ------------------------------------------------------------------------------

def _small_target(fs: float = 1024.0, seconds: float = 4.0) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.standard_normal((4, int(seconds * fs)))


def test_a_missing_control_channel_is_named() -> None:
    model = MODELS["mid_size_tractor"]
    target = accelerations(_small_target(), 1024.0).select(CONTROL_CHANNELS[:3])
    with pytest.raises(InputError, match="acc_z_RR"):
        invert(target, model)


def test_a_wrong_rate_is_refused() -> None:
    with pytest.raises(InputError, match="512 Hz"):
        invert(accelerations(_small_target(512.0), 512.0), MODELS["mid_size_tractor"])


def test_a_unit_that_is_not_an_acceleration_is_refused() -> None:
    with pytest.raises(InputError, match=r"acc_z_FL.*'g'"):
        invert(accelerations(_small_target(), 1024.0, unit="g"), MODELS["mid_size_tractor"])
    with pytest.raises(InputError, match="'m'"):
        invert(accelerations(_small_target(), 1024.0, unit="m"), MODELS["mid_size_tractor"])


@pytest.mark.parametrize("unit", ["m/s²", "m/s2", "[m/s^2]", "m s^-2", "meterspersecondsquared"])
def test_every_spelling_of_m_per_s2_the_readers_know_is_taken(unit: str) -> None:
    model = MODELS["mid_size_tractor"]
    values = _small_target()
    expected = invert(accelerations(values, 1024.0), model).drive.values
    np.testing.assert_array_equal(invert(accelerations(values, 1024.0, unit=unit), model)
                                  .drive.values, expected)


@pytest.mark.parametrize("shape", [(3, 4096), (4096,), (5, 4096), (4, 4096, 1), (4, 1), (4, 0)])
def test_a_wrong_array_shape_is_refused(shape: tuple[int, ...]) -> None:
    with pytest.raises(InputError, match="shape"):
        Inverter(MODELS["mid_size_tractor"]).inverse(np.zeros(shape))


@pytest.mark.parametrize("taper", [float("nan"), float("inf"), -1.0])
def test_a_taper_that_is_not_a_finite_length_is_refused(taper: float) -> None:
    with pytest.raises(InputError, match="taper must be a finite number"):
        InversionSettings(BAND, taper=taper)


@pytest.mark.parametrize("band", [(0.5, 600.0), (0.5, 400.0), (5.0, 1.0), (0.0, 50.0)])
def test_band_edges_that_do_not_fit_the_rig_are_refused(band: tuple[float, float]) -> None:
    with pytest.raises(InputError, match="band"):
        Inverter(MODELS["mid_size_tractor"], InversionSettings(band))


def test_the_four_control_channels_must_be_the_vertical_ones() -> None:
    target = accelerations(_small_target(), 1024.0)
    inverter = Inverter(MODELS["mid_size_tractor"])
    with pytest.raises(InputError, match="vertical hub channels"):
        inverter.invert(target, control_channels=("acc_z_FR", "acc_z_FL", "acc_z_RL",
                                                  "acc_z_RR"))
