"""Rig backends: what plays a drive and returns the response.

:class:`RigBackend` is the interface (play, close, a context manager), the backends by name
are in :data:`rigdrive.backends.BACKENDS`; :class:`SimulatedRig` is the nonlinear simulated
four-poster (numba is imported when the first rig is built and compiles its kernel on the
first ``advance``, from an on-disk cache after the first process; importing this package
compiles nothing).
"""

from rigdrive.rigs._base import RigBackend
from rigdrive.rigs._field import (
    FieldSimulator,
    WheelPaths,
    check_speed,
    field_model,
    wheel_offsets,
    wheel_radii,
)
from rigdrive.rigs._simulated import RigStep, SimulatedRig

__all__ = [
    "FieldSimulator", "RigBackend", "RigStep", "SimulatedRig", "WheelPaths", "check_speed",
    "field_model", "wheel_offsets", "wheel_radii",
]
