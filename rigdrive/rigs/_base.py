"""The one interface every rig backend implements: play a drive, return the response."""

from __future__ import annotations

import abc
from types import TracebackType
from typing import TYPE_CHECKING, Self

from rigdrive.errors import RigError

if TYPE_CHECKING:
    from drivefiles import TimeHistory


class RigBackend(abc.ABC):
    """A rig that plays a drive and returns the measured response.

    The life cycle is python-can's ``BusABC``'s: a backend is usable from construction until
    :meth:`close`, and as a context manager closes itself on leaving the block::

        with SimulatedRig(model) as rig:
            response = rig.play(drive)

    The backends by name are in :data:`rigdrive.backends.BACKENDS`.

    Attributes
    ----------
    name
        Short name of the backend (``"sim"``, ``"can"``: its key in
        :data:`~rigdrive.backends.BACKENDS`), recorded in the response's ``meta["rig"]`` and
        in session manifests.
    """

    name: str
    _closed: bool = False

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

        Raises
        ------
        RigError
            If the rig is closed (:meth:`require_open`) or fails while it plays.
        """

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called: a closed rig plays no more."""
        return self._closed

    def close(self) -> None:
        """Release what the backend holds (a bus, a connection); calling it again does nothing.

        Backends that hold something override this and call ``super().close()``.
        """
        self._closed = True

    def require_open(self) -> None:
        """Raise unless the rig can still play (what :meth:`play` calls first).

        Raises
        ------
        RigError
            If the rig is closed.
        """
        if self._closed:
            raise RigError(f"the {self.name} rig is closed: make a new one to play a drive")

    def __enter__(self) -> Self:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()
