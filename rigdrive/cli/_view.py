"""``rigdrive view`` and ``rigdrive report``: look at a session, or write its report."""

from __future__ import annotations

from pathlib import Path

import click


@click.command()
@click.argument("directory", type=click.Path(path_type=Path, file_okay=False))
@click.option("--screenshot", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Render the window to this PNG (offscreen, no display needed) and exit.")
@click.option("--size", nargs=2, type=click.IntRange(100, 10000), default=(1600, 1000),
              show_default=True, metavar="WIDTH HEIGHT", help="Window size in pixels.")
def view(directory: Path, screenshot: Path | None, size: tuple[int, int]) -> None:
    """Open the viewer on the session in DIRECTORY (a damaged session is an error, exit 2)."""
    import os

    from rigdrive.guards import check_output
    from rigdrive.session import Session

    if screenshot is not None:
        check_output(screenshot, what="the screenshot")
    opened = Session.open(directory)
    if screenshot is not None:
        # Rendering to a file needs no display; an explicit platform choice is kept.
        os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from rigdrive.gui import open_viewer

    written = open_viewer(opened, screenshot=screenshot, size=(size[0], size[1]))
    if written is not None:
        click.echo(f"wrote {written}")


@click.command()
@click.argument("directory", type=click.Path(path_type=Path, file_okay=False))
@click.option("-o", "--output", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="The HTML file to write (self-contained: images embedded).")
def report(directory: Path, output: Path) -> None:
    """Write a self-contained HTML report of the session in DIRECTORY."""
    from rigdrive.guards import check_output
    from rigdrive.report import write_report
    from rigdrive.session import Session

    check_output(output, what="the report")
    written = write_report(Session.open(directory), output)
    click.echo(f"wrote {written}")
