"""The reduced linear rig model: six coordinates, lateral bars, about the static equilibrium.

Coordinates ``q = [Z, Y, phi, theta, psi, alpha]`` (heave, lateral, roll, pitch, yaw of the
chassis, and the front axle's roll relative to the chassis), small-angle kinematics as in
DESIGN.md. ``M q'' + D q' + K q = Jz^T u`` with ``u`` the four vertical tyre forces.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from rig_models._channels import ACCELERATION_CHANNELS, PAN_CHANNELS
from rig_models._schema import FRONT_WHEELS, GRAVITY, WHEELS, ModelFileError, RigModel

if TYPE_CHECKING:
    import control

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

COORDINATES: tuple[str, ...] = ("Z", "Y", "phi", "theta", "psi", "alpha")
COORDINATE_NAMES: dict[str, str] = {
    "Z": "heave", "Y": "lateral", "phi": "roll", "theta": "pitch", "psi": "yaw",
    "alpha": "axle roll",
}


@dataclass(frozen=True, eq=False)
class LinearRig:
    """Matrices of the reduced linear model of one :class:`RigModel`.

    Attributes
    ----------
    mass, damping, stiffness
        ``M``, ``D``, ``K`` (6 x 6) of the body with bars and pan lateral stiffness, without
        the vertical tyres (their forces are the inputs of the force form).
    hub_z, hub_y
        Kinematic Jacobians (4 x 6): hub vertical and lateral displacement from ``q``.
    tyre_stiffness, tyre_damping
        Vertical tyre stiffness and damping per wheel (4,).
    """

    model: RigModel
    mass: FloatArray
    damping: FloatArray
    stiffness: FloatArray
    hub_z: FloatArray
    hub_y: FloatArray
    tyre_stiffness: FloatArray
    tyre_damping: FloatArray

    @property
    def tyre_stiffness_matrix(self) -> FloatArray:
        """``Jz^T diag(k) Jz``: the tyres' contribution to ``K`` when the pans are held."""
        return self.hub_z.T @ np.diag(self.tyre_stiffness) @ self.hub_z

    @property
    def tyre_damping_matrix(self) -> FloatArray:
        """``Jz^T diag(c) Jz``."""
        return self.hub_z.T @ np.diag(self.tyre_damping) @ self.hub_z


def hub_jacobians(model: RigModel) -> tuple[FloatArray, FloatArray]:
    """Return ``(Jz, Jy)``, 4 x 6: hub vertical and lateral displacement per coordinate.

    Parameters
    ----------
    model
        The rig model.
    """
    pivot = model.front_axle.pivot
    jz = np.zeros((len(WHEELS), len(COORDINATES)))
    jy = np.zeros((len(WHEELS), len(COORDINATES)))
    for row, name in enumerate(WHEELS):
        px, py, pz = model.wheels[name].position
        # dz = Z + phi*py - theta*px ; dy = Y + psi*px - phi*pz
        jz[row, [0, 2, 3]] = (1.0, py, -px)
        jy[row, [1, 4, 2]] = (1.0, px, -pz)
        if name in FRONT_WHEELS:
            jz[row, 5] = py - pivot[1]
            jy[row, 5] = -(pz - pivot[2])
    return jz, jy


def _pivot_jacobian(model: RigModel) -> FloatArray:
    """Translation (y, z) of the front axle's centre of mass, taken at the pivot."""
    px, py, pz = model.front_axle.pivot
    jacobian = np.zeros((2, len(COORDINATES)))
    jacobian[0, [1, 4, 2]] = (1.0, px, -pz)
    jacobian[1, [0, 2, 3]] = (1.0, py, -px)
    return jacobian


def linear_rig(model: RigModel) -> LinearRig:
    """Build the matrices of the reduced linear rig model.

    The front axle's mass sits at its pivot and rolls with ``phi + alpha``; its pitch and yaw
    inertia are neglected (small beside the chassis'). Bars act on the barred hubs' lateral
    motion, the tyres' lateral stiffness on every hub's.

    Parameters
    ----------
    model
        The rig model.
    """
    jz, jy = hub_jacobians(model)
    ixx, iyy, izz = model.chassis.inertia
    mass = np.diag([model.chassis.mass, model.chassis.mass, ixx, iyy, izz, 0.0])
    pivot = _pivot_jacobian(model)
    mass += model.front_axle.mass * pivot.T @ pivot
    roll = np.zeros(len(COORDINATES))
    roll[[2, 5]] = 1.0
    mass += model.front_axle.roll_inertia * np.outer(roll, roll)

    stiffness = np.zeros((6, 6))
    damping = np.zeros((6, 6))
    for row, name in enumerate(WHEELS):
        stiffness += model.wheels[name].lateral_stiffness * np.outer(jy[row], jy[row])
    for bar in model.rig.lateral_bars:
        row = WHEELS.index(bar.wheel)
        stiffness += bar.stiffness * np.outer(jy[row], jy[row])
        damping += bar.damping * np.outer(jy[row], jy[row])
    return LinearRig(
        model=model, mass=mass, damping=damping, stiffness=stiffness, hub_z=jz, hub_y=jy,
        tyre_stiffness=np.array([model.wheels[n].stiffness for n in WHEELS]),
        tyre_damping=np.array([model.wheels[n].damping for n in WHEELS]),
    )


