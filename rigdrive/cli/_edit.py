"""``rigdrive edit TARGET -o SHORT``: fatigue editing, a shorter target with the same damage."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from rigdrive.cli._common import RPC3_SUFFIXES, band_option, map_option
from rigdrive.editing import (
    DEFAULT_BLEND,
    DEFAULT_KEEP_DAMAGE,
    DEFAULT_LEAD,
    DEFAULT_LOW_DAMAGE,
    DEFAULT_MIN_CUT,
    DEFAULT_SLOPE,
    DEFAULT_WINDOW,
)


@click.command()
@click.argument("target", type=click.Path(path_type=Path, dir_okay=False))
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help=f"Short target to write (.csv, {RPC3_SUFFIXES}, .dac); the summary goes "
                   "beside it as OUTPUT.edit.json, the kept intervals as OUTPUT.kept.csv.")
@click.option("--keep-damage", type=float, default=DEFAULT_KEEP_DAMAGE, show_default=True,
              help="Share of each channel's pseudo-damage to keep at least.")
@click.option("--channels", metavar="A,B,...",
              help="Channels whose damage is kept (after --map); default: every channel with "
                   "content in the band. All channels are cut at the same instants.")
@map_option
@click.option("--window", type=float, default=DEFAULT_WINDOW, show_default=True,
              help="Window length in s.")
@click.option("--blend", type=float, default=DEFAULT_BLEND, show_default=True,
              help="Cross-fade at each join, s.")
@click.option("--min-cut", type=float, default=DEFAULT_MIN_CUT, show_default=True,
              help="Shortest stretch cut out, s.")
@click.option("--lead", type=float, default=DEFAULT_LEAD, show_default=True,
              help="Quiet signal kept before the first and after the last kept stretch, s.")
@click.option("--low-damage", type=float, default=DEFAULT_LOW_DAMAGE, show_default=True,
              help="Cut only stretches doing at most this share of the mean damage per "
                   "second, on every channel.")
@click.option("--slope", type=float, default=DEFAULT_SLOPE, show_default=True,
              help="Basquin exponent (as session start --slope).")
@band_option
@click.option("--model", "model_file", metavar="MODEL", default=None,
              help="Model file: invert the edited target and check the rig's limits.")
@click.option("--taper", type=float, default=1.0, show_default=True,
              help="Fades in s of that inversion (as session start --taper).")
@click.option("--plot", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Also write a PNG of the original with the kept stretches marked.")
@click.option("--json", "as_json", is_flag=True,
              help="Print the summary as JSON (without the plot data) instead of a table.")
def edit(target: Path, output: Path, keep_damage: float, channels: str | None,
         channel_map: str | None, window: float, blend: float, min_cut: float, lead: float,
         low_damage: float, slope: float, band: tuple[float, float], model_file: str | None,
         taper: float, plot: Path | None, as_json: bool) -> None:
    """Cut the low-damage stretches out of TARGET, the same instants on every channel.

    Stretches of low rainflow pseudo-damage are cut, the least damaging first, as long as
    every channel keeps at least --keep-damage of its damage, measured on the edited signal
    itself (joins included); the cuts are joined by short cross-fades where the
    low-frequency content of both sides agrees. Units and sample rate stay those of
    TARGET. A target with no low-damage stretch is written unchanged, and the summary
    says so.
    """
    import drivefiles
    from rigdrive import preprocess
    from rigdrive.editing import EditSettings, check_output, edit_target, write_edited

    settings = EditSettings(
        keep_damage=keep_damage, window=window, blend=blend, min_cut=min_cut, lead=lead,
        low_damage=low_damage, slope=slope, band=(band[0], band[1]),
        channels=None if channels is None else tuple(
            name.strip() for name in channels.split(",") if name.strip()),
    )
    check_output(target, output, [channel_map, model_file])
    if plot is not None:
        from rigdrive.guards import check_output as check_file

        check_file(plot, [target, output, channel_map, model_file], what="--plot")
    rig_model = None
    if model_file is not None:
        from rig_models import load_model
        rig_model = load_model(model_file)

    history = drivefiles.read(target)
    if channel_map is not None:
        # Map entries by the file's name or its Group/Channel key, as every command takes them.
        inventory = drivefiles.inventory(target)
        in_history = preprocess.names_by_key(inventory, history)
        renames, unused = {}, []
        for source, name in preprocess.parse_channel_map(channel_map).items():
            key = preprocess.channel_key(inventory, source)
            if key in in_history:
                renames[in_history[key]] = name
            else:
                unused.append(source)
        if unused:
            click.echo(f"  warning: channel map entries not in {target}: {', '.join(unused)}",
                       err=True)
        history = history.renamed(renames)

    result = edit_target(history, settings, model=rig_model, taper=taper,
                         on_progress=lambda line: click.echo(f"  {line}", err=True))
    summary = write_edited(result, output, source=target)
    if plot is not None:
        _write_plot(summary, plot)
    if as_json:
        shown = {k: v for k, v in summary.items() if k not in ("envelope", "psd_curves")}
        click.echo(json.dumps(shown, indent=1))
        return
    _print_summary(summary, output, plot)


def _write_plot(summary: dict[str, Any], path: Path) -> None:
    from drivefiles import atomic_path
    from rigdrive.report import editing_figure

    with atomic_path(path) as temporary:
        editing_figure(summary).savefig(temporary, format="png")


def _print_summary(summary: dict[str, Any], output: Path, plot: Path | None) -> None:
    from rigdrive.cli._common import table
    from rigdrive.editing import summary_path

    click.echo(summary["note"])
    time = summary["time"]
    click.echo(f"time kept: {time['kept_s']:.6g} s of {time['original_s']:.6g} s "
               f"({100 * time['kept_fraction']:.1f} %), {len(summary['joins'])} joins")
    rows = []
    for name in summary["channels"]:
        change = summary["psd_change_db"][name]
        rows.append([name, f"{summary['damage_kept'][name]:.4f}",
                     f"{summary['rms_ratio'][name]:.4f}",
                     f"{change['min']:+.2f} / {change['median']:+.2f} / {change['max']:+.2f}"
                     if change else "-"])
    click.echo(table(["channel", "damage kept", "RMS ratio", "PSD change dB min/median/max"],
                     rows))
    if summary["joins"]:
        worst_step = max(j["step_ratio"] for j in summary["joins"])
        worst_second = max(j["second_difference_ratio"] for j in summary["joins"])
        click.echo(f"joins: largest change {worst_step:.2f} (first difference) and "
                   f"{worst_second:.2f} (second) of the target's own largest")
    limits = summary["limits"]
    if limits["checked"]:
        usage = limits["edited_usage"]
        click.echo(f"rig limits ({limits['model']}): within; peak use stroke "
                   f"{100 * usage['stroke']:.0f} %, velocity {100 * usage['velocity']:.0f} %, "
                   f"acceleration {100 * usage['acceleration']:.0f} %")
    else:
        click.echo(limits["note"])
    written = [str(output), str(output.parent / summary["intervals_csv"]),
               str(summary_path(output))] + ([str(plot)] if plot else [])
    click.echo("wrote " + ", ".join(written))
