"""``python -m rigdrive``."""

from rigdrive.cli import run

run()
