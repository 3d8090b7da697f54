"""The names of mocaplab's own files, in one place: every module that writes one of them or
looks for one asks here (docs/workbooks.md).

- ``<subject>.xlsx``: a subject workbook (continued in ``<subject>.2.xlsx``... past the size
  limit: :func:`part_path`, :func:`parts_of`);
- ``<subject>_kinematics.xlsx``: its kinematics, written by the batch and the recorder;
- ``population.xlsx``, ``results.csv`` and ``plots/``: the batch's results for a folder.
"""

from __future__ import annotations

import re
from pathlib import Path

KINEMATICS_SUFFIX = "_kinematics"
POPULATION = "population.xlsx"
RESULTS_CSV = "results.csv"
PLOTS = "plots"
KINETICS_CSV = "kinetics.csv"
RESULT_NAMES = (POPULATION, RESULTS_CSV, KINETICS_CSV)
PART_RE = re.compile(r"(?P<base>.+)\.(?P<part>[2-9]|[1-9][0-9]{1,3})")   # <stem>.<k>, k = 2..9999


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


def part_path(path: Path, k: int) -> Path:
    """The ``k``-th workbook of a series: ``S01.xlsx``, then ``S01.2.xlsx``, ``S01.3.xlsx``..."""
    return path if k == 1 else path.with_name(f"{path.stem}.{k}{path.suffix}")


def part_number(path: Path) -> int:
    """The ``k`` of a series' ``k``-th workbook (``S01.3.xlsx``: 3; ``S01.xlsx``: 1)."""
    m = PART_RE.fullmatch(path.stem)
    return int(m["part"]) if m else 1


def parts_of(path: Path) -> list[Path]:
    """The workbooks of ``path``'s series that exist, in order."""
    out = []
    k = 1
    while (p := part_path(path, k)).exists() or k == 1:
        if p.exists():
            out.append(p)
        k += 1
    return out