def gravity_load(model: RigModel) -> FloatArray:
    """Generalised gravity force on ``q`` (6,).

    Parameters
    ----------
    model
        The rig model.
    """
    force = np.zeros(len(COORDINATES))
    force[0] = -model.chassis.mass * GRAVITY
    force += -model.front_axle.mass * GRAVITY * _pivot_jacobian(model)[1]
    return force


def static_wheel_loads(model: RigModel) -> dict[str, float]:
    """Static vertical tyre force per wheel (N, compression positive) on the level rig.

    Parameters
    ----------
    model
        The rig model.

    Raises
    ------
    ModelFileError
        If a wheel would carry a negative load (the tractor would tip).
    """
    rig = linear_rig(model)
    total_stiffness = rig.stiffness + rig.tyre_stiffness_matrix
    q_static = np.linalg.lstsq(total_stiffness, gravity_load(model), rcond=None)[0]
    loads = -rig.tyre_stiffness * (rig.hub_z @ q_static)
    negative = [n for n, f in zip(WHEELS, loads, strict=True) if f <= 0]
    if negative:
        raise ModelFileError(f"{model.source}: wheels {negative} carry no static load")
    return dict(zip(WHEELS, (float(f) for f in loads), strict=True))


def _first_order(rig: LinearRig, with_tyres: bool) -> tuple[FloatArray, FloatArray]:
    stiffness = rig.stiffness + (rig.tyre_stiffness_matrix if with_tyres else 0.0)
    damping = rig.damping + (rig.tyre_damping_matrix if with_tyres else 0.0)
    inverse_mass = np.asarray(np.linalg.inv(rig.mass), dtype=np.float64)
    n = len(COORDINATES)
    a: FloatArray = np.block([[np.zeros((n, n)), np.eye(n)],
                              [-inverse_mass @ stiffness, -inverse_mass @ damping]])
    return a, inverse_mass


def _state_names() -> list[str]:
    return [f"{c}" for c in COORDINATES] + [f"{c}_dot" for c in COORDINATES]


def force_input_model(model: RigModel) -> control.StateSpace:
    """The paper's form (eqs. 2.2-2.4): tyre forces ``F_*`` in; states and hub accelerations out.

    Outputs are the twelve states ``[q, q']`` followed by ``acc_z_*`` and ``acc_y_*``.

    Parameters
    ----------
    model
        The rig model.
    """
    import control

    rig = linear_rig(model)
    a, inverse_mass = _first_order(rig, with_tyres=False)
    n = len(COORDINATES)
    b = np.vstack([np.zeros((n, len(WHEELS))), inverse_mass @ rig.hub_z.T])
    acc = np.vstack([rig.hub_z, rig.hub_y])
    c = np.vstack([np.eye(2 * n), acc @ a[n:]])
    d = np.vstack([np.zeros((2 * n, len(WHEELS))), acc @ b[n:]])
    return control.ss(
        a, b, c, d, inputs=[f"F_{w}" for w in WHEELS],
        outputs=_state_names() + list(ACCELERATION_CHANNELS),
        states=_state_names(), name=f"{model.name} (tyre forces in)",
    )


def pan_input_model(model: RigModel) -> control.StateSpace:
    """Pan displacements ``pan_*`` in; hub displacements ``z_*``, ``y_*`` out.

    The tyre damper makes the pan velocity an input; the state ``p = M q' - Jz^T C w`` removes
    it, so the model stays proper. (Hub *accelerations* from pan displacement are improper:
    take ``s^2`` of the displacements, as :func:`drive_frequency_response` does.)

    Parameters
    ----------
    model
        The rig model.
    """
    import control

    rig = linear_rig(model)
    n = len(COORDINATES)
    inverse_mass = np.linalg.inv(rig.mass)
    k_total = rig.stiffness + rig.tyre_stiffness_matrix
    d_total = rig.damping + rig.tyre_damping_matrix
    kt = rig.hub_z.T @ np.diag(rig.tyre_stiffness)
    ct = rig.hub_z.T @ np.diag(rig.tyre_damping)
    a = np.block([[np.zeros((n, n)), inverse_mass],
                  [-k_total, -d_total @ inverse_mass]])
    b = np.vstack([inverse_mass @ ct, kt - d_total @ inverse_mass @ ct])
    c = np.hstack([np.vstack([rig.hub_z, rig.hub_y]), np.zeros((2 * len(WHEELS), n))])
    return control.ss(
        a, b, c, 0.0, inputs=list(PAN_CHANNELS),
        outputs=[f"z_{w}" for w in WHEELS] + [f"y_{w}" for w in WHEELS],
        states=list(COORDINATES) + [f"p_{c}" for c in COORDINATES],
        name=f"{model.name} (pan displacements in)",
    )


