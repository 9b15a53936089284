"""rigdrive's filter designs against scipy.signal's, and the commands that run without it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from rigdrive.errors import InputError
from rigdrive.filter_design import (
    bilinear_sections,
    butterworth_poles,
    butterworth_sections,
    steady_states,
)

RATES = (256.0, 1000.0, 1024.0, 5000.0)


@pytest.mark.parametrize("fs", RATES)
@pytest.mark.parametrize("order", range(1, 11))
@pytest.mark.parametrize("btype, fraction", [("lowpass", 0.1), ("lowpass", 0.95),
                                             ("highpass", 0.0005), ("highpass", 0.4),
                                             ("bandpass", (0.001, 0.1)), ("bandpass", (0.02, 0.9))])
def test_butterworth_sections_are_scipys_bit_for_bit(fs: float, order: int, btype: str,
                                                     fraction: float | tuple[float, float]
                                                     ) -> None:
    """Corners given as fractions of the Nyquist frequency, one of them near it."""
    corner = np.multiply(fraction, fs / 2).tolist()
    ours = butterworth_sections(order, corner, fs, btype)  # type: ignore[arg-type]
    theirs = signal.butter(order, corner, btype=btype, fs=fs, output="sos")
    np.testing.assert_array_equal(ours, theirs)
    np.testing.assert_array_equal(steady_states(ours), signal.sosfilt_zi(theirs))


@pytest.mark.parametrize("order", range(1, 9))
def test_butterworth_poles_are_scipys(order: int) -> None:
    np.testing.assert_array_equal(butterworth_poles(order), signal.buttap(order)[1])


@pytest.mark.parametrize("zeros, poles, gain", [
    ([], list(np.roots([1.0, 2 * 0.7 * 377.0, 377.0**2])), 377.0**2),  # an actuator's loop
    ([], list(np.roots([1.0, 2 * 1.5 * 377.0, 377.0**2])), 377.0**2),  # an over-damped one
    ([0.0, 0.0], [-1.0 + 2.0j, -1.0 - 2.0j], 1.0),  # a shaping section
    ([0.0] * 4, list(signal.buttap(4)[1] * 2 * np.pi * 0.26), 1.0),  # the band's high-pass
    ([-3.0], [-1.0, -20.0, -5.0 + 9.0j, -5.0 - 9.0j, -300.0], 7.0),  # real poles, odd count
    ([], [-281.9, -3201.2, -1539.7], 1.0),  # real poles paired by nearness to the circle
    ([-3.0 + 1e-16j], [-1.0 + 1e-15j, -2.0], 1.0),  # real ones with round-off's imaginary part
    ([], [], 3.0),  # a gain alone
])
def test_bilinear_sections_are_scipys_bit_for_bit(zeros: list[complex], poles: list[complex],
                                                  gain: float) -> None:
    z, p, k = signal.bilinear_zpk(np.asarray(zeros), np.asarray(poles), gain, 1024.0)
    np.testing.assert_array_equal(bilinear_sections(zeros, poles, gain, 1024.0),
                                  signal.zpk2sos(z, p, k))


def test_steady_states_hold_a_constant_input_at_rest() -> None:
    sections = butterworth_sections(8, 40.0, 1024.0)
    states = 2.5 * steady_states(sections)
    output, final = signal.sosfilt(sections, np.full(500, 2.5), zi=states)
    np.testing.assert_allclose(output, 2.5, rtol=1e-12)
    np.testing.assert_allclose(final, states, rtol=1e-12)


@pytest.mark.parametrize("order, corner, btype, message", [
    (4, 600.0, "lowpass", "Nyquist"),
    (4, 0.0, "highpass", "Nyquist"),
    (4, 5.0, "bandpass", "two increasing corners"),
    (4, (50.0, 5.0), "bandpass", "two increasing corners"),
    (4, (5.0, 50.0), "lowpass", "one corner"),
    (4, 5.0, "notch", "btype"),
    (0, 5.0, "lowpass", "order of 1 or more"),
    (2.5, 5.0, "lowpass", "whole order"),
])
def test_a_design_out_of_reach_is_refused(order: int, corner: float | tuple[float, float],
                                          btype: str, message: str) -> None:
    with pytest.raises(InputError, match=message):
        butterworth_sections(order, corner, 1024.0, btype)  # type: ignore[arg-type]


def test_a_rate_or_sections_out_of_reach_are_refused() -> None:
    with pytest.raises(InputError, match="sample rate must be positive"):
        butterworth_sections(4, 5.0, -1024.0)
    with pytest.raises(InputError, match="sample rate must be positive"):
        bilinear_sections([], [-1.0], 1.0, 0.0)
    with pytest.raises(InputError, match="rows of six"):
        steady_states(np.ones((2, 5)))
    with pytest.raises(InputError, match="a0 != 0"):
        steady_states(np.array([[1.0, 0.0, 0.0, 0.0, 0.1, 0.0]]))


def test_poles_must_pair_and_outnumber_the_zeros() -> None:
    with pytest.raises(InputError, match="no more zeros than poles"):
        bilinear_sections([0.0, 0.0, 0.0], [-1.0, -2.0], 1.0, 100.0)
    with pytest.raises(InputError, match="conjugate pairs"):
        bilinear_sections([], [-1.0 + 1.0j, -2.0 + 1.0j], 1.0, 100.0)


def test_a_session_step_and_an_inversion_do_not_import_scipy_signal(tmp_path: Path) -> None:
    """Its import costs a CLI command about a second; the default method's steps and the
    inversion (at a rate that needs no decimation) design their filters without it."""
    import drivefiles
    from rig_models import load_model
    from rigdrive.demo import make_target

    target, _ = make_target(load_model("mid_size_tractor"), 30.0)  # the track needs scipy.signal
    drivefiles.write(target, tmp_path / "target.rsp")
    code = f"""
import sys
from pathlib import Path
from rig_models import load_model
from rigdrive.demo import demo_rig_model
from rigdrive.inverse import invert
from rigdrive.iteration import IterationSettings
import drivefiles
from rigdrive.preprocess import load_drive
from rigdrive.rigs import SimulatedRig
from rigdrive.session import Session

folder = Path({str(tmp_path)!r})
model = load_model("mid_size_tractor")
target = drivefiles.read(folder / "target.rsp")
invert(target, model)
rig = SimulatedRig(demo_rig_model(model), seed=1)
session = Session.create(folder / "s", model, target, IterationSettings())
for _ in range(3):  # the identification run, then two drives
    drive, _ = load_drive(session.path / str(session.next_drive_name))
    session.step(rig.play(drive))
    session = Session.open(session.path)
assert len(session.entries) == 2, session.entries
assert "scipy.signal" not in sys.modules, "scipy.signal imported"
"""
    subprocess.run([sys.executable, "-c", code], check=True)
