"""``rigdrive invert TARGET --model MODEL -o DRIVE``."""

from __future__ import annotations

from pathlib import Path

import click

from rigdrive.cli._common import (
    band_option,
    csv_options,
    map_option,
    rate_options,
    units_option,
    with_options,
)


@click.command()
@click.argument("target", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--model", "model_file", required=True, metavar="MODEL", help="Model file.")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="Drive file to write: RPC III (.drv .rsp .tim .rpc, full scale = stroke), "
                   ".csv, or DAC, one file per channel (DIR/ or drive_{channel}.dac).")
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
    from rig_models import load_model
    from rigdrive.cli._common import csv_read_options, load_target, write_drive_file
    from rigdrive.inverse import InversionSettings, Inverter

    rig_model = load_model(model_file)
    history, _ = load_target(target, rig_model, channel_map, units,
                             **csv_read_options(csv_sep, decimal))
    result = Inverter(rig_model, InversionSettings((band[0], band[1]), taper)).invert(history)
    paths, drive = write_drive_file(result.require_within_limits(), output, rig_model,
                                    rate=rate, allow_any_rate=allow_any_rate,
                                    drive_unit=drive_unit)
    peak = abs(drive.values).max()
    click.echo(f"wrote {', '.join(map(str, paths))}: {drive.n_channels} drives, "
               f"{drive.duration:g} s at {drive.fs:g} Hz, peak {1e3 * peak:.2f} mm of "
               f"+-{1e3 * rig_model.rig.stroke:g} mm")
