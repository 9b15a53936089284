"""``rigdrive invert TARGET --model MODEL -o DRIVE``."""

from __future__ import annotations

from pathlib import Path

import click

from rigdrive.cli._common import (
    band_option,
    csv_options,
    drive_output_option,
    map_option,
    rate_options,
    units_option,
    with_options,
)


@click.command()
@click.argument("target", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--model", "model_file", required=True, metavar="MODEL", help="Model file.")
@drive_output_option
@band_option
@map_option
@units_option
@with_options(*csv_options)
@click.option("--taper", type=float, default=1.0, show_default=True, help="Fades in s.")
@with_options(*rate_options)
def invert(target: Path, model_file: str, output: Path, band: tuple[float, float],
           channel_map: str | None, units: str | None, csv_sep: str | None,
           decimal: str | None, taper: float, rate: float | None, allow_any_rate: bool,
           drive_unit: str) -> None:
    """Invert target accelerations into one drive (no session).

    The drive is written only if, as written (resampled and quantised), it stays inside the
    rig's stroke, velocity and acceleration; otherwise every violation is printed and
    nothing is written.
    """
    from rig_models import CONTROL_CHANNELS, load_model
    from rigdrive.cli._common import csv_read_options, echo_written_drive, load_target
    from rigdrive.guards import check_target_span
    from rigdrive.inverse import InversionSettings, Inverter, prepare_kernels
    from rigdrive.preprocess import check_output_files, write_drive

    prepare_kernels()
    settings = InversionSettings((band[0], band[1]), taper)
    inputs: list[str | Path | None] = [target, model_file, channel_map, units]
    check_output_files(output, inputs=inputs)
    rig_model = load_model(model_file)
    # The drive is made of the control channels alone: the others are not read.
    history, _ = load_target(target, rig_model, channel_map, units, only=CONTROL_CHANNELS,
                             **csv_read_options(csv_sep, decimal))
    check_target_span(history, settings.band, taper)
    inverted = Inverter(rig_model, settings).drive(history)
    del history  # the drive read back takes its memory (the write's peak: 113 MiB less an hour)
    # Checked once, against the limits as written (resampled and quantised).
    paths, drive = write_drive(inverted, output, model=rig_model, rate=rate,
                               allow_any_rate=allow_any_rate, unit=drive_unit, inputs=inputs)
    echo_written_drive(paths, drive, rig_model.rig.stroke)
