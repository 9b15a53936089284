"""Fixtures of the CAN tests: unique virtual channels, and no bus may leak out of a test."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from can.interfaces import virtual

from drivefiles import TimeHistory
from rig_models import DRIVE_CHANNELS, RigModel
from rigdrive.can import POSITION_SCALE

_channels = itertools.count()


@pytest.fixture(autouse=True)
def no_leaked_buses() -> Iterator[None]:
    """Fail a test that leaves a virtual bus open."""
    before = set(virtual.channels)
    yield
    leaked = set(virtual.channels) - before
    assert not leaked, f"virtual CAN buses left open on channels {sorted(leaked)}"


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    """A virtual channel name no other test uses."""
    return f"rigdrive-test-{request.node.name}-{next(_channels)}"


@pytest.fixture(scope="session")
def model(nominal: RigModel) -> RigModel:
    """The shipped model the CAN tests stream for (the root's ``nominal``)."""
    return nominal


def _make_drive(model: RigModel, seconds: float = 1.0, *, start: float = 0.0,
                amplitude: float = 0.01) -> TimeHistory:
    """A smooth drive on the setpoint grid (so it plays bit-exact), tapered unless ``start``."""
    fs = model.rig.sample_rate
    n = int(seconds * fs)
    t = np.arange(n) / fs
    taper = np.sin(np.pi * np.arange(n) / (n - 1)) ** 2
    values = np.stack([amplitude * np.sin(2 * np.pi * (3 + 2 * k) * t + k) * taper
                       for k in range(4)]) + start
    values = np.round(values / POSITION_SCALE) * POSITION_SCALE
    return TimeHistory(values, fs, DRIVE_CHANNELS,
                       ("m",) * 4)


@pytest.fixture
def make_drive() -> Callable[..., TimeHistory]:
    """``make_drive(model, seconds, start=, amplitude=)``: a drive on the setpoint grid."""
    return _make_drive
