"""The batch command end to end: good and bad subjects side by side, results checked
independently from the tidy table."""

import csv
import statistics
from collections import defaultdict

import numpy as np
import pytest
from openpyxl import load_workbook

from mocaplab.processing.cli.batch import batch_command
from mocaplab.processing.cli.lab import lab_command
from mocaplab.processing.cli.sample import sample_command
from mocaplab.processing.formats.books import write_subject_workbook
from mocaplab.processing.formats.seedfiles import write_seed_files
from mocaplab.processing.synthetic import make_subject

from helpers import write_rows_workbook

# The cohort runs with two worker processes, and the commands start pools.
pytestmark = pytest.mark.processes


def sheet_rows(path, sheet):
    ws = load_workbook(path, read_only=True)[sheet]
    rows = [list(r) for r in ws.iter_rows(values_only=True)]
    return rows[0], rows[1:]


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    src = tmp_path_factory.mktemp("cohort")
    subjects = {}
    for i in range(3):
        s = make_subject(f"S{i + 1:03d}", seed=40 + i, duration_s=3.0, repetitions=2 if i == 0 else 1,
                         activities=("squat", "gait"))
        write_subject_workbook(src / f"S{i + 1:03d}.xlsx", s.record)
        subjects[s.record.subject_id] = s
    # One subject with a trial holding text in a marker cell: its other trials still count.
    s = make_subject("S004", seed=44, duration_s=3.0, activities=("squat",))
    write_subject_workbook(src / "S004.xlsx", s.record)
    from openpyxl import load_workbook as lw
    wb = lw(src / "S004.xlsx")
    wb["squat01"]["C10"] = "oops"
    wb.save(src / "S004.xlsx")
    # A seed-style subject, as CSV files with NDI's sentinel.
    s = make_subject("010", seed=50, duration_s=3.0, activities=("squat",))
    write_seed_files(src, s.record)
    # Broken inputs.
    (src / "corrupt.xlsx").write_bytes(b"not a workbook at all")
    write_rows_workbook(src / "future.xlsx", {"meta": [["key", "value"], ["schema_version", 9]],
                                              "t": [["frame", "time_s"], [0, 0]]})
    write_rows_workbook(src / "escape.xlsx", {"subject": [["key", "value"], ["id", "../../x"]],
                                              "meta": [["key", "value"], ["schema_version", 1]],
                                              "t": [["frame", "time_s"], [0, 0]]})
    dup = make_subject("S001", seed=60, duration_s=2.0, activities=("gait",))
    write_subject_workbook(src / "S001-copy.xlsx", dup.record)
    (src / "notes.txt").write_text("ignored")
    out = tmp_path_factory.mktemp("out")
    status = batch_command([str(src), "--out", str(out), "--jobs", "2", "--quiet"])
    return src, out, status, subjects


def test_exit_status_and_outputs(cohort):
    src, out, status, _ = cohort
    assert status == 1
    for sid in ("S001", "S002", "S003", "S004", "010"):
        assert (out / f"{sid}_kinematics.xlsx").is_file(), sid
    assert (out / "population.xlsx").is_file() and (out / "results.csv").is_file()
    assert {p.name for p in (out / "plots").iterdir()} == {
        "peak_flexion.png", "flexion_squat.png", "flexion_gait.png", "bands_squat.png",
        "bands_gait.png", "cycles_gait.png"}          # the default lab's [gait]: gait cycles
    assert not (out / ".staging").exists()
    assert not list(out.glob(".*.xlsx")), "temporary files left behind"


def test_failures_listed(cohort):
    _, out, _, _ = cohort
    _, rows = sheet_rows(out / "population.xlsx", "failures")
    text = "\n".join(" | ".join(str(c) for c in r) for r in rows)
    assert "corrupt.xlsx" in text and "not a readable Excel workbook" in text
    assert "future.xlsx" in text and "schema_version 9" in text
    assert "escape.xlsx" in text and "escape the output folder" in text
    assert "S001-copy.xlsx" in text and "also the subject of" in text
    bad = [r for r in rows if r[0] == "S004"]
    assert len(bad) == 1 and bad[0][1] == "squat01" and "cell C10" in bad[0][2]
    assert "'oops'" in bad[0][2]


def test_population_statistics_from_the_tidy_table(cohort):
    _, out, _, _ = cohort
    peaks: dict = defaultdict(lambda: defaultdict(list))
    series: dict = defaultdict(list)
    with (out / "results.csv").open() as fh:
        for row in csv.DictReader(fh):
            if row["component"] == "flexion" and row["trial"] != "static" and row["angle"]:
                series[(row["subject"], row["trial"], row["joint"])].append(float(row["angle"]))
    for (sid, trial, joint), values in series.items():
        peaks[(trial.rstrip("0123456789"), joint)][sid].append(max(values))
    header, rows = sheet_rows(out / "population.xlsx", "peak_flexion")
    assert header == ["trial_type", "joint", "mean_deg", "sd_deg", "n"]
    got = {(r[0], r[1]): r[2:] for r in rows}
    assert set(got) == set(peaks)
    for key, per_subject in peaks.items():
        values = [statistics.fmean(v) for v in per_subject.values()]  # repetitions averaged
        mean, sd, n = got[key]
        assert n == len(values)
        assert mean == pytest.approx(statistics.fmean(values), abs=1e-5)
        assert sd == pytest.approx(statistics.stdev(values), abs=1e-5)
    # S004 lost its only squat, so squat has S001, S002, S003 and the seed subject 010.
    assert got[("squat", "RKnee")][2] == 4 and got[("gait", "RKnee")][2] == 3