def actuator_response(model: RigModel, frequencies: npt.ArrayLike) -> ComplexArray:
    """Pan displacement per drive of one actuator, with its delay: ``W(j w)`` (n_freq,).

    Parameters
    ----------
    model
        The rig model; without ``[rig.actuator]`` the response is 1.
    frequencies
        Frequencies in Hz.
    """
    f = np.asarray(frequencies, dtype=np.float64)
    actuator = model.rig.actuator
    if actuator is None:
        return np.ones(f.shape, dtype=np.complex128)
    s = 2j * np.pi * f
    wn = 2 * np.pi * actuator.natural_frequency
    loop = wn**2 / (s**2 + 2 * actuator.damping_ratio * wn * s + wn**2)
    return np.asarray(loop * np.exp(-s * actuator.delay), dtype=np.complex128)


def drive_frequency_response(model: RigModel, frequencies: npt.ArrayLike,
                             outputs: str = "z") -> ComplexArray:
    """Frequency response from the four drives to hub accelerations, ``(n_freq, 4 or 8, 4)``.

    Parameters
    ----------
    model
        The rig model (with actuator dynamics and delay, when it has them).
    frequencies
        Frequencies in Hz.
    outputs
        ``"z"`` for ``acc_z_*`` (4 rows), ``"zy"`` for ``acc_z_*`` then ``acc_y_*`` (8 rows).
    """
    f = np.asarray(frequencies, dtype=np.float64)
    rig = linear_rig(model)
    s = (2j * np.pi * f)[:, None, None]
    k_total = rig.stiffness + rig.tyre_stiffness_matrix
    d_total = rig.damping + rig.tyre_damping_matrix
    dynamic = s**2 * rig.mass + s * d_total + k_total
    tyre_input = rig.hub_z.T @ np.diag(rig.tyre_stiffness) + s * (
        rig.hub_z.T @ np.diag(rig.tyre_damping))
    q = np.linalg.solve(dynamic, tyre_input)
    kinematics = rig.hub_z if outputs == "z" else np.vstack([rig.hub_z, rig.hub_y])
    accel = s**2 * (kinematics @ q)
    response: ComplexArray = accel * actuator_response(model, f)[:, None, None]
    return response


@dataclass(frozen=True)
class Mode:
    """One vibration mode of the rig model (tyres on held pans)."""

    name: str
    frequency: float
    damping_ratio: float
    shape: tuple[float, ...]


def rig_modes(model: RigModel) -> list[Mode]:
    """Natural frequencies (Hz), damping ratios and named shapes, lowest first.

    A mode is named by the coordinates holding most of its kinetic energy ("roll + lateral").

    Parameters
    ----------
    model
        The rig model.
    """
    rig = linear_rig(model)
    a, _ = _first_order(rig, with_tyres=True)
    eigenvalues, vectors = np.linalg.eig(a)
    n = len(COORDINATES)
    modes = []
    for value, vector in zip(eigenvalues, vectors.T, strict=True):
        if value.imag <= 0:
            continue
        shape = vector[:n]
        energy = np.real(np.conj(shape) * (rig.mass @ shape))
        energy = np.clip(energy, 0.0, None)
        energy = energy / energy.sum()
        order = np.argsort(energy)[::-1]
        parts = [COORDINATE_NAMES[COORDINATES[order[0]]]]
        if energy[order[1]] > 0.3:
            parts.append(COORDINATE_NAMES[COORDINATES[order[1]]])
        real_shape = np.real(shape * np.exp(-1j * np.angle(shape[order[0]])))
        real_shape = real_shape / np.max(np.abs(real_shape))
        modes.append(Mode(" + ".join(parts), float(abs(value) / (2 * np.pi)),
                          float(-value.real / abs(value)), tuple(float(x) for x in real_shape)))
    return sorted(modes, key=lambda m: m.frequency)
