"""The field simulator: the tractor of a model file rolling over a road at a constant speed.

Each wheel follows its track's rigid-disc envelope of its own radius
(:meth:`rigdrive.tracks.Road.wheel_path`); under it acts the tyre of the model file and its
``[simulation]`` table (progressive spring, damper, lift-off). In the field there are no
lateral bars and no actuators: the body is held laterally by its tyres alone
(:func:`field_model`).

It is built on :class:`~rigdrive.rigs.SimulatedRig`: a model without actuator and without bars
moves its pans exactly as commanded, so the pans here are the wheel paths. The rig ramps
linearly between its samples, so the tyre damper would see a path slope that is constant over
a sample (half a sample of lag, several per cent of RMS near 40 Hz against the smooth path);
the field therefore runs at :data:`FIELD_OVERSAMPLING` times the model's rate, one integration
step per sample, and every that-many-th sample is kept: the same work as the rig's own
substeps, a quarter of the lag.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import numpy.typing as npt

from drivefiles import TimeHistory
from rig_models import (
    FRONT_WHEELS,
    RESPONSE_CHANNELS,
    RESPONSE_UNITS,
    WHEELS,
    LateralBar,
    ModelFileError,
    Rig,
    RigModel,
)
from rigdrive.errors import InputError
from rigdrive.rigs._simulated import SimulatedRig
from rigdrive.tracks import Road

FloatArray = npt.NDArray[np.float64]

#: Samples of the field simulation per sample of the model's rate.
FIELD_OVERSAMPLING = 4

# No stroke, velocity or acceleration limit binds a wheel rolling over a road.
_UNLIMITED = 1.0e6

_BLOCK = 2**16  # output samples simulated at once (bounded memory on long roads)


def wheel_radii(model: RigModel) -> dict[str, float]:
    """Loaded rolling radius of every wheel, m.

    Parameters
    ----------
    model
        The tractor.

    Raises
    ------
    ModelFileError
        If a wheel has no ``radius`` (naming the model file and the wheels).
    """
    missing = [w for w in WHEELS if model.wheels[w].radius is None]
    if missing:
        keys = ", ".join(f"'wheels.{w}.radius'" for w in missing)
        raise ModelFileError(
            f"{model.source}: {keys} missing: field paths need the loaded rolling radius (m) "
            "of every wheel"
        )
    return {w: float(model.wheels[w].radius or 0.0) for w in WHEELS}


def wheel_offsets(model: RigModel) -> dict[str, float]:
    """Where each wheel stands along the track when the front wheels stand at 0, m.

    The front wheels stand at 0 (the foremost, should they differ); the rear ones a
    wheelbase behind, at minus their distance from it.

    Parameters
    ----------
    model
        The tractor.
    """
    front = max(model.wheels[w].position[0] for w in FRONT_WHEELS)
    return {w: model.wheels[w].position[0] - front for w in WHEELS}


def field_model(model: RigModel) -> RigModel:
    """The tractor of ``model`` in the field: no lateral bars, no actuator, no rig limits.

    Without bars only the tyres hold the body laterally, and the model file gives their
    lateral stiffness but no damping: the lateral and yaw modes would ring undamped (on the rig
    the bars damp them). Each tyre gets the lateral damping of its vertical time constant,
    ``c_lat = k_lat c / k``, as a damper on its hub's lateral motion (the slot of a bar with
    no stiffness).

    Parameters
    ----------
    model
        A model file's model.

    Returns
    -------
    RigModel
        The same tractor (body, tyres, ``[simulation]``) whose "pans" are the wheel paths.
    """
    tyre_dampers = tuple(
        LateralBar(w, 0.0, model.wheels[w].lateral_stiffness * model.wheels[w].damping
                   / model.wheels[w].stiffness)
        for w in WHEELS if model.wheels[w].lateral_stiffness > 0
    )
    rig = Rig(sample_rate=model.rig.sample_rate, stroke=_UNLIMITED, max_velocity=_UNLIMITED,
              max_acceleration=_UNLIMITED, lateral_bars=tyre_dampers)
    return dataclasses.replace(model, name=f"{model.name} (field)", rig=rig)


class WheelPaths:
    """The four wheel paths of a tractor on a road: each wheel's rigid-disc envelope of its
    own radius along the track it rolls on, the front wheels at ``x = 0`` at ``t = 0``.

    Parameters
    ----------
    road
        The tracks.
    model
        The tractor: wheel positions (which track, how far behind the front) and radii.

    Raises
    ------
    ModelFileError
        If a wheel has no radius.
    InputError
        If a wheel has no track within 0.1 m of its lateral position (named).
    """

    def __init__(self, road: Road, model: RigModel) -> None:
        radii = wheel_radii(model)
        self.offsets = wheel_offsets(model)
        self.tracks = {w: road.track_for(w, model.wheels[w].position[1]) for w in WHEELS}
        self._paths = {w: road.wheel_path(self.tracks[w], radii[w]) for w in WHEELS}
        self._road = road

    def at(self, speed: float, time: npt.ArrayLike, derivative: int = 0) -> FloatArray:
        """Path heights (4, n) in m at ``time`` (s) rolling at ``speed`` (m/s), FL FR RL RR;
        with ``derivative`` 1 or 2 their first or second time derivative.

        Parameters
        ----------
        speed
            Forward speed, m/s.
        time
            Times, s (0: the front wheels at ``x = 0``).
        derivative
            0 for heights, 1 or 2 for their first or second time derivative.
        """
        t = np.asarray(time, dtype=np.float64)
        return np.vstack([speed**derivative
                          * self._paths[w](speed * t + self.offsets[w], derivative)
                          for w in WHEELS])

    def off_road(self, speed: float, duration: float) -> dict[str, float]:
        """Wheels that stand beyond the road's ends in ``duration`` seconds at ``speed``, and
        for how many metres (their path holds its end value there).

        Parameters
        ----------
        speed
            Forward speed, m/s.
        duration
            Length of the run, s.
        """
        out = {}
        for w in WHEELS:
            first, last = self.offsets[w], self.offsets[w] + speed * duration
            beyond = max(self._road.start - first, 0.0) + max(last - self._road.end, 0.0)
            if beyond > 1e-9:
                out[w] = beyond
        return out


class FieldSimulator:
    """The tractor of a model file rolling over a :class:`~rigdrive.tracks.Road`.

    Parameters
    ----------
    model
        The tractor: body, tyres with their ``radius``, ``[simulation]`` (tyre progression,
        lift-off, sensor noise, seed). Its rig table gives only the sample rate.
    sensor_noise
        Accelerometer noise (m/s^2 RMS); overrides ``simulation.sensor_noise`` (0 for a
        prediction, the model's for a "measured" field run).
    seed
        Seed of the sensor noise; overrides ``simulation.seed``.
    rig_bars
        Keep the rig's lateral bars (``model.rig.lateral_bars``): not the field, but what the
        field would be if it held the tractor as the rig does (to tell the bars' effect).

    Raises
    ------
    ModelFileError
        If a wheel of ``model`` has no radius.
    """

    name = "field"

    def __init__(self, model: RigModel, *, sensor_noise: float | None = None,
                 seed: int | None = None, rig_bars: bool = False) -> None:
        wheel_radii(model)
        self.model = model
        simulation = model.simulation
        fine = field_model(model)
        if rig_bars:
            bars = (*fine.rig.lateral_bars, *model.rig.lateral_bars)
            fine = dataclasses.replace(fine, rig=dataclasses.replace(fine.rig,
                                                                    lateral_bars=bars))
        self._fine = dataclasses.replace(
            fine,
            rig=dataclasses.replace(fine.rig, sample_rate=FIELD_OVERSAMPLING * self.fs),
            simulation=dataclasses.replace(
                simulation, substeps=1,
                sensor_noise=simulation.sensor_noise if sensor_noise is None else sensor_noise),
        )
        self._seed = seed

    @property
    def fs(self) -> float:
        """Output sample rate, Hz (the model's ``rig.sample_rate``)."""
        return self.model.rig.sample_rate

    def samples_on(self, road: Road, speed: float) -> int:
        """Samples until the front wheels, starting at 0, reach the road's end.

        Parameters
        ----------
        road
            The road.
        speed
            Forward speed, m/s.

        Raises
        ------
        InputError
            If the speed is not positive or the road ends before 0.
        """
        check_speed(speed)
        if road.end <= 0:
            raise InputError(f"the road ends at x = {road.end:g} m, before the front wheels "
                             "at 0: nothing to roll over")
        return int(np.floor(road.end / speed * self.fs + 1e-9)) + 1

    def run(self, road: Road, speed: float, n_samples: int | None = None) -> TimeHistory:
        """Roll over ``road`` at ``speed`` and return what the hubs measure.

        At ``t = 0`` the front wheels stand at ``x = 0`` and the tractor rests on the road in
        static equilibrium; from then on it rolls at ``speed``.

        Parameters
        ----------
        road
            The tracks. Each wheel rolls on the one within 0.1 m of its lateral position.
        speed
            Forward speed, m/s.
        n_samples
            Length of the run; by default until the front wheels reach the road's end
            (:meth:`samples_on`). Beyond the road's ends a wheel path holds its end value.

        Returns
        -------
        TimeHistory
            :data:`~rig_models.RESPONSE_CHANNELS` at :attr:`fs`: hub accelerations and, as
            ``pan_*``, each wheel path relative to where it started (m). ``meta``: ``rig``
            (``"field"``), ``speed``, ``seed``, ``off_road`` (wheel -> metres beyond the road).

        Raises
        ------
        InputError
            If the speed is not positive, or a wheel has no track within 0.1 m.
        """
        n = self.samples_on(road, speed) if n_samples is None else int(n_samples)
        check_speed(speed)
        if n < 1:
            raise InputError(f"a field run needs at least one sample, got {n}")
        paths = WheelPaths(road, self.model)
        rig = SimulatedRig(self._fine, seed=self._seed)
        fine_fs = self._fine.rig.sample_rate
        response = np.empty((len(RESPONSE_CHANNELS), n))
        start = paths.at(speed, [0.0])
        for first in range(0, n, _BLOCK):
            count = min(_BLOCK, n - first)
            t = (FIELD_OVERSAMPLING * first + np.arange(FIELD_OVERSAMPLING * count)) / fine_fs
            setpoints = paths.at(speed, t) - start
            response[:, first:first + count] = rig.advance(setpoints)[:, ::FIELD_OVERSAMPLING]
        meta: dict[str, Any] = {
            "rig": self.name, "speed": speed, "seed": rig.seed, "model": self.model.name,
            "road": str(road.meta.get("source", "")),
            "off_road": paths.off_road(speed, (n - 1) / self.fs),
        }
        return TimeHistory(response, self.fs, RESPONSE_CHANNELS, RESPONSE_UNITS, meta)


def check_speed(speed: float) -> None:
    """Raise :class:`~rigdrive.errors.InputError` unless ``speed`` (m/s) is positive.

    Parameters
    ----------
    speed
        Forward speed, m/s.
    """
    if not (np.isfinite(speed) and speed > 0):
        raise InputError(f"speed must be positive, got {speed!r} m/s")
