"""Subject workbooks and seed files: round trips, and every bad input named precisely."""

from dataclasses import replace

import numpy as np
import pytest
from openpyxl import load_workbook

from mocaplab.processing.analysis.pipeline import process_subject
from mocaplab.processing.config import default_config
from mocaplab.processing.formats.books import trial_table, write_subject_workbook
from mocaplab.processing.formats.seedfiles import NDI_SENTINEL, write_seed_files
from mocaplab.processing.formats.workbook import (
    cell_name,
    check_subject_id,
    parse_trial,
    read_seed_file,
    read_subject_workbook,
)
from mocaplab.processing.formats.xlsx import safe_text
from mocaplab.processing.records import trial_type
from mocaplab.processing.synthetic import make_subject
from mocaplab.shared.errors import TrialError, WorkbookError

from helpers import write_rows_workbook

HEADER = ["frame", "time_s", "PA_x", "PA_y", "PA_z"]


def rows(n=6):
    return [HEADER] + [[i, i * 0.01, 1.0 + i, 2.0, 3.0] for i in range(n)]


def test_round_trip(tmp_path, gappy_subject):
    path = tmp_path / "S02.xlsx"
    write_subject_workbook(path, gappy_subject.record)
    back = read_subject_workbook(path)
    assert back.subject_id == "S02"
    assert back.info["sex"] == gappy_subject.record.info["sex"]
    assert [t.name for t in back.trials] == [t.name for t in gappy_subject.record.trials]
    for a, b in zip(back.trials, gappy_subject.record.trials):
        assert a.marker_names == b.marker_names
        np.testing.assert_array_equal(a.frame, b.frame)
        np.testing.assert_allclose(a.markers, b.markers, rtol=0, atol=1e-9, equal_nan=True)
        assert np.array_equal(np.isnan(a.markers), np.isnan(b.markers))
    assert set(back.landmarks) == set(gappy_subject.record.landmarks)


def test_column_order_is_free():
    shuffled = [["PA_z", "time_s", "PA_x", "frame", "PA_y"], [3.0, 0.0, 1.0, 0, 2.0],
                [3.0, 0.01, 1.5, 1, 2.0]]
    trial = parse_trial("t1", shuffled, path="f.xlsx")
    np.testing.assert_allclose(trial.markers[:, 0], [[1, 2, 3], [1.5, 2, 3]])


def test_trial_type():
    assert trial_type("squat01") == "squat" and trial_type("stairs_2") == "stairs"
    assert trial_type("static") == "static"


@pytest.mark.parametrize("bad,match,cell", [
    ([HEADER] + [[0, 0.0, "abc", 2, 3]], "'abc' in column 'PA_x' is not a number", "C2"),
    ([HEADER] + [[0, 0.0, 1, 2, 3], [1, 0.0, 1, 2, 3]], "time repeats", "B3"),
    ([HEADER] + [[0, 0.1, 1, 2, 3], [1, 0.05, 1, 2, 3]], "time goes back", "B3"),
    ([HEADER] + [[0, "", 1, 2, 3]], "time is missing", "B2"),
    ([["frame", "PA_x", "PA_y", "PA_z"], [0, 1, 2, 3]], "no 'time_s' column", "1:1"),
    ([["frame", "time_s", "PA_x", "PA_y"], [0, 0, 1, 2]], "no PA_z column", None),
    ([HEADER + ["PA_x"], [0, 0, 1, 2, 3, 4]], "appears twice", "F1"),
    ([HEADER + ["x"], [0.5, 0, 1, 2, 3, 4]], "not an integer", "A2"),
])
def test_bad_trial_cells_are_named(bad, match, cell):
    with pytest.raises(TrialError, match=match) as info:
        parse_trial("t1", bad, path="f.xlsx")
    assert "f.xlsx" in str(info.value) and "sheet 't1'" in str(info.value)
    if cell:
        assert info.value.cell == cell


def test_sheet_name_that_is_not_a_trial(tmp_path):
    path = write_rows_workbook(tmp_path / "A1.xlsx", {
        "meta": [["key", "value"], ["schema_version", 1]], "subject": [["key", "value"], ["id", "A1"]],
        "My notes": [["hello"]], "squat01": rows()})
    rec = read_subject_workbook(path)
    assert [t.name for t in rec.trials] == ["squat01"]
    (name, msg), = rec.trial_errors
    assert name == "My notes" and "not a trial name" in msg and "A1.xlsx" in msg


def test_unknown_schema_version(tmp_path):
    path = write_rows_workbook(tmp_path / "A1.xlsx", {
        "meta": [["key", "value"], ["schema_version", 2]], "t": rows()})
    with pytest.raises(WorkbookError, match="schema_version 2 is not known.*version 1"):
        read_subject_workbook(path)


