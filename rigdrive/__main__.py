"""``python -m rigdrive``."""

from rigdrive.cli import main

main()
