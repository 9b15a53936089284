"""``rigdrive session start|step|run|status|export``.

Every argument is checked before the first file is written or the rig moves; every writing
command holds the session's lock from before it reads the session until it is done.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from rigdrive.backends import BACKENDS
from rigdrive.cli._common import (
    band_option,
    drive_output_option,
    map_option,
    rate_options,
    units_option,
    with_options,
)
from rigdrive.errors import InputError, UnitError

if TYPE_CHECKING:
    from rigdrive.rigs import RigBackend


@click.group()
def session() -> None:
    """Drive iteration sessions: a folder that keeps every drive and response."""


def _refuse_inputs_in_session(directory: Path, *inputs: str | Path | None) -> None:
    """An input that is (or would be) one of the session's own files would be overwritten."""
    from rigdrive.session import is_session_file

    for given in inputs:
        if given is not None and Path(given).exists() and is_session_file(directory, given):
            raise InputError(f"{given}: the session in {directory} would write over this input; "
                             "keep inputs outside the session's own files")


@session.command()
@click.argument("directory", type=click.Path(path_type=Path, file_okay=False))
@click.option("--model", "model_file", required=True, metavar="MODEL", help="Model file.")
@click.option("--target", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="Target accelerations (.csv, .rsp, .dac, .mf4, .mdf, .tdms, ...).")
@map_option
@units_option
@click.option("--method", type=click.Choice(["adaptive", "frf", "model"]), default="adaptive",
              show_default=True,
              help="Learning operator (rigdrive.learning): adaptive (rigdrive's; the first run "
                   "also measures the rig), frf (the classic method: an identification run "
                   "first), model (the paper's).")
@click.option("--gain", type=float, default=None, help="Gain (default: the method's).")
@click.option("--max-iter", type=click.IntRange(min=1), default=10, show_default=True,
              help="Rig runs at most.")
@click.option("--rms-tolerance", type=float, default=0.05, show_default=True)
@click.option("--damage-band", nargs=2, type=float, default=(0.8, 1.25), show_default=True)
@click.option("--slope", type=float, default=5.0, show_default=True, help="Basquin exponent.")
@band_option
@click.option("--taper", type=float, default=1.0, show_default=True, help="Fades in s.")
@click.option("--first-drive", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Start from this drive (e.g. from `rigdrive retarget`) instead of the "
                   "model's inverse: at the rig's rate, the target's length, inside the "
                   "rig's limits; played as it is, after the identification run where "
                   "the method makes one.")
@click.option("--json", "as_json", is_flag=True,
              help="Print one JSON object: the drive to play next (next_drive).")
def start(directory: Path, model_file: str, target: Path,
          channel_map: str | None, units: str | None, method: str,
          gain: float | None, max_iter: int, rms_tolerance: float,
          damage_band: tuple[float, float], slope: float, band: tuple[float, float],
          taper: float, first_drive: Path | None, as_json: bool) -> None:
    """Create a session and write the drive to play first: DIR/iter_000/drive.drv, or for
    the methods that measure the rig (adaptive, the default, and frf) the identification
    run's DIR/identify/drive.drv.

    A target from `rigdrive edit` brings its editing summary along (shown by `rigdrive
    report`).
    """
    from rig_models import load_model
    from rigdrive.cli._common import echo_report, load_target
    from rigdrive.editing import load_edit_summary
    from rigdrive.iteration import IterationSettings
    from rigdrive.preprocess import load_drive
    from rigdrive.session import Session

    _refuse_inputs_in_session(directory, target, model_file, channel_map, first_drive)
    editing = load_edit_summary(target)
    rig_model = load_model(model_file)
    settings = IterationSettings(method=method, gain=gain, max_iterations=max_iter,
                                 rms_tolerance=rms_tolerance,
                                 damage_band=(damage_band[0], damage_band[1]),
                                 basquin_slope=slope, band=(band[0], band[1]), taper=taper)
    history, report = load_target(target, rig_model, channel_map, units)
    given = None
    if first_drive is not None:
        try:
            given, drive_report = load_drive(first_drive, fs=rig_model.rig.sample_rate)
        except UnitError as exc:
            raise UnitError(f"{exc}; here --units and --map are the target's: give the first "
                            f"drive its units with `rigdrive convert {first_drive} DRIVE.drv "
                            f"--units drive_FL=UNIT,...` and start from DRIVE.drv") from exc
        echo_report(drive_report)
    created = Session.create(directory, rig_model, history, settings,
                             target_source=str(target), target_report=report.as_dict(),
                             model_file=rig_model.source, first_drive=given,
                             target_editing=editing)
    next_drive = directory / str(created.next_drive_name)
    identifying = created.state == "awaiting_identification"
    if as_json:
        click.echo(json.dumps({"next_drive": str(next_drive), "identification": identifying}))
        return
    identification = created.identification
    click.echo(identification["note"] if identifying and identification
               else created.current.note)
    what = "identification drive" if identifying else "first drive"
    click.echo(f"session {directory}: {what} {next_drive}")