def test_no_meta_sheet(tmp_path):
    path = write_rows_workbook(tmp_path / "A1.xlsx", {"t": rows()})
    with pytest.raises(WorkbookError, match="no 'meta' sheet"):
        read_subject_workbook(path)


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 this is not a zip", b"hello, world\n" * 10])
def test_corrupt_or_non_excel_file(tmp_path, content):
    path = tmp_path / "X1.xlsx"
    path.write_bytes(content)
    with pytest.raises(WorkbookError, match="X1.xlsx") as info:
        read_subject_workbook(path)
    assert "not a readable Excel workbook" in str(info.value) or "cannot read" in str(info.value)


@pytest.mark.parametrize("sid", ["../evil", "a/b", "..", "", " ", "x" * 65, "C:\\x", "-rf", "=1+1"])
def test_subject_id_that_would_escape(sid):
    with pytest.raises(WorkbookError, match="not valid"):
        check_subject_id(sid, where="f.xlsx")


def test_subject_id_from_workbook_is_checked(tmp_path):
    path = write_rows_workbook(tmp_path / "ok.xlsx", {
        "subject": [["key", "value"], ["id", "../../etc/x"]],
        "meta": [["key", "value"], ["schema_version", 1]], "t": rows()})
    with pytest.raises(WorkbookError, match="could escape the output folder"):
        read_subject_workbook(path)


def test_workbook_too_large_is_refused(tmp_path, gappy_subject):
    path = tmp_path / "S02.xlsx"
    write_subject_workbook(path, gappy_subject.record)
    with pytest.raises(WorkbookError, match="above the limit of 1 MB"):
        read_subject_workbook(path, max_mb=1)


def test_missing_marker_column_names_marker_sheet_file(tmp_path, clean_subject, lab):
    trial = clean_subject.record.trials[1]
    keep = [i for i, m in enumerate(trial.marker_names) if m != "RSB"]
    bad = replace(trial, marker_names=tuple(trial.marker_names[i] for i in keep),
                  markers=trial.markers[:, keep])
    rec = replace(clean_subject.record, trials=[clean_subject.record.trials[0], bad],
                  trial_errors=[])
    result = process_subject(rec, lab, path="S01.xlsx")
    (name, msg), = result.failures
    assert name == bad.name and "RSB" in msg and "S01.xlsx" in msg and bad.name in msg
    assert [t.name for t in result.trials] == ["static"]


def test_all_empty_frame_marker(clean_subject, lab):
    trial = clean_subject.record.trials[1]
    m = trial.markers.copy()
    m[:, trial.marker_names.index("LFB")] = np.nan
    rec = replace(clean_subject.record, trials=[replace(trial, markers=m)], trial_errors=[])
    (name, msg), = process_subject(rec, lab, path="S01.xlsx").failures
    assert "'LFB'" in msg and "no valid sample" in msg


def test_all_empty_spare_marker_is_no_failure(clean_subject, lab):
    trial = clean_subject.record.trials[1]
    m = trial.markers.copy()
    m[:, trial.marker_names.index("LFD")] = np.nan
    rec = replace(clean_subject.record, trials=[replace(trial, markers=m)], trial_errors=[])
    result = process_subject(rec, lab, path="S01.xlsx")
    assert not result.failures
    err = np.abs(result.trials[0].angles - clean_subject.truth[trial.name])
    assert np.nanmax(err) < 1e-6


def test_fewer_than_four_frames(clean_subject, lab):
    trial = clean_subject.record.trials[1]
    short = replace(trial, frame=trial.frame[:3], time_s=trial.time_s[:3], markers=trial.markers[:3])
    rec = replace(clean_subject.record, trials=[short], trial_errors=[])
    (name, msg), = process_subject(rec, lab, path="S01.xlsx").failures
    assert "at least 4" in msg


def test_fewer_than_four_valid_frames(clean_subject, lab):
    trial = clean_subject.record.trials[1]
    m = trial.markers.copy()
    m[3:, :] = np.nan            # every marker gone after three frames
    rec = replace(clean_subject.record, trials=[replace(trial, markers=m)], trial_errors=[])
    (name, msg), = process_subject(rec, lab, path="S01.xlsx").failures
    assert "fewer than 4 valid frames" in msg


