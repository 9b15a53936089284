"""Drive iteration: correct the drive from the rig's response until the rig reproduces the
target (DESIGN.md "Iteration").

``d0 = s Inv(target)`` (``s`` = ``first_drive_scale``, one half by default: the first run on
an uncalibrated model is gentle); after each rig run ``d(k+1) = d(base) + step`` from the
error ``e = target - r(base)`` by a learning operator:

- ``"calibrated"`` (rigdrive's default): the model's physical parameters are calibrated on
  every drive/response pair so far (:mod:`rigdrive.calibration`), and the step is the secant
  ``Inv(r + beta e) - Inv(r)`` of the calibrated model's flight-aware inverse, with a gain by
  frequency: full where the calibrated model explains the rig, lower where it does not:
  ``beta(f) = 1 / (1 + delta(f)^2)``, ``delta`` the relative output error the calibrated
  model leaves at ``f`` (the gain that minimises the expected error when the model's relative
  error there is ``delta``);
- ``"model"``: the paper's operator, ``beta Inv(e)`` with the model file's linear inverse;
- ``"frf"``: the classic method, the inverse of a frequency response measured on the rig with
  pink noise before the first run.

The loop keeps the best drive, steps back from it with half the gain when an error grows,
cuts a step back locally where it would leave the rig's limits, and stops with a verdict:
converged, no further progress, the iteration limit, or limits that leave no step.
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from drivefiles import TimeHistory
from rig_models import RigModel
from rigdrive.calibration import CalibrationResult, PairSpectra, calibrate
from rigdrive.errors import DriveLimitError, InputError
from rigdrive.guards import check_first_drive
from rigdrive.inverse import (
    CONTROL_CHANNELS,
    DRIVE_CHANNELS,
    InversionSettings,
    Inverter,
    cosine_taper,
    step_within_limits,
)
from rigdrive.metrics import ChannelMetrics, compare
from rigdrive.rigs import RigBackend

FloatArray = npt.NDArray[np.float64]
logger = logging.getLogger(__name__)

METHODS: tuple[str, ...] = ("calibrated", "model", "frf")
DEFAULT_GAIN: dict[str, float] = {"calibrated": 1.0, "model": 0.7, "frf": 0.7}


@dataclass(frozen=True)
class IterationSettings:
    """Settings of a drive iteration.

    Parameters
    ----------
    method
        Learning operator: ``"calibrated"``, ``"model"`` or ``"frf"`` (see the module).
    gain
        Gain ``beta`` (0 < beta <= 1); ``None`` takes the method's default.
    max_iterations
        Rig runs at most (iterations 0 .. max_iterations - 1).
    rms_tolerance
        Acceptance: relative RMS error of every control channel at most this.
    damage_band
        Acceptance: pseudo-damage ratio of every control channel inside this band.
    basquin_slope
        Basquin exponent of the pseudo-damage.
    band, taper
        Control band (Hz) and fades (s), as :class:`~rigdrive.inverse.InversionSettings`.
    first_drive_scale
        The first drive is the model's inverse times this: the first run on a rig the model
        has not seen yet is played gently, and its response, nearer the linear range (less
        lift-off), is what the first calibration learns from.
    """

    method: str = "calibrated"
    gain: float | None = None
    max_iterations: int = 10
    rms_tolerance: float = 0.05
    damage_band: tuple[float, float] = (0.8, 1.25)
    basquin_slope: float = 5.0
    band: tuple[float, float] = (0.5, 50.0)
    taper: float = 1.0
    first_drive_scale: float = 0.5

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.gain is not None and not 0 < self.gain <= 1:
            raise InputError(f"gain must satisfy 0 < gain <= 1, got {self.gain}")
        if self.max_iterations < 1:
            raise InputError(f"max_iterations must be at least 1, got {self.max_iterations}")
        if not 0 < self.rms_tolerance < 1:
            raise InputError(f"rms_tolerance must lie in (0, 1), got {self.rms_tolerance}")
        low, high = self.damage_band
        if not 0 < low < 1 < high:
            raise InputError(f"damage_band must satisfy 0 < low < 1 < high, got {self.damage_band}")
        if not 0 < self.first_drive_scale <= 1:
            raise InputError(
                f"first_drive_scale must satisfy 0 < scale <= 1, got {self.first_drive_scale}")
        if not 1 <= self.basquin_slope <= 30:  # also refuses nan; 3-15 is what metals have
            raise InputError(
                f"basquin_slope must lie in [1, 30] (Basquin exponent), got {self.basquin_slope}")
        InversionSettings(self.band, self.taper)  # validates band and taper

    @property
    def effective_gain(self) -> float:
        """The gain used: the setting, or the method's default."""
        return self.gain if self.gain is not None else DEFAULT_GAIN[self.method]

    @property
    def inversion(self) -> InversionSettings:
        """The inversion settings these iteration settings imply."""
        return InversionSettings(self.band, self.taper)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (for the session manifest)."""
        return {
            "method": self.method, "gain": self.gain, "max_iterations": self.max_iterations,
            "rms_tolerance": self.rms_tolerance, "damage_band": list(self.damage_band),
            "basquin_slope": self.basquin_slope, "band": list(self.band), "taper": self.taper,
            "first_drive_scale": self.first_drive_scale,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> IterationSettings:
        """Inverse of :meth:`as_dict`."""
        return cls(
            method=data["method"], gain=data["gain"], max_iterations=data["max_iterations"],
            rms_tolerance=data["rms_tolerance"], damage_band=tuple(data["damage_band"]),
            basquin_slope=data["basquin_slope"], band=tuple(data["band"]), taper=data["taper"],
            first_drive_scale=data["first_drive_scale"],
        )


# -- learning operators ---------------------------------------------------------------------

class LearningOperator(abc.ABC):
    """What turns control-channel accelerations (4, n) into drives (4, n)."""

    @abc.abstractmethod
    def first_drive(self, target: FloatArray) -> FloatArray:
        """The drive before any rig run."""

    @abc.abstractmethod
    def learn(self, pairs: Sequence[tuple[FloatArray, FloatArray]]) -> None:
        """Take note of every (drive, response) pair of control channels measured so far."""

    @abc.abstractmethod
    def increment(self, error: FloatArray, response: FloatArray, gain: float) -> FloatArray:
        """Drive increment for ``error`` measured with ``response``, at ``gain``."""

    def describe(self) -> dict[str, Any]:
        """What the operator learnt, JSON-ready (stored per iteration)."""
        return {}

    def resume(self, state: dict[str, Any]) -> None:  # noqa: B027 (optional hook)
        """Take up a state :meth:`describe` gave (a resumed session); nothing by default."""


class ModelInverse(LearningOperator):
    """The paper's operator: the model file's linear inverse, whatever the rig does."""

    def __init__(self, model: RigModel, settings: InversionSettings) -> None:
        self._inverter = Inverter(model, settings)

    def first_drive(self, target: FloatArray) -> FloatArray:
        return self._inverter.inverse(target, unilateral=False)

    def learn(self, pairs: Sequence[tuple[FloatArray, FloatArray]]) -> None:
        """Nothing to learn: the model is fixed."""

    def increment(self, error: FloatArray, response: FloatArray, gain: float) -> FloatArray:
        return gain * self._inverter.inverse(error, unilateral=False)


class CalibratedInverse(LearningOperator):
    """rigdrive's operator: calibrated model inverse with a frequency-dependent gain.

    Parameters
    ----------
    model
        The model file's model (prior of the calibration).
    settings
        Band and tapers.
    confidence_scale
        Relative output error at which the gain falls to one half (1: the minimum expected
        error gain ``1 / (1 + delta^2)``).
    """

    def __init__(self, model: RigModel, settings: InversionSettings,
                 confidence_scale: float = 1.0) -> None:
        self._model = model
        self._settings = settings
        self._confidence_scale = confidence_scale
        self._inverter = Inverter(model, settings)
        self.calibration: CalibrationResult | None = None
        self._spectra: list[tuple[float, PairSpectra]] = []  # (fingerprint, spectra) per pair
        self._start: dict[str, float] | None = None

    def learn(self, pairs: Sequence[tuple[FloatArray, FloatArray]]) -> None:
        """Calibrate on every pair so far (spectra of pairs seen before are kept)."""
        fs, band = self._inverter.fs, self._settings.band
        for i, (drive, response) in enumerate(pairs):
            fingerprint = float(np.sum(np.abs(drive))) + float(np.sum(np.abs(response)))
            if i < len(self._spectra) and self._spectra[i][0] == fingerprint:
                continue
            del self._spectra[i:]
            self._spectra.append((fingerprint, PairSpectra.from_pair(drive, response, fs, band)))
        pooled = self._spectra[0][1]
        for _, spectra in self._spectra[1:]:
            pooled = pooled + spectra
        start = self.calibration.parameters if self.calibration is not None else self._start
        self.calibration = calibrate(self._model, pooled, start=start)
        self._inverter = Inverter(self.calibration.model, self._settings)

    def gain_curve(self) -> tuple[FloatArray, FloatArray]:
        """``(frequencies, beta(f))`` of the last calibration, smoothed over about 1 Hz."""
        if self.calibration is None:
            raise InputError("no calibration yet: learn from a drive/response pair first")
        f = self.calibration.frequencies
        delta = self.calibration.relative_error
        width = max(1, round(1.0 / max(f[1] - f[0], 1e-9)))
        smooth = np.convolve(delta, np.ones(width) / width, mode="same")
        return f, 1.0 / (1.0 + (smooth / self._confidence_scale) ** 2)

    def first_drive(self, target: FloatArray) -> FloatArray:
        return self._inverter.inverse(target)

    def increment(self, error: FloatArray, response: FloatArray, gain: float) -> FloatArray:
        """The secant ``Inv(r + gain beta(f) e) - Inv(r)`` of the flight-aware inverse.

        Both terms give the pans their flight paths where the target (``r + e``) has its
        wheels in flight, so the step is continuous in the gain: linear parts give
        ``gain Inv(beta e)``, and in flight the path moves with its take-off and landing
        instead of winding up a correction the rig cannot follow.
        """
        flights = self._inverter.flights(response + error)
        if self.calibration is not None:
            error = _shape_spectrum(error, self._inverter.fs, *self.gain_curve())
        return (self._inverter.inverse(response + gain * error, flights=flights)
                - self._inverter.inverse(response, flights=flights))

    def describe(self) -> dict[str, Any]:
        if self.calibration is None:
            return {}
        _f, gain = self.gain_curve()
        return {
            "calibration_parameters": dict(self.calibration.parameters),
            "calibration_factors": self.calibration.factors(),
            "unexplained_before": self.calibration.unexplained_before,
            "unexplained_after": self.calibration.unexplained_after,
            "gain_min": float(gain.min()),
            "gain_median": float(np.median(gain)),
        }

    def resume(self, state: dict[str, Any]) -> None:
        """Start the next calibration where the stored one ended, as the run would have."""
        parameters = state.get("calibration_parameters")
        if parameters is not None:
            self._start = {str(k): float(v) for k, v in parameters.items()}


class FrfInverse(LearningOperator):
    """The classic operator: the inverse of a measured frequency response matrix.

    Parameters
    ----------
    frequencies
        Frequencies (Hz) of ``response``.
    response
        Measured drive-to-acceleration frequency response, (n_f, 4, 4).
    settings
        Band and tapers.
    fs
        Sample rate.
    regularisation
        Tikhonov term relative to the largest singular value squared at each frequency.
    """

    def __init__(self, frequencies: FloatArray, response: npt.NDArray[np.complex128],
                 settings: InversionSettings, fs: float, regularisation: float = 1e-3) -> None:
        self.frequencies = np.asarray(frequencies, dtype=np.float64)
        self.response = np.asarray(response, dtype=np.complex128)
        self._settings = settings
        self._fs = fs
        h = self.response
        h_h = np.conj(np.transpose(h, (0, 2, 1)))
        normal = h_h @ h
        load = regularisation * np.linalg.norm(h, ord=2, axis=(1, 2)) ** 2
        self._inverse = np.linalg.solve(normal + load[:, None, None] * np.eye(4), h_h)

    def learn(self, pairs: Sequence[tuple[FloatArray, FloatArray]]) -> None:
        """Nothing to learn: the measured FRF stays (re-estimating it from the iteration's
        pairs stalls; see DESIGN.md)."""

    def first_drive(self, target: FloatArray) -> FloatArray:
        return self._apply_inverse(target)

    def increment(self, error: FloatArray, response: FloatArray, gain: float) -> FloatArray:
        return gain * self._apply_inverse(error)

    def _apply_inverse(self, accelerations: FloatArray) -> FloatArray:
        n = accelerations.shape[1]
        window = cosine_taper(n, self._fs, self._settings.taper)
        n_fft = int(2 ** np.ceil(np.log2(2 * n)))
        spectrum = np.fft.rfft(accelerations * window, n_fft, axis=-1)
        f = np.asarray(np.fft.rfftfreq(n_fft, 1.0 / self._fs), dtype=np.float64)
        inverse = np.stack([
            np.stack([_interpolate_complex(f, self.frequencies, self._inverse[:, i, j])
                      for j in range(4)]) for i in range(4)
        ])  # (4, 4, n_f)
        low, high = self._settings.band
        inverse[..., (f < low) | (f > high)] = 0.0
        drive = np.fft.irfft(np.einsum("ijf,jf->if", inverse, spectrum), n_fft, axis=-1)[:, :n]
        return drive * window

    def describe(self) -> dict[str, Any]:
        return {"frf_frequencies": int(self.frequencies.size)}


def _interpolate_complex(x: FloatArray, xp: FloatArray, fp: npt.NDArray[np.complex128]
                         ) -> npt.NDArray[np.complex128]:
    return np.interp(x, xp, fp.real) + 1j * np.interp(x, xp, fp.imag)


def _shape_spectrum(values: FloatArray, fs: float, frequencies: FloatArray,
                    gain: FloatArray) -> FloatArray:
    """Multiply each row's spectrum by a real, zero-phase gain curve (whole-signal FFT)."""
    n = values.shape[1]
    n_fft = int(2 ** np.ceil(np.log2(n)))
    spectrum = np.fft.rfft(values, n_fft, axis=-1)
    f = np.fft.rfftfreq(n_fft, 1.0 / fs)
    spectrum *= np.interp(f, frequencies, gain)
    return np.fft.irfft(spectrum, n_fft, axis=-1)[:, :n]


