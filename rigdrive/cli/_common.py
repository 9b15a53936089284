"""Pieces the subcommands share: options, loading with reports, tables."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import click

from drivefiles import RPC3_EXTENSIONS

F = TypeVar("F", bound=Callable[..., Any])

#: RPC III suffixes as the reader and writer know them, for help texts and messages.
RPC3_SUFFIXES = " ".join(RPC3_EXTENSIONS)
drive_output_option = click.option(
    "-o", "--output", type=click.Path(path_type=Path), required=True,
    help=f"Drive file to write: RPC III ({RPC3_SUFFIXES}, full scale = stroke), .csv, or DAC, "
         "one file per channel (DIR/ or drive_{channel}.dac).")

band_option = click.option(
    "--band", nargs=2, type=float, default=(0.5, 50.0), show_default=True,
    metavar="LOW HIGH", help="Control band in Hz.")
map_option = click.option(
    "--map", "channel_map", metavar="MAP",
    help="Channel map, which also selects the channels read: 'FILE=rigdrive,...' "
         "('Group/Channel' where a name is in several groups) or a TOML file with a "
         "[channels] (and optionally [units]) table.")
units_option = click.option(
    "--units", metavar="NAME=UNIT,...",
    help="Declare units the file does not give (or gives as unknown), by the file's channel "
         "name, its Group/Channel key or rigdrive's name: 'LF=g,RF=g', or a TOML file with a "
         "[units] table (these win over a map file's [units]).")
rate_options = (
    click.option("--rate", type=float, default=None, metavar="HZ",
                 help="Resample the drive to this rate (polyphase) before writing."),
    click.option("--allow-any-rate", is_flag=True,
                 help="Write RPC III at rates an MTS controller does not play."),
    click.option("--drive-unit", type=click.Choice(["m", "mm"]), default="m",
                 show_default=True, help="Unit the drive is written in."),
)
csv_options = (
    click.option("--csv-sep", "csv_sep", default=None, metavar="SEP",
                 help="CSV field separator (',', ';', 'tab'); default: sniffed."),
    click.option("--decimal", default=None, type=click.Choice([".", ","]),
                 help="CSV decimal mark; default: sniffed."),
)


def with_options(*options: Callable[[F], F]) -> Callable[[F], F]:
    """Apply several click options as one decorator."""
    def apply(function: F) -> F:
        for option in reversed(options):
            function = option(function)
        return function
    return apply


def csv_read_options(csv_sep: str | None, decimal: str | None) -> dict[str, str | None]:
    """``drivefiles.read`` keywords from ``--csv-sep`` and ``--decimal``."""
    separator = "\t" if csv_sep in ("tab", "\\t") else csv_sep
    return {"delimiter": separator, "decimal": decimal}


def echo_written_drive(paths: Sequence[Path], drive: Any, stroke: float) -> None:
    """Print the files a drive went to, its length and its peak against the stroke.

    The peak is the larger of the maximum and minus the minimum: ``abs(values).max()`` made
    an array as large as the drive for it (0.14 s for an hour of four drives).
    """
    values = drive.values
    peak = max(float(values.max()), -float(values.min()))
    click.echo(f"wrote {', '.join(map(str, paths))}: {drive.n_channels} drives, "
               f"{drive.duration:g} s at {drive.fs:g} Hz, peak {1e3 * peak:.2f} mm of "
               f"+-{1e3 * stroke:g} mm")


def echo_report(report: Any) -> None:
    """Print a DataReport's notes and warnings, indented, on stderr."""
    for note in report.notes:
        click.echo(f"  {note}", err=True)
    for warning in report.warnings:
        click.echo(f"  warning: {warning}", err=True)


def load_target(path: Path, model: Any, channel_map: str | None, units: str | None = None,
                only: Sequence[str] | None = None, **read_options: str | None) -> Any:
    """Read a TARGET or RESPONSE file for ``model``'s rig (only the channels ``only``, where
    given), printing what was done to it."""
    from rig_models import CONTROL_CHANNELS
    from rigdrive.preprocess import load_field_data

    history, report = load_field_data(path, fs=model.rig.sample_rate, channel_map=channel_map,
                                      units=units, required=CONTROL_CHANNELS, only=only,
                                      **read_options)
    echo_report(report)
    return history, report


def table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A plain text table, columns right-aligned but the first."""
    cells = [[str(h) for h in header]] + [[_cell(v) for v in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = []
    for n, row in enumerate(cells):
        parts = [row[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(row[1:], widths[1:],
                                                                        strict=True)]
        lines.append("  ".join(parts))
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def metrics_table(entries: Sequence[Any], channels: Sequence[str]) -> str:
    """Iteration by iteration: RMS error (%) and damage ratio of each channel."""
    header = ["iter"] + [f"{c} rms%" for c in channels] + [f"{c} D" for c in channels]
    rows = []
    for entry in entries:
        if not entry.metrics:
            continue
        rows.append([entry.iteration]
                    + [f"{100 * entry.metrics[c]['rms_error']:.2f}" for c in channels]
                    + [f"{entry.metrics[c]['damage_ratio']:.3f}" for c in channels])
    return table(header, rows)
