"""``rigdrive stream`` and ``rigdrive simrig``: the CAN rig from the command line."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import click

from rigdrive.cli._common import csv_options, map_option, units_option, with_options

logger = logging.getLogger(__name__)

_interface = click.option("--interface", default=None,
                          help="python-can interface (socketcan, pcan, vector, virtual, ...); "
                               "omitted: python-can's configuration (CAN_INTERFACE, ~/.canrc). "
                               "virtual starts the simulated rig here.")
_channel = click.option("--channel", default=None,
                        help="python-can channel; omitted: python-can's configuration "
                             "(CAN_CHANNEL, ~/.canrc), for virtual 'rigdrive'.")
_bitrate = click.option("--bitrate", type=int, default=None, help="Nominal bit rate, bit/s.")
_model = click.option("--model", "model_path", required=True,
                      help="Model file or shipped model name.")
_fd = click.option("--fd", is_flag=True, help="Use the CAN FD frames.")


@click.command()
@click.argument("drive_path", metavar="DRIVE", type=click.Path(path_type=Path, dir_okay=False))
@_model
@_interface
@_channel
@_bitrate
@map_option
@units_option
@with_options(*csv_options)
@click.option("--log", "log_path", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="Log all frames (format by extension: .blf, .asc, .csv, ...).")
@click.option("--record", "record_path", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="Write the recorded response here.")
@_fd
@click.option("--seed", type=click.IntRange(min=0), default=None,
              help="Seed of the in-process simulated rig (interface virtual).")
@click.option("--view", is_flag=True,
              help="Show setpoints, feedback and the rig's buffer live in a window.")
def stream(drive_path: Path, model_path: str, interface: str | None, channel: str | None,
           bitrate: int | None, channel_map: str | None, units: str | None,
           csv_sep: str | None, decimal: str | None, log_path: Path | None,
           record_path: Path | None, fd: bool, seed: int | None, view: bool) -> None:
    """Stream DRIVE to a rig over CAN (with interface virtual, to a simulated rig here).

    The drive is read as every drive is: lengths converted to m, a drive in another unit (or
    none, unless declared with --units) or at another rate than the rig's is refused.
    """
    import sys

    from tqdm import tqdm

    from rig_models import load_model
    from rigdrive.can import CanRig
    from rigdrive.cli._common import csv_read_options, echo_report
    from rigdrive.preprocess import load_drive

    _check_outputs(drive_path, model_path, log_path, record_path)
    model = load_model(model_path)
    drive, report = load_drive(drive_path, fs=model.rig.sample_rate, channel_map=channel_map,
                               units=units, **csv_read_options(csv_sep, decimal))
    echo_report(report)
    rig = CanRig(model, interface=interface, channel=channel, bitrate=bitrate, log=log_path,
                 fd=fd, seed=seed)
    with rig, tqdm(total=drive.n_samples, unit="sample", file=sys.stderr,
                   desc="streaming") as bar:

        def progress(played: int) -> None:
            bar.update(max(0, played - bar.n))

        rig.progress = progress
        if view:
            from rigdrive.gui import stream_with_viewer
            response = stream_with_viewer(rig, drive)
        else:
            response = rig.play(drive)
    result = rig.last_result
    assert result is not None
    click.echo(f"streamed {result.samples_sent} samples in {result.frames_sent} frames on "
               f"interface {rig.interface!r}, channel {rig.channel!r}; underruns "
               f"{result.underruns}, retries {result.retries}, worst lateness "
               f"{1e3 * result.worst_lateness:.1f} ms", err=True)
    if record_path is not None:
        _write_record(response, record_path)


def _write_record(response: Any, record_path: Path) -> None:
    """Write the recorded response; if that fails now (a full disk), keep it in the system's
    temporary folder rather than lose a rig run."""
    import tempfile
    import time

    import drivefiles
    from rigdrive.errors import InputError, describe_error

    try:
        drivefiles.write(response, record_path)
    except (OSError, drivefiles.DriveFileError) as exc:
        stamp = time.strftime("%Y%m%dT%H%M%S")
        kept = Path(tempfile.gettempdir()) / f"rigdrive-response-{stamp}.rsp"
        drivefiles.write_rpc3(response, kept, floating_point=True, allow_any_rate=True)
        raise InputError(f"--record: the response could not be written "
                         f"({describe_error(exc)}); it is kept in {kept}") from exc


def _check_outputs(drive_path: Path, model_path: str, log_path: Path | None,
                   record_path: Path | None) -> None:
    """--log and --record can be written, and overwrite no input: checked before the rig
    moves, not after the whole drive was streamed."""
    import drivefiles
    from rigdrive.can import check_log_path
    from rigdrive.errors import InputError
    from rigdrive.guards import check_output

    inputs: list[str | Path] = [drive_path, model_path]
    if record_path is not None:
        check_output(record_path, inputs, what="--record", extensions=drivefiles.WRITERS)
        if log_path is not None and record_path.resolve() == log_path.resolve():
            raise InputError(f"{record_path}: --record and --log name the same file")
    if log_path is not None:
        check_output(log_path, inputs, what="--log")
        check_log_path(log_path, "--log")


@click.command()
@_model
@_interface
@_channel
@_bitrate
@_fd
@click.option("--seed", type=click.IntRange(min=0), default=None,
              help="Seed of the simulated rig.")
def simrig(model_path: str, interface: str | None, channel: str | None, bitrate: int | None,
           fd: bool, seed: int | None) -> None:
    """Run the simulated rig as a CAN node on a wall clock at the rig's rate, until Ctrl-C."""
    import numpy as np

    from rig_models import load_model
    from rigdrive.can import CLASSIC, FD, RigNode, open_bus, run_node_wall_clock
    from rigdrive.rigs import SimulatedRig

    model = load_model(model_path)
    plant = SimulatedRig(model, seed=seed)
    # Compile the simulation now: compiling at the first setpoint stalls the node for
    # seconds, and the host aborts after 0.1 s without a status frame.
    SimulatedRig(model).advance(np.zeros((4, 1)))
    bus = open_bus(interface, channel, bitrate=bitrate, fd=fd)
    node = RigNode(bus, plant, model, profile=FD if fd else CLASSIC)
    click.echo(f"simulated rig on {bus.channel_info} at {node.fs:g} Hz; Ctrl-C stops", err=True)
    try:
        run_node_wall_clock(node)
    except KeyboardInterrupt:
        click.echo(f"stopped after {node.samples_played} samples played, "
                   f"{node.underruns} underruns, {node.rejected_frames} frames rejected", err=True)
    finally:
        bus.shutdown()
