"""Running host and rig together, and the ``CanRig`` backend of the iteration."""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from drivefiles import TimeHistory
from rig_models import DRIVE_CHANNELS, RESPONSE_CHANNELS, RESPONSE_UNITS
from rigdrive.can._node import RigNode
from rigdrive.can._protocol import CLASSIC, FD, MAX_POSITION
from rigdrive.can._streamer import (
    Streamer,
    StreamResult,
    StreamSettings,
    abort_on_signals,
    run_wall_clock,
)
from rigdrive.errors import InputError, RigError
from rigdrive.rigs._base import RigBackend

if TYPE_CHECKING:
    from rig_models import RigModel

logger = logging.getLogger(__name__)



#: Channel of the ``virtual`` interface when neither ``--channel`` nor python-can's config
#: gives one.
DEFAULT_VIRTUAL_CHANNEL = "rigdrive"


def bus_config(interface: str | None, channel: str | None) -> dict[str, Any]:
    """The bus settings python-can users expect: what is given, else python-can's config.

    ``interface`` and ``channel`` that are None come from python-can's configuration
    (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``~/.canrc``, ``~/.can``,
    ``/etc/can.conf``), with their other settings; ``virtual`` without a channel gets
    :data:`DEFAULT_VIRTUAL_CHANNEL`.

    Parameters
    ----------
    interface
        python-can interface (``socketcan``, ``pcan``, ``virtual``, ...); None: configured.
    channel
        python-can channel; None: configured.

    Raises
    ------
    RigError
        If no interface is given or configured, or the configuration names an unknown one.
    """
    given = {key: value for key, value in (("interface", interface), ("channel", channel))
             if value is not None}
    try:
        config = dict(can.util.load_config(config=given))
    except can.CanInterfaceNotImplementedError as error:
        if '"None"' not in str(error):  # python-can's words when no interface is configured
            raise RigError(f"CAN configuration: {error}") from error
        config = {}
    except (can.CanError, ValueError) as error:
        raise RigError(f"CAN configuration: {error}") from error
    if not config.get("interface"):
        raise RigError(
            "no CAN interface: pass --interface (socketcan, pcan, kvaser, vector, virtual, ...) "
            "or configure python-can (CAN_INTERFACE, ~/.canrc)"
        )
    if config["interface"] == "virtual" and config.get("channel") is None:
        config["channel"] = DEFAULT_VIRTUAL_CHANNEL
    return config


def open_bus(interface: str | None, channel: str | None, *, bitrate: int | None = None,
             fd: bool = False) -> can.BusABC:
    """Open a python-can bus; omitted settings come from python-can's config (:func:`bus_config`).

    ``virtual`` buses keep the senders' timestamps, so lock-step runs log sample-clock times.

    Parameters
    ----------
    interface, channel
        As for :func:`bus_config`.
    bitrate
        Bit rate, bit/s; None: configured or the interface's default.
    fd
        Open the bus for CAN FD frames.

    Raises
    ------
    RigError
        If no interface is configured or the bus cannot be opened; the message names the
        interface and channel that were tried.
    """
    kwargs = bus_config(interface, channel)
    if bitrate is not None:
        kwargs["bitrate"] = bitrate
    if fd:
        kwargs["fd"] = True
    if kwargs["interface"] == "virtual":
        kwargs["preserve_timestamps"] = True
    try:
        return can.Bus(**kwargs)
    except (can.CanError, ValueError, OSError, ImportError) as error:
        raise RigError(f"cannot open CAN bus: interface {kwargs['interface']!r}, channel "
                       f"{kwargs.get('channel')!r}: {error}") from error


def run_node_wall_clock(node: RigNode, *, until: Callable[[], bool] = lambda: False,
                        clock: Callable[[], float] = time.perf_counter,
                        sleep: Callable[[float], None] = time.sleep,
                        max_lag: int | None = None) -> int:
    """Play ``node`` at its rate on a wall clock until ``until()`` (or Ctrl-C).

    A node that falls behind (a loaded machine, a garbage collection) catches up one status
    period at a time, so its status frames keep coming and a host's status timeout does not
    trip; beyond ``max_lag`` samples (default half the setpoint buffer) it drops the rest of
    the debt rather than playing its buffer empty, and says so in the log.

    Parameters
    ----------
    node
        The rig node to play.
    until
        Polled between rounds: True stops the node.
    clock
        Wall clock, s.
    sleep
        Waits between rounds, s.
    max_lag
        Samples the node may fall behind before it drops the rest; None: half its setpoint buffer.

    Returns
    -------
    int
        The largest lag seen, in samples.
    """
    block = node.profile.status_divider
    max_lag = node.buffer_capacity // 2 if max_lag is None else max_lag
    started = clock()
    worst = 0
    while not until():
        due = int((clock() - started) * node.fs) - node.tick
        if due <= 0:
            sleep(0.5 / node.fs)
            continue
        worst = max(worst, due)
        if due > max_lag:
            logger.warning("simulated rig %d samples behind the wall clock: %d dropped",
                           due, due - max_lag)
            started += (due - max_lag) / node.fs
            due = max_lag
        node.step(min(due, block))
    return worst