def pink_noise_drive(n_samples: int, fs: float, rms: float, band: tuple[float, float],
                     seed: int = 0) -> FloatArray:
    """Four independent pink (1/f) noise drives, band-limited, tapered, of a given rms (m)."""
    rng = np.random.default_rng(seed)
    n_fft = int(2 ** np.ceil(np.log2(n_samples)))
    f = np.fft.rfftfreq(n_fft, 1.0 / fs)
    shape = np.zeros_like(f)
    inside = (f >= band[0]) & (f <= band[1])
    shape[inside] = 1.0 / np.sqrt(f[inside])
    spectrum = (rng.standard_normal((4, f.size)) + 1j * rng.standard_normal((4, f.size))) * shape
    noise = np.fft.irfft(spectrum, n_fft, axis=-1)[:, :n_samples]
    noise *= cosine_taper(n_samples, fs, 1.0)
    scaled: FloatArray = noise * (rms / noise.std(axis=-1, keepdims=True))
    return scaled


def measure_frf(rig: RigBackend, model: RigModel, settings: IterationSettings, *,
                duration: float = 120.0, rms: float = 0.004, seed: int = 0
                ) -> tuple[FloatArray, npt.NDArray[np.complex128]]:
    """Measure the rig's drive-to-acceleration FRF with pink noise (H1 estimate, Welch).

    Returns
    -------
    frequencies, response
        (n_f,) inside the band and (n_f, 4, 4).
    """
    fs = model.rig.sample_rate
    drive = pink_noise_drive(int(duration * fs), fs, rms, settings.band, seed)
    history = TimeHistory(drive, fs, DRIVE_CHANNELS, ("m",) * 4, {"kind": "frf excitation"})
    response = rig.play(history).select(CONTROL_CHANNELS).values
    spectra = PairSpectra.from_pair(drive, response, fs, settings.band)
    h1 = spectra.cross @ np.linalg.inv(spectra.drive)
    return spectra.frequencies, h1


