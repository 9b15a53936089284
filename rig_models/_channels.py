"""Channel names and their units: the one place they are spelled (DESIGN.md, "Channel names").

A channel name is a quantity's prefix and a wheel: ``drive_FL``, ``acc_z_RR``, ``pan_RL``.
Files, the CLI, the tests, the simulated and CAN rigs, sessions and the linear model's inputs
and outputs all name their signals with these tuples, in wheel order (FL, FR, RL, RR).

| quantity | names | unit |
|---|---|---|
| drive (actuator displacement command) | :data:`DRIVE_CHANNELS` | m |
| hub vertical acceleration (what the drive controls) | :data:`CONTROL_CHANNELS` | m/s^2 |
| hub lateral acceleration (monitored) | :data:`LATERAL_CHANNELS` | m/s^2 |
| pan position (what the rig measures of its actuators) | :data:`PAN_CHANNELS` | m |
| longitudinal tyre force (optional, for field paths) | :data:`LONGITUDINAL_FORCE_CHANNELS` | N |
"""

from __future__ import annotations

from rig_models._schema import WHEELS

#: SI unit of every acceleration channel.
ACCELERATION_UNIT = "m/s^2"
#: SI unit of every displacement channel (drives, pans).
LENGTH_UNIT = "m"
#: SI unit of every force channel.
FORCE_UNIT = "N"


def _per_wheel(prefix: str) -> tuple[str, ...]:
    return tuple(f"{prefix}{wheel}" for wheel in WHEELS)


#: Actuator displacement commands, m: what a drive file holds.
DRIVE_CHANNELS: tuple[str, ...] = _per_wheel("drive_")
#: Hub vertical accelerations, m/s^2: the four channels the four actuators control.
CONTROL_CHANNELS: tuple[str, ...] = _per_wheel("acc_z_")
#: Hub lateral accelerations, m/s^2: monitored, not controlled.
LATERAL_CHANNELS: tuple[str, ...] = _per_wheel("acc_y_")
#: Pan positions, m: the actuators' motion as the rig measures it.
PAN_CHANNELS: tuple[str, ...] = _per_wheel("pan_")
#: Longitudinal tyre forces, N: optional channels of a field target (field paths, eq. 2.22).
LONGITUDINAL_FORCE_CHANNELS: tuple[str, ...] = _per_wheel("force_x_")
#: The hub accelerations a field measurement (a target) holds.
ACCELERATION_CHANNELS: tuple[str, ...] = CONTROL_CHANNELS + LATERAL_CHANNELS
#: What a rig returns for a drive, in this order (the simulated rig, the CAN feedback).
RESPONSE_CHANNELS: tuple[str, ...] = ACCELERATION_CHANNELS + PAN_CHANNELS
#: The units of :data:`RESPONSE_CHANNELS`.
RESPONSE_UNITS: tuple[str, ...] = ((ACCELERATION_UNIT,) * len(ACCELERATION_CHANNELS)
                                   + (LENGTH_UNIT,) * len(PAN_CHANNELS))

#: Quantity and SI unit of a channel by the prefix of its name; ``acc_`` covers ``acc_z_*``,
#: ``acc_y_*`` and any other axis a channel map names.
QUANTITY_PREFIXES: dict[str, tuple[str, str]] = {
    "acc_": ("acceleration", ACCELERATION_UNIT),
    "drive_": ("length", LENGTH_UNIT),
    "pan_": ("length", LENGTH_UNIT),
}

_NAMED = frozenset(DRIVE_CHANNELS + RESPONSE_CHANNELS)


def channel_quantity(name: str) -> tuple[str, str] | None:
    """The quantity and SI unit a channel's name stands for.

    Parameters
    ----------
    name
        A channel name (``acc_z_FL``, ``drive_RR``, ``Temp1``).

    Returns
    -------
    tuple of str or None
        ``(quantity, SI unit)``, e.g. ``("acceleration", "m/s^2")``; None for a name of no
        quantity rigdrive knows.
    """
    return next((q for prefix, q in QUANTITY_PREFIXES.items() if name.startswith(prefix)), None)


def is_rigdrive_channel(name: str) -> bool:
    """Whether ``name`` is one of the drive, acceleration or pan channels of the table above.

    Parameters
    ----------
    name
        A channel name as a file gives it.

    Returns
    -------
    bool
        True for ``drive_*``, ``acc_z_*``, ``acc_y_*`` and ``pan_*`` of the four wheels: the
        channels a file may carry under rigdrive's own names, read without a channel map.
    """
    return name in _NAMED
