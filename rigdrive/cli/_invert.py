"""``rigdrive invert TARGET --model MODEL -o DRIVE``."""

from __future__ import annotations

from pathlib import Path

import click

from rigdrive.cli._common import band_option, map_option


@click.command()
@click.argument("target", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--model", "model_file", required=True, metavar="MODEL", help="Model file.")
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="Drive file to write (.csv, .rsp/.drv/.tim/.rpc, .dac).")
@band_option
@map_option
@click.option("--taper", type=float, default=1.0, show_default=True, help="Fades in s.")
def invert(target: Path, model_file: str, output: Path, band: tuple[float, float],
           channel_map: str | None, taper: float) -> None:
    """Invert target accelerations into one drive (no session).

    The drive is written only if it stays inside the rig's stroke, velocity and
    acceleration; otherwise every violation is printed and nothing is written.
    """
    import drivefiles
    from rig_models import load_model
    from rigdrive.cli._common import load_target
    from rigdrive.guards import (
        check_output_path,
        check_target_span,
        refuse_overwrite,
        refuse_session_output,
        write_drive,
    )
    from rigdrive.inverse import InversionSettings, Inverter

    settings = InversionSettings((band[0], band[1]), taper)
    refuse_overwrite(output, [target, model_file, channel_map], "drive")
    check_output_path(output, what="the drive", extensions=drivefiles.WRITERS)
    refuse_session_output(output, "the drive")
    rig_model = load_model(model_file)
    history, _ = load_target(target, rig_model, channel_map)
    check_target_span(history, (band[0], band[1]), taper)
    result = Inverter(rig_model, settings).invert(history)
    drive = result.require_within_limits()
    write_drive(drive, output, rig_model)
    peak = abs(drive.values).max()
    click.echo(f"wrote {output}: {drive.n_channels} drives, {drive.duration:g} s at "
               f"{drive.fs:g} Hz, peak {1e3 * peak:.2f} mm of +-{1e3 * rig_model.rig.stroke:g} mm")
