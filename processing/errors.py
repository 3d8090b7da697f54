"""The processing layer's errors: workbooks, trials and kinematics.

The root of the tree (:class:`~mocaplab.shared.errors.MocapError`) and :class:`ConfigError` live in
:mod:`mocaplab.shared.errors`, shared by every layer; they are imported here so that processing code names
all of its errors from one module. Bad argument values raise plain ``ValueError``.
"""

from __future__ import annotations

from mocaplab.shared.errors import ConfigError, MocapError, one_line

__all__ = ["C3DError", "ConfigError", "DataFileError", "MocapError", "TrialError", "WorkbookError"]


class DataFileError(MocapError):
    """A data file cannot be read or written; the message names the file and, where known, the
    sheet, column or cell at fault."""

    def __init__(self, message: str, *, path: str | None = None, sheet: str | None = None,
                 cell: str | None = None) -> None:
        where = ", ".join(
            part for part in (
                path and one_line(path),
                sheet and f"sheet {sheet!r}",
                cell and f"cell {cell}",
            ) if part
        )
        super().__init__(f"{where}: {message}" if where else message)
        self.path = path
        self.sheet = sheet
        self.cell = cell
        self.reason = message


class WorkbookError(DataFileError):
    """A workbook (``.xlsx``, ``.xls``, the paper's ``.csv``) cannot be read or written."""


class C3DError(DataFileError):
    """A C3D file cannot be read or written."""


class TrialError(DataFileError):
    """One trial of a workbook cannot be processed; the other trials of the subject still are."""