# -- the loop -------------------------------------------------------------------------------

@dataclass(frozen=True)
class IterationRecord:
    """One rig run: the drive played, the response measured, and what was computed of it."""

    iteration: int
    drive: TimeHistory
    gain_scale: float  # scale on the gain that produced this drive (1 for iteration 0)
    base: int | None  # iteration whose drive this one stepped from (None for iteration 0)
    response: TimeHistory | None = None
    metrics: dict[str, ChannelMetrics] = field(default_factory=dict)

    @property
    def max_rms_error(self) -> float:
        """Largest relative RMS error of the control channels."""
        return max(self.metrics[c].rms_error for c in CONTROL_CHANNELS)


@dataclass(frozen=True)
class StepResult:
    """What the loop decided after a response."""

    iteration: int
    metrics: dict[str, ChannelMetrics]
    converged: bool
    stopped: bool
    verdict: str
    next_drive: TimeHistory | None
    next_gain_scale: float
    next_base: int | None
    best_iteration: int
    operator: dict[str, Any]

    def as_dict(self) -> dict[str, Any]:
        """The JSON object ``session step --json`` prints (without ``next_drive``'s path)."""
        return {
            "iteration": self.iteration, "converged": self.converged, "stopped": self.stopped,
            "verdict": self.verdict, "best_iteration": self.best_iteration,
            "channels": {n: m.as_dict() for n, m in self.metrics.items()},
        }


