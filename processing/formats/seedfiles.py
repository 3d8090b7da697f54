"""Writing the paper's per-activity files (``gait001.csv``): one file per subject and activity,
the trial sheet's columns, and NDI's missing-marker sentinel in place of blanks, as the tracker's
export tools write them. The batch stage reads these as well as subject workbooks."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mocaplab.shared.errors import WorkbookError

from ..records import SubjectRecord, trial_type
from .books import trial_table
from .xlsx import atomic_path

NDI_SENTINEL = -3.697314e28


def write_seed_files(out_dir: Path, record: SubjectRecord) -> list[Path]:
    """One ``<activity><subject>.csv`` per trial. The subject id must be digits and each activity
    appear once, as the paper's naming (``gait001``) allows nothing else."""
    if not record.subject_id.isdigit():
        raise WorkbookError(f"subject id {record.subject_id!r} must be digits for seed-style "
                            f"files (<activity><subject>, e.g. gait001)")
    written = []
    for trial in record.trials:
        activity = trial_type(trial.name)
        path = Path(out_dir) / f"{activity}{record.subject_id}.csv"
        if path in written:
            raise WorkbookError(f"activity {activity!r} appears twice; paper-style files hold one "
                                f"trial per activity", path=str(path))
        header, data = trial_table(trial)
        data = np.where(np.isnan(data), NDI_SENTINEL, data)
        with atomic_path(path, ".csv") as tmp:
            with tmp.open("w", encoding="utf-8", newline="") as fh:
                fh.write(",".join(header) + "\n")
                np.savetxt(fh, data, fmt=["%d", "%.4f"] + ["%.6g"] * (data.shape[1] - 2),
                           delimiter=",")
        written.append(path)
    return written
