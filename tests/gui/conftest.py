"""Fixtures of the GUI and report tests: Qt offscreen, and small sessions built in code.

The sessions run on the root's ``truth`` rig with the root's ``target`` (nothing here
redefines them: a test moved into or out of this folder keeps its rig)."""

from __future__ import annotations

import os

# Before any Qt import: no display in tests (without it a run aborts with exit 134).
os.environ["QT_QPA_PLATFORM"] = "offscreen"

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from drivefiles import TimeHistory
from rig_models import RigModel
from rigdrive.iteration import IterationSettings
from rigdrive.rigs import SimulatedRig
from rigdrive.session import Session


@pytest.fixture
def new_session(tmp_path: Path, nominal: RigModel,
                target: TimeHistory) -> Callable[[int], Session]:
    """A function making a fresh session (nothing run yet) with an iteration limit."""

    def make(max_iterations: int) -> Session:
        return Session.create(tmp_path / f"session_{max_iterations}", nominal, target,
                              IterationSettings(method="model", max_iterations=max_iterations))

    return make


@pytest.fixture(scope="session")
def run_session(tmp_path_factory: pytest.TempPathFactory, nominal: RigModel, truth: RigModel,
                target: TimeHistory,
                make_rig: Callable[[RigModel], SimulatedRig]) -> Path:
    """A session run to its limit of 3 iterations (read-only: copy it before damaging it)."""
    folder = tmp_path_factory.mktemp("gui") / "session"
    session = Session.create(folder, nominal, target,
                             IterationSettings(method="model", max_iterations=3))
    session.run(make_rig(truth))
    return folder


@pytest.fixture
def session_copy(run_session: Path, tmp_path: Path) -> Path:
    """A copy of :func:`run_session` that a test may change."""
    return Path(shutil.copytree(run_session, tmp_path / "copy"))
