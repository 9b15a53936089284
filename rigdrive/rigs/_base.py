"""The one interface every rig backend implements: play a drive, return the response."""

from __future__ import annotations

import abc
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from drivefiles import TimeHistory


class RigBackend(abc.ABC):
    """A rig that plays a drive and returns the measured response.

    Attributes
    ----------
    name
        Short name of the backend (``"sim"``, ``"can"``, ``"external"``), recorded in the
        response's ``meta["rig"]`` and in session manifests.
    """

    name: str

    @abc.abstractmethod
    def play(self, drive: TimeHistory) -> TimeHistory:
        """Play ``drive`` on the rig and return the measured response.

        Parameters
        ----------
        drive
            Actuator displacement commands, channels ``drive_FL`` ... ``drive_RR`` in m.

        Returns
        -------
        TimeHistory
            The response recorded while the drive played, on the drive's time base.
        """
