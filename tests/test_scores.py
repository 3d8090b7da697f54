"""Gait scores against a reference population (docs/scores.md): the GVS, GPS and overall GPS
of Baker et al. (2009) on analytic cases, the reference's leave-one-out distribution against an
independent computation, and a reference built from batch results scoring a subject, with the
refusals of a reference that cannot be."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from mocaplab.processing.analysis.pipeline import process_subject
from mocaplab.processing.cli.batch import batch_command
from mocaplab.processing.cli.reference import reference_command
from mocaplab.processing.config import Gait, default_config
from mocaplab.processing.formats.books import write_kinematics_workbook
from mocaplab.processing.formats.reference import (
    GPS_VARIABLES,
    MIN_SUBJECTS,
    Reference,
    build_reference,
    import_normative,
    overall_gps,
    read_reference,
    score,
    side_variables,
    write_reference,
)
from mocaplab.processing.numerics.scores import gps, gvs, leave_one_out
from mocaplab.processing.synthetic import make_subject
from mocaplab.shared.errors import ReferencePopulationError

X = np.linspace(0, 1, 101)


def flat_reference(sd=2.0):
    """A reference whose every curve is a sine with a constant SD."""
    ref = Reference("paper", "gait", GPS_VARIABLES, tuple(f"R{i}" for i in range(5)))
    for side in ("L", "R"):
        for v in side_variables(GPS_VARIABLES, side):
            ref.curves[(v, side)] = (10 * np.sin(2 * np.pi * X), np.full(101, sd),
                                     np.full(101, 5))
    return ref


def subject_like(ref, shift=None):
    out = {k: m.copy() for k, (m, _, _) in ref.curves.items()}
    for key, delta in (shift or {}).items():
        out[key] = out[key] + delta
    return out


def by_variable(rows):
    return {(side, v): g for side, v, g, _ in rows}


def test_a_subject_equal_to_the_reference_scores_zero():
    ref = flat_reference()
    got = by_variable(score(subject_like(ref), ref, where="S"))
    assert all(g == 0.0 for g in got.values())
    assert set(got) == {(s, v) for s in "LR" for v in [*side_variables(GPS_VARIABLES, s), "GPS"]} \
        | {("both", "GPS_overall")}


def test_an_offset_of_k_sd_in_one_variable_scores_k_sd_and_its_share_of_the_gps():
    ref = flat_reference(sd=2.0)
    k = 1.5
    got = by_variable(score(subject_like(ref, {("LKnee_flexion", "L"): k * 2.0}), ref, where="S"))
    assert got[("L", "LKnee_flexion")] == pytest.approx(k * 2.0)
    # the GPS is the RMS of the nine GVS: one of them k SD, the others 0
    assert got[("L", "GPS")] == pytest.approx(math.sqrt((k * 2.0) ** 2 / 9))
    assert got[("R", "GPS")] == 0.0
    # overall: 15 variables, the pelvis once
    assert got[("both", "GPS_overall")] == pytest.approx(math.sqrt((k * 2.0) ** 2 / 15))


def test_a_cycle_shifted_by_a_known_angle_scores_that_angle():
    ref = flat_reference()
    got = by_variable(score(subject_like(ref, {("Pelvis_tilt", "R"): -4.0}), ref, where="S"))
    assert got[("R", "Pelvis_tilt")] == pytest.approx(4.0)
    # the pelvis counted once in the overall: the mean square of its two sides
    assert got[("both", "GPS_overall")] == pytest.approx(math.sqrt(0.5 * 16.0 / 15))


def test_the_gvs_is_taken_at_the_51_points_of_2_percent_steps():
    curve = np.zeros(101)
    curve[1::2] = 100.0               # every odd point (1 %, 3 % ...) is off, none of Baker's
    assert gvs(curve, np.zeros(101)) == 0.0
    curve[50] = 51.0 ** 0.5           # one of the 51 points: RMS = sqrt(51 / 51)
    assert gvs(curve, np.zeros(101)) == pytest.approx(1.0)


def test_leave_one_out_matches_an_independent_computation(rng):
    curves = rng.normal(0, 5, (7, 9, 101))
    got = leave_one_out(curves)
    for i in range(7):
        for v in range(9):
            others = [curves[j, v] for j in range(7) if j != i]
            mean = [sum(o[p] for o in others) / 6 for p in range(101)]
            sq = [(curves[i, v, p] - mean[p]) ** 2 for p in range(0, 101, 2)]
            assert got[i, v] == pytest.approx(math.sqrt(sum(sq) / 51))
    assert gps(got).shape == (7,)


GAIT_LAB = replace(default_config(), gait=Gait(pelvis=("Pelvis",), pelvis_body="Pelvis",
                                                feet=(("L", "LFoot"), ("R", "RFoot"))))
GAIT_TOML = ('[gait]\npelvis = "Pelvis"\n[gait.segments]\npelvis = "Pelvis"\nL = "LFoot"\n'
             'R = "RFoot"\n')


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """Six typical walkers' batch results, and a seventh subject's."""
    root = tmp_path_factory.mktemp("ref")
    for i in range(7):
        s = make_subject(f"T{i:02d}", seed=40 + i, activities=("gait",), duration_s=4.0)
        r = process_subject(s.record, GAIT_LAB, path=f"T{i:02d}")
        folder = root / ("subject" if i == 6 else "typical")
        folder.mkdir(exist_ok=True)
        write_kinematics_workbook(folder / f"T{i:02d}_kinematics.xlsx", r, GAIT_LAB, "test")
    return root


def test_a_reference_built_from_batch_results_scores_a_subject(results, tmp_path):
    ref_path = tmp_path / "ref.json"
    assert reference_command(["build", str(results / "typical"), "--out", str(ref_path)]) == 0
    ref = read_reference(ref_path)
    assert len(ref.subjects) == 6 and ref.trial_type == "gait"
    assert len(ref.loo_gps["overall"]) == 6 and all(g > 0 for g in ref.loo_gps["L"])
    # a reference subject's leave-one-out GVS is its mean cycle against the others' mean
    books = sorted((results / "typical").iterdir())
    again, _ = build_reference(books, trial_type="gait", lab="paper")
    assert again.loo_gvs == ref.loo_gvs
    # the subject's scores: the batch writes them in its kinematics workbook and population
    lab = tmp_path / "gait.toml"
    lab.write_text(GAIT_TOML)
    subject_in = tmp_path / "in"
    subject_in.mkdir()
    s = make_subject("T06", seed=46, activities=("gait",), duration_s=4.0)
    from mocaplab.processing.formats.books import write_subject_workbook

    write_subject_workbook(subject_in / "T06.xlsx", s.record)
    out = tmp_path / "out"
    assert batch_command([str(subject_in), "--out", str(out), "--config", str(lab), "--quiet",
                          "--no-plots", "--jobs", "1", "--reference", str(ref_path)]) == 0
    from python_calamine import CalamineWorkbook

    rows = CalamineWorkbook.from_path(str(out / "T06_kinematics.xlsx")).get_sheet_by_name(
        "scores").to_python()
    assert rows[0] == ["trial_type", "side", "variable", "gvs_deg", "z"]
    listed = [(r[1], r[2]) for r in rows[1:]]
    assert listed == [(side, v) for side in "LR" for v in
                      [*side_variables(GPS_VARIABLES, side), "GPS"]] + [("both", "GPS_overall")]
    gvs_l = [r[3] for r in rows[1:10]]
    assert rows[10][3] == pytest.approx(math.sqrt(sum(g * g for g in gvs_l) / 9))
    assert all(isinstance(r[4], float) and math.isfinite(r[4]) for r in rows[1:])
    pop = CalamineWorkbook.from_path(str(out / "population.xlsx")).get_sheet_by_name(
        "scores").to_python()
    assert pop[1][:4] == ["T06", "gait", "L", "Pelvis_tilt"]
    # and its report (docs/report.md)
    assert sorted(p.name for p in (out / "reports").iterdir()) == ["T06_report.html",
                                                                   "T06_report.pdf"]


def test_a_reference_with_a_lab_that_finds_no_cycle_is_refused_at_once(results, tmp_path,
                                                                       capsys):
    """Issue 41, item 1: a batch whose lab had no [gait] failed every subject with 'no complete
    gait cycle to score', never naming the section that was missing."""
    ref_path = tmp_path / "ref.json"
    assert reference_command(["build", str(results / "typical"), "--out", str(ref_path)]) == 0
    off = tmp_path / "off.toml"
    off.write_text("[gait]\nenabled = false\n")
    capsys.readouterr()
    out = tmp_path / "out"
    assert batch_command([str(results / "typical"), "--out", str(out), "--config", str(off),
                          "--reference", str(ref_path)]) == 2
    assert capsys.readouterr().err == (
        f"mocaplab batch: configuration error: --reference {ref_path}: lab 'paper' has no [gait] "
        f"section, so no gait cycle would be found to score; add one (docs/gait.md)\n")
    assert not out.exists()


