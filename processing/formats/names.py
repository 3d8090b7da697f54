"""The names of mocaplab's own files, in one place: every module that writes one of them or
looks for one asks here (docs/workbooks.md).

- ``<subject>.xlsx``: a subject workbook (continued in ``<subject>.2.xlsx``...);
- ``<subject>_kinematics.xlsx``: its kinematics, written by the batch and the recorder;
- ``population.xlsx``, ``results.csv`` and ``plots/``: the batch's results for a folder.
"""

from __future__ import annotations

from pathlib import Path

KINEMATICS_SUFFIX = "_kinematics"
POPULATION = "population.xlsx"
RESULTS_CSV = "results.csv"
PLOTS = "plots"
RESULT_NAMES = (POPULATION, RESULTS_CSV)


def subject_workbook(subject: str) -> str:
    """The file name of ``subject``'s workbook."""
    return f"{subject}.xlsx"


def kinematics_workbook(subject: str) -> str:
    """The file name of ``subject``'s kinematics workbook."""
    return f"{subject}{KINEMATICS_SUFFIX}.xlsx"


def kinematics_subject(path: str | Path) -> str | None:
    """The subject whose kinematics workbook ``path`` names, or None if it names none."""
    p = Path(path)
    if p.suffix.lower() != ".xlsx" or not p.stem.endswith(KINEMATICS_SUFFIX):
        return None
    return p.stem[:-len(KINEMATICS_SUFFIX)]
