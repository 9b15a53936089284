"""The rig backends by name: one table that ``session run --rig`` and scripts read.

Each row names where a :class:`~rigdrive.rigs.RigBackend` class lives; the class is imported
when it is asked for (as python-can loads its interfaces), so naming the backends, as
``rigdrive session run --help`` does, costs no import of scipy, numba or python-can. A
backend's :attr:`~rigdrive.rigs.RigBackend.name` is its key here.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from rigdrive.errors import InputError

if TYPE_CHECKING:
    from rigdrive.rigs import RigBackend

__all__ = ["BACKENDS", "backend_class"]

#: name -> (module, class, what it is).
BACKENDS: dict[str, tuple[str, str, str]] = {
    "sim": ("rigdrive.rigs", "SimulatedRig",
            "the nonlinear simulated four-poster (lift-off, servo delay, saturation, noise)"),
    "can": ("rigdrive.can", "CanRig",
            "a rig controller over CAN (python-can; 'virtual' starts the simulated rig node)"),
}


def backend_class(name: str) -> type[RigBackend]:
    """The backend class of a name in :data:`BACKENDS`, imported now.

    Parameters
    ----------
    name
        A key of :data:`BACKENDS` (``"sim"``, ``"can"``).

    Returns
    -------
    type
        The :class:`~rigdrive.rigs.RigBackend` subclass.

    Raises
    ------
    InputError
        If no backend has that name; the message lists those that do.
    """
    if name not in BACKENDS:
        raise InputError(f"no rig backend {name!r}; backends: {', '.join(BACKENDS)}")
    module, attribute, _ = BACKENDS[name]
    backend: type[RigBackend] = getattr(importlib.import_module(module), attribute)
    return backend
