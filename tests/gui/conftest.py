"""Fixtures of the GUI and report tests: Qt offscreen, and small sessions built in code."""

from __future__ import annotations

import os

# Before any Qt import: no display in tests (without it a run aborts with exit 134).
os.environ["QT_QPA_PLATFORM"] = "offscreen"

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from drivefiles import TimeHistory
from rig_models import ACCELERATION_CHANNELS, RigModel, load_model, scale_parameters
from rigdrive.iteration import IterationSettings
from rigdrive.rigs import SimulatedRig
from rigdrive.session import Session
from rigdrive.tracks import track_drive


@pytest.fixture(scope="session")
def model() -> RigModel:
    return load_model("mid_size_tractor")


@pytest.fixture(scope="session")
def truth(model: RigModel) -> RigModel:
    """The 'real' rig: the model with its parameters 15 % off."""
    return scale_parameters(model, mass=1.15, tyre_stiffness=0.85, tyre_damping=1.2,
                            name="rig truth")


@pytest.fixture(scope="session")
def target(truth: RigModel) -> TimeHistory:
    """20 s of merry-go-round accelerations measured on the 'real' rig."""
    played = SimulatedRig(truth, seed=1).play(track_drive(truth, 20.0, obstacle_height=0.06))
    return played.select(ACCELERATION_CHANNELS)


@pytest.fixture
def new_session(tmp_path: Path, model: RigModel,
                target: TimeHistory) -> Callable[[int], Session]:
    """A function making a fresh session (nothing run yet) with an iteration limit."""

    def make(max_iterations: int) -> Session:
        return Session.create(tmp_path / f"session_{max_iterations}", model, target,
                              IterationSettings(max_iterations=max_iterations))

    return make


@pytest.fixture(scope="session")
def run_session(tmp_path_factory: pytest.TempPathFactory, model: RigModel, truth: RigModel,
                target: TimeHistory) -> Path:
    """A session run to its limit of 3 iterations (read-only: copy it before damaging it)."""
    folder = tmp_path_factory.mktemp("gui") / "session"
    session = Session.create(folder, model, target, IterationSettings(max_iterations=3))
    session.run(SimulatedRig(truth, seed=3))
    return folder


@pytest.fixture
def session_copy(run_session: Path, tmp_path: Path) -> Path:
    """A copy of :func:`run_session` that a test may change."""
    return Path(shutil.copytree(run_session, tmp_path / "copy"))
