"""One rate rule for every filter (at most 40 % of the rate), and the settings sheet saying what
each trial had: a squat captured at 12 Hz under a lab whose marker filter cuts at 6 Hz is left
unfiltered (its angles are those of the same lab without the filter) and its kinematics workbook
names it; the same subject at 100 Hz is filtered (its angles differ) and no trial row is
written."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mocaplab.processing.analysis.pipeline import process_subject
from mocaplab.processing.config import default_config
from mocaplab.processing.formats.books import write_kinematics_workbook
from mocaplab.processing.formats.workbook import read_sheet_rows
from mocaplab.processing.numerics.signal import MAX_CUTOFF_FRACTION, cutoff_problem
from mocaplab.processing.synthetic import make_subject


def test_the_rule_is_forty_percent_of_the_rate():
    assert MAX_CUTOFF_FRACTION == 0.4
    assert cutoff_problem(40.0, 100.0) is None
    assert cutoff_problem(40.001, 100.0) == "cut-off 40.001 Hz is above 40% of the 100 Hz rate"


def lab(filtered: bool):
    base = default_config()
    return dataclasses.replace(base, filter=dataclasses.replace(base.filter, enabled=filtered,
                                                                cutoff_hz=6.0))


@pytest.mark.parametrize("rate", [12.0, 100.0])
def test_a_rate_too_low_for_the_filter_leaves_the_trial_unfiltered_and_says_so(rate, tmp_path):
    record = make_subject("R1", seed=3, activities=("squat",), rate_hz=rate, duration_s=6.0,
                          gaps=False).record
    on = process_subject(record, lab(True))
    off = process_subject(record, lab(False))
    squat_on = next(t for t in on.trials if t.name == "squat01")
    squat_off = next(t for t in off.trials if t.name == "squat01")
    skipped = rate * MAX_CUTOFF_FRACTION < 6.0
    if skipped:
        np.testing.assert_array_equal(squat_on.angles, squat_off.angles)
        assert squat_on.unfiltered == {"filter": f"none: cut-off 6 Hz is above 40% of the "
                                                 f"{rate:g} Hz rate of the frames"}
    else:
        assert not np.allclose(squat_on.angles, squat_off.angles, equal_nan=True)
        assert squat_on.unfiltered == {}
    path = tmp_path / "R1_kinematics.xlsx"
    write_kinematics_workbook(path, on, lab(True), "test")
    rows = {r[0]: r[1] for r in read_sheet_rows(path, ["settings"])["settings"][1:]}
    assert rows["filter"].startswith("butterworth zero-lag order 4 cutoff 6 Hz, where at most 40%")
    assert ("filter_squat01" in rows) == skipped