def test_kinematics_workbook_matches_truth_and_table(cohort):
    _, out, _, subjects = cohort
    path = out / "S002_kinematics.xlsx"
    wb = load_workbook(path, read_only=True)
    assert wb.sheetnames[:3] == ["static", "squat01", "gait01"]
    assert {"summary", "anthropometry", "quality", "fills", "settings"} <= set(wb.sheetnames)
    header, rows = sheet_rows(path, "squat01")
    assert header[:4] == ["time_s", "RHip_flexion", "RHip_flexion_vel", "RHip_flexion_acc"]
    data = np.array([[np.nan if v is None else v for v in r] for r in rows], dtype=float)
    truth = subjects["S002"].truth["squat01"]
    knee = header.index("RKnee_flexion")
    # noisy markers (0.3 mm) and gaps: within a few degrees of the known motion
    assert np.nanmax(np.abs(data[:, knee] - truth[:, 1, 0])) < 3.0
    _, settings = sheet_rows(path, "settings")
    assert dict((r[0], r[1]) for r in settings)["convention"] == "paper"


def test_all_good_exits_zero_and_jobs_one(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    for i in range(2):
        write_subject_workbook(src / f"G{i}.xlsx", make_subject(
            f"G{i}", seed=i, duration_s=2.0, activities=("gait",)).record)
    assert batch_command([str(src), "--out", str(tmp_path / "out"), "--jobs", "1", "--quiet",
                          "--no-plots", "--convention", "cardan:xzy"]) == 0
    _, settings = sheet_rows(tmp_path / "out" / "G0_kinematics.xlsx", "settings")
    assert dict((r[0], r[1]) for r in settings)["convention"] == "cardan:xzy"


def test_bad_usage_exits_two(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert batch_command([str(empty), "--out", str(tmp_path / "o")]) == 2
    assert "no subject workbooks" in capsys.readouterr().err
    assert batch_command([str(tmp_path / "absent"), "--out", str(tmp_path / "o")]) == 2
    assert batch_command([str(empty), "--out", str(tmp_path / "o"), "--jobs", "0"]) == 2
    assert batch_command([str(empty), "--out", str(tmp_path / "o"), "--convention", "zxz"]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text("[filter]\norder = 5\n")
    assert batch_command([str(empty), "--out", str(tmp_path / "o"), "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "filter.order" in err and "Traceback" not in err


def test_sample_and_lab_commands(tmp_path, capsys):
    assert sample_command([str(tmp_path / "s"), "--subjects", "2", "--duration", "1",
                           "--jobs", "1", "--format", "seed"]) == 0
    assert sorted(p.name for p in (tmp_path / "s").iterdir())[:2] == ["gait001.csv", "gait002.csv"]
    assert sample_command([str(tmp_path / "s"), "--activities", "swim"]) == 2
    capsys.readouterr()
    assert lab_command([]) == 0
    text = capsys.readouterr().out
    (tmp_path / "lab.toml").write_text(text)
    assert lab_command(["--check", str(tmp_path / "lab.toml")]) == 0
    assert "7 bodies" in capsys.readouterr().out


def test_a_far_cell_costs_one_trial_not_the_batch(tmp_path):
    """--jobs 1 (the subject read in the batch's own process): one stray value at XFD1048576 once
    aborted the whole process (exit 134, no outputs, .staging left behind)."""
    from openpyxl import load_workbook as open_book

    src = tmp_path / "in"
    src.mkdir()
    for sid, seed in (("G1", 1), ("F9", 3)):
        write_subject_workbook(src / f"{sid}.xlsx", make_subject(
            sid, seed=seed, activities=("squat",), duration_s=1.0).record)
    wb = open_book(src / "F9.xlsx")
    wb["squat01"]["XFD1048576"] = 5
    wb.save(src / "F9.xlsx")
    out = tmp_path / "out"
    assert batch_command([str(src), "--out", str(out), "--jobs", "1", "--quiet",
                          "--no-plots"]) == 1
    assert (out / "G1_kinematics.xlsx").is_file() and (out / "F9_kinematics.xlsx").is_file()
    assert not (out / ".staging").exists()
    failures = load_workbook(out / "population.xlsx", read_only=True)["failures"]
    rows = [r for r in failures.iter_rows(values_only=True)][1:]
    assert [(r[0], r[1]) for r in rows] == [("F9", "squat01")] and "stray cell" in rows[0][2]


def test_a_failure_of_a_subject_whose_name_holds_a_line_break_is_one_row(tmp_path):
    """Issue 39, residue of the last round: a failure's subject cell held a raw newline, two
    rows in the table and in population.xlsx; every cell of a failure is one line."""
    from mocaplab.processing.batch.runner import run_batch
    from mocaplab.processing.config import default_config
    from mocaplab.processing.formats.workbook import read_sheet_rows

    src = tmp_path / "in"
    src.mkdir()
    (src / "S0\n1.xlsx").write_bytes(b"not a workbook")
    report = run_batch(src, tmp_path / "out", default_config(), jobs=1, plots=False, version="t")
    assert report.failures and all("\n" not in cell for row in report.failures for cell in row)
    assert report.failures[0][0] == "S0\\n1"
    rows = read_sheet_rows(tmp_path / "out" / "population.xlsx", ["failures"])["failures"]
    assert all("\n" not in str(cell) for row in rows for cell in row)
