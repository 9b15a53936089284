"""Drive iteration: correct the drive from the rig's response until the rig reproduces the
target (DESIGN.md "Iteration").

After each rig run the loop's policy (:class:`IterationPolicy`) decides: stop (accepted, the
iteration limit, no progress, limits that leave no step) or take the next step
``d(k+1) = d(base) + step`` from the error ``e = target - r(base)`` of a base run (the current
one, or the best one at a lower gain when the error grew), with the learning operator of the
settings' method (:mod:`rigdrive.learning`: ``"adaptive"``, rigdrive's default; ``"frf"``, the
classic method; ``"model"``, the paper's). Every drive goes through the same guard,
whatever the method: :func:`~rigdrive.inverse.project_into_limits` takes bursts of pan
velocity and acceleration beyond the limits out of the high frequencies where they sit, and
:func:`~rigdrive.inverse.step_within_limits` cuts back what is left, so no drive ever leaves
the rig's stroke, velocity or acceleration.

A method may ask for an identification run before its first drive (``frf``); it is a rig run
like the others (:attr:`DriveIteration.rig_runs` counts it) but is not judged against the
target.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from drivefiles import TimeHistory
from rig_models import CONTROL_CHANNELS, DRIVE_CHANNELS, RigModel
from rigdrive.errors import DriveLimitError, InputError
from rigdrive.guards import check_first_drive
from rigdrive.inverse import InversionSettings, Inverter, project_into_limits, step_within_limits
from rigdrive.learning import DEFAULT_GAIN, METHODS, LearningOperator, make_operator
from rigdrive.metrics import BandLimitedTarget, ChannelMetrics
from rigdrive.rigs import RigBackend

__all__ = [
    "Decision", "DriveIteration", "IdentificationRun", "IterationPolicy", "IterationRecord",
    "IterationSettings", "StepResult", "run_iteration",
]

FloatArray = npt.NDArray[np.float64]
logger = logging.getLogger(__name__)

#: Methods of earlier releases, and the method a session of theirs continues with.
RETIRED_METHODS: dict[str, str] = {"calibrated": "adaptive"}


@dataclass(frozen=True)
class IterationSettings:
    """Settings of a drive iteration.

    Parameters
    ----------
    method
        Learning operator: ``"adaptive"``, ``"frf"`` or ``"model"`` (:mod:`rigdrive.learning`).
    gain
        Gain ``beta`` (0 < beta <= 1); ``None`` takes the method's default.
    max_iterations
        Rig runs at most (iterations 0 .. max_iterations - 1; an identification run comes on
        top).
    rms_tolerance
        Acceptance: relative RMS error of every control channel at most this.
    damage_band
        Acceptance: pseudo-damage ratio of every control channel inside this band.
    basquin_slope
        Basquin exponent of the pseudo-damage.
    band, taper
        Control band (Hz) and fades (s), as :class:`~rigdrive.inverse.InversionSettings`.
    """

    method: str = "adaptive"
    gain: float | None = None
    max_iterations: int = 10
    rms_tolerance: float = 0.05
    damage_band: tuple[float, float] = (0.8, 1.25)
    basquin_slope: float = 5.0
    band: tuple[float, float] = (0.5, 50.0)
    taper: float = 1.0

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
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> IterationSettings:
        """Inverse of :meth:`as_dict`; a retired method continues as its successor
        (:data:`RETIRED_METHODS`), a retired setting (``first_drive_scale``) is ignored.

        Parameters
        ----------
        data
            What :meth:`as_dict` gave.
        """
        method = RETIRED_METHODS.get(data["method"], data["method"])
        return cls(
            method=method, gain=data["gain"], max_iterations=data["max_iterations"],
            rms_tolerance=data["rms_tolerance"], damage_band=tuple(data["damage_band"]),
            basquin_slope=data["basquin_slope"], band=tuple(data["band"]), taper=data["taper"],
        )


# -- records --------------------------------------------------------------------------------

#: A response as a run holds it: the history, or a function that reads it where it is stored
#: (read at the first use, once), or None while the run awaits it.
Measurement = TimeHistory | Callable[[], TimeHistory] | None


class _Measured:
    """What a run's ``measurement`` (:data:`Measurement`) gives."""

    measurement: Measurement

    @property
    def measured(self) -> bool:
        """The run has its response (read or not yet)."""
        return self.measurement is not None

    @property
    def response(self) -> TimeHistory | None:
        """The rig's response, None while the run awaits it (read now, and kept, where it
        was given as a function)."""
        measurement = self.measurement
        if measurement is None or isinstance(measurement, TimeHistory):
            return measurement
        response = measurement()
        object.__setattr__(self, "measurement", response)  # frozen dataclasses
        return response


