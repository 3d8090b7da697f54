"""The rules for the names that become file names, sheet names and cells: subject ids, trial
names and trial types, and the sheets mocaplab writes itself."""

from __future__ import annotations

import re
from collections.abc import Iterable

SUBJECT_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
SUBJECT_ID_RULE = "1 to 64 letters, digits, _ or -, starting with a letter or digit"
SUBJECT_SHEETS = ("subject", "meta", "landmarks")      # a subject workbook's sheets that are no trial
KINEMATICS_SHEETS = ("summary", "anthropometry", "quality", "fills", "settings", "warnings",
                     "events", "gait_cycles", "cycle_curves", "scores")   # a kinematics workbook's
RESERVED_SHEETS = SUBJECT_SHEETS + KINEMATICS_SHEETS   # no trial is named like one, in any case
TYPE_SHEET_PREFIXES = ("curves_", "cycles_")           # population.xlsx: a sheet per trial type
MAX_SHEET = 31                                         # Excel's longest sheet name
MAX_TRIAL_TYPE = MAX_SHEET - max(len(p) for p in TYPE_SHEET_PREFIXES)   # 24
TRIAL_NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,30}")
TRIAL_NAME_RULE = (f"a letter, then letters, digits, _ or -, at most {MAX_SHEET} characters, "
                   f"at most {MAX_TRIAL_TYPE} without the trailing number; not one of mocaplab's "
                   f"own sheets ({', '.join(RESERVED_SHEETS)}) in any case")
TRIAL_TYPE_RE = re.compile(r"[A-Za-z][A-Za-z_-]{0,%d}[A-Za-z]|[A-Za-z]" % (MAX_TRIAL_TYPE - 2))
TRIAL_TYPE_RULE = (f"a trial name without its number: letters, _ or -, at most {MAX_TRIAL_TYPE}, "
                   f"ending in a letter")


def trial_type(name: str) -> str:
    """The trial name without its trailing digits (``squat01`` -> ``squat``)."""
    return name.rstrip("0123456789").rstrip("_-") or name


def is_trial_type(value: object) -> bool:
    """Whether ``value`` is a trial type that numbered trials (``gait01``) can be made of."""
    return isinstance(value, str) and TRIAL_TYPE_RE.fullmatch(value) is not None


def is_subject_id(value: object) -> bool:
    """Whether ``value`` is a subject id: a plain file name and nothing else (``fullmatch``, so a
    trailing newline does not pass)."""
    return isinstance(value, str) and SUBJECT_ID_RE.fullmatch(value) is not None


def is_trial_name(value: object) -> bool:
    """Whether ``value`` can name a trial: a sheet of the subject's workbooks and a file of its
    own (Excel's 31 characters; its trial type fits ``population.xlsx``'s ``cycles_<type>``;
    none of the sheets mocaplab itself writes, whatever the case)."""
    return (isinstance(value, str) and TRIAL_NAME_RE.fullmatch(value) is not None
            and value.lower() not in RESERVED_SHEETS
            and len(trial_type(value)) <= MAX_TRIAL_TYPE)


def case_clash(name: str, existing: Iterable[str]) -> str | None:
    """The name among ``existing`` that ``name`` equals but for case (``GAIT01`` and ``gait01``;
    spreadsheet programs and some file systems take them for one), or whose trial type it equals
    but for case (``GAIT02`` beside ``gait01``: one ``population.xlsx`` sheet each); None when
    there is none. ``name`` itself among ``existing`` is no clash."""
    folded, kind = name.casefold(), trial_type(name)
    for other in existing:
        if other == name:
            continue
        if other.casefold() == folded:
            return other
        other_kind = trial_type(other)
        if other_kind != kind and other_kind.casefold() == kind.casefold():
            return other
    return None


def clash_reason(name: str, other: str) -> str:
    """What ``name`` clashes with in ``other`` (:func:`case_clash`'s answer), one phrase: the
    name itself but for case, or its trial type but for case."""
    if name.casefold() == other.casefold():
        return f"differs only in case from {other!r}"
    return (f"is of trial type {trial_type(name)!r}, which differs only in case from the type "
            f"{trial_type(other)!r} of {other!r}")
