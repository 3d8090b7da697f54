"""The exception tree shared by every layer of mocaplab.

``processing`` is the lowest layer, so the base class lives here; ``acquisition`` adds its transport,
protocol, device and bus errors under the same base. Bad argument values raise plain ``ValueError``.
"""

from __future__ import annotations


class MocapError(Exception):
    """Base of every error mocaplab raises on purpose."""


class ConfigError(MocapError):
    """A lab configuration file (or a command-line setting) is wrong; the message names the key."""


class WorkbookError(MocapError):
    """A workbook cannot be read or written; the message names the file and, where known, the sheet,
    column or cell at fault."""

    def __init__(self, message: str, *, path: str | None = None, sheet: str | None = None,
                 cell: str | None = None) -> None:
        where = ", ".join(
            part for part in (
                path and f"{path}",
                sheet and f"sheet {sheet!r}",
                cell and f"cell {cell}",
            ) if part
        )
        super().__init__(f"{where}: {message}" if where else message)
        self.path = path
        self.sheet = sheet
        self.cell = cell
        self.reason = message


class TrialError(WorkbookError):
    """One trial of a workbook cannot be processed; the other trials of the subject still are."""


class KinematicsError(MocapError):
    """The data are readable but the kinematics cannot be computed (too few frames, and the like)."""