@session.command()
@click.argument("directory", type=click.Path(path_type=Path, file_okay=False))
@click.option("--response", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="The rig's response to the current drive (any format rigdrive reads).")
@click.option("--iteration", type=click.IntRange(min=0), default=None,
              help="Iteration whose drive was played (checked against the current one).")
@map_option
@units_option
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
def step(directory: Path, response: Path, iteration: int | None, channel_map: str | None,
         units: str | None, as_json: bool) -> None:
    """Record RESPONSE for the current drive and write the next drive (unless done)."""
    from rigdrive.cli._common import load_target, metrics_table
    from rigdrive.session import Session

    with Session.open_for_writing(directory) as opened:
        history, _ = load_target(response, opened.model, channel_map, units)
        result, next_drive = opened.step(history, iteration, source=str(response))
        if result.iteration < 0:  # the identification run
            if as_json:
                click.echo(json.dumps(opened.status()[0]))
            else:
                click.echo(result.verdict)
                click.echo(f"next drive: {directory / str(next_drive)}")
            return
        entry = opened.entries[result.iteration]
    if as_json:
        click.echo(json.dumps(entry.step_json(directory, next_drive)))
        return
    click.echo(metrics_table([entry], list(entry.metrics or {})))
    click.echo(result.verdict)
    if next_drive:
        click.echo(f"next drive: {directory / next_drive}")


@session.command()
@click.argument("directory", type=click.Path(path_type=Path, file_okay=False))
@click.option("--rig", "rig_kind", type=click.Choice(list(BACKENDS)), default="sim",
              show_default=True,
              help="Rig backend: " + "; ".join(f"{name}: {what}" for name, (_, _, what)
                                                in BACKENDS.items()) + ".")
@click.option("--sim-model", metavar="MODEL", default=None,
              help="Model file the simulated rig runs (default: the session's model).")
@click.option("--seed", type=click.IntRange(min=0), default=None,
              help="Seed of the simulated rig's noise.")
@click.option("--max-iter", type=click.IntRange(min=1), default=None,
              help="Change the iteration limit.")
@click.option("--interface", default=None,
              help="python-can interface (--rig can); omitted: python-can's configuration.")
@click.option("--channel", default=None,
              help="python-can channel (--rig can); omitted: python-can's configuration.")
@click.option("--bitrate", type=click.IntRange(min=1), default=None,
              help="CAN bitrate (--rig can).")
