"""``rigdrive model info MODEL``."""

from __future__ import annotations

import click


@click.group()
def model() -> None:
    """Inspect model files (rig_models/*.toml, or a shipped model's name)."""


@model.command()
@click.argument("model_file", metavar="MODEL")
def info(model_file: str) -> None:
    """Static wheel loads, natural frequencies and damping ratios, and the rig's limits."""
    from rig_models import load_model, rig_modes, static_wheel_loads
    from rigdrive.cli._common import table

    rig_model = load_model(model_file)
    click.echo(f"{rig_model.name}  ({rig_model.source})")
    click.echo(f"total mass {rig_model.total_mass:.0f} kg\n")
    loads = static_wheel_loads(rig_model)
    total = sum(loads.values())
    click.echo(table(["wheel", "static load kN", "share %"],
                     [[w, f"{f / 1e3:.2f}", f"{100 * f / total:.1f}"] for w, f in loads.items()]))
    click.echo("\nmodes on the rig (tyres on held pans, bars fitted):")
    click.echo(table(["mode", "frequency Hz", "damping %"],
                     [[m.name, f"{m.frequency:.2f}", f"{100 * m.damping_ratio:.1f}"]
                      for m in rig_modes(rig_model)]))
    rig = rig_model.rig
    click.echo(f"\nrig: {rig.sample_rate:g} Hz, stroke +-{1e3 * rig.stroke:g} mm, "
               f"max velocity {rig.max_velocity:g} m/s, max acceleration "
               f"{rig.max_acceleration:g} m/s^2")
    if rig.actuator is not None:
        a = rig.actuator
        click.echo(f"actuators: {a.natural_frequency:g} Hz, damping {a.damping_ratio:g}, "
                   f"delay {1e3 * a.delay:g} ms")
    bars = ", ".join(f"{b.wheel} ({b.stiffness:.3g} N/m)" for b in rig.lateral_bars) or "none"
    click.echo(f"lateral bars: {bars}")
