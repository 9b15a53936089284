"""The rig backends: one table by name, and the life cycle of python-can's BusABC."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from drivefiles import TimeHistory
from rig_models import DRIVE_CHANNELS, RigModel, load_model
from rigdrive.backends import BACKENDS, backend_class
from rigdrive.errors import InputError, RigError
from rigdrive.rigs import RigBackend, SimulatedRig

MODEL = load_model("mid_size_tractor")


def _still_drive(model: RigModel) -> TimeHistory:
    return TimeHistory(np.zeros((4, 64)), model.rig.sample_rate, DRIVE_CHANNELS, ("m",) * 4)


@pytest.mark.parametrize("name", list(BACKENDS))
def test_each_backend_is_found_by_its_own_name(name: str) -> None:
    backend = backend_class(name)
    assert issubclass(backend, RigBackend)
    assert backend.name == name


def test_an_unknown_backend_is_refused_with_the_known_ones() -> None:
    with pytest.raises(InputError, match=r"'external'.*sim, can"):
        backend_class("external")


def test_naming_the_backends_imports_none_of_them() -> None:
    code = ("import sys, rigdrive.backends; heavy = [m for m in ('scipy', 'can', 'numba', "
            "'rigdrive.rigs') if m in sys.modules]; assert not heavy, heavy")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_rig_closes_on_leaving_its_block_and_then_refuses_to_play() -> None:
    drive = _still_drive(MODEL)
    with SimulatedRig(MODEL) as rig:
        assert not rig.closed
        played = rig.play(drive)
    assert rig.closed
    with pytest.raises(RigError, match="sim rig is closed"):
        rig.play(drive)
    with pytest.raises(RigError, match="closed"):
        rig.advance(drive.values)
    rig.close()  # again: nothing happens
    assert played.n_samples == drive.n_samples


def test_a_rig_closes_when_its_block_raises() -> None:
    with pytest.raises(InputError), SimulatedRig(MODEL) as rig:
        rig.play(TimeHistory(np.zeros((1, 64)), MODEL.rig.sample_rate, ("speed",)))
    assert rig.closed


def test_a_closed_can_rig_opens_no_bus() -> None:
    from can.interfaces import virtual

    from rigdrive.can import CanRig

    rig = CanRig(MODEL, interface="virtual", channel="rigdrive-test-closed")
    rig.close()
    before = set(virtual.channels)
    with pytest.raises(RigError, match="can rig is closed"):
        rig.play(_still_drive(MODEL))
    assert set(virtual.channels) == before
