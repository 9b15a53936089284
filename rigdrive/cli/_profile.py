"""``rigdrive profile SOURCE --model M --speed KMH -o road.csv`` and
``rigdrive retarget ROAD --model OTHER --speed KMH -o drive.drv``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from rigdrive.cli._common import (
    RPC3_SUFFIXES,
    band_option,
    drive_output_option,
    echo_written_drive,
    map_option,
    rate_options,
    units_option,
    with_options,
)

#: Virtual iterations when ``--max-iter`` is not given: a target's open-loop road is iterated
#: (Fuchs et al. 2025, Fig. 8); a session's pans are measured, and only evaluated.
DEFAULT_TARGET_ITERATIONS = 5

speed_option = click.option("--speed", type=float, required=True, metavar="KMH",
                            help="Forward speed in km/h.")
taper_option = click.option("--taper", type=float, default=1.0, show_default=True,
                            help="Fades in s.")


@click.command()
@click.argument("source", type=click.Path(path_type=Path))
@click.option("--model", "model_file", required=True, metavar="MODEL",
              help="Model file of the measured tractor (with wheel radii).")
@speed_option
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help=f"Road file: .csv, or RPC III ({RPC3_SUFFIXES}); a sidecar .json beside.")
@map_option
@units_option
@band_option
@taper_option
@click.option("--max-iter", type=int, default=None,
              help=f"Field simulations of the virtual iteration at most (default "
                   f"{DEFAULT_TARGET_ITERATIONS} from a target, 1 = evaluate only from a "
                   "session).")
@click.option("--rms-tolerance", type=float, default=0.05, show_default=True,
              help="Stop the virtual iteration below this max RMS error.")
@click.option("--max-gradient", type=float, default=None,
              help="Peak elimination: steepest road slope kept (default 1.0, 45 degrees).")
@click.option("--step", type=float, default=None,
              help="Road grid step in m (default: the distance per sample, rounded down).")
@click.option("--longitudinal-stiffness", type=float, default=None, metavar="N_PER_M",
              help="Longitudinal tyre stiffness: with force_x_FL..RR channels in the target, "
                   "the contact points are corrected by F/k (eqs. 2.21-2.22).")
def profile(source: Path, model_file: str, speed: float, output: Path,
            channel_map: str | None, units: str | None, band: tuple[float, float], taper: float,
            max_iter: int | None, rms_tolerance: float, max_gradient: float | None,
            step: float | None, longitudinal_stiffness: float | None) -> None:
    """Identify the road under a tractor: SOURCE is a target file (open loop, then the
    virtual iteration) or a session folder (its best run's pans).

    Reports how closely the model, rolling over the road, reproduces the source's
    accelerations; the road itself is not unique (Fuchs et al. 2025, Fig. 14).
    """
    from rig_models import CONTROL_CHANNELS, load_model
    from rigdrive.fieldpath import (
        DEFAULT_MAX_GRADIENT,
        ProfileSettings,
        check_road_output,
        profile_from_session,
        profile_from_target,
        write_road,
    )

    rig_model = load_model(model_file)
    check_road_output(output, [source, channel_map, units, model_file])
    from_session = source.is_dir()
    settings = ProfileSettings(
        band=(band[0], band[1]), taper=taper,
        max_gradient=DEFAULT_MAX_GRADIENT if max_gradient is None else max_gradient,
        step=step, rms_tolerance=rms_tolerance,
        max_iterations=max_iter or (1 if from_session else DEFAULT_TARGET_ITERATIONS),
    )
    metres_per_second = speed / 3.6

    def on_step(record: Any, result: Any) -> None:
        click.echo(f"virtual iteration {record.iteration}: max RMS error "
                   f"{record.max_rms_error:.2%}")

    if from_session:
        if longitudinal_stiffness is not None or channel_map or units:
            raise click.UsageError("--longitudinal-stiffness, --map and --units are for a "
                                   f"target file; {source} is a session folder")
        result = profile_from_session(source, rig_model, metres_per_second, settings, on_step)
    else:
        from rigdrive.cli._common import load_target

        target, _ = load_target(source, rig_model, channel_map, units)
        longitudinal = (None if longitudinal_stiffness is None
                        else _longitudinal(target, longitudinal_stiffness))
        result = profile_from_target(target, rig_model, metres_per_second, settings,
                                     source=str(source), longitudinal=longitudinal,
                                     on_step=on_step)
    for note in result.notes:
        click.echo(f"  {note}")
    road_file, sidecar = write_road(result.road, output)
    ratios = [m.damage_ratio for c, m in result.metrics.items() if c in CONTROL_CHANNELS]
    click.echo(result.verdict)
    click.echo(f"the model rolling over the road reproduces the source's accelerations within "
               f"{result.max_rms_error:.2%} RMS (max channel), damage ratios "
               f"{min(ratios):.3f}-{max(ratios):.3f}; judge the road by that, not by its "
               "geometry (it is not unique)")
    click.echo(f"wrote {road_file} and {sidecar}: tracks {', '.join(result.road.tracks)}, "
               f"x {result.road.start:.2f}..{result.road.end:.2f} m in steps of "
               f"{1e3 * result.road.step:g} mm")


def _longitudinal(target: Any, stiffness: float) -> Any:
    from rig_models import FORCE_UNIT, LONGITUDINAL_FORCE_CHANNELS, WHEELS
    from rigdrive.errors import InputError
    from rigdrive.fieldpath import LongitudinalForces

    names = LONGITUDINAL_FORCE_CHANNELS
    missing = [n for n in names if n not in target.names]
    if missing:
        raise InputError(f"--longitudinal-stiffness needs the channels {', '.join(names)} (N) "
                         f"in the target; missing {', '.join(missing)} (map them with --map)")
    wrong = [n for n in names if target.unit(n) != FORCE_UNIT]
    if wrong:
        raise InputError(f"channels {', '.join(wrong)} must be forces in N, got "
                         f"{', '.join(target.unit(n) or 'no unit' for n in wrong)}")
    return LongitudinalForces(target.select(names).values, dict.fromkeys(WHEELS, stiffness))


@click.command()
@click.argument("road", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--model", "model_file", required=True, metavar="OTHER",
              help="Model file of the tractor to drive (with wheel radii).")
@speed_option
@drive_output_option
@click.option("--target-out", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Also write the tractor's predicted field accelerations (a session target).")
@click.option("--rig-runs", type=click.IntRange(0, 20), default=0, show_default=True,
              help="Virtual runs on the model's simulated rig that correct the drive for the "
                   "rig's lateral bars (towards the predicted field accelerations).")
@band_option
@taper_option
@with_options(*rate_options)
def retarget(road: Path, model_file: str, speed: float, output: Path, target_out: Path | None,
             rig_runs: int, band: tuple[float, float], taper: float, rate: float | None,
             allow_any_rate: bool, drive_unit: str) -> None:
    """Make the rig drive for another tractor from an identified ROAD.

    Each wheel rolls on its track with a disc of its own radius, the rear ones a wheelbase
    of their own behind; the pans follow those paths through the rig's actuator inverse.
    Nothing is written unless the drive, as written (resampled, quantised), stays inside
    the rig's limits.
    """
    import drivefiles
    from rig_models import load_model
    from rigdrive.errors import InputError
    from rigdrive.fieldpath import read_road, sidecar_path
    from rigdrive.guards import check_output
    from rigdrive.inverse import InversionSettings
    from rigdrive.preprocess import check_output_files, write_drive
    from rigdrive.retarget import retarget as make_drive

    inputs: list[str | Path | None] = [road, sidecar_path(road), model_file]
    drive_files = check_output_files(output, inputs=inputs)
    if target_out is not None:
        check_output(target_out, inputs, what="--target-out", extensions=drivefiles.WRITERS)
        if target_out.resolve() in [p.resolve() for p in drive_files]:
            raise InputError(f"{target_out}: --target-out and -o name the same file")
    rig_model = load_model(model_file)

    def on_step(record: Any, result: Any) -> None:
        click.echo(f"virtual rig run {record.iteration}: max RMS error against the predicted "
                   f"field run {record.max_rms_error:.2%}")

    result = make_drive(read_road(road), rig_model, speed / 3.6,
                        InversionSettings((band[0], band[1]), taper), rig_runs=rig_runs,
                        on_step=on_step)
    for note in result.notes:
        click.echo(f"  {note}")
    paths, drive = write_drive(result.inversion.require_within_limits(), output,
                               model=rig_model, rate=rate, allow_any_rate=allow_any_rate,
                               unit=drive_unit, inputs=inputs)
    echo_written_drive(paths, drive, rig_model.rig.stroke)
    if target_out is not None:
        drivefiles.write(result.predicted, target_out)
        click.echo(f"wrote {target_out}: the predicted field accelerations "
                   f"({', '.join(result.predicted.names)})")
