"""Calibrating the rig model's physical parameters from the drive/response pairs an iteration
produces anyway.

The fit is in the frequency domain: Welch cross-spectra of every pair, pooled, and the
model's drive-to-acceleration response ``G(f; p)``; the cost is the output-error power
``sum_f tr E[(r - G d)(r - G d)^H]`` relative to the response's power in the band, which
needs no inverse of the drive spectrum (drives of a field target are often coherent across
wheels). Parameters are log-factors on the model's own values with a Gaussian prior around
the model file and hard bounds: directions the data cannot see (all masses and stiffnesses
scaled together) stay where the file put them instead of wandering off.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import optimize, signal

from rig_models import Actuator, RigModel, drive_frequency_response

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

logger = logging.getLogger(__name__)

#: Calibrated parameters; each a log-factor on the model file's value (the delay: seconds added).
PARAMETERS: tuple[str, ...] = (
    "mass", "roll_inertia", "pitch_inertia", "front_tyre_stiffness", "rear_tyre_stiffness",
    "front_tyre_damping", "rear_tyre_damping", "actuator_frequency", "actuator_damping",
    "actuator_delay",
)
#: Prior standard deviation of each parameter (log-factor, or seconds for the delay).
PRIOR_SIGMA: dict[str, float] = {
    "mass": 0.15, "roll_inertia": 0.2, "pitch_inertia": 0.2, "front_tyre_stiffness": 0.2,
    "rear_tyre_stiffness": 0.2, "front_tyre_damping": 0.3, "rear_tyre_damping": 0.3,
    "actuator_frequency": 0.2, "actuator_damping": 0.3, "actuator_delay": 0.002,
}
#: Largest excursion of a log-factor from the file's value (factor 0.6 to 1.65).
LOG_BOUND = 0.5
MAX_ADDED_DELAY = 0.010


def apply_parameters(model: RigModel, values: dict[str, float]) -> RigModel:
    """Return ``model`` with the calibration parameters applied (log-factors, added delay)."""
    factor = {name: float(np.exp(values.get(name, 0.0))) for name in PARAMETERS}
    ixx, iyy, izz = model.chassis.inertia
    chassis = dataclasses.replace(
        model.chassis, mass=model.chassis.mass * factor["mass"],
        inertia=(ixx * factor["roll_inertia"], iyy * factor["pitch_inertia"], izz),
    )
    axle = dataclasses.replace(model.front_axle, mass=model.front_axle.mass * factor["mass"])
    wheels = {}
    for name, wheel in model.wheels.items():
        axle_name = "front" if name.startswith("F") else "rear"
        wheels[name] = dataclasses.replace(
            wheel, stiffness=wheel.stiffness * factor[f"{axle_name}_tyre_stiffness"],
            damping=wheel.damping * factor[f"{axle_name}_tyre_damping"],
        )
    actuator = model.rig.actuator
    if actuator is not None:
        actuator = Actuator(
            actuator.natural_frequency * factor["actuator_frequency"],
            actuator.damping_ratio * factor["actuator_damping"],
            max(0.0, actuator.delay + values.get("actuator_delay", 0.0)),
        )
    return dataclasses.replace(model, chassis=chassis, front_axle=axle, wheels=wheels,
                               rig=dataclasses.replace(model.rig, actuator=actuator))


@dataclass(frozen=True)
class PairSpectra:
    """Pooled Welch spectra of drive/response pairs inside the band."""

    frequencies: FloatArray  # (n_f,)
    drive: ComplexArray  # S_dd (n_f, 4, 4)
    cross: ComplexArray  # S_rd = E[r d^H] (n_f, 4, 4)
    response: FloatArray  # tr S_rr per frequency (n_f,)

    @classmethod
    def from_pair(cls, drive: FloatArray, response: FloatArray, fs: float,
                  band: tuple[float, float], resolution: float = 0.25) -> PairSpectra:
        """Estimate from one ``(drive, response)`` pair of (4, n) arrays (control channels)."""
        nperseg = min(int(2 ** np.ceil(np.log2(fs / resolution))), drive.shape[1])
        f, s_dd = signal.csd(drive[:, None, :], drive[None, :, :], fs=fs, nperseg=nperseg)
        _, s_rd = signal.csd(drive[None, :, :], response[:, None, :], fs=fs, nperseg=nperseg)
        _, s_rr = signal.welch(response, fs=fs, nperseg=nperseg)
        inside = (f >= band[0]) & (f <= band[1])
        # csd(x, y) = E[conj(X) Y]: with x = drive[j], y = response[i] that is E[R_i D_j^*].
        return cls(f[inside], np.moveaxis(s_dd, -1, 0)[inside].conj(),
                   np.moveaxis(s_rd, -1, 0)[inside], s_rr.sum(axis=0)[inside])

    def __add__(self, other: PairSpectra) -> PairSpectra:
        """Pooled spectra of two sets of pairs (same frequencies)."""
        if not np.array_equal(self.frequencies, other.frequencies):
            raise ValueError("pair spectra on different frequency grids cannot be pooled")
        return PairSpectra(self.frequencies, self.drive + other.drive,
                           self.cross + other.cross, self.response + other.response)

    def residual_power(self, response_model: ComplexArray) -> FloatArray:
        """``tr E[(r - G d)(r - G d)^H]`` per frequency for ``G`` (n_f, 4, 4)."""
        g_sdd_gh = np.einsum("fij,fjk,fik->f", response_model, self.drive,
                             response_model.conj()).real
        g_sdr = np.einsum("fij,fji->f", response_model, self.cross.conj().transpose(0, 2, 1))
        power: FloatArray = np.maximum(self.response - 2 * g_sdr.real + g_sdd_gh, 0.0)
        return power


@dataclass(frozen=True)
class CalibrationResult:
    """A calibrated model and how well it explains the measured pairs."""

    model: RigModel
    parameters: dict[str, float]
    unexplained_before: float  # fraction of response power the file's model leaves unexplained
    unexplained_after: float
    frequencies: FloatArray
    relative_error: FloatArray  # sqrt(residual power / response power) per frequency

    def factors(self) -> dict[str, float]:
        """Readable form: multiplicative factors, and the added delay in ms."""
        out = {n: float(np.exp(v)) for n, v in self.parameters.items() if n != "actuator_delay"}
        out["actuator_delay_ms"] = 1e3 * self.parameters.get("actuator_delay", 0.0)
        return out


def calibrate(model: RigModel, spectra: PairSpectra,
              parameters: Sequence[str] = PARAMETERS,
              start: dict[str, float] | None = None) -> CalibrationResult:
    """Fit the model's physical parameters to measured pair spectra.

    Parameters
    ----------
    model
        The model file's model: the prior's centre.
    spectra
        Pooled spectra of the iteration's drive/response pairs.
    parameters
        Which of :data:`PARAMETERS` to fit (actuator ones are skipped without an actuator).
    start
        Where the search starts (the previous calibration of the same iteration); the
        prior stays centred on the model file.

    Returns
    -------
    CalibrationResult
        The calibrated model with the fitted values and the unexplained power before and after.
    """
    names = [p for p in parameters if model.rig.actuator is not None or
             not p.startswith("actuator")]
    sigma = np.array([PRIOR_SIGMA[n] for n in names])
    lower = np.array([-model.rig.actuator.delay if n == "actuator_delay" and model.rig.actuator
                      else -LOG_BOUND for n in names])
    upper = np.array([MAX_ADDED_DELAY if n == "actuator_delay" else LOG_BOUND for n in names])
    total = float(spectra.response.sum())
    # Weighted so that a parameter the data pins down moves freely while one it cannot see
    # costs about as much as 0.1 % of unexplained power per prior standard deviation.
    prior_weight = np.sqrt(1e-3)
    f = spectra.frequencies

    def model_at(x: FloatArray) -> RigModel:
        return apply_parameters(model, dict(zip(names, (float(v) for v in x), strict=True)))

    def whitened(x: FloatArray) -> FloatArray:
        power = spectra.residual_power(drive_frequency_response(model_at(x), f))
        return np.concatenate([np.sqrt(power / total), prior_weight * x / sigma])

    before = float(np.sum(whitened(np.zeros(len(names)))[: f.size] ** 2))
    x0 = np.clip([(start or {}).get(n, 0.0) for n in names], lower, upper)
    solution = optimize.least_squares(whitened, x0, bounds=(lower, upper), x_scale=sigma,
                                      diff_step=1e-4, ftol=1e-6, xtol=1e-6, max_nfev=100)
    after_power = spectra.residual_power(drive_frequency_response(model_at(solution.x), f))
    after = float(after_power.sum() / total)
    values = dict(zip(names, (float(v) for v in solution.x), strict=True))
    logger.info("calibration: unexplained power %.3g -> %.3g, factors %s", before, after,
                {n: round(float(np.exp(v)), 3) for n, v in values.items()})
    relative = np.sqrt(after_power / np.maximum(spectra.response, 1e-300))
    return CalibrationResult(model_at(solution.x), values, before, after, f, relative)