def test_seed_files_csv_xlsx_and_xls(tmp_path, gappy_subject, lab):
    rec = replace(gappy_subject.record, subject_id="007")
    paths = write_seed_files(tmp_path, rec)
    assert sorted(p.name for p in paths) == ["gait007.csv", "squat007.csv", "stairs007.csv",
                                             "static007.csv"]
    text = (tmp_path / "squat007.csv").read_text()
    assert "-3.69731e+28" in text   # the NDI sentinel marks missing samples
    sid, trial = read_seed_file(tmp_path / "squat007.csv")
    assert sid == "007" and trial.name == "squat"
    original = rec.trials[1].markers
    np.testing.assert_allclose(trial.markers[np.isfinite(original)], original[np.isfinite(original)],
                               rtol=1e-5)
    assert (np.abs(trial.markers[np.isnan(original)]) > 1e10).all()

    # the same trial as legacy .xls (written with xlwt) and as .xlsx
    import xlwt

    header, data = trial_table(rec.trials[1])
    data = np.where(np.isnan(data), NDI_SENTINEL, data)
    book = xlwt.Workbook()
    sheet = book.add_sheet("Sheet1")
    for c, h in enumerate(header):
        sheet.write(0, c, h)
    for r, row in enumerate(data[:200].tolist(), start=1):
        for c, v in enumerate(row):
            sheet.write(r, c, v)
    book.save(str(tmp_path / "squat008.xls"))
    sid, xls_trial = read_seed_file(tmp_path / "squat008.xls")
    assert sid == "008" and xls_trial.markers.shape == (200, 40, 3)
    write_rows_workbook(tmp_path / "gait009.xlsx", {"Sheet1": [header] + data[:50].tolist()})
    sid, x_trial = read_seed_file(tmp_path / "gait009.xlsx")
    assert sid == "009" and x_trial.name == "gait"


def test_seed_file_name_must_name_activity_and_subject(tmp_path):
    (tmp_path / "gait.csv").write_text(",".join(HEADER) + "\n0,0,1,2,3\n")
    with pytest.raises(WorkbookError, match="<activity><subject>"):
        read_seed_file(tmp_path / "gait.csv")


def test_recorded_text_never_becomes_a_formula(tmp_path, clean_subject):
    rec = replace(clean_subject.record, info={**clean_subject.record.info,
                                              "note": "=HYPERLINK(\"http://x\",\"y\")",
                                              "cmd": "@SUM(1)", "neg": "-2+3"})
    path = tmp_path / "S01.xlsx"
    write_subject_workbook(path, rec)
    ws = load_workbook(path)["subject"]
    values = {r[0].value: r[1] for r in ws.iter_rows(min_row=2)}
    for key in ("note", "cmd", "neg"):
        assert values[key].data_type == "s"
        assert values[key].value.startswith("'")
    assert safe_text("plain") == "plain"


def _far_cell_workbook(path):
    """A subject workbook whose trial sheet has one stray value at XFD1048576: read whole, it
    would be a grid of some 17 billion cells."""
    from openpyxl import load_workbook

    rec = make_subject("F9", seed=3, activities=("squat",), duration_s=1.0).record
    write_subject_workbook(path, rec)
    wb = load_workbook(path)
    wb[rec.trials[1].name]["XFD1048576"] = 5
    wb.save(path)
    return rec.trials[1].name


def test_a_far_cell_is_refused_before_the_reader_builds_the_sheet(tmp_path):
    """One value at XFD1048576 once made python-calamine allocate about 550 GB and abort the
    process that read the workbook (the batch, the recorder, the daemon)."""
    name = _far_cell_workbook(tmp_path / "F9.xlsx")
    record = read_subject_workbook(tmp_path / "F9.xlsx")
    (trial_name, error), = record.trial_errors
    assert trial_name == name
    assert "1,048,576 rows by 16,384 columns" in error and "F9.xlsx" in error
    assert [t.name for t in record.trials] == ["static"]      # the other sheets read as ever


def test_a_zip_bomb_is_refused_before_it_is_parsed(tmp_path):
    import zipfile

    from mocaplab.processing.batch.subject import discover

    bomb = tmp_path / "B1.xlsx"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("xl/sharedStrings.xml", b"\0" * 60_000_000)   # ~60 kB on disk
        zf.writestr("xl/workbook.xml", b"<workbook/>")
    assert bomb.stat().st_size < 200_000
    with pytest.raises(WorkbookError, match="zip bomb"):
        read_subject_workbook(bomb)
    with pytest.raises(WorkbookError, match="above the limit of 50 MB"):
        read_subject_workbook(bomb, max_mb=50)
    (job,) = discover(tmp_path)                # never opened: the worker gives the reason
    assert job.kind == "workbook"


def test_the_extent_check_finds_every_far_reference():
    """The fast pass of the extent check: a far column, a far row in a cell or in a row element
    send the sheet to the exact count; the references of an ordinary trial sheet do not."""
    from mocaplab.processing.formats.xlsxguard import _FAR_REF

    for far in (b'<c r="XFD1">', b'<c r="KA3">', b'<c r="A100000">', b'<row r="1048576">',
                b'<c r="AB1048576" t="n">'):
        assert _FAR_REF.search(far), far
    for near in (b'<c r="A1">', b'<c r="DR99999">', b'<row r="99999" spans="1:122">',
                 b'<c r="JZ42">'):
        assert not _FAR_REF.search(near), near


