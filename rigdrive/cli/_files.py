"""``rigdrive info`` and ``rigdrive convert``: look into and convert time-history files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from rigdrive.cli._common import (
    RPC3_SUFFIXES,
    csv_options,
    echo_report,
    map_option,
    units_option,
    with_options,
)
from rigdrive.errors import InputError

_HEADER_KEYS = ("TIME_TYPE", "DATA_TYPE", "FORMAT", "DATE", "OPERATION")


@click.command()
@click.argument("path", type=click.Path(path_type=Path, dir_okay=False))
@with_options(*csv_options)
def info(path: Path, csv_sep: str | None, decimal: str | None) -> None:
    """Show PATH's groups (raster, offset, channel count), header essentials and a table of
    every channel: group, unit, rate and statistics (text channels are listed as text)."""
    import drivefiles
    from rigdrive.cli._common import csv_read_options

    options = csv_read_options(csv_sep, decimal)
    inventory = drivefiles.inventory(path, **options)
    click.echo(f"{path}: {inventory.format}")
    groups = inventory.groups
    readable = [c for c in inventory.channels
                if c.numeric and c.raster is not None and c.raster.fs is not None]
    by_group: dict[str, list[Any]] = {}
    for channel in readable:
        by_group.setdefault(channel.group, []).append(channel)
    histories = {group: drivefiles.read(path, [c.key for c in members], **options)
                 for group, members in by_group.items()}
    click.echo(f"  channels     {len(inventory.channels)}")
    if len(groups) == 1 and groups[0].raster is not None and groups[0].raster.fs is not None:
        raster = groups[0].raster
        assert raster.fs is not None
        click.echo(f"  samples      {raster.n_samples}")
        click.echo(f"  sample rate  {raster.fs:.10g} Hz")
        click.echo(f"  duration     {raster.n_samples / raster.fs:.10g} s")
        if raster.start:
            click.echo(f"  offset       {raster.start:.10g} s")
    else:
        click.echo(f"  groups       {len(groups)}")
        click.echo("")
        width = max(5, *(len(g.name) for g in groups))
        click.echo(f"{'group':<{width}}  {'rate Hz':>12} {'offset s':>12} {'samples':>10} "
                   f"{'channels':>8}")
        for group in groups:
            base = group.raster
            rate = f"{base.fs:.10g}" if base is not None and base.fs is not None else "-"
            offset = f"{base.start:.6g}" if base is not None else "-"
            samples = base.n_samples if base is not None else "-"
            click.echo(f"{group.name:<{width}}  {rate:>12} {offset:>12} {samples:>10} "
                       f"{group.n_channels:>8}")
    header: dict[str, str] = next((h.meta.get("header", {}) for h in histories.values()), {})
    for key in _HEADER_KEYS:
        if key in header:
            click.echo(f"  {key.lower().replace('_', ' '):<12} {header[key]}")
    _channel_table(inventory, histories)


def _channel_table(inventory: Any, histories: dict[str, Any]) -> None:
    import numpy as np

    names = [c.name for c in inventory.channels]
    labels = [c.key if names.count(c.name) > 1 else c.name for c in inventory.channels]
    grouped = len(inventory.groups) > 1
    width = max(7, *(len(label) for label in labels))
    group_width = max(5, *(len(c.group) for c in inventory.channels)) if grouped else 0
    click.echo("")
    click.echo(f"{'channel':<{width}}  " + (f"{'group':<{group_width}}  " if grouped else "")
               + f"{'unit':<8} " + (f"{'rate Hz':>10} " if grouped else "")
               + f"{'min':>12} {'max':>12} {'mean':>12} {'std':>12} {'rms':>12}")
    for label, channel in zip(labels, inventory.channels, strict=True):
        history = histories.get(channel.group)
        raster = channel.raster
        if history is not None and channel.key in history.names:
            values = history.channel(channel.key)
            with np.errstate(over="ignore"):  # values near the float range: inf is the truth
                std = values.std(ddof=1) if values.size > 1 else 0.0
                statistics = (values.min(), values.max(), values.mean(), std,
                              np.sqrt(np.mean(values**2)))
            cells = " ".join(f"{x:>12.6g}" for x in statistics)
        elif not channel.numeric:
            cells = "text"
        else:
            cells = f"no time base ({raster.problem if raster is not None else 'none'})"
        rate = (f"{raster.fs:>10.6g} " if raster is not None and raster.fs is not None
                else f"{'-':>10} ") if grouped else ""
        click.echo(f"{label:<{width}}  " + (f"{channel.group:<{group_width}}  " if grouped
                                            else "")
                   + f"{channel.unit:<8} " + rate + cells)


@click.command()
@click.argument("source", type=click.Path(path_type=Path, dir_okay=False))
@click.argument("target", type=click.Path(path_type=Path))
@map_option
@units_option
@with_options(*csv_options)
@click.option("--to-si", is_flag=True, help="Convert units to SI (g -> m/s^2, mm -> m, kN -> N).")
@click.option("--full-scale", metavar="X[,X...]",
              help="RPC III full scale, one for all channels or one per channel, in the "
                   "written unit (the rig stroke for drives); default: a drive's own full "
                   "scale, else each peak rounded up to a nice number.")
@click.option("--time-type", type=click.Choice(["DRIVE", "RESPONSE"], case_sensitive=False),
              help="RPC III TIME_TYPE; default: DRIVE for a drive (a file of TIME_TYPE DRIVE, "
                   "or of drive_* channels), else RESPONSE.")
@click.option("--rate", type=float, default=None, metavar="HZ",
              help="Resample to this rate (polyphase) before writing.")
@click.option("--allow-any-rate", is_flag=True,
              help="Write RPC III at rates an MTS controller does not play.")
@click.option("--drive-unit", type=click.Choice(["m", "mm"]), default=None,
              help="Write a drive in this unit (default m).")
def convert(source: Path, target: Path, channel_map: str | None, units: str | None,
            csv_sep: str | None, decimal: str | None, to_si: bool, full_scale: str | None,
            time_type: str | None, rate: float | None, allow_any_rate: bool,
            drive_unit: str | None) -> None:
    """Convert SOURCE to TARGET, the formats chosen by extension.

    A drive stays a drive: TIME_TYPE DRIVE, its full scale, lengths in m (or --drive-unit
    mm). A DAC TARGET gets one file per channel (DIR/ or stem_{channel}.dac). Nothing is
    written over an input or into a session folder; everything is checked before the first
    file is written.
    """
    import drivefiles
    from rigdrive import preprocess
    from rigdrive.cli._common import csv_read_options

    suffix = target.suffix.lower()
    rpc3_target = suffix in drivefiles.RPC3_EXTENSIONS
    given = [name for name, value in (("--full-scale", full_scale), ("--time-type", time_type),
                                      ("--allow-any-rate", allow_any_rate)) if value]
    if given and not rpc3_target:
        # InputError, not click.UsageError: the CLI reports it as one line with exit code 2.
        raise InputError(f"{', '.join(given)} only apply to RPC III targets "
                         f"({RPC3_SUFFIXES}), not {target.suffix!r}")
    scales = _parse_full_scale(full_scale) if full_scale is not None else None
    options = csv_read_options(csv_sep, decimal)
    inputs: list[str | Path | None] = [source, channel_map, units]
    tables = preprocess.declaration_tables(channel_map, units)
    declared: dict[str, str] = {}
    sources: dict[str, str] = {}  # rigdrive name -> the file's, for declarations by either
    if channel_map is not None:
        history, mapping, report, declared = preprocess.read_mapped(source, channel_map, options,
                                                                    declared=tables)
        history = history.renamed(mapping)
        sources = {t: s for s, t in mapping.items()}
    else:
        history = drivefiles.read(source, **options)
        report = preprocess.DataReport()
        if any(tables):  # found in the file as read_mapped finds them
            inventory = drivefiles.inventory(source, **options)
            declared, warnings = preprocess.resolve_declared_units(
                inventory, tables, preprocess.names_by_key(inventory, history))
            report = preprocess.DataReport((), tuple(warnings))
    if _is_drive(history) and (time_type or "DRIVE").upper() == "DRIVE":
        # Read again as drives are read, which says what it found once.
        _convert_drive(source, target, channel_map, units, options, scales, rate,
                       allow_any_rate, drive_unit or "m", inputs)
        return
    echo_report(report)
    if drive_unit is not None:
        raise InputError(f"{source}: --drive-unit applies to drives (TIME_TYPE DRIVE or "
                         f"drive_* channels); this file holds {', '.join(history.names)}")
    written = preprocess.check_output_files(target, names=history.names, inputs=inputs,
                                            what="the converted file")
    if declared:
        history, notes = preprocess.declare_units(history, declared, sources)
        for note in notes:
            click.echo(f"  {note}", err=True)
    if to_si:
        history, notes = preprocess.to_si(history)
        for note in notes:
            click.echo(f"  {note}", err=True)
    if rate is not None:
        history, note = preprocess.resample(history, rate)
        click.echo(f"  {note}", err=True)
    write_options: dict[str, Any] = {}
    if rpc3_target:
        write_options = {"full_scale": scales, "time_type": (time_type or "RESPONSE").upper(),
                         "allow_any_rate": allow_any_rate}
    if written[0].suffix.lower() == ".dac":
        drivefiles.write_dac_channels(history, target)
    else:
        drivefiles.write(history, target, **write_options)
    _echo_written(written, history)


def _is_drive(history: Any) -> bool:
    from rig_models import DRIVE_CHANNELS

    return (str(history.meta.get("time_type", "")).upper() == "DRIVE"
            or all(name in DRIVE_CHANNELS for name in history.names))


def _convert_drive(source: Path, target: Path, channel_map: str | None,
                   units: str | None, options: dict[str, str | None],
                   scales: float | list[float] | None, rate: float | None,
                   allow_any_rate: bool, drive_unit: str,
                   inputs: list[str | Path | None]) -> None:
    """A drive read as drives are read (lengths to m) and written as drives are written."""
    import numpy as np

    from rigdrive.preprocess import DRIVE_UNITS, load_drive, write_drive

    drive, report = load_drive(source, channel_map=channel_map, units=units,
                               delimiter=options["delimiter"], decimal=options["decimal"])
    echo_report(report)
    if scales is not None:
        full_scale: Any = np.divide(scales, DRIVE_UNITS[drive_unit])
    else:
        own = drive.meta.get("full_scale") or {}
        full_scale = [own[n] for n in drive.names] if all(n in own for n in drive.names) \
            else None
    written, _ = write_drive(drive, target, full_scale=full_scale, rate=rate,
                             allow_any_rate=allow_any_rate, unit=drive_unit, inputs=inputs)
    _echo_written(written, drive)


def _echo_written(written: list[Path], history: Any) -> None:
    click.echo(f"wrote {', '.join(map(str, written))}: {history.n_channels} channels, "
               f"{history.n_samples} samples at {history.fs:.10g} Hz "
               f"({', '.join(history.names)})")


def _parse_full_scale(text: str) -> float | list[float]:
    try:
        numbers = [float(part) for part in text.split(",")]
    except ValueError:
        raise InputError(
            f"--full-scale {text!r} is not a number or a comma-separated list of numbers"
        ) from None
    return numbers[0] if len(numbers) == 1 else numbers
