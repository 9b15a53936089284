"""The ``rigdrive`` command line.

Subcommands live in their own modules and are imported only when run, so that
``rigdrive --help`` answers instantly.
"""

from __future__ import annotations

import atexit
import importlib
import logging
import os
import sys
import threading
from typing import Any

import click

from rigdrive.errors import USER_ERRORS, describe_error

# name -> (module, attribute, one-line help); imported only when the command runs.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "model": ("rigdrive.cli._model", "model", "Inspect model files."),
    "invert": ("rigdrive.cli._invert", "invert", "Invert target accelerations into a drive."),
    "edit": ("rigdrive.cli._edit", "edit", "Cut low-damage stretches out of a target."),
    "session": ("rigdrive.cli._session", "session", "Drive iteration sessions."),
    "demo": ("rigdrive.cli._demo", "demo", "Run the embedded merry-go-round demo end to end."),
    "info": ("rigdrive.cli._files", "info", "Show a file's header and channel statistics."),
    "convert": ("rigdrive.cli._files", "convert", "Convert a time history between formats."),
    "stream": ("rigdrive.cli._can", "stream", "Stream a drive to a rig over CAN."),
    "simrig": ("rigdrive.cli._can", "simrig", "Run the simulated rig as a CAN node."),
    "view": ("rigdrive.cli._view", "view", "Open the viewer on a session."),
    "profile": ("rigdrive.cli._profile", "profile", "Identify the road under a tractor."),
    "retarget": ("rigdrive.cli._profile", "retarget", "Make a drive for another tractor."),
    "report": ("rigdrive.cli._view", "report", "Write a self-contained HTML report of a session."),
}


class LazyGroup(click.Group):
    """A click group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS:
            return None
        module_name, attribute, _ = COMMANDS[cmd_name]
        command: click.Command = getattr(importlib.import_module(module_name), attribute)
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, COMMANDS[name][2]) for name in self.list_commands(ctx)]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


@click.group(cls=LazyGroup)
@click.version_option(package_name="rigdrive")
@click.option("-v", "--verbose", count=True, help="More log output (-v info, -vv debug).")
def cli(verbose: int) -> None:
    """rigdrive: field accelerations in, four-poster drive files out."""
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


def main(argv: list[str] | None = None) -> Any:
    """Run the CLI; bad input prints one line on stderr and exits with code 2.

    Parameters
    ----------
    argv
        The arguments after ``rigdrive``; None: ``sys.argv[1:]``.
    """
    try:
        return cli.main(args=argv, prog_name="rigdrive", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("Aborted.", err=True)
        sys.exit(130)
    except click.UsageError as exc:
        # One line like every other error (click's own form is usage, hint, blank, error).
        where = exc.ctx.command_path if exc.ctx is not None else "rigdrive"
        message = exc.format_message().rstrip(".")
        click.echo(f"rigdrive: error: {where}: {message} (see '{where} --help')",
                   err=True)
        sys.exit(2)
    except click.ClickException as exc:
        click.echo(f"rigdrive: error: {exc.format_message()}", err=True)
        sys.exit(2)
    except USER_ERRORS as exc:
        click.echo(f"rigdrive: error: {describe_error(exc)}", err=True)
        sys.exit(2)
    except MemoryError as exc:
        # Input that asks for more memory than there is (validation should have refused it).
        click.echo(f"rigdrive: error: not enough memory ({exc})", err=True)
        sys.exit(2)


def run() -> None:
    """The ``rigdrive`` program: :func:`main`, then an exit that skips the interpreter's
    teardown.

    Tearing down the interpreter (freeing some 1200 modules, scipy's and numba's compiled
    code among them) took 0.3-0.45 s after ``rigdrive invert``, and nothing in it is needed
    once a command has ended: files are closed and renamed by then. The exit handlers still
    run and the output is flushed; where a thread that is not a daemon still runs, or the
    command ends in an unexpected error (a traceback), the exit is the interpreter's own.
    """
    try:
        code: str | int | None = main()  # what a console script hands to sys.exit
    except SystemExit as exc:
        code = exc.code
    if any(not thread.daemon for thread in threading.enumerate()
           if thread is not threading.main_thread()):
        sys.exit(code)
    if code is None:
        code = 0
    elif not isinstance(code, int):  # as sys.exit does with a message
        print(code, file=sys.stderr)
        code = 1
    atexit._run_exitfuncs()
    try:
        for stream in (sys.stdout, sys.stderr):
            if stream is not None:  # None where the program was started without it
                stream.flush()
    except (OSError, ValueError):  # a closed pipe: the interpreter's own exit code for it
        code = 120
    os._exit(code)