def test_formula_cells_are_named_never_read_as_data(tmp_path):
    """``=1+1`` in a marker cell was read as a blank and filled without a word; a formula in a
    frame or time cell gave "frame number is missing". A marker formula is now a missing sample
    the warnings name; a frame or time formula refuses the trial, naming the cell."""
    from openpyxl import load_workbook as open_book

    rec = make_subject("X1", seed=4, activities=("squat",), duration_s=1.0).record
    write_subject_workbook(tmp_path / "X1.xlsx", rec)
    wb = open_book(tmp_path / "X1.xlsx")
    squat = wb["squat01"]
    header = [c.value for c in squat[1]]
    col = header.index("PA_x") + 1
    squat.cell(row=5, column=col, value="=1+1")
    wb["static"]["A7"] = "=A6+1"                    # the frame column of the static trial
    wb.save(tmp_path / "X1.xlsx")
    record = read_subject_workbook(tmp_path / "X1.xlsx")
    (name, error), = record.trial_errors
    assert name == "static" and "cell A7" in error and "formula (=A6+1)" in error
    (squat_trial,) = record.trials
    assert np.isnan(squat_trial.select(("PA",))[3, 0, 0])          # row 5 = the fourth frame
    (note,) = squat_trial.notes
    assert f"cell {cell_name(4, col - 1)}" in note and "=1+1" in note
    result = process_subject(record, default_config())
    assert any("=1+1" in w for w in result.warnings)


def test_a_formula_in_a_cell_without_a_reference_is_refused(tmp_path):
    """The cells of a row may go without a reference (mocaplab writes its numbers so); a formula
    hidden in such a cell of a hostile workbook is refused in one line, never copied on."""
    import zipfile

    rec = make_subject("X2", seed=4, activities=("squat",), duration_s=0.5).record
    good = tmp_path / "good.xlsx"
    write_subject_workbook(good, rec)
    bad = tmp_path / "X2.xlsx"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bad, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if b"<c><v>" in data:                      # a numeric sheet: its first cell
                data = data.replace(b"<c><v>", b'<c><f>HYPERLINK("http://x")</f><v>', 1)
            dst.writestr(info, data)
    with pytest.raises(WorkbookError) as err:
        read_subject_workbook(bad)
    message = str(err.value)
    assert "formula in a cell without a reference" in message and "X2.xlsx" in message
    assert "\n" not in message


def test_a_trials_force_plates_round_trip_and_a_bad_placement_is_one_line(tmp_path):
    """Plates written with a trial (docs/workbooks.md, "Force plates") read back equal, load
    and corners; plate columns that meta does not place, or places with garbage, refuse that
    trial alone in one line."""
    import dataclasses

    from mocaplab.processing.formats.books import _key_value_sheet, write_subject_workbook
    from mocaplab.processing.formats.loads import lab_plate
    from mocaplab.processing.formats.xlsxpatch import set_sheets
    from mocaplab.processing.synthetic import make_subject

    subject = make_subject("P7", seed=5, activities=("gait",), duration_s=2.0, plates=True)
    static, walk = subject.record.trials
    plates = tuple(lab_plate(p.number, p.geometry.corners, p.rate_hz, p.samples_per_frame,
                             p.force, p.moment) for p in walk.plates)
    record = dataclasses.replace(subject.record,
                                 trials=[static, dataclasses.replace(walk, plates=plates)])
    path = tmp_path / "P7.xlsx"
    write_subject_workbook(path, record)
    back = read_subject_workbook(path)
    assert not back.trial_errors and not back.trials[0].plates
    for got, want in zip(back.trials[1].plates, walk.plates, strict=True):
        np.testing.assert_array_equal(got.force, want.force)
        np.testing.assert_array_equal(got.moment, want.moment)
        np.testing.assert_allclose(got.geometry.corners, want.geometry.corners, atol=1e-6)
    meta = dict(back.meta)
    for bad, says in ((None, "meta has no 'plates_gait01'"),
                      ("[{]", "meta 'plates_gait01' is not JSON"),
                      ('[{"number": 1}]', "lists a plate without number")):
        changed = {k: v for k, v in meta.items() if k != "plates_gait01"}
        if bad is not None:
            changed["plates_gait01"] = bad
        set_sheets(path, {"meta": _key_value_sheet("meta", changed)[1]})
        again = read_subject_workbook(path)
        assert [t.name for t in again.trials] == ["static"]             # the others stand
        ((name, error),) = again.trial_errors
        assert name == "gait01" and says in error and "\n" not in error
