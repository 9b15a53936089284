"""Shared fixtures: the rig "truth" the inverting model gets wrong, a field-like target made
on it, and a session iterated on it to convergence.

The expensive things are session-scoped: the truth model, a 20 s merry-go-round target with
lift-off, and one converged session folder (tests that change a session copy it first).
Helpers are handed out as fixtures too (``make_target``, ``make_rig``, ``random_drive``,
``play_linear``): test modules do not import this file (several folders have a
``conftest.py``), and no folder's ``conftest.py`` redefines these fixtures (a test moved
between folders keeps its rig).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from drivefiles import TimeHistory
from rig_models import ACCELERATION_CHANNELS, RigModel, load_model, scale_parameters
from rigdrive.inverse import cosine_taper

if TYPE_CHECKING:
    from rigdrive.rigs import SimulatedRig

#: Third-party files for interop tests, beside the project as in CI (never copied into it).
INTEROP = Path(__file__).resolve().parents[1].parent / "shared" / "interop"

TARGET_SECONDS = 20.0
TRUTH_FACTORS = {"mass": 1.15, "inertia": 1.12, "tyre_stiffness": 0.85, "tyre_damping": 1.2,
                 "actuator_frequency": 0.85}
TARGET_SEED = 1  # sensor noise of the run that made the target
RIG_SEED = 3  # sensor noise of the rig the iteration runs on


def _acceleration_channels(history: TimeHistory) -> TimeHistory:
    """The hub accelerations of a simulated rig's response (what a field file holds)."""
    return history.select(ACCELERATION_CHANNELS)


def _make_target(truth: RigModel, duration: float = TARGET_SECONDS, *,
                obstacle_height: float = 0.06) -> tuple[TimeHistory, TimeHistory]:
    """A field-like target: a merry-go-round track played on the truth rig.

    Returns the target (accelerations only) and the full response it came from (with the
    pans and the run's meta, e.g. ``lift_off_fraction``).
    """
    from rigdrive.rigs import SimulatedRig
    from rigdrive.tracks import track_drive

    response = SimulatedRig(truth, seed=TARGET_SEED).play(
        track_drive(truth, duration, obstacle_height=obstacle_height))
    return _acceleration_channels(response), response


def _random_drive(fs: float, duration: float, *, rms: float = 0.002,
                 band: tuple[float, float] = (0.5, 50.0), seed: int = 0,
                 taper: float = 2.0) -> np.ndarray:
    """Four independent random drives (4, n): flat spectrum inside ``band``, tapered, of a
    given rms (m)."""
    rng = np.random.default_rng(seed)
    n = round(duration * fs)
    n_fft = 2 * n
    f = np.fft.rfftfreq(n_fft, 1.0 / fs)
    inside = (f >= band[0]) & (f <= band[1])
    spectrum = (rng.standard_normal((4, f.size)) + 1j * rng.standard_normal((4, f.size))) * inside
    drive = np.fft.irfft(spectrum, n_fft, axis=-1)[:, :n] * cosine_taper(n, fs, taper)
    return drive * (rms / drive.std(axis=-1, keepdims=True))


def _play_linear(model: RigModel, drive: np.ndarray) -> np.ndarray:
    """Hub vertical accelerations (4, n) of the linear rig model for a drive (4, n).

    Frequency domain, zero-padded to at least twice the length so that the circular
    convolution of the FFT does not wrap the response's tail onto its start.
    """
    from rig_models import drive_frequency_response

    fs = model.rig.sample_rate
    n = drive.shape[1]
    n_fft = int(2 ** np.ceil(np.log2(2 * n)))
    f = np.fft.rfftfreq(n_fft, 1.0 / fs)
    response = drive_frequency_response(model, f)
    spectrum = np.einsum("fij,jf->if", response, np.fft.rfft(drive, n_fft, axis=-1))
    return np.fft.irfft(spectrum, n_fft, axis=-1)[:, :n]


