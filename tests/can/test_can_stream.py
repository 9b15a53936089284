"""Streaming over the virtual bus, host and simulated rig in lock-step (deterministic)."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from rigdrive.can import (
    CLASSIC,
    FD,
    CanRig,
    Fault,
    RigNode,
    RigState,
    Streamer,
    StreamSettings,
    load_database,
    open_bus,
    run_lockstep,
)
from rigdrive.can._protocol import ACCELERATION_SCALE, POSITION_SCALE
from rigdrive.errors import DriveLimitError
from rigdrive.rigs import SimulatedRig


class RecordingPlant:
    """The simulated rig under a node, keeping every command its actuators were given (the
    node's buffered setpoints and its own ramps alike)."""

    def __init__(self, rig: SimulatedRig) -> None:
        self.rig = rig
        self.commands: list[np.ndarray] = []

    @property
    def fs(self) -> float:
        return self.rig.fs

    @property
    def pan_position(self) -> np.ndarray:
        return self.rig.pan_position

    def advance(self, setpoints: np.ndarray) -> np.ndarray:
        self.commands.append(np.array(setpoints))
        return self.rig.advance(setpoints)

    @property
    def last_command(self) -> np.ndarray:
        return self.commands[-1][:, -1]


def _stream(model, channel, drive_values, *, fd=False, host_runs=None, inject=None, seed=0,
            settings=None, settle=0):
    """Run one lock-step stream; return (result, node); ``node.plant`` records the commands."""
    settings = settings or StreamSettings(profile=FD if fd else StreamSettings().profile)
    with open_bus("virtual", channel, fd=fd) as node_bus, \
            open_bus("virtual", channel, fd=fd) as bus:
        node = RigNode(node_bus, RecordingPlant(SimulatedRig(model, seed=seed)), model,
                       profile=FD if fd else CLASSIC, record_played=True)
        streamer = Streamer(bus, model, drive_values, settings=settings,
                            clock=lambda: node.tick / node.fs)

        def runs(tick: int) -> bool:
            if inject is not None:
                inject(tick, node, streamer)
            return host_runs(tick) if host_runs is not None else True

        result = run_lockstep(streamer, node, host_runs=runs)
        node.step(settle)   # the rig keeps its clock after the host has gone
    return result, node


@pytest.mark.parametrize("fd", [False, True])
def test_whole_drive_arrives_in_order_none_lost_or_duplicated(model, channel, make_drive,
                                                              fd) -> None:
    drive = make_drive(model, 1.0)
    result, node = _stream(model, channel, drive.values, fd=fd)
    assert not result.aborted
    n = drive.n_samples
    assert node.played_sequences == list(range(n))
    np.testing.assert_allclose(np.stack(node.played_setpoints, axis=1), drive.values,
                               atol=POSITION_SCALE / 2)
    assert result.samples_sent == n and result.underruns == 0
    assert node.rejected_frames == 0 and node.sequence_gaps == 0
    assert node.state == RigState.IDLE


@pytest.mark.parametrize("fd", [False, True])
def test_response_over_can_equals_offline_simulated_rig(model, channel, make_drive,
                                                        fd) -> None:
    drive = make_drive(model, 1.0)
    response = CanRig(model, interface="virtual", channel=channel, fd=fd, seed=7).play(drive)
    offline = SimulatedRig(model, seed=7).play(drive)
    assert response.names == offline.names
    assert response.fs == drive.fs and response.n_samples == drive.n_samples
    quantum = np.array([ACCELERATION_SCALE] * 8 + [POSITION_SCALE] * 4)[:, None]
    assert np.all(np.abs(response.values - offline.values) <= quantum / 2 + 1e-12)
    assert np.abs(offline.values[:8]).max() > 100 * ACCELERATION_SCALE  # not a trivial match


def test_ramps_in_from_the_rig_position_and_out_to_neutral(model, channel, make_drive) -> None:
    drive = make_drive(model, 0.5, start=0.02)    # starts and ends 20 mm off neutral
    result, node = _stream(model, channel, drive.values)
    assert not result.aborted
    assert result.ramp_in_samples > 0 and result.ramp_out_samples > 0
    played = np.stack(node.played_setpoints, axis=1)
    assert played.shape[1] == result.ramp_in_samples + drive.n_samples + result.ramp_out_samples
    assert np.abs(played[:, 0]).max() < 1e-3                 # starts where the rig was
    np.testing.assert_allclose(played[:, -1], 0.0, atol=POSITION_SCALE)   # ends at neutral
    velocity = np.abs(np.diff(played, axis=1)) * model.rig.sample_rate
    assert velocity.max() <= model.rig.max_velocity


def test_stalled_sender_makes_the_rig_ramp_to_neutral_and_report_underrun(
        model, channel, make_drive) -> None:
    drive = make_drive(model, 2.0, amplitude=0.012)
    fs = model.rig.sample_rate
    stall_from = int(0.8 * fs)
    stall = range(stall_from, stall_from + int(0.3 * fs))
    result, node = _stream(model, channel, drive.values, host_runs=lambda t: t not in stall)
    assert node.underruns == 1 and node.faults & Fault.UNDERRUN
    assert result.aborted and "UNDERRUN" in (result.abort_reason or "")
    assert result.underruns == 1
    played = np.stack(node.played_setpoints, axis=1)
    assert len(node.played_sequences) < drive.n_samples       # the drive did not finish
    assert node.state == RigState.IDLE
    np.testing.assert_allclose(node.plant.last_command, 0.0, atol=1e-12)  # ramped to neutral
    assert np.abs(played[:, -1]).max() > 1e-4  # the underrun happened off neutral


def test_rig_fault_stops_the_streamer_and_ramps_out(model, channel, make_drive) -> None:
    drive = make_drive(model, 2.0, amplitude=0.012)
    fault_at = 720   # a round boundary (rounds are 8 samples)

    def inject(tick, node, streamer):
        if tick == fault_at:
            node.inject_fault(Fault.EXTERNAL)

    result, node = _stream(model, channel, drive.values, inject=inject)
    assert result.aborted and "EXTERNAL" in (result.abort_reason or "")
    assert result.samples_sent < drive.n_samples
    assert node.state == RigState.IDLE and node.underruns == 0
    np.testing.assert_allclose(node.plant.last_command, 0.0, atol=1e-12)


def test_lost_status_aborts_the_stream(model, channel, make_drive) -> None:
    drive = make_drive(model, 2.0)

    def inject(tick, node, streamer):
        if tick == 600:
            node.silent = True

    result, node = _stream(model, channel, drive.values, inject=inject, settle=2048)
    assert result.aborted and "no rig status" in (result.abort_reason or "")
    assert node.state == RigState.IDLE   # the node got the stop (or lost its host) and ramped


def test_bus_error_aborts_to_a_ramp_out(model, channel, make_drive) -> None:
    drive = make_drive(model, 2.0)

    def inject(tick, node, streamer):
        if tick == 600:
            def broken(message, timeout=None):
                raise can.CanOperationError("bus off")
            streamer.bus.send = broken

    result, node = _stream(model, channel, drive.values, inject=inject, settle=2048)
    assert result.aborted and "bus error" in (result.abort_reason or "")
    # The host cannot send any more: the rig's own heartbeat watchdog or underrun brings it home.
    assert node.faults & (Fault.UNDERRUN | Fault.HEARTBEAT_LOST)
    assert node.state == RigState.IDLE
    np.testing.assert_allclose(node.plant.last_command, 0.0, atol=1e-12)


def test_sigint_aborts_and_the_handler_is_restored(model, channel, make_drive) -> None:
    drive = make_drive(model, 2.0)
    before = signal.getsignal(signal.SIGINT)

    def inject(tick, node, streamer):
        if tick == 400:
            os.kill(os.getpid(), signal.SIGINT)

    result, node = _stream(model, channel, drive.values, inject=inject)
    assert result.aborted and result.abort_reason == "SIGINT"
    assert signal.getsignal(signal.SIGINT) is before
    assert node.state == RigState.IDLE


def test_corrupted_frames_are_rejected_and_counted(model, channel, make_drive) -> None:
    drive = make_drive(model, 1.0)
    bad_crc, bad_counter = [], []
    rogue = open_bus("virtual", channel)
    database = load_database()
    front = database.get_message_by_name("SetpointFront")

    host_setpoints: list[bytes] = []

    def inject(tick, node, streamer):
        # After the host's frames of this round: replay its last setpoint frame as the bus
        # carried it (a repeated alive counter) and a copy with one flipped bit (bad CRC).
        while (seen := rogue.recv(timeout=0)) is not None:
            if seen.arbitration_id == front.frame_id:
                host_setpoints.append(bytes(seen.data))
        if tick in (200, 408, 616) and host_setpoints:
            last = host_setpoints[-1]
            rogue.send(can.Message(arbitration_id=front.frame_id, data=last,
                                   is_extended_id=False))
            bad_counter.append(tick)
            flipped = bytearray(last)
            flipped[6] ^= 0x10
            rogue.send(can.Message(arbitration_id=front.frame_id, data=bytes(flipped),
                                   is_extended_id=False))
            bad_crc.append(tick)

    try:
        result, node = _stream(model, channel, drive.values, inject=inject)
    finally:
        rogue.shutdown()
    assert node.rejected_crc == len(bad_crc) == 3
    assert node.rejected_counter == len(bad_counter) == 3
    assert result.rejected_by_rig == 6
    assert not result.aborted
    assert node.played_sequences == list(range(drive.n_samples))   # the stream was unharmed


def test_drive_over_the_limits_is_refused_before_any_frame(model, channel, make_drive) -> None:
    drive = make_drive(model, 1.0)
    values = drive.values.copy()
    values[2, 300] = model.rig.stroke + 0.01
    with open_bus("virtual", channel) as listener, open_bus("virtual", channel) as bus:
        with pytest.raises(DriveLimitError, match=r"drive_RL: \|stroke\| .* t = 0\.29"):
            Streamer(bus, model, values)
        fast = drive.values.copy()
        fast[0, 500:] += 0.005                # a 5 mm step in one sample: the pan cannot follow
        with pytest.raises(DriveLimitError, match=r"drive_FL: \|(velocity|acceleration)\|"):
            CanRig(model, interface="virtual", channel=channel).play(drive.with_values(fast))
        assert listener.recv(timeout=0) is None


def test_log_reads_back_and_decodes_into_the_setpoints_sent(model, channel, make_drive,
                                                             tmp_path) -> None:
    drive = make_drive(model, 0.5)
    log = tmp_path / "stream.blf"
    CanRig(model, interface="virtual", channel=channel, log=log, seed=1).play(drive)
    database = cantools.database.load_string(
        (Path(__file__).resolve().parents[2] / "rigdrive" / "can" / "rigdrive.dbc").read_text())
    positions: dict[int, dict[str, float]] = {}
    with can.LogReader(log) as reader:
        for message in reader:
            name = database.get_message_by_frame_id(message.arbitration_id).name
            if name.startswith("Setpoint"):
                fields = database.decode_message(message.arbitration_id, message.data)
                positions.setdefault(int(fields["Sequence"]), {}).update(
                    {k: v for k, v in fields.items() if k.startswith("Position_")})
    assert sorted(positions) == list(range(drive.n_samples))
    decoded = np.array([[positions[s][f"Position_{w}"] for s in sorted(positions)]
                        for w in ("FL", "FR", "RL", "RR")])
    np.testing.assert_allclose(decoded, drive.values, atol=POSITION_SCALE / 2)


def test_stream_without_a_rig_gives_up_after_the_start_timeout(model, channel,
                                                               make_drive) -> None:
    with open_bus("virtual", channel) as bus:
        ticks = iter(range(10**6))
        streamer = Streamer(bus, model, make_drive(model, 0.1).values,
                            settings=StreamSettings(start_timeout=0.05),
                            clock=lambda: next(ticks) / 1000.0)
        while not streamer.done:
            streamer.step()
    assert streamer.result.aborted
    assert "no status from the rig within 0.05 s" in (streamer.result.abort_reason or "")
    assert streamer.result.samples_sent == 0
