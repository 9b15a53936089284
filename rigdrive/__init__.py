"""rigdrive: drive files for four-poster test rigs from field accelerations.

The few names a script needs are here; each is imported on first use, so ``import rigdrive``
(and ``rigdrive --help``, which imports this package) stays instant::

    import rigdrive

    model = rigdrive.load_model("mid_size_tractor")
    target = rigdrive.read("field.rsp")
    result = rigdrive.invert(target, model)
    rigdrive.write(result.require_within_limits(), "drive.drv")

Everything else lives in the submodules (``rigdrive.inverse``, ``rigdrive.session``,
``rigdrive.rigs``, ...), the file formats in ``drivefiles``, the model files in
``rig_models``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: name -> the module that defines it (imported when the name is first asked for: importing
#: them all up front takes about a second, scipy and pandas included).
_EXPORTS: dict[str, str] = {
    "RigdriveError": "drivefiles",
    "TimeHistory": "drivefiles",
    "read": "drivefiles",
    "write": "drivefiles",
    "load_model": "rig_models",
    "Inverter": "rigdrive.inverse",
    "invert": "rigdrive.inverse",
    "Session": "rigdrive.session",
    "SimulatedRig": "rigdrive.rigs",
}

__all__ = [
    "Inverter", "RigdriveError", "Session", "SimulatedRig", "TimeHistory", "invert",
    "load_model", "read", "write",
]

if TYPE_CHECKING:
    from drivefiles import RigdriveError, TimeHistory, read, write
    from rig_models import load_model
    from rigdrive.inverse import Inverter, invert
    from rigdrive.rigs import SimulatedRig
    from rigdrive.session import Session


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'rigdrive' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value  # asked once: later lookups do not come here
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
