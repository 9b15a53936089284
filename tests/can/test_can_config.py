"""CAN set-up as python-can users expect it, and the simulated rig node on a wall clock."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import drivefiles
from rigdrive.can import (
    DEFAULT_VIRTUAL_CHANNEL,
    FrameCodec,
    RigNode,
    bus_config,
    open_bus,
    run_node_wall_clock,
)
from rigdrive.cli import main
from rigdrive.errors import RigError
from rigdrive.rigs import SimulatedRig


@pytest.fixture(autouse=True)
def no_user_config(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """A home without ~/.canrc and no CAN_* variables; returns that home."""
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    return home


def test_interface_and_channel_come_from_the_environment(monkeypatch: pytest.MonkeyPatch,
                                                         channel: str) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    config = bus_config(None, None)
    assert (config["interface"], config["channel"]) == ("virtual", channel)
    assert bus_config("virtual", "given")["channel"] == "given"


def test_interface_and_channel_come_from_canrc(no_user_config: Path, channel: str) -> None:
    (no_user_config / ".canrc").write_text(f"[default]\ninterface = virtual\nchannel = {channel}\n")
    config = bus_config(None, None)
    assert (config["interface"], config["channel"]) == ("virtual", channel)


def test_virtual_without_a_channel_gets_the_default_one() -> None:
    assert bus_config("virtual", None)["channel"] == DEFAULT_VIRTUAL_CHANNEL
    with open_bus("virtual", None) as bus:
        assert bus.channel_info.endswith(DEFAULT_VIRTUAL_CHANNEL) or \
            DEFAULT_VIRTUAL_CHANNEL in str(bus.channel_info)


def test_errors_name_the_interface_and_channel() -> None:
    with pytest.raises(RigError, match=r"no CAN interface: pass --interface"):
        bus_config(None, None)
    with pytest.raises(RigError, match=r"interface 'socketcan', channel 'rigdrive-nocan9'"):
        open_bus("socketcan", "rigdrive-nocan9")


def test_stream_with_virtual_from_the_environment_starts_the_simulated_rig(
        monkeypatch: pytest.MonkeyPatch, model, channel, make_drive, tmp_path: Path) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    drive = make_drive(model, 0.5)
    drive_path = drivefiles.write(drive, tmp_path / "drive.csv")
    record = tmp_path / "response.csv"
    main(["stream", str(drive_path), "--model", model.source, "--record", str(record),
          "--seed", "4"])
    offline = SimulatedRig(model, seed=4).play(drive)
    response = drivefiles.read(record).select(offline.names)
    np.testing.assert_allclose(response.values[8:], offline.values[8:], atol=1e-5)


class _Clock:
    """A wall clock the test moves: sleeping advances it, and once, after the node started,
    it jumps ``stall`` samples ahead (the machine stalled)."""

    def __init__(self, fs: float, stall: int) -> None:
        self.fs = fs
        self.now = 0.0
        self.stall = stall

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds

    def stall_once(self) -> None:
        self.now += self.stall / self.fs
        self.stall = 0


def test_a_node_behind_the_wall_clock_catches_up_one_status_period_at_a_time(
        model, channel) -> None:
    with open_bus("virtual", channel) as node_bus, open_bus("virtual", channel) as host:
        node = RigNode(node_bus, SimulatedRig(model), model)
        clock = _Clock(node.fs, 300)
        steps: list[int] = []
        original = node.step

        def step(n: int = 1) -> None:
            steps.append(n)
            original(n)

        node.step = step  # type: ignore[method-assign]
        def until() -> bool:
            clock.stall_once()
            return node.tick >= 300

        worst = run_node_wall_clock(node, until=until, clock=clock, sleep=clock.sleep)
        assert worst == 300 and node.tick == 300
        assert max(steps) == node.profile.status_divider
        status_id = FrameCodec("Status").frame_id
        statuses = 0
        while (message := host.recv(timeout=0)) is not None:
            statuses += message.arbitration_id == status_id
        # One status frame per status period played: no gap for the host's timeout.
        assert statuses == 300 // node.profile.status_divider


def test_a_node_far_behind_drops_the_debt_beyond_half_its_buffer(model, channel) -> None:
    with open_bus("virtual", channel) as bus:
        node = RigNode(bus, SimulatedRig(model), model)
        clock = _Clock(node.fs, 2000)
        half = node.buffer_capacity // 2

        def until() -> bool:
            clock.stall_once()
            return clock.now > 2100 / node.fs

        worst = run_node_wall_clock(node, until=until, clock=clock, sleep=clock.sleep)
        assert worst == 2000
        # 2000 behind: half a buffer is played, the rest dropped, then the clock is followed
        # (about 100 samples more) instead of replaying 1744 samples in a burst.
        assert half <= node.tick <= half + 110


@pytest.mark.parametrize(("extra", "message"), [
    (["--log", "traffic.xyz"], "python-can writes no .xyz log"),
    (["--record", "response.xyz"], "cannot be written as '.xyz'"),
    (["--seed", "-1"], "-1 is not in the range"),
])
def test_stream_refuses_bad_outputs_before_the_rig_moves(model, channel, make_drive,
                                                         tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str],
                                                         extra: list[str], message: str) -> None:
    drive_path = drivefiles.write(make_drive(model, 0.5), tmp_path / "drive.csv")
    before = sorted(tmp_path.iterdir())
    with pytest.raises(SystemExit) as exit_info:
        main(["stream", str(drive_path), "--model", model.source, "--interface", "virtual",
              "--channel", channel, *[str(tmp_path / e) if "." in e else e for e in extra]])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert sorted(tmp_path.iterdir()) == before
