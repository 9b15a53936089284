"""Rig backends: what plays a drive and returns the response.

:class:`RigBackend` is the interface (play, close, a context manager), the backends by name
are in :data:`rigdrive.backends.BACKENDS`; :class:`SimulatedRig` is the nonlinear simulated
four-poster (numba is imported when the first rig is built and compiles its kernel on the
first ``advance``, from an on-disk cache after the first process; importing this package
compiles nothing); :class:`ReferenceRig` a simulated four-poster richer than any model file,
with families of them drawn from seeds (:func:`draw_reference_rig`), each with the model file
an engineer would write, and targets made on them (:func:`reference_target`): what
convergence is judged on.
"""

from rigdrive.rigs._base import RigBackend
from rigdrive.rigs._family import RigDraw, draw_reference_rig, reference_target
from rigdrive.rigs._field import (
    FieldSimulator,
    WheelPaths,
    check_speed,
    field_model,
    wheel_offsets,
    wheel_radii,
)
from rigdrive.rigs._reference import ReferenceRig, ReferenceTractor
from rigdrive.rigs._simulated import RigStep, SimulatedRig

__all__ = [
    "FieldSimulator", "ReferenceRig", "ReferenceTractor", "RigBackend", "RigDraw", "RigStep",
    "SimulatedRig", "WheelPaths", "check_speed", "draw_reference_rig", "field_model",
    "reference_target", "wheel_offsets", "wheel_radii",
]