def run_lockstep(streamer: Streamer, node: RigNode, *, block: int | None = None,
                 host_runs: Callable[[int], bool] | None = None,
                 max_samples: int | None = None) -> StreamResult:
    """Run host and simulated rig in one process, alternately, clocked by the node's samples.

    Parameters
    ----------
    streamer
        Its clock must read the node's sample clock (``node.tick / node.fs``).
    node
        The rig node, on the same virtual channel.
    block
        Node samples per round (default: the status period).
    host_runs
        Called with the node's sample count before each round; False stalls the host for
        that round (how tests simulate a frozen sender).
    max_samples
        Safety bound on the node's samples; exceeding it raises.

    Returns
    -------
    StreamResult
        The streamer's result.

    Raises
    ------
    RigError
        If the stream does not finish within ``max_samples``.
    """
    block = block or node.profile.status_divider
    if max_samples is None:
        max_samples = 4 * streamer.drive.shape[1] + int(60 * node.fs)
    with abort_on_signals(streamer):
        while not streamer.done:
            if host_runs is None or host_runs(node.tick):
                streamer.step()
            node.step(block)
            if node.tick > max_samples:
                raise RigError(f"stream did not finish within {max_samples} rig samples")
    return streamer.result


@contextlib.contextmanager
def simulated_node(model: RigModel, channel: str, *, fd: bool = False, seed: int | None = None,
                   **node_options: Any) -> Iterator[RigNode]:
    """A :class:`RigNode` on a fresh ``SimulatedRig``, on virtual ``channel``; shut down after.

    Parameters
    ----------
    model
        The rig the node simulates.
    channel
        The virtual channel.
    fd
        CAN FD frames (the FD profile) instead of classic ones.
    seed
        Seed of the simulated rig's sensor noise; None: the model's.
    **node_options
        Passed to :class:`RigNode` (``buffer_capacity``, ``record_played``, ...).
    """
    from rigdrive.rigs import SimulatedRig

    bus = open_bus("virtual", channel, fd=fd)
    try:
        yield RigNode(bus, SimulatedRig(model, seed=seed), model, profile=FD if fd else CLASSIC,
                      **node_options)
    finally:
        bus.shutdown()