def test_a_reference_refuses_too_few_subjects_and_another_labs_layout(results, tmp_path):
    books = sorted((results / "typical").iterdir())
    with pytest.raises(ReferencePopulationError, match=f"needs at least {MIN_SUBJECTS}"):
        build_reference(books[:MIN_SUBJECTS - 1], trial_type="gait", lab="paper")
    with pytest.raises(ReferencePopulationError, match=r"variable 'LToe_flexion' \(L cycles\) is missing"):
        build_reference(books, trial_type="gait", lab="paper",
                        gps_variables=GPS_VARIABLES + ("{S}Toe_flexion",))
    with pytest.raises(ReferencePopulationError, match=r"0 subject\(s\) with stairs cycles"):
        build_reference(books, trial_type="stairs", lab="paper")


def test_a_subject_without_a_variable_or_a_cycle_is_a_one_line_failure():
    ref = flat_reference()
    curves = subject_like(ref)
    del curves[("RFoot_progression", "R")]
    with pytest.raises(ReferencePopulationError, match="no R cycle gives variable 'RFoot_progression'"):
        score(curves, ref, where="S09")


def test_a_bad_reference_file_is_refused_naming_the_key(tmp_path, results):
    ref_path = tmp_path / "ref.json"
    ref, _ = build_reference(sorted((results / "typical").iterdir()), trial_type="gait",
                             lab="paper")
    write_reference(ref_path, ref)
    doc = json.loads(ref_path.read_text())
    doc["curves"][3]["mean"][7] = "x"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(ReferencePopulationError, match=r"curves\[3\]\.mean: 'x' is not a finite number"):
        read_reference(bad)
    bad.write_text('{"schema": "mocaplab-reference", "version": 9}')
    with pytest.raises(ReferencePopulationError, match="version: 9 is not a version"):
        read_reference(bad)
    bad.write_text("[1, 2")
    with pytest.raises(ReferencePopulationError, match="not JSON"):
        read_reference(bad)
    bad.write_text(ref_path.read_text().replace('"mean": [', '"mean": [NaN, ', 1))
    with pytest.raises(ReferencePopulationError, match="NaN is not a number a reference holds"):
        read_reference(bad)