@dataclass(frozen=True)
class IterationRecord(_Measured):
    """One rig run: the drive played, the response measured, and what was computed of it.

    A stored session gives ``measurement`` as a function that reads the response file:
    a step reads only the responses it uses.
    """

    iteration: int
    drive: TimeHistory
    gain_scale: float  # scale on the gain that produced this drive (1 for iteration 0)
    base: int | None  # iteration whose drive this one stepped from (None for iteration 0)
    measurement: Measurement = None
    metrics: dict[str, ChannelMetrics] = field(default_factory=dict)

    @property
    def max_rms_error(self) -> float:
        """Largest relative RMS error of the control channels."""
        return max(self.metrics[c].rms_error for c in CONTROL_CHANNELS)


@dataclass(frozen=True)
class IdentificationRun(_Measured):
    """The identification run a method asked for: its drive, and its response once played
    (``measurement`` as :class:`IterationRecord` has it)."""

    drive: TimeHistory
    measurement: Measurement = None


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


# -- the policy -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Decision:
    """The policy's word after a run: stop with a verdict, or step from ``base`` at
    ``gain_scale`` of the method's gain."""

    stop: bool
    converged: bool = False
    verdict: str = ""
    base: int | None = None
    gain_scale: float = 1.0


@dataclass(frozen=True)
class IterationPolicy:
    """When the loop stops and where it steps from.

    Rules, in order:

    1. *acceptance*: every control channel's RMS error at most ``rms_tolerance`` and its damage
       ratio inside ``damage_band`` -> converged;
    2. *iteration limit*: ``max_iterations`` runs made -> stop;
    3. *step back*: an error above the best run's by more than :attr:`growth_tolerance` ->
       step from the best run at :attr:`step_back_factor` of the gain scale the current
       drive was made with;
    4. *gain floor*: a gain scale below :attr:`gain_floor` -> no further progress, stop;
    5. *stall*: the best error not better by :attr:`stall_improvement` (relative) than the
       best before the last :attr:`stall_window` runs -> no further progress, stop;
    6. otherwise step from the current run at its gain scale.

    Parameters
    ----------
    growth_tolerance, step_back_factor, gain_floor, stall_window, stall_improvement
        As the rules say.
    """

    growth_tolerance: float = 0.02
    step_back_factor: float = 0.5
    gain_floor: float = 0.1
    stall_window: int = 3
    stall_improvement: float = 0.01

    @staticmethod
    def accepted(metrics: dict[str, ChannelMetrics], settings: IterationSettings) -> bool:
        """Rule 1 for one run's metrics.

        Parameters
        ----------
        metrics
            Per control channel.
        settings
            Tolerance and damage band.
        """
        low, high = settings.damage_band
        return all(metrics[c].rms_error <= settings.rms_tolerance
                   and low <= metrics[c].damage_ratio <= high for c in CONTROL_CHANNELS)

    def decide(self, records: Sequence[IterationRecord],
               settings: IterationSettings) -> Decision:
        """Apply the rules to the measured runs (the last one just measured).

        Parameters
        ----------
        records
            Every run so far, each with its metrics.
        settings
            Acceptance and the iteration limit.
        """
        current = records[-1]
        best = min(records, key=lambda r: r.max_rms_error)
        k = current.iteration
        summary = (f"max RMS error {current.max_rms_error:.2%}, damage ratios "
                   f"{_damage_span(current.metrics)}")
        if self.accepted(current.metrics, settings):
            return Decision(True, True, f"converged at iteration {k}: {summary}")
        if k + 1 >= settings.max_iterations:
            return Decision(True, verdict=(
                f"iteration limit ({settings.max_iterations} runs) reached; best is iteration "
                f"{best.iteration} with max RMS error {best.max_rms_error:.2%}"))
        if (current is not best
                and current.max_rms_error > best.max_rms_error * (1 + self.growth_tolerance)):
            base, scale = best, current.gain_scale * self.step_back_factor
            logger.info("error grew at iteration %d: stepping back to %d with gain scale %.3g",
                        k, best.iteration, scale)
        else:
            base, scale = current, current.gain_scale
        if scale < self.gain_floor:
            return Decision(True, verdict=(
                f"no further progress: the error grows even at {scale:.2g} of the gain; best "
                f"is iteration {best.iteration} with {best.max_rms_error:.2%}"))
        if len(records) > self.stall_window:
            earlier = min(r.max_rms_error for r in records[: -self.stall_window])
            if best.max_rms_error > (1 - self.stall_improvement) * earlier:
                return Decision(True, verdict=(
                    f"no further progress over {self.stall_window} iterations; best is "
                    f"iteration {best.iteration} with {best.max_rms_error:.2%}"))
        return Decision(False, verdict=summary, base=base.iteration, gain_scale=scale)


