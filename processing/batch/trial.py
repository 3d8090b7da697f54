"""One recorded trial into its subject's kinematics workbook: what the recorder runs for the
trial it just saved, computed as ``mocaplab batch`` computes every trial of the subject.

The subject is read as the batch reads it (its ``subject`` sheet's info, body mass included,
its ``meta`` with the force plates, its landmarks), the trial is computed by the batch's own
per-trial step (:func:`~..analysis.pipeline.subject_trial`: angles, gait, kinetics), and its
sheet and table rows are added to ``<subject>_kinematics.xlsx`` without rewriting the trials
already there. The workbook so built trial by trial equals, sheet for sheet and cell for cell,
the one the batch writes for the same recording (a test holds it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mocaplab.shared.errors import MocapError, TrialError

from ..analysis.pipeline import (
    Layout,
    anthropometry_of,
    gives_anthropometry,
    known_local,
    subject_trial,
)
from ..config import LabConfig
from ..formats.books import add_trial_kinematics, part_for
from ..formats.names import kinematics_workbook
from ..formats.results import trial_columns
from ..formats.workbook import read_sheet_rows, read_subject_trial


@dataclass(frozen=True)
class TrialKinematics:
    """What :func:`add_recorded_trial` wrote: the kinematics workbook, and the one-line failures
    of the trial's gait analysis or kinetics (its angles stand without them)."""

    workbook: Path
    failures: tuple[str, ...]


def add_recorded_trial(subject_book: str | Path, trial: str, config: LabConfig, *,
                       version: str, part: str | Path | None = None) -> TrialKinematics:
    """Add trial ``trial`` of the subject workbook ``subject_book`` (held in ``part`` of its
    series, when not in the first) to the kinematics workbook beside it. Raises
    :class:`MocapError` naming the file, sheet or cell at fault when the trial gives no
    kinematics (nothing is written then), ``OSError`` when the workbook cannot be written."""
    first = Path(subject_book)
    limit = config.limits.max_workbook_mb
    record = read_subject_trial(first, trial, part=part, max_mb=limit)
    source = str(part or first)
    layout = Layout.from_config(config)
    warnings: list[str] = []
    known = known_local(record, config, layout, warnings)
    done = subject_trial(record, record.trials[0], config, layout, known=known, path=source)
    if done.result is None:
        raise TrialError(done.failures[0])
    result = done.result
    warnings += done.warnings
    out_first = first.parent / kinematics_workbook(record.subject_id)
    anthro, anthro_trial = None, ""
    if done.clean is not None and gives_anthropometry(trial, config,
                                                      have_one=_has_anthropometry(out_first, limit)):
        (anthro, lacking), anthro_trial = anthropometry_of(done.clean, trial, layout), trial
        warnings += lacking
    joints = tuple(j.name for j in config.joints)
    out = part_for(out_first, len(result.time_s) + 1, len(trial_columns(joints, result)), limit)
    add_trial_kinematics(out, result, joints=joints, config=config, version=version,
                         warnings=warnings, anthropometry=anthro,
                         anthropometry_trial=anthro_trial, max_mb=limit)
    return TrialKinematics(out, tuple(done.failures))


def _has_anthropometry(book: Path, max_mb: float) -> bool:
    """Whether the kinematics workbook has its anthropometry already."""
    if not book.exists():
        return False
    try:
        rows = read_sheet_rows(book, ["anthropometry"], max_mb=max_mb).get("anthropometry")
    except MocapError:
        return False
    return bool(rows and len(rows) > 1)
