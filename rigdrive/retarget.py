"""Retargeting: the rig drive for another tractor, made from an identified road.

A road (:func:`rigdrive.fieldpath.read_road`) does not depend on the tractor that found it
(Fuchs et al. 2025, section 4). For another tractor, each wheel rolls on its track with a
rigid disc of its own radius, the rear ones its own wheelbase behind the front ones
(:class:`rigdrive.rigs.WheelPaths`): those paths are what its pans must do on the rig, as
they are what the road does to its tyres in the field. The drive is the pan motion through
the inverse of that tractor's rig actuators (position loop and delay, as
:class:`rigdrive.inverse.Inverter` inverts them), band-limited, faded and checked against
its rig's limits like ``invert``'s. The tractor's field run over the road
(:class:`rigdrive.rigs.FieldSimulator`) gives the accelerations the drive should reproduce:
the target of a session that starts from the drive.

On a rig the lateral bars hold the tractor where in the field only its tyres do, and that
changes its roll and so its vertical hub accelerations: the paths alone reproduce the field
only as far as the bars do not matter. With ``rig_runs`` the drive is iterated virtually on
the tractor's model rig (:class:`rigdrive.rigs.SimulatedRig` of its model file, the paper's
operator) until the model reproduces its own predicted field run there: the bars' effect as
the model sees it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import signal

from drivefiles import TimeHistory
from rig_models import ACCELERATION_CHANNELS, DRIVE_CHANNELS, LENGTH_UNIT, RigModel
from rigdrive.filter_design import butterworth_sections
from rigdrive.inverse import (
    InversionResult,
    InversionSettings,
    check_limits,
    cosine_taper,
)
from rigdrive.iteration import IterationRecord, StepResult
from rigdrive.metrics import remove_linear_trend
from rigdrive.rigs import FieldSimulator, WheelPaths, check_speed, wheel_radii
from rigdrive.tracks import Road

__all__ = [
    "VIRTUAL_RIG_TOLERANCE", "RetargetResult", "pan_command", "retarget",
]

FloatArray = npt.NDArray[np.float64]

#: The virtual rig runs stop when the model's rig reproduces its field run this closely.
VIRTUAL_RIG_TOLERANCE = 0.02


@dataclass(frozen=True)
class RetargetResult:
    """A retargeted drive, its limit check, and what it should make the tractor measure.

    Attributes
    ----------
    inversion
        The drive (``drive_*``, m, at the rig's rate) and its violations of the rig's limits:
        ``inversion.require_within_limits()`` gives the drive or raises.
    predicted
        The tractor's hub accelerations (``acc_z_*``, ``acc_y_*``) rolling over the road in
        the field simulator, on the drive's time base, without sensor noise.
    notes
        What was done (tracks, wheels beyond the road's ends).
    """

    inversion: InversionResult
    predicted: TimeHistory
    notes: tuple[str, ...]

    @property
    def drive(self) -> TimeHistory:
        """The drive, whether or not it is inside the rig's limits."""
        return self.inversion.drive


def pan_command(paths: WheelPaths, model: RigModel, speed: float, n_samples: int,
                settings: InversionSettings | None = None) -> FloatArray:
    """Actuator commands (4, n) that make the pans of ``model``'s rig follow the wheel paths.

    The position loop ``w = wn^2 / (s^2 + 2 zeta wn s + wn^2) e^{-s delay} u`` is inverted as
    :class:`rigdrive.inverse.Inverter` does: ``u = w + 2 zeta / wn w' + w'' / wn^2``, the
    delay by an advance. The paths' derivatives are the exact ones of their splines, at the
    advanced time. Then the Inverter's zero-phase band limit (flat within 1 % inside the
    band), mean and drift removed, cosine fades.

    Parameters
    ----------
    paths
        The wheel paths on the road.
    model
        The tractor on its rig (``[rig.actuator]`` if it has one, ``sample_rate``).
    speed
        Forward speed, m/s.
    n_samples
        Length of the drive.
    settings
        Band and fades.
    """
    settings = settings or InversionSettings()
    fs = model.rig.sample_rate
    time = np.arange(n_samples) / fs
    # Inverter takes accelerations, and its step 4 (pan -> command) is not exposed: the same
    # three terms here, on the paths' exact derivatives instead of filtered ones.
    actuator = model.rig.actuator
    if actuator is None:
        command = paths.at(speed, time)
    else:
        wn = 2 * np.pi * actuator.natural_frequency
        advanced = time + actuator.delay
        command = (paths.at(speed, advanced)
                   + 2 * actuator.damping_ratio / wn * paths.at(speed, advanced, 1)
                   + paths.at(speed, advanced, 2) / wn**2)
    window = cosine_taper(n_samples, fs, settings.taper)
    faded = remove_linear_trend(command) * window
    highpass = butterworth_sections(4, settings.highpass_corner, fs, "highpass")
    lowpass = butterworth_sections(8, settings.lowpass_corner, fs)
    limited = signal.sosfiltfilt(lowpass, signal.sosfiltfilt(highpass, faded))
    drive: FloatArray = remove_linear_trend(limited) * window
    return drive


def retarget(road: Road, model: RigModel, speed: float,
             settings: InversionSettings | None = None, n_samples: int | None = None, *,
             rig_runs: int = 0,
             on_step: Callable[[IterationRecord, StepResult], None] | None = None
             ) -> RetargetResult:
    """The rig drive for ``model`` from an identified road, and its field accelerations.

    Parameters
    ----------
    road
        The tracks (e.g. :func:`rigdrive.fieldpath.read_road`).
    model
        The other tractor on its rig, with wheel radii.
    speed
        Forward speed, m/s.
    settings
        Band and fades of the drive.
    n_samples
        Length; by default until the front wheels, starting at 0, reach the road's end.
    rig_runs
        Virtual runs on the model's simulated rig that correct the drive towards the
        predicted field accelerations (0: the paths through the actuator inverse alone).
    on_step
        Progress of those runs: called with each run's record and decision.

    Returns
    -------
    RetargetResult
        The drive with its limit check, the predicted field accelerations, notes.

    Raises
    ------
    rig_models.ModelFileError
        If a wheel has no radius.
    InputError
        If the speed is not positive, or a wheel of ``model`` has no track within 0.1 m of
        its lateral position (naming the wheel and the nearest track).
    """
    check_speed(speed)
    paths = WheelPaths(road, model)
    simulator = FieldSimulator(model, sensor_noise=0.0)
    n = simulator.samples_on(road, speed) if n_samples is None else int(n_samples)
    fs = model.rig.sample_rate
    values = pan_command(paths, model, speed, n, settings)
    drive = TimeHistory(values, fs, DRIVE_CHANNELS, (LENGTH_UNIT,) * len(DRIVE_CHANNELS),
                        {"model": model.name, "kind": "drive", "road": road.meta.get("file", ""),
                         "speed": speed})
    field_run = simulator.run(road, speed, n)
    predicted = field_run.select(ACCELERATION_CHANNELS)
    notes = [f"{wheel} rolls on track {road.tracks[track]!r} "
             f"(y = {road.track_y[track]:+.3f} m), radius {radius:.3f} m"
             for (wheel, track), radius in zip(paths.tracks.items(),
                                               wheel_radii(model).values(), strict=True)]
    for wheel, metres in paths.off_road(speed, (n - 1) / fs).items():
        notes.append(f"{wheel} stands {metres:.2f} m beyond the road's ends: its path holds "
                     "the road's end value there")
    if rig_runs > 0:
        drive, note = _towards_field(drive, predicted, model, settings or InversionSettings(),
                                     rig_runs, on_step)
        notes.append(note)
    return RetargetResult(InversionResult(drive, check_limits(drive, model)), predicted,
                          tuple(notes))


def _towards_field(drive: TimeHistory, predicted: TimeHistory, model: RigModel,
                   settings: InversionSettings, runs: int,
                   on_step: Callable[[IterationRecord, StepResult], None] | None
                   ) -> tuple[TimeHistory, str]:
    """The drive iterated on the model's own simulated rig towards ``predicted``."""
    import dataclasses

    from rigdrive.iteration import IterationSettings, run_iteration
    from rigdrive.rigs import SimulatedRig

    quiet = dataclasses.replace(model, simulation=dataclasses.replace(model.simulation,
                                                                      sensor_noise=0.0))
    iteration = IterationSettings(method="model", max_iterations=runs + 1,
                                  rms_tolerance=VIRTUAL_RIG_TOLERANCE, band=settings.band,
                                  taper=settings.taper)
    loop, result = run_iteration(model, predicted, SimulatedRig(quiet), iteration, on_step,
                                 first_drive=drive)
    errors = [r.max_rms_error for r in loop.records if r.response is not None]
    best = loop.best
    return (drive.with_values(best.drive.values),
            f"corrected for the rig on the model's simulated rig: the model reproduces its "
            f"predicted field run within {best.max_rms_error:.1%} (the paths alone "
            f"{errors[0]:.1%}); {result.verdict}")