def _damage_span(metrics: dict[str, ChannelMetrics]) -> str:
    ratios = [metrics[c].damage_ratio for c in CONTROL_CHANNELS]
    return f"{min(ratios):.3f}-{max(ratios):.3f}"


# -- the loop -------------------------------------------------------------------------------

class DriveIteration:
    """The iteration's state: target, operator and every rig run so far.

    It is rebuilt exactly from the stored runs and the operator's state (:meth:`restore`), so
    a session can be killed and resumed at any point.

    Parameters
    ----------
    model
        The model file's model.
    target
        Target at the rig's rate with the four ``acc_z_*`` channels (others are monitored).
    settings
        Iteration settings.
    policy
        When to stop and where to step from.
    """

    def __init__(self, model: RigModel, target: TimeHistory, settings: IterationSettings,
                 policy: IterationPolicy | None = None) -> None:
        self.model = model
        self.settings = settings
        self.policy = policy or IterationPolicy()
        self._inverter = Inverter(model, settings.inversion)
        self._target_control = self._inverter.control_values(target)
        self.target = target
        self.records: list[IterationRecord] = []
        self.identification: IdentificationRun | None = None
        self.operator: LearningOperator = make_operator(settings.method, model,
                                                        settings.inversion)
        self._judged_target: BandLimitedTarget | None = None

    @property
    def fs(self) -> float:
        """The rig's rate (Hz)."""
        return self._inverter.fs

    @property
    def rig_runs(self) -> int:
        """Rig runs measured so far, an identification run included."""
        identified = self.identification is not None and self.identification.measured
        return int(identified) + sum(r.measured for r in self.records)

    # -- identification -------------------------------------------------------------------

    @property
    def needs_identification(self) -> bool:
        """The method wants an identification run that has not been measured yet."""
        return (self.operator.identification_seconds > 0
                and (self.identification is None or not self.identification.measured))

    def identification_drive(self) -> TimeHistory:
        """The identification run's drive (made once), inside the rig's limits.

        Raises
        ------
        InputError
            If the method wants none.
        DriveLimitError
            If it cannot be kept inside the limits.
        """
        if self.identification is None:
            values = self.operator.identification_drive()
            drive = self._guarded(np.zeros_like(values), values, -1, "the identification drive")
            self.identification = IdentificationRun(drive)
        return self.identification.drive

    def record_identification(self, response: TimeHistory) -> None:
        """Take the identification run's response; the first drive can be made next.

        Parameters
        ----------
        response
            The rig's response to :meth:`identification_drive`.

        Raises
        ------
        InputError
            If no identification run is awaiting its response, or the response does not
            cover its drive.
        """
        if self.identification is None or self.identification.measured:
            raise InputError("no identification run is awaiting its response")
        drive = self.identification.drive
        if response.n_samples != drive.n_samples:
            raise InputError(f"the identification response has {response.n_samples} samples, "
                             f"its drive {drive.n_samples}")
        self.operator.identify(drive.values, self._inverter.control_values(response))
        self.identification = IdentificationRun(drive, response)

    # -- drives ---------------------------------------------------------------------------

    def first_drive(self, drive: TimeHistory | None = None) -> tuple[TimeHistory, str]:
        """The operator's first drive, or ``drive`` where one is given (a retargeted drive),
        recorded as iteration 0, and a note on what was done.

        The operator's drive goes through the loop's limit guard (the note says how much of
        it was cut back); a given drive is taken as it is, once
        :func:`~rigdrive.guards.check_first_drive` accepts it.

        Parameters
        ----------
        drive
            A drive to start from instead.

        Raises
        ------
        InputError
            If ``drive`` does not cover the target (channels, rate, length), the first drive
            exists already, or an identification run is still to be measured.
        DriveLimitError
            If it cannot be brought inside the limits (``drive``: if it leaves them).
        """
        if self.records:
            raise InputError("the first drive exists already")
        if drive is not None:
            given = check_first_drive(drive, self.target, self.model)
            self.records.append(IterationRecord(0, given, 1.0, None))
            return given, f"first drive given: {given.meta.get('source') or 'by the caller'}"
        if self.needs_identification:
            raise InputError("the identification run comes first: play "
                             "identification_drive() and record_identification()")
        values = self.operator.first_drive(self._target_control)
        guarded = self._guarded(np.zeros_like(values), values, 0, "the first drive")
        self.records.append(IterationRecord(0, guarded, 1.0, None))
        note = guarded.meta.get("note", "first drive inside the rig's limits")
        return guarded, str(note)

    def _guarded(self, base: FloatArray, step: FloatArray, iteration: int,
                 what: str) -> TimeHistory:
        """``base + step`` through the limit guard (see the module).

        Raises
        ------
        DriveLimitError
            If it cannot be kept inside the limits.
        """
        base_drive = self._drive_history(base, iteration)
        proposal = project_into_limits(base_drive.with_values(base + step), self.model)
        limited = step_within_limits(base_drive, proposal.values - base, self.model)
        if limited.violations:
            raise DriveLimitError(f"{what} cannot be kept inside the rig's limits: "
                                  + "; ".join(map(str, limited.violations)))
        meta = dict(limited.drive.meta)
        if limited.reduced_fraction > 0:
            meta["note"] = (f"{what} cut back over {limited.reduced_fraction:.1%} of its samples "
                            "to stay inside the rig's limits")
        return TimeHistory(limited.drive.values, self.fs, DRIVE_CHANNELS, ("m",) * 4, meta)

    def _drive_history(self, values: FloatArray, iteration: int) -> TimeHistory:
        kind = "identification" if iteration < 0 else "drive"
        meta: dict[str, Any] = {"kind": kind}
        if iteration >= 0:
            meta["iteration"] = iteration
        return TimeHistory(values, self.fs, DRIVE_CHANNELS, ("m",) * 4, meta)

    def control_values(self, history: TimeHistory) -> FloatArray:
        """A target's or response's four control channels (4, n), validated (channels, unit,
        rate).

        Parameters
        ----------
        history
            Target or response.

        Raises
        ------
        InputError
            Naming what does not fit.
        """
        return self._inverter.control_values(history)

    def validate_response(self, response: TimeHistory) -> None:
        """Check a response against the target's time base and channels.

        Parameters
        ----------
        response
            A rig response.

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

        Parameters
        ----------
        response
            The rig's response to the current drive.

        Raises
        ------
        InputError
            If the response does not fit (see :meth:`validate_response`) or there is no
            drive awaiting a response.
        """
        if not self.records or self.records[-1].measured:
            raise InputError("no drive is awaiting a response")
        self.validate_response(response)
        current = self.records[-1]
        self.records[-1] = IterationRecord(current.iteration, current.drive, current.gain_scale,
                                           current.base, response, self.metrics(response))
        self._learn_pending()
        return self._next()

    def _learn_pending(self) -> None:
        """Let the operator learn every measured pair it has not seen (in order)."""
        measured = [r for r in self.records if r.measured]
        for record in measured[self.operator.pairs_learned:]:
            assert record.response is not None
            self.operator.learn(record.drive.values,
                                self._inverter.control_values(record.response))

    def metrics(self, response: TimeHistory) -> dict[str, ChannelMetrics]:
        """RMS error and damage ratio of every target channel the response has.

        Judged between the fades: the drive is brought to rest over ``taper`` seconds at
        either end by design, so what the target does there cannot be asked of the rig.

        Parameters
        ----------
        response
            A rig response on the target's time base.
        """
        span = slice(round(self.settings.taper * self.target.fs),
                     self.target.n_samples - round(self.settings.taper * self.target.fs))
        channels = tuple(n for n in self.target.names if n in response.names)
        if self._judged_target is None or self._judged_target.names != channels:
            self._judged_target = BandLimitedTarget(
                self.target.with_values(self.target.values[:, span]), channels,
                band=self.settings.band, slope=self.settings.basquin_slope)
        inner_response = response.select(channels)
        return self._judged_target.compare(
            inner_response.with_values(inner_response.values[:, span]))

    def _next(self) -> StepResult:
        records = self.records
        current = records[-1]
        k = current.iteration
        best = min(records, key=lambda r: r.max_rms_error)
        decision = self.policy.decide(records, self.settings)

        def stop(verdict: str, converged: bool = False) -> StepResult:
            return StepResult(k, current.metrics, converged, True, verdict, None, 0.0, None,
                              best.iteration, self.operator.describe())

        if decision.stop:
            return stop(decision.verdict, decision.converged)
        assert decision.base is not None
        base = records[decision.base]
        assert base.response is not None
        error = self._target_control - self._inverter.control_values(base.response)
        previous = None
        if current.base is not None:  # the error the step that made this run corrected
            before = records[current.base].response
            assert before is not None
            previous = self._target_control - self._inverter.control_values(before)
        gain = self.settings.effective_gain * decision.gain_scale
        step = self.operator.increment(error, gain, previous)
        try:
            drive = self._guarded(base.drive.values, step, k + 1, "the next drive")
        except DriveLimitError as exc:
            return stop(str(exc))
        verdict = decision.verdict
        if "note" in drive.meta:
            verdict += "; " + str(drive.meta["note"])
        records.append(IterationRecord(k + 1, drive, decision.gain_scale, base.iteration))
        return StepResult(k, current.metrics, False, False,
                          f"iteration {k}: {verdict}; next drive from iteration "
                          f"{base.iteration} at gain {gain:.3g}",
                          drive, decision.gain_scale, base.iteration, best.iteration,
                          self.operator.describe())

    def restore(self, records: Sequence[IterationRecord],
                identification: IdentificationRun | None = None,
                operator_state: dict[str, npt.NDArray[Any]] | None = None) -> None:
        """Take over stored runs (a resumed session) instead of starting anew.

        Parameters
        ----------
        records
            The stored runs, first to last; a response given as a function is read, and
            checked, at its first use.
        identification
            The identification run, where the method has one.
        operator_state
            What the operator had learnt (:meth:`LearningOperator.state`) when it was stored;
            pairs beyond what it covers are learnt again, so the state is exactly what it was.

        Raises
        ------
        InputError
            If runs exist already, or a stored run does not fit the target.
        """
        if self.records:
            raise InputError("runs exist already: restore only into a fresh iteration")
        checked = [self._checked_when_read(record) for record in records]
        self.identification = identification
        if operator_state:
            self.operator.load_state(operator_state)
        elif identification is not None and identification.response is not None:
            self.operator.identify(identification.drive.values,
                                   self._inverter.control_values(identification.response))
        self.records = checked
        self._learn_pending()

    def _checked_when_read(self, record: IterationRecord) -> IterationRecord:
        """``record`` with its response checked (:meth:`validate_response`): now if it is
        read, else when it is."""
        measurement = record.measurement
        if measurement is None or isinstance(measurement, TimeHistory):
            if measurement is not None:
                self.validate_response(measurement)
            return record
        read = measurement

        def read_and_check() -> TimeHistory:
            response = read()
            self.validate_response(response)
            return response

        return dataclasses.replace(record, measurement=read_and_check)

    @property
    def best(self) -> IterationRecord:
        """The run with the smallest max RMS error (the last drive if nothing was run)."""
        run = [r for r in self.records if r.measured]
        return min(run, key=lambda r: r.max_rms_error) if run else self.records[-1]


def run_iteration(model: RigModel, target: TimeHistory, rig: RigBackend,
                  settings: IterationSettings,
                  on_step: Callable[[IterationRecord, StepResult], None] | None = None,
                  first_drive: TimeHistory | None = None
                  ) -> tuple[DriveIteration, StepResult]:
    """The whole loop against a rig backend, in memory (an identification run first, where
    the method wants one).

    Parameters
    ----------
    model, target, settings
        As :class:`DriveIteration`.
    rig
        Plays the drives.
    on_step
        Called after each rig run with the run's record and the decision (progress).
    first_drive
        Start from this drive instead of the operator's (:meth:`DriveIteration.first_drive`),
        after the identification run where the method makes one (the operator learns from it).

    Raises
    ------
    DriveLimitError
        If the first drive cannot be brought inside the rig's limits.
    """
    iteration = DriveIteration(model, target, settings)
    if iteration.needs_identification:
        iteration.record_identification(rig.play(iteration.identification_drive()))
    drive, _ = iteration.first_drive(first_drive)
    while True:
        result = iteration.record_response(rig.play(drive))
        if on_step is not None:
            on_step(iteration.records[result.iteration], result)
        if result.next_drive is None:
            return iteration, result
        drive = result.next_drive
