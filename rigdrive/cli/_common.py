"""Pieces the subcommands share: options, loading with reports, tables."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

band_option = click.option(
    "--band", nargs=2, type=float, default=(0.5, 50.0), show_default=True,
    metavar="LOW HIGH", help="Control band in Hz.")
map_option = click.option(
    "--map", "channel_map", metavar="MAP",
    help="Channel map: 'FILE=rigdrive,...' or a TOML file with a [channels] table.")


def load_target(path: Path, model: Any, channel_map: str | None) -> Any:
    """Read a TARGET or RESPONSE file for ``model``'s rig, printing what was done to it."""
    from rigdrive.inverse import CONTROL_CHANNELS
    from rigdrive.preprocess import load_field_data

    history, report = load_field_data(path, fs=model.rig.sample_rate, channel_map=channel_map,
                                      required=CONTROL_CHANNELS)
    for note in report.notes:
        click.echo(f"  {note}", err=True)
    for warning in report.warnings:
        click.echo(f"  warning: {warning}", err=True)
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
