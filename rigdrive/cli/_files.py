"""``rigdrive info`` and ``rigdrive convert``: look into and convert time-history files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from rigdrive.errors import InputError


@click.command()
@click.argument("path", type=click.Path(path_type=Path, dir_okay=False))
def info(path: Path) -> None:
    """Show PATH's header essentials and a table of per-channel statistics."""
    import numpy as np

    import drivefiles

    history = drivefiles.read(path)
    meta = history.meta
    click.echo(f"{path}: {meta.get('format', path.suffix.lstrip('.').upper())}")
    click.echo(f"  channels     {history.n_channels}")
    click.echo(f"  samples      {history.n_samples}")
    click.echo(f"  sample rate  {history.fs:.10g} Hz")
    click.echo(f"  duration     {history.duration:.10g} s")
    header = meta.get("header", {})
    for key in ("TIME_TYPE", "DATA_TYPE", "FORMAT", "DATE", "OPERATION"):
        if key in header:
            click.echo(f"  {key.lower().replace('_', ' '):<12} {header[key]}")
    values = history.values
    rows = zip(
        history.names, history.units, values.min(axis=1), values.max(axis=1),
        values.mean(axis=1), values.std(axis=1, ddof=1) if history.n_samples > 1
        else np.zeros(history.n_channels), np.sqrt(np.mean(values**2, axis=1)), strict=True,
    )
    width = max(7, *(len(n) for n in history.names))
    click.echo("")
    click.echo(f"{'channel':<{width}}  {'unit':<8} {'min':>12} {'max':>12} {'mean':>12} "
               f"{'std':>12} {'rms':>12}")
    for name, unit, *numbers in rows:
        click.echo(f"{name:<{width}}  {unit:<8} " + " ".join(f"{x:>12.6g}" for x in numbers))


@click.command()
@click.argument("source", type=click.Path(path_type=Path, dir_okay=False))
@click.argument("target", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--map", "channel_map", metavar="MAP",
              help="Rename channels: 'LF=acc_z_FL,RF=acc_z_FR' or a TOML file with [channels].")
@click.option("--to-si", is_flag=True, help="Convert units to SI (g -> m/s^2, mm -> m, kN -> N).")
@click.option("--full-scale", metavar="X[,X...]",
              help="RPC III full scale, one for all channels or one per channel (the rig "
                   "stroke for drives); default: each peak rounded up to a nice number.")
@click.option("--time-type", type=click.Choice(["DRIVE", "RESPONSE"], case_sensitive=False),
              help="RPC III TIME_TYPE (default RESPONSE).")
@click.option("--allow-any-rate", is_flag=True,
              help="Write RPC III at rates an MTS controller does not play.")
def convert(source: Path, target: Path, channel_map: str | None, to_si: bool,
            full_scale: str | None, time_type: str | None, allow_any_rate: bool) -> None:
    """Convert SOURCE to TARGET, the formats chosen by extension."""
    import drivefiles
    from rigdrive import preprocess

    options: dict[str, Any] = {}
    rpc3_target = drivefiles.WRITERS.get(target.suffix.lower()) is drivefiles.write_rpc3
    given = [name for name, value in (("--full-scale", full_scale), ("--time-type", time_type),
                                      ("--allow-any-rate", allow_any_rate)) if value]
    if given and not rpc3_target:
        # InputError, not click.UsageError: the CLI reports it as one line with exit code 2.
        raise InputError(f"{', '.join(given)} only apply to RPC III targets "
                         f"(.rsp .drv .tim .rpc), not {target.suffix!r}")
    if full_scale is not None:
        options["full_scale"] = _parse_full_scale(full_scale)
    if time_type is not None:
        options["time_type"] = time_type.upper()
    if allow_any_rate:
        options["allow_any_rate"] = True

    history = drivefiles.read(source)
    if channel_map is not None:
        history = history.renamed(preprocess.parse_channel_map(channel_map))
    if to_si:
        history, notes = preprocess.to_si(history)
        for note in notes:
            click.echo(note, err=True)
    written = drivefiles.write(history, target, **options)
    click.echo(f"wrote {written}: {history.n_channels} channels, {history.n_samples} samples "
               f"at {history.fs:.10g} Hz ({', '.join(history.names)})")


def _parse_full_scale(text: str) -> float | list[float]:
    try:
        numbers = [float(part) for part in text.split(",")]
    except ValueError:
        raise InputError(
            f"--full-scale {text!r} is not a number or a comma-separated list of numbers"
        ) from None
    return numbers[0] if len(numbers) == 1 else numbers
