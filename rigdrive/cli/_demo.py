"""``rigdrive demo``: the embedded default, end to end."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click


@click.command()
@click.option("--out", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="Output folder (default: drivefiles/demo/ in the source tree).")
@click.option("--duration", type=float, default=60.0, show_default=True,
              help="Length of the merry-go-round target in s.")
@click.option("--compare/--no-compare", default=True, show_default=True,
              help="Also run the classic FRF method and the paper's loop on the same rig.")
@click.option("--max-iter", type=click.IntRange(1, 100), default=10, show_default=True)
def demo(out: Path | None, duration: float, compare: bool, max_iter: int) -> None:
    """Make a merry-go-round target on a rig the model gets 10-20 % wrong, invert it with the
    shipped model and iterate on that rig until it reproduces the target."""
    from tqdm import tqdm

    from rig_models import CONTROL_CHANNELS
    from rigdrive.cli._common import metrics_table, table
    from rigdrive.demo import DEFAULT_OUT, RIG_ERRORS, run_demo
    from rigdrive.guards import minimum_target_seconds
    from rigdrive.iteration import IterationSettings

    # Checked here: the demo empties its folder before it makes the target.
    defaults = IterationSettings()
    shortest = minimum_target_seconds(defaults.band, defaults.taper)
    if not shortest <= duration <= 3600:
        raise click.BadParameter(f"{duration:g} s: the demo's target lasts {shortest:g} s to "
                                 "1 h", param_hint="'--duration'")
    target_dir = out or DEFAULT_OUT
    bars: list[Any] = []  # made at the first rig run: a refused --out prints nothing

    def on_step(method: str, iteration: int, error: float) -> None:
        if not bars:
            click.echo("rig the demo iterates on: the shipped model with "
                       + ", ".join(f"{k.replace('_', ' ')} x{v:g}"
                                   for k, v in RIG_ERRORS.items()))
            bars.append(tqdm(desc="rig runs", unit="run", leave=False))
        bars[0].update(1)
        bars[0].write(f"{method:>12}  iteration {iteration}: max RMS error {error:.2%}")

    try:
        result = run_demo(target_dir, duration=duration, compare=compare,
                          max_iterations=max_iter, on_step=on_step)
    finally:
        for bar in bars:
            bar.close()
    session = result.session
    channels = [c for c in session.target().names if c in CONTROL_CHANNELS]
    click.echo("\nlift-off in the target: "
               + ", ".join(f"{w} {100 * f:.1f} %" for w, f in result.lift_off.items()))
    click.echo("\nrigdrive, per iteration (RMS error % and damage ratio per control channel):")
    click.echo(metrics_table(session.entries, channels))
    click.echo(session.verdict or "")
    if len(result.history) > 1:
        names = {"rigdrive": "rigdrive", "frf": "classic FRF", "model": "paper's loop"}
        longest = max(len(h) for h in result.history.values())

        def cell(history: list[float | None], run: int) -> str:
            if run >= len(history):
                return ""
            error = history[run]
            return "identification" if error is None else f"{100 * error:.2f}"

        rows = [[k + 1] + [cell(h, k) for h in result.history.values()]
                for k in range(longest)]
        click.echo("\nmax control-channel RMS error % per rig run, same rig and seed:")
        click.echo(table(["run"] + [names[m] for m in result.history], rows))
        for method in result.history:
            reached = [result.first_below(method, level) for level in (0.05, 0.02)]
            said = [f"at rig run {k}" if k is not None else
                    f"not in {len(result.history[method])} runs" for k in reached]
            click.echo(f"{names[method]:>12}: <= 5 % {said[0]}, <= 2 % {said[1]}")
    click.echo(f"\nwrote {session.path} and")
    for file in result.files:
        click.echo(f"  {file}")
