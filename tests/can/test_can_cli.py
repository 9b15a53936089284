"""``rigdrive stream`` on the virtual interface, end to end through files."""

from __future__ import annotations

import can
import numpy as np

import drivefiles
from rigdrive.can._protocol import ACCELERATION_SCALE, POSITION_SCALE
from rigdrive.cli import main
from rigdrive.rigs import SimulatedRig


def test_stream_command_records_the_response_and_logs(model, channel, make_drive,
                                                      tmp_path) -> None:
    drive = make_drive(model, 0.5)
    drive_path = tmp_path / "drive.csv"
    drivefiles.write(drive, drive_path)
    record, log = tmp_path / "response.csv", tmp_path / "traffic.asc"
    main(["stream", str(drive_path), "--model", model.source, "--interface", "virtual",
          "--channel", channel, "--record", str(record), "--log", str(log), "--seed", "4"])
    response = drivefiles.read(record)
    offline = SimulatedRig(model, seed=4).play(drivefiles.read(drive_path))
    quantum = np.array([ACCELERATION_SCALE] * 8 + [POSITION_SCALE] * 4)[:, None]
    assert np.all(np.abs(response.select(offline.names).values - offline.values)
                  <= quantum / 2 + 1e-9)
    with can.LogReader(log) as reader:
        ids = {message.arbitration_id for message in reader}
    assert {0x010, 0x020, 0x021, 0x030, 0x100} <= ids