def test_normative_data_imported_from_csv(tmp_path):
    lines = ["variable,side,percent,mean,sd,n"]
    for side in "LR":
        for v in side_variables(GPS_VARIABLES, side):
            lines += [f"{v},{side},{p},{p / 10:g},2,30" for p in range(0, 101, 2)]
    path = tmp_path / "norms.csv"
    path.write_text("\n".join(lines) + "\n")
    ref = import_normative(path, lab="paper", trial_type="gait")
    mean, sd, n = ref.curves[("LKnee_flexion", "L")]
    np.testing.assert_allclose(mean, np.arange(101) / 10)       # 2 % steps interpolated to 1 %
    assert (sd == 2).all() and (n == 30).all()
    rows = score(subject_like(ref), ref, where="S")
    assert all(g == 0.0 and math.isnan(z) for _, _, g, z in rows)   # no distribution: no z
    path.write_text("variable,side,percent,mean,sd,n\nLKnee_flexion,Q,0,1,1,1\n")
    with pytest.raises(ReferencePopulationError, match=r"row 2: side 'Q'"):
        import_normative(path, lab="paper", trial_type="gait")


def test_overall_gps_counts_the_pelvis_once():
    scores = {(v, s): 1.0 for s in "LR" for v in side_variables(GPS_VARIABLES, s)}
    assert overall_gps(scores, GPS_VARIABLES) == pytest.approx(1.0)
    scores[("Pelvis_tilt", "L")] = 3.0
    assert overall_gps(scores, GPS_VARIABLES) == pytest.approx(math.sqrt((14 + 0.5 * (9 + 1))
                                                                         / 15))