class CanRig(RigBackend):
    """A rig reached over CAN: streams the drive, records the feedback.

    Parameters
    ----------
    model
        The rig model (sample rate, limits).
    interface, channel, bitrate
        python-can bus settings; None: python-can's configuration (:func:`bus_config`).
        ``virtual`` (given or configured) starts a simulated rig node on the same channel
        in-process, run in lock-step with the host (deterministic, faster than real
        time); a fresh ``SimulatedRig(model, seed=seed)`` per :meth:`play`, so each play equals
        ``SimulatedRig(model, seed=seed).play(drive)`` up to the feedback quantisation.
    log
        Log every frame to this file (python-can picks BLF, ASC, CSV, ... by extension).
    fd
        Use the CAN FD frames (no feedback backlog) instead of classic CAN.
    seed
        Seed of the in-process simulated rig (``interface="virtual"`` only).
    settings
        Streaming settings; their ``profile`` follows ``fd``.
    progress
        Called with the number of samples played.

    Raises
    ------
    InputError
        If the model's stroke does not fit the setpoint frames.
    RigError
        If no CAN interface is given or configured.
    InputError
        If ``log`` has a suffix python-can writes no log for.
    """

    name = "can"

    def __init__(self, model: RigModel, *, interface: str | None, channel: str | None,
                 bitrate: int | None = None, log: Path | None = None, fd: bool = False,
                 seed: int | None = None, settings: StreamSettings | None = None,
                 progress: Callable[[int], None] | None = None) -> None:
        if model.rig.stroke > MAX_POSITION:
            raise InputError(
                f"the stroke +-{model.rig.stroke:g} m of {model.source} exceeds the setpoint "
                f"frames' range +-{MAX_POSITION:g} m"
            )
        self.model = model
        config = bus_config(interface, channel)
        self.interface: str = str(config["interface"])
        self.channel = config.get("channel")
        self.bitrate = bitrate
        self.log = Path(log) if log is not None else None
        if self.log is not None:
            check_log_path(self.log)
        self.fd = fd
        self.seed = seed
        base = settings or StreamSettings()
        self.settings = StreamSettings(**{**vars(base), "profile": FD if fd else CLASSIC})
        self.progress = progress
        # Node samples per lock-step round: larger rounds amortise the per-call cost of the
        # simulated rig; 32 samples (31 ms) stays well inside the buffer's low mark.
        self.lockstep_block = 32
        self.last_result: StreamResult | None = None

    def play(self, drive: TimeHistory) -> TimeHistory:
        """Stream ``drive`` and return the recorded response on its time base.

        Parameters
        ----------
        drive
            Channels ``drive_FL`` ... ``drive_RR`` in m at the model's sample rate.

        Returns
        -------
        TimeHistory
            ``acc_z_*``, ``acc_y_*`` (m/s^2), ``pan_*`` (m); same fs and length as ``drive``.
            ``meta["stream"]`` holds the stream's figures.

        Raises
        ------
        DriveLimitError
            If the drive leaves the rig's limits (nothing is sent).
        InputError
            If the drive's rate is not the rig's.
        RigError
            If the rig is closed, the stream aborted or feedback is missing.
        """
        self.require_open()
        fs = float(self.model.rig.sample_rate)
        if not math.isclose(drive.fs, fs, rel_tol=1e-9):
            raise InputError(
                f"drive sample rate {drive.fs:g} Hz differs from the rig's {fs:g} Hz "
                f"(rig.sample_rate of {self.model.source})"
            )
        values = drive.select(DRIVE_CHANNELS).values
        with contextlib.ExitStack() as stack:
            listener = None
            if self.log is not None:
                listener = can.Logger(self.log)
                stack.callback(listener.stop)
            bus = open_bus(self.interface, self.channel, bitrate=self.bitrate, fd=self.fd)
            stack.callback(bus.shutdown)
            if self.interface == "virtual":
                node = stack.enter_context(simulated_node(
                    self.model, str(self.channel), fd=self.fd, seed=self.seed))
                streamer = Streamer(bus, self.model, values, settings=self.settings,
                                    clock=lambda: node.tick / node.fs, log=listener,
                                    progress=self.progress)
                result = run_lockstep(streamer, node, block=self.lockstep_block)
            else:
                streamer = Streamer(bus, self.model, values, settings=self.settings,
                                    clock=time.time, log=listener, progress=self.progress)
                result = run_wall_clock(streamer)
        self.last_result = result
        if result.aborted:
            raise RigError(f"CAN stream on interface {self.interface!r}, channel "
                           f"{self.channel!r} aborted: {result.abort_reason}")
        response = result.response
        assert response is not None
        missing = np.isnan(response).any(axis=0)
        if missing.any():
            raise RigError(f"feedback missing for {int(missing.sum())} of {missing.size} samples "
                           f"(first at t = {np.argmax(missing) / fs:.4f} s)")
        meta = {"rig": self.name, "interface": self.interface, "channel": self.channel,
                "fd": self.fd, "stream": {
                    "frames_sent": result.frames_sent, "underruns": result.underruns,
                    "retries": result.retries, "worst_lateness": result.worst_lateness,
                    "ramp_in_samples": result.ramp_in_samples,
                    "ramp_out_samples": result.ramp_out_samples}}
        return TimeHistory(response, drive.fs, RESPONSE_CHANNELS, RESPONSE_UNITS, meta)


def check_log_path(path: Path, what: str = "log") -> None:
    """Refuse a CAN log python-can has no writer for, before anything moves (not after the
    stream); ``what`` names the log in the message (``"--log"``).

    Parameters
    ----------
    path
        The log file to write.
    what
        Names the log in the message (``"--log"``).

    Raises
    ------
    InputError
        Naming the file and the suffixes python-can writes.
    """
    from can.io.logger import MESSAGE_WRITERS

    suffixes = [x.lower() for x in path.suffixes]
    suffix = suffixes[-2] if len(suffixes) >= 2 and suffixes[-1] == ".gz" else path.suffix.lower()
    if suffix not in MESSAGE_WRITERS:
        raise InputError(f"{path}: {what}: python-can writes no {suffix or 'suffix-less'} log; "
                         f"use one of {', '.join(sorted(MESSAGE_WRITERS))}")