class DriveIteration:
    """The iteration's state: target, operator and every rig run so far.

    It is rebuilt exactly from the stored runs (:meth:`restore`), so a session can be killed
    and resumed at any point.

    Parameters
    ----------
    model
        The model file's model.
    target
        Target at the rig's rate with the four ``acc_z_*`` channels (others are monitored).
    settings
        Iteration settings.
    frf
        ``(frequencies, response)`` measured on the rig: required for ``method="frf"``.
    """

    stall_window = 3  # iterations without a 1 % relative improvement of the best: no progress

    def __init__(self, model: RigModel, target: TimeHistory, settings: IterationSettings,
                 frf: tuple[FloatArray, npt.NDArray[np.complex128]] | None = None) -> None:
        self.model = model
        self.settings = settings
        self._inverter = Inverter(model, settings.inversion)
        self._target_control = self._inverter.control_values(target)
        self.target = target
        self.records: list[IterationRecord] = []
        self.operator = self._make_operator(frf)

    def _make_operator(self, frf: tuple[FloatArray, npt.NDArray[np.complex128]] | None
                       ) -> LearningOperator:
        inversion = self.settings.inversion
        if self.settings.method == "model":
            return ModelInverse(self.model, inversion)
        if self.settings.method == "calibrated":
            return CalibratedInverse(self.model, inversion)
        if frf is None:
            raise InputError("method 'frf' needs a measured frequency response (measure_frf)")
        return FrfInverse(frf[0], frf[1], inversion, self._inverter.fs)

    # -- drives ---------------------------------------------------------------------------

    def first_drive(self, drive: TimeHistory | None = None) -> tuple[TimeHistory, str]:
        """``d0 = Inv(target)``, or ``drive`` where one is given (a retargeted drive),
        recorded as iteration 0, and a note on what was done.

        Where the first drive would leave the rig's limits it is cut back locally
        (:func:`~rigdrive.inverse.step_within_limits`; the note says how much of it). A
        given drive is taken as it is (no scale, no cut-back), once
        :func:`~rigdrive.guards.check_first_drive` accepts it.

        Raises
        ------
        InputError
            If ``drive`` does not cover the target (channels, rate, length).
        DriveLimitError
            If it cannot be brought inside the limits (``drive``: if it leaves them).
        """
        if self.records:
            raise InputError("the first drive exists already")
        if drive is not None:
            given = check_first_drive(drive, self.target, self.model)
            self.records.append(IterationRecord(0, given, 1.0, None))
            return given, f"first drive given: {given.meta.get('source') or 'by the caller'}"
        values = self.operator.first_drive(self._target_control)
        values *= self.settings.first_drive_scale
        zero = self._drive_history(np.zeros_like(values), 0)
        limited = step_within_limits(zero, values, self.model)
        if limited.violations:
            raise DriveLimitError("the first drive cannot be brought inside the rig's limits: "
                                  + "; ".join(map(str, limited.violations)))
        drive = limited.drive
        note = "first drive inside the rig's limits"
        if limited.reduced_fraction > 0:
            note = (f"first drive cut back over {limited.reduced_fraction:.1%} of its samples "
                    "to stay inside the rig's limits (the iteration works its way up)")
            logger.warning(note)
        self.records.append(IterationRecord(0, drive, 1.0, None))
        return drive, note

    def _drive_history(self, values: FloatArray, iteration: int) -> TimeHistory:
        return TimeHistory(values, self._inverter.fs, DRIVE_CHANNELS, ("m",) * 4,
                           {"kind": "drive", "iteration": iteration})

    def validate_response(self, response: TimeHistory) -> None:
        """Check a response against the target's time base and channels.

        Raises
        ------
        InputError
            If rate, length or control channels differ from the target's (named).
        """
        if abs(response.fs - self.target.fs) > 1e-9 * self.target.fs:
            raise InputError(
                f"response at {response.fs:g} Hz but the drive runs at {self.target.fs:g} Hz"
            )
        if response.n_samples != self.target.n_samples:
            raise InputError(
                f"response has {response.n_samples} samples but the drive has "
                f"{self.target.n_samples} ({self.target.duration:g} s): a response must cover "
                "the drive sample by sample"
            )
        self._inverter.control_values(response)

    def record_response(self, response: TimeHistory) -> StepResult:
        """Record the response to the current drive and decide the next one.

        Raises
        ------
        InputError
            If the response does not fit (see :meth:`validate_response`) or there is no
            drive awaiting a response.
        """
        if not self.records or self.records[-1].response is not None:
            raise InputError("no drive is awaiting a response")
        self.validate_response(response)
        current = self.records[-1]
        metrics = self.metrics(response)
        current = IterationRecord(current.iteration, current.drive, current.gain_scale,
                                  current.base, response, metrics)
        self.records[-1] = current
        return self._decide()

    def metrics(self, response: TimeHistory) -> dict[str, ChannelMetrics]:
        """RMS error and damage ratio of every target channel the response has.

        Judged between the fades: the drive is brought to rest over ``taper`` seconds at
        either end by design, so what the target does there cannot be asked of the rig.
        """
        span = slice(round(self.settings.taper * self.target.fs),
                     self.target.n_samples - round(self.settings.taper * self.target.fs))
        channels = [n for n in self.target.names if n in response.names]
        inner_target = self.target.with_values(self.target.values[:, span])
        inner_response = response.select(channels)
        inner_response = inner_response.with_values(inner_response.values[:, span])
        return compare(inner_target, inner_response, channels, band=self.settings.band,
                       slope=self.settings.basquin_slope)

    def _accepted(self, record: IterationRecord) -> bool:
        low, high = self.settings.damage_band
        return all(record.metrics[c].rms_error <= self.settings.rms_tolerance
                   and low <= record.metrics[c].damage_ratio <= high for c in CONTROL_CHANNELS)

    def _decide(self) -> StepResult:
        records = self.records
        current = records[-1]
        k = current.iteration
        best = min(records, key=lambda r: r.max_rms_error)
        summary = (f"max RMS error {current.max_rms_error:.2%}, damage ratios "
                   f"{_damage_span(current.metrics)}")

        def stop(verdict: str, converged: bool = False) -> StepResult:
            return StepResult(k, current.metrics, converged, True, verdict, None, 0.0, None,
                              best.iteration, self.operator.describe())

        if self._accepted(current):
            return stop(f"converged at iteration {k}: {summary}", converged=True)
        if k + 1 >= self.settings.max_iterations:
            return stop(f"iteration limit ({self.settings.max_iterations} runs) reached; best is "
                        f"iteration {best.iteration} with max RMS error {best.max_rms_error:.2%}")
        if current is not best and current.max_rms_error > best.max_rms_error * 1.02:
            base, scale = best, current.gain_scale * 0.5
            logger.info("error grew at iteration %d: stepping back to %d with gain scale %.3g",
                        k, best.iteration, scale)
        else:
            base, scale = current, current.gain_scale
        if scale < 0.1:
            return stop(f"no further progress: the error grows even at {scale:.2g} of the gain; "
                        f"best is iteration {best.iteration} with {best.max_rms_error:.2%}")
        if len(records) > self.stall_window:
            earlier = min(r.max_rms_error for r in records[: -self.stall_window])
            if best.max_rms_error > 0.99 * earlier:
                return stop(f"no further progress over {self.stall_window} iterations; best is "
                            f"iteration {best.iteration} with {best.max_rms_error:.2%}")
        pairs = [(r.drive.values, self._inverter.control_values(r.response))
                 for r in records if r.response is not None]
        self.operator.learn(pairs)
        assert base.response is not None
        response = self._inverter.control_values(base.response)
        error = self._target_control - response
        step = self.operator.increment(error, response, self.settings.effective_gain * scale)
        limited = step_within_limits(base.drive, step, self.model)
        if limited.violations:
            return stop("the next drive cannot be kept inside the rig's limits: "
                        + "; ".join(map(str, limited.violations)))
        drive = self._drive_history(limited.drive.values, k + 1)
        if limited.reduced_fraction > 0:
            summary += (f"; step cut back over {limited.reduced_fraction:.1%} of the samples "
                        "for the rig's limits")
        records.append(IterationRecord(k + 1, drive, scale, base.iteration))
        return StepResult(k, current.metrics, False, False,
                          f"iteration {k}: {summary}; next drive from iteration "
                          f"{base.iteration} at gain {self.settings.effective_gain * scale:.3g}",
                          drive, scale, base.iteration, best.iteration, self.operator.describe())

    def restore(self, records: Sequence[IterationRecord],
                operator_state: dict[str, Any] | None = None) -> None:
        """Take over stored runs (a resumed session) instead of starting anew.

        The operator learns from them again when the next drive is decided, starting from
        ``operator_state`` (what the last decision's ``StepResult.operator`` held), so the
        state is exactly what it was when the session stopped.

        Raises
        ------
        InputError
            If runs exist already, or a stored run does not fit the target.
        """
        if self.records:
            raise InputError("runs exist already: restore only into a fresh iteration")
        for record in records:
            if record.response is not None:
                self.validate_response(record.response)
        self.records = list(records)
        if operator_state:
            self.operator.resume(operator_state)

    @property
    def best(self) -> IterationRecord:
        """The run with the smallest max RMS error (the last drive if nothing was run)."""
        run = [r for r in self.records if r.response is not None]
        return min(run, key=lambda r: r.max_rms_error) if run else self.records[-1]