@click.option("--view", is_flag=True, help="Show the session live in a window.")
def run(directory: Path, rig_kind: str, sim_model: str | None, seed: int | None,
        max_iter: int | None, interface: str | None, channel: str | None, bitrate: int | None,
        view: bool) -> None:
    """Run the whole loop against a rig, with progress and the per-iteration table."""
    from tqdm import tqdm

    from rig_models import CONTROL_CHANNELS
    from rigdrive.cli._common import metrics_table
    from rigdrive.errors import SessionError
    from rigdrive.session import Session

    with Session.open_for_writing(directory) as opened:
        # Everything is checked before the manifest changes or the rig moves.
        if opened.state not in ("awaiting_response", "awaiting_identification"):
            raise SessionError(f"{directory}: the session has {opened.state}: "
                               f"{opened.verdict}")
        if max_iter is not None and max_iter <= opened.runs_made:
            raise InputError(f"--max-iter {max_iter}: runs made so far: "
                             f"{opened.runs_made}; the limit must exceed that")
        rig = _make_rig(opened, rig_kind, sim_model, seed, interface, channel, bitrate)
        if max_iter is not None:
            opened.set_max_iterations(max_iter)
        channels = [c for c in opened.target().names if c in CONTROL_CHANNELS]
        total = opened.settings.max_iterations
        with rig, tqdm(total=total, initial=opened.runs_made, desc="iterations",
                       unit="run", leave=False) as bar:
            def on_step(entry: Any, result: Any) -> None:
                bar.update(1)
                bar.write(f"iteration {entry.iteration}: max RMS error "
                          f"{max(entry.metrics[c]['rms_error'] for c in channels):.2%}")

            if view:
                from rigdrive.gui import run_with_viewer
                result = run_with_viewer(opened, rig, on_step)
            else:
                result = opened.run(rig, on_step)
        click.echo(metrics_table(opened.entries, channels))
    click.echo(result.verdict)


def _make_rig(opened: Any, rig_kind: str, sim_model: str | None, seed: int | None,
              interface: str | None, channel: str | None, bitrate: int | None) -> RigBackend:
    from rig_models import load_model
    from rigdrive.backends import backend_class

    model = load_model(sim_model) if sim_model else opened.model
    if model.rig.sample_rate != opened.model.rig.sample_rate:
        raise InputError(f"--sim-model {sim_model}: its rig runs at {model.rig.sample_rate:g} "
                         f"Hz, the session's drives at {opened.model.rig.sample_rate:g} Hz")
    # The backends take different settings; the table says where each class lives.
    rig_class: Any = backend_class(rig_kind)
    if rig_kind == "can":
        rig: RigBackend = rig_class(model, interface=interface, channel=channel,
                                    bitrate=bitrate, seed=seed)
        return rig
    if interface is not None or channel is not None or bitrate is not None:
        raise InputError("--interface, --channel and --bitrate apply to --rig can only")
    simulated: RigBackend = rig_class(model, seed=seed)
    return simulated


@session.command()
@click.argument("directory", type=click.Path(path_type=Path, file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list instead of a table.")
def status(directory: Path, as_json: bool) -> None:
    """Where a session stands, per iteration and channel."""
    from rig_models import CONTROL_CHANNELS
    from rigdrive.cli._common import metrics_table
    from rigdrive.session import Session

    opened = Session.open(directory)
    if as_json:
        click.echo(json.dumps(opened.status()))
        return
    channels = [c for c in opened.target().names if c in CONTROL_CHANNELS]
    click.echo(metrics_table(opened.entries, channels))
    state = opened.state.replace("_", " ")
    click.echo(f"state: {state}" + (f": {opened.verdict}" if opened.verdict else
                                    f" (drive {directory / str(opened.next_drive_name)})"))
    if opened.best_iteration is not None:
        click.echo(f"best: iteration {opened.best_iteration}")
    kept = opened.kept_response
    if kept is not None:
        click.echo(f"a response measured but not stepped: {kept} (the next `session run` "
                   f"steps it; or `session step {directory} --response {kept}`)")


@session.command()
@click.argument("directory", type=click.Path(path_type=Path, file_okay=False))
@drive_output_option
@with_options(*rate_options)
def export(directory: Path, output: Path, rate: float | None, allow_any_rate: bool,
           drive_unit: str) -> None:
    """Write the session's best drive, checked again against the session's rig limits as
    written (resampled, quantised, in its unit)."""
    from rigdrive.preprocess import check_output_files
    from rigdrive.session import Session

    check_output_files(output, what="the export")
    opened = Session.open(directory)
    paths, iteration = opened.export(output, rate=rate, allow_any_rate=allow_any_rate,
                                     unit=drive_unit)
    click.echo(f"wrote {', '.join(map(str, paths))}: the drive of iteration {iteration}")
