"""rigdrive: drive files for four-poster test rigs from field accelerations.

The package namespace stays light; import the submodules you need
(``rigdrive.inverse``, ``rigdrive.iteration``, ``rigdrive.rigs``, ...).
"""

__version__ = "0.1.0"