def _damage_span(metrics: dict[str, ChannelMetrics]) -> str:
    ratios = [metrics[c].damage_ratio for c in CONTROL_CHANNELS]
    return f"{min(ratios):.3f}-{max(ratios):.3f}"


def run_iteration(model: RigModel, target: TimeHistory, rig: RigBackend,
                  settings: IterationSettings,
                  on_step: Callable[[IterationRecord, StepResult], None] | None = None,
                  frf: tuple[FloatArray, npt.NDArray[np.complex128]] | None = None,
                  first_drive: TimeHistory | None = None
                  ) -> tuple[DriveIteration, StepResult]:
    """The whole loop against a rig backend, in memory.

    Parameters
    ----------
    on_step
        Called after each rig run with the run's record and the decision (progress).
    first_drive
        Start from this drive instead of the model's inverse (:meth:`DriveIteration.first_drive`).

    Raises
    ------
    DriveLimitError
        If the first drive cannot be brought inside the rig's limits.
    """
    iteration = DriveIteration(model, target, settings, frf)
    drive, _ = iteration.first_drive(first_drive)
    while True:
        result = iteration.record_response(rig.play(drive))
        if on_step is not None:
            on_step(iteration.records[result.iteration], result)
        if result.next_drive is None:
            return iteration, result
        drive = result.next_drive
