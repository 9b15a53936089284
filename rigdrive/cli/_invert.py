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
    from rigdrive.inverse import InversionSettings, Inverter

    rig_model = load_model(model_file)
    history, _ = load_target(target, rig_model, channel_map)
    result = Inverter(rig_model, InversionSettings((band[0], band[1]), taper)).invert(history)
    drive = result.require_within_limits()
    options = {}
    if output.suffix.lower() in (".rsp", ".drv", ".tim", ".rpc"):
        options = {"full_scale": rig_model.rig.stroke, "time_type": "DRIVE"}
    drivefiles.write(drive, output, **options)
    peak = abs(drive.values).max()
    click.echo(f"wrote {output}: {drive.n_channels} drives, {drive.duration:g} s at "
               f"{drive.fs:g} Hz, peak {1e3 * peak:.2f} mm of +-{1e3 * rig_model.rig.stroke:g} mm")
