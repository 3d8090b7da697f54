"""The device's mode, which every part reads and only the device's mode commands change:
initialised (after ``INIT``) and tracking (between ``TSTART`` and ``TSTOP``)."""

from __future__ import annotations

from dataclasses import dataclass

from mocaplab.shared.errors import Refused

from .codes import Code


@dataclass
class Mode:
    initialized: bool = False
    tracking: bool = False

    def setup_only(self) -> None:
        """A setup command (ports, the frame rate) is refused while tracking."""
        if self.tracking:
            raise Refused(Code.INVALID_MODE)

    def tracking_only(self) -> None:
        if not self.tracking:
            raise Refused(Code.INVALID_MODE)
