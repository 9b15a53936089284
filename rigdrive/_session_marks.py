"""What marks a folder as a session: its manifest's name and the format it declares.

Apart from :mod:`rigdrive.session`, which loads the loop, its operators and their libraries:
a guard that only asks whether a path lies in a session (``rigdrive invert -o``) must not
pay for those imports (0.3 s a process).
"""

MANIFEST = "manifest.json"
FORMAT = "rigdrive-session"
