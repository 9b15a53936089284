"""Streaming drives to a four-poster over CAN, and the simulated rig as a CAN node.

The frames are defined once, in the packaged ``rigdrive.dbc`` (:func:`load_database`).
:class:`Streamer` keeps the rig's buffer filled with pre-encoded setpoints and ramps in and
out safely; :class:`RigNode` plays them on a simulated rig, clocked by sample index;
:class:`CanRig` is the iteration's backend; :func:`bus_load` gives the worst-case bus load.
"""

from rigdrive.can._node import RigNode
from rigdrive.can._protocol import (
    CLASSIC,
    FD,
    MAX_POSITION,
    POSITION_SCALE,
    PROFILES,
    BusLoad,
    Fault,
    FrameCodec,
    Mode,
    Profile,
    RigState,
    bus_load,
    cosine_ramp,
    crc8,
    frame_time_worst_case,
    load_database,
)
from rigdrive.can._rig import (
    DEFAULT_VIRTUAL_CHANNEL,
    CanRig,
    bus_config,
    check_log_path,
    open_bus,
    run_lockstep,
    run_node_wall_clock,
    simulated_node,
)
from rigdrive.can._streamer import (
    Streamer,
    StreamResult,
    StreamSettings,
    abort_on_signals,
    check_drive_limits,
    run_wall_clock,
)

__all__ = [
    "CLASSIC", "DEFAULT_VIRTUAL_CHANNEL", "FD", "MAX_POSITION", "POSITION_SCALE", "PROFILES",
    "BusLoad", "CanRig", "Fault", "FrameCodec", "Mode", "Profile", "RigNode", "RigState",
    "StreamResult", "StreamSettings", "Streamer", "abort_on_signals", "bus_config", "bus_load",
    "check_drive_limits", "check_log_path", "cosine_ramp", "crc8", "frame_time_worst_case",
    "load_database",
    "open_bus", "run_lockstep", "run_node_wall_clock", "run_wall_clock", "simulated_node",
]