@pytest.fixture(scope="session")
def interop() -> Callable[[str], Path]:
    """``interop(name) -> Path`` of a third-party file in ``../shared/interop``.

    The test skips, saying why, where the folder is absent (a fresh clone of the project
    alone): only tests of third-party files use this; fuzz and damaged-file tests run on
    files the project writes itself.
    """
    def find(name: str) -> Path:
        path = INTEROP / name
        if not path.is_file():
            pytest.skip(f"third-party interop file {name} not found: {INTEROP} is absent "
                        f"(it lies beside the project in CI, not in a clone of it)")
        return path

    return find


@pytest.fixture(scope="session")
def make_target() -> Callable[..., tuple[TimeHistory, TimeHistory]]:
    """``make_target(truth, duration=20, *, obstacle_height=0.06) -> (target, response)``."""
    return _make_target


def _make_rig(rig: RigModel) -> SimulatedRig:
    """The simulated rig iterations run on: ``rig``'s model with the tests' rig noise."""
    from rigdrive.rigs import SimulatedRig

    return SimulatedRig(rig, seed=RIG_SEED)


@pytest.fixture(scope="session")
def make_rig() -> Callable[[RigModel], SimulatedRig]:
    """``make_rig(model) -> SimulatedRig`` seeded as every test's rig (not as the target's
    run): ``make_rig(truth)`` is the rig the sessions and iterations of the tests run on."""
    return _make_rig


@pytest.fixture(scope="session")
def random_drive() -> Callable[..., np.ndarray]:
    """``random_drive(fs, duration, *, rms=0.002, band=(0.5, 50), seed=0, taper=2)``."""
    return _random_drive


@pytest.fixture(scope="session")
def play_linear() -> Callable[[RigModel, np.ndarray], np.ndarray]:
    """``play_linear(model, drive) -> hub vertical accelerations`` of the linear model."""
    return _play_linear


@pytest.fixture(scope="session")
def nominal() -> RigModel:
    """The model file's model: what inverts and iterates."""
    return load_model("mid_size_tractor")


@pytest.fixture(scope="session")
def truth(nominal: RigModel) -> RigModel:
    """The rig as it really is: 12-20 % away from the model file."""
    return scale_parameters(nominal, name="rig truth", **TRUTH_FACTORS)


@pytest.fixture(scope="session")
def target_run(truth: RigModel) -> tuple[TimeHistory, TimeHistory]:
    """``(target, full response)`` of a 20 s merry-go-round with 6 cm obstacles."""
    return _make_target(truth)


@pytest.fixture(scope="session")
def target(target_run: tuple[TimeHistory, TimeHistory]) -> TimeHistory:
    """The 20 s target: hub accelerations acc_z_*, acc_y_* in m/s^2 at 1024 Hz."""
    return target_run[0]


@pytest.fixture(scope="session")
def converged_session_folder(tmp_path_factory: pytest.TempPathFactory, nominal: RigModel,
                             truth: RigModel, target: TimeHistory) -> Path:
    """A session iterated on the truth rig until it stopped (read-only: copy to change it)."""
    from rigdrive.iteration import IterationSettings
    from rigdrive.session import Session

    folder = tmp_path_factory.mktemp("converged") / "session"
    session = Session.create(folder, nominal, target, IterationSettings(max_iterations=8))
    session.run(_make_rig(truth))
    return folder


@pytest.fixture
def run_cli(capsys: pytest.CaptureFixture[str]) -> Callable[[list[str]], tuple[int, str, str]]:
    """``run_cli(args) -> (exit code, stdout, stderr)`` through ``rigdrive.cli.main``."""
    from rigdrive.cli import main

    def run(args: list[str]) -> tuple[int, str, str]:
        capsys.readouterr()
        try:
            main(args)
            code = 0
        except SystemExit as exc:
            code = int(exc.code or 0)
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return run

