"""C3D, TRC and MOT: read back by the tools that own the formats (ezc3d, OpenSim), and C3D files
that another program made read exactly as their points say."""

from __future__ import annotations

import dataclasses
import struct
import subprocess
import sys

import ezc3d
import numpy as np
import pytest
from python_calamine import CalamineWorkbook

from mocaplab.processing.cli.batch import batch_command
from mocaplab.processing.cli.export import export_command
from mocaplab.processing.formats.books import write_subject_workbook
from mocaplab.processing.formats.c3d import _load_isolated, read_c3d, write_c3d
from mocaplab.processing.formats.c3dsection import DEC, MIPS
from mocaplab.processing.formats.c3dsection import floats as _floats
from mocaplab.processing.records import MarkedEvent, Trial
from mocaplab.processing.synthetic import make_subject
from mocaplab.shared.errors import C3DError, DataFileError

opensim = pytest.importorskip("opensim")

# C3D files are read in a reader process (ezc3d can crash on a malformed file)
pytestmark = pytest.mark.processes


def int_parameter(c, group, name, values):
    p = ezc3d.ezc3d.Parameter(name)
    p.set(ezc3d.ezc3d.VecInt([int(v) for v in values]), [len(values)])
    c["parameters"].add_parameter(group, p)


def foreign_c3d(path, *, labels, points, rate=200.0, first_frame=1, units="mm", residuals=None,
                extra=None):
    """A C3D made with ezc3d directly, as another program would make it; ``points`` is
    ``(frames, labels, 3)`` in ``units``."""
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    data = np.ones((4, len(labels), points.shape[0]))
    data[:3] = np.moveaxis(points, (0, 1, 2), (2, 1, 0))
    c["data"]["points"] = data
    if residuals is not None:
        c["data"]["meta_points"]["residuals"] = residuals.T[None]
    c["header"]["points"]["first_frame"] = first_frame - 1
    c.add_parameter("POINT", "UNITS", [units])
    for fn in extra or ():
        fn(c)
    c.write(str(path))
    return path


@pytest.fixture(scope="module")
def subject():
    s = make_subject("S07", seed=5, duration_s=2.0, activities=("squat", "gait"))
    # frame numbers from 1, as a tracker counts them (a C3D cannot hold frame 0)
    s.record.trials[:] = [dataclasses.replace(t, frame=t.frame + 1) for t in s.record.trials]
    return s


def test_a_c3d_from_another_program_reads_as_its_points_say(tmp_path, rng):
    n = 50
    markers = [f"M{i:03d}" for i in range(300)]                  # past 255: LABELS2 continues
    labels = [f"Ann:{m}" for m in markers] + ["Ann:LKneeAngles", "Ann:LHipMoment"]
    points = rng.uniform(-2.0, 2.0, (n, len(labels), 3))          # metres
    residual = np.ones((n, len(labels)))
    residual[7, 3] = -1.0                                          # occluded
    residual[10:14, 299] = -1.0
    points[20, 5] = 0.0                                            # exactly (0, 0, 0): missing

    def more(c):
        c.add_parameter("SUBJECTS", "USES_PREFIXES", 1)
        c.add_parameter("SUBJECTS", "LABEL_PREFIXES", ["Ann:"])
        c.add_parameter("POINT", "ANGLES", ["Ann:LKneeAngles"])
        c.add_parameter("POINT", "MOMENTS", ["Ann:LHipMoment"])
        c.add_parameter("PROCESSING", "Bodymass", 64.5)
        c.add_parameter("PROCESSING", "LLegLength", 880.0)
        c.add_event([0, 1.25], "Left", "Foot Strike")
        c.add_event([0, 0.75], "Right", "Foot Off")

    folder = tmp_path / "Ann"
    folder.mkdir()
    path = foreign_c3d(folder / "walk03.c3d", labels=labels, points=points, rate=200.0,
                       first_frame=241, units="m", residuals=residual, extra=[more])
    written = ezc3d.c3d(str(path))["parameters"]["POINT"]
    assert "LABELS2" in written, "the file must continue its labels past 255"
    info, trial = read_c3d(path)
    assert trial.name == "walk03"
    assert trial.marker_names == tuple(markers)
    expected = points[:, :300].astype(np.float32).astype(float) * 1000.0
    expected[7, 3] = np.nan
    expected[10:14, 299] = np.nan
    expected[20, 5] = np.nan
    np.testing.assert_array_equal(trial.markers, expected)
    np.testing.assert_array_equal(trial.frame, np.arange(241, 241 + n))
    np.testing.assert_allclose(trial.time_s, (np.arange(241, 241 + n) - 1) / 200.0, rtol=0,
                               atol=1e-12)
    assert trial.events == (MarkedEvent("Foot Off", "Right", 0.75), MarkedEvent("Foot Strike", "Left", 1.25))
    assert info["Bodymass"] == 64.5 and info["mass_kg"] == 64.5 and info["LLegLength"] == 880.0


def test_a_trial_longer_than_65535_frames_reads_whole(tmp_path, rng):
    n, first = 70_000, 5
    pts = rng.uniform(-1000, 1000, (n, 2, 3))
    residual = np.zeros((n, 2))
    residual[69_990, 1] = -1.0                                    # past the header's reach

    def fields(c):
        last = first + n - 1
        int_parameter(c, "TRIAL", "ACTUAL_START_FIELD", [first & 0xFFFF, first >> 16])
        int_parameter(c, "TRIAL", "ACTUAL_END_FIELD", [last & 0xFFFF, last >> 16])

    path = foreign_c3d(tmp_path / "long.c3d", labels=["A", "B"], points=pts, first_frame=first,
                       residuals=residual, extra=[fields])
    assert ezc3d.c3d(str(path))["data"]["points"].shape[2] == 65_535   # what ezc3d gives alone
    _, trial = read_c3d(path)
    expected = pts.astype(np.float32).astype(float)
    expected[69_990, 1] = np.nan
    np.testing.assert_array_equal(trial.markers, expected)
    assert trial.frame[0] == first and trial.frame[-1] == first + n - 1


def test_our_long_c3d_reads_back_whole(tmp_path, rng):
    n = 66_000
    trial = Trial("long01", np.arange(100_000, 100_000 + n), np.arange(n) / 400.0, ("A",),
                  rng.uniform(-1e3, 1e3, (n, 1, 3)))
    write_c3d(tmp_path / "long01.c3d", trial, rate_hz=400.0)
    _, back = read_c3d(tmp_path / "long01.c3d")
    np.testing.assert_array_equal(back.frame, trial.frame)
    np.testing.assert_array_equal(back.markers, trial.markers.astype(np.float32).astype(float))


def test_dec_and_mips_floats():
    # VAX F-float 1.0 is the words 0x4080, 0x0000 stored low byte first; -2.5 is 0xC120, 0x0000
    assert _floats(bytes([0x80, 0x40, 0, 0, 0x20, 0xC1, 0, 0]), DEC).tolist() == [1.0, -2.5]
    assert _floats(struct.pack(">2f", 1.5, -3.25), MIPS).tolist() == [1.5, -3.25]


@pytest.mark.parametrize("case, message", [
    ("not_c3d", "not a C3D file"),
    ("truncated", "truncated"),
    ("zero_frames", "no frames"),
    ("no_points", "no points"),
    ("only_modelled", "no marker points"),
    ("unit", "unknown unit 'in'"),
    ("rate", "0 Hz is outside the frame rates"),
    # issue 28: 1e30 was an internal error for the batch and made simulate spin, 1e-30 passed;
    # frames holding no data with a huge TRIAL:ACTUAL_END_FIELD passed the length check and
    # were a MemoryError (5.44 TiB) in the parent process
    ("rate_huge", "1e+30 Hz is outside the frame rates"),
    ("rate_tiny", "1e-30 Hz is outside the frame rates"),
    ("no_data_per_frame", "4,294,967,295 frames hold no data"),
    ("twice", "'LASI' is used twice"),
])
def test_bad_c3d_is_one_line_naming_the_file(tmp_path, case, message):
    path = tmp_path / f"{case}.c3d"
    pts = np.ones((10, 2, 3))
    if case == "not_c3d":
        path.write_bytes(b"PK\x03\x04" + b"\0" * 600)
    elif case == "truncated":
        foreign_c3d(path, labels=["A", "B"], points=np.ones((400, 2, 3)))
        path.write_bytes(path.read_bytes()[:-4000])
    elif case == "zero_frames":
        c = ezc3d.c3d()
        c["parameters"]["POINT"]["RATE"]["value"] = [100.0]
        c["parameters"]["POINT"]["LABELS"]["value"] = ("A", "B")
        c["data"]["points"] = np.ones((4, 2, 0))
        del c["data"]["rotations"]                          # ezc3d divides by the frames
        c.write(str(path))
    elif case == "no_points":
        foreign_c3d(path, labels=[], points=np.ones((10, 0, 3)))
    elif case == "only_modelled":
        foreign_c3d(path, labels=["A", "B"], points=pts,
                    extra=[lambda c: c.add_parameter("POINT", "ANGLES", ["A", "B"])])
    elif case == "unit":
        foreign_c3d(path, labels=["A", "B"], points=pts, units="in")
    elif case.startswith("rate"):
        # ezc3d refuses to write a rate of 0 (it aborts the process), so patch one in: the header's
        # rate and POINT:RATE hold the float 100.0, nothing else in this file does
        foreign_c3d(path, labels=["A", "B"], points=pts, rate=100.0)
        raw = path.read_bytes()
        assert raw.count(struct.pack("<f", 100.0)) >= 2
        bad = {"rate": 0.0, "rate_huge": 1e30, "rate_tiny": 1e-30}[case]
        path.write_bytes(raw.replace(struct.pack("<f", 100.0), struct.pack("<f", bad)))
    elif case == "no_data_per_frame":
        foreign_c3d(path, labels=["A", "B"], points=pts, extra=[
            lambda c: c.add_parameter("TRIAL", "ACTUAL_START_FIELD", [1, 0]),
            lambda c: c.add_parameter("TRIAL", "ACTUAL_END_FIELD", [0xFFFF, 0xFFFF])])
        raw = bytearray(path.read_bytes())
        raw[2:4] = struct.pack("<H", 0)            # the header: no points in a frame
        path.write_bytes(bytes(raw))
    else:
        foreign_c3d(path, labels=["S:LASI", "LASI"], points=pts,
                    extra=[lambda c: c.add_parameter("SUBJECTS", "USES_PREFIXES", 1)])
    with pytest.raises(C3DError) as err:
        read_c3d(path)
    text = str(err.value)
    assert str(path) in text and message in text and "\n" not in text


def kinematics_sheets(path):
    wb = CalamineWorkbook.from_path(str(path))
    out = {}
    for name in wb.sheet_names:
        rows = wb.get_sheet_by_name(name).to_python()
        if rows and rows[0][0] == "time_s":
            out[name] = np.array([[np.nan if v == "" else v for v in r] for r in rows[1:]],
                                 dtype=float)
        else:
            out[name] = sorted(tuple(r) for r in rows)
    return out


def test_workbook_to_c3d_to_batch_gives_the_workbook_kinematics(tmp_path, subject):
    books, c3ds = tmp_path / "books", tmp_path / "c3d"
    books.mkdir()
    write_subject_workbook(books / "S07.xlsx", subject.record)
    assert export_command([str(books / "S07.xlsx"), "--to", "c3d", "--out", str(c3ds / "S07")]) == 0
    for p in (c3ds / "S07").iterdir():
        p.rename(p.with_name(p.name.removeprefix("S07_")))     # <subject>/<trial>.c3d
    # a bad trial beside the good ones, and a subject that is all bad: the batch goes on
    (c3ds / "S07" / "broken.c3d").write_bytes(b"\0\x50" + b"\0" * 100)
    (c3ds / "Bad").mkdir()
    (c3ds / "Bad" / "walk01.c3d").write_bytes(b"nonsense")
    assert batch_command([str(books), "--out", str(tmp_path / "a"), "--quiet", "--no-plots",
                          "--jobs", "1"]) == 0
    assert batch_command([str(c3ds), "--out", str(tmp_path / "b"), "--quiet", "--no-plots",
                          "--jobs", "1"]) == 1
    a = kinematics_sheets(tmp_path / "a" / "S07_kinematics.xlsx")
    b = kinematics_sheets(tmp_path / "b" / "S07_kinematics.xlsx")
    for trial in ("static", "squat01", "gait01"):
        np.testing.assert_array_equal(np.isnan(a[trial]), np.isnan(b[trial]))
        np.testing.assert_array_equal(a[trial][:, 0], b[trial][:, 0])           # times
        angles = slice(1, None, 3)
        # C3D holds float32 mm (0.06 um at 1 m): the angles agree to a ten-thousandth of a degree
        # as a rule, and to a hundredth where a gap's fill amplifies the rounding
        diff = np.abs(a[trial][:, angles] - b[trial][:, angles])
        assert np.nanmedian(diff) < 1e-4 and np.nanmax(diff) < 1e-2
    assert a["quality"] == b["quality"] and a["fills"] == b["fills"]
    assert a["anthropometry"] != [] and len(a["anthropometry"]) == len(b["anthropometry"])
    wb = CalamineWorkbook.from_path(str(tmp_path / "b" / "population.xlsx"))
    failures = wb.get_sheet_by_name("failures").to_python()
    text = "\n".join(" | ".join(map(str, r)) for r in failures)
    assert "broken.c3d" in text and "Bad" in text and "walk01.c3d" in text
    # each named for what is wrong with it: a text file's second byte, a header cut short
    assert "second byte is 0x6f" in text and "102 bytes, shorter than a C3D header's 512" in text
    assert "second byte is 0x50" not in text
    subjects = wb.get_sheet_by_name("subjects").to_python()
    row = dict(zip(subjects[0], next(r for r in subjects if r[0] == "S07")))
    assert row["mass_kg"] == subject.record.info["mass_kg"]


def opensim_markers(path):
    table = opensim.TimeSeriesTableVec3(str(path))
    m = table.getMatrix()
    values = np.array([[list(m.getElt(i, j).to_numpy()) for j in range(table.getNumColumns())]
                       for i in range(table.getNumRows())])
    return table, values


def test_trc_read_by_opensim_equals_the_workbook(tmp_path, subject):
    write_subject_workbook(tmp_path / "S07.xlsx", subject.record)
    trial = next(t for t in subject.record.trials if t.name == "squat01")
    assert export_command([str(tmp_path / "S07.xlsx"), "--to", "trc", "--out", str(tmp_path / "o")]) == 0
    table, values = opensim_markers(tmp_path / "o" / "S07_squat01.trc")
    assert list(table.getColumnLabels()) == list(trial.marker_names)
    np.testing.assert_array_equal(np.isnan(values), np.isnan(trial.markers))
    np.testing.assert_allclose(values, trial.markers, rtol=0, atol=1e-6, equal_nan=True)
    np.testing.assert_array_equal(np.asarray(table.getIndependentColumn()), trial.time_s)
    assert table.getTableMetaDataAsString("Units") == "mm"
    assert int(table.getTableMetaDataAsString("OrigDataStartFrame")) == trial.frame[0]


def test_trc_with_markers_missing_in_the_last_columns(tmp_path, rng):
    from mocaplab.processing.formats.opensim import write_trc

    m = rng.uniform(-500, 500, (6, 3, 3))
    m[2, 2] = np.nan                       # the last marker of a row
    m[3, 1:] = np.nan                      # the last two
    m[4] = np.nan                          # a row with nothing
    trial = Trial("t", np.arange(1, 7), np.arange(6) / 100.0, ("A", "B", "C"), m)
    write_trc(tmp_path / "t.trc", trial, rate_hz=100.0)
    for line in (tmp_path / "t.trc").read_text().splitlines()[6:]:
        assert len(line.split("\t")) == 3 * 3 + 2
    _, values = opensim_markers(tmp_path / "t.trc")
    np.testing.assert_array_equal(values, m)


def test_mot_read_by_opensim_equals_the_kinematics_sheet(tmp_path, subject):
    (tmp_path / "in").mkdir()
    write_subject_workbook(tmp_path / "in" / "S07.xlsx", subject.record)
    assert batch_command([str(tmp_path / "in"), "--out", str(tmp_path / "k"), "--quiet",
                          "--no-plots", "--jobs", "1"]) == 0
    book = tmp_path / "k" / "S07_kinematics.xlsx"
    assert export_command([str(book), "--to", "mot,c3d", "--out", str(tmp_path / "o")]) == 0
    sheets = kinematics_sheets(book)
    wb = CalamineWorkbook.from_path(str(book))
    header = wb.get_sheet_by_name("gait01").to_python()[0]
    table = opensim.TimeSeriesTable(str(tmp_path / "o" / "S07_gait01.mot"))
    labels = list(table.getColumnLabels())
    angle_cols = [i for i, h in enumerate(header) if h.endswith(("_flexion", "_abduction", "_rotation"))]
    assert labels == [header[i] for i in angle_cols]
    assert table.getTableMetaDataAsString("inDegrees") == "yes"
    np.testing.assert_array_equal(np.asarray(table.getIndependentColumn()), sheets["gait01"][:, 0])
    np.testing.assert_array_equal(table.getMatrix().to_numpy(), sheets["gait01"][:, angle_cols])
    # the same angles as C3D angle points, listed in POINT:ANGLES
    c = ezc3d.c3d(str(tmp_path / "o" / "S07_gait01_angles.c3d"))
    assert c["parameters"]["POINT"]["ANGLES"]["value"][0] == "RHipAngles"
    knee = c["parameters"]["POINT"]["LABELS"]["value"].index("RKneeAngles")
    flexion = header.index("RKnee_flexion")
    np.testing.assert_allclose(c["data"]["points"][0, knee], sheets["gait01"][:, flexion],
                               rtol=0, atol=1e-4, equal_nan=True)


def test_export_refuses_what_a_file_cannot_give(tmp_path, subject, capsys):
    write_subject_workbook(tmp_path / "S07.xlsx", subject.record)
    assert export_command([str(tmp_path / "S07.xlsx"), "--to", "mot", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "mot cannot be made from a subject workbook" in err and err.count("\n") == 1
    assert export_command([str(tmp_path / "S07.xlsx"), "--to", "fbx", "--out", str(tmp_path)]) == 2
    assert "--to 'fbx'" in capsys.readouterr().err
    (tmp_path / "S07_kinematics.xlsx").write_bytes(b"junk")
    assert export_command([str(tmp_path / "S07_kinematics.xlsx"), "--to", "mot", "--out",
                           str(tmp_path)]) == 2
    assert "not a readable Excel workbook" in capsys.readouterr().err


def test_c3d_export_carries_info_and_events(tmp_path, subject):
    trial = dataclasses.replace(subject.record.trials[1], events=(MarkedEvent("Foot Strike", "Left", 0.5),))
    write_c3d(tmp_path / "x.c3d", trial, rate_hz=100.0, info=subject.record.info)
    info, back = read_c3d(tmp_path / "x.c3d")
    assert info["height_cm"] == subject.record.info["height_cm"]
    # on the C3D's clock, frame f at (f - 1) / rate: the event keeps its place among the frames
    shift = (trial.frame[0] - 1) / 100.0 - trial.time_s[0]
    assert back.events[0].label == "Foot Strike" and back.events[0].context == "Left"
    assert back.events[0].time_s == pytest.approx(0.5 + shift, abs=1e-6)
    np.testing.assert_array_equal(back.frame, trial.frame)
    np.testing.assert_array_equal(np.isnan(back.markers), np.isnan(trial.markers))


def test_a_c3d_that_crashes_ezc3d_or_eats_memory_is_refused_and_the_process_lives(tmp_path):
    path = foreign_c3d(tmp_path / "base.c3d", labels=["A", "B", "C"], points=np.ones((50, 3, 3)),
                       extra=[lambda c: c.add_event([0, 0.5], "Left", "Foot Strike")])
    raw = bytearray(path.read_bytes())
    raw[1173] = 181                 # one byte of the parameter section, found by fuzzing
    bad = tmp_path / "walk01.c3d"
    bad.write_bytes(bytes(raw))
    alone = subprocess.run([sys.executable, "-c", f"import ezc3d; ezc3d.c3d({str(bad)!r})"],
                           capture_output=True, timeout=120)
    assert alone.returncode < 0, "ezc3d read it in a process of its own without crashing"
    with pytest.raises(C3DError, match="the C3D reader crashed on it") as err:
        read_c3d(bad)
    assert str(bad) in str(err.value)
    _, trial = read_c3d(path)          # and the next file reads
    assert trial.markers.shape == (50, 3, 3)
    raw = bytearray(path.read_bytes())
    raw[880] = 172                  # a 4 kB file that makes ezc3d ask for 12 GB
    bad.write_bytes(bytes(raw))
    with pytest.raises(C3DError, match="claims more data than its size can hold"):
        read_c3d(bad)
    raw = bytearray(path.read_bytes())
    raw[609], raw[691] = 12, 149    # two bytes that send ezc3d into a loop that never ends
    bad.write_bytes(bytes(raw))
    with pytest.raises(C3DError, match=r"the C3D reader did not finish in 1 s"):
        _load_isolated(bad, timeout_s=1.0)
    _, trial = read_c3d(path)          # a new reader takes the next file
    assert trial.markers.shape == (50, 3, 3)


def test_mutated_c3d_files_are_read_or_refused_in_one_line(tmp_path):
    base = foreign_c3d(tmp_path / "base.c3d", labels=["A", "B", "C"], points=np.ones((50, 3, 3)),
                       extra=[lambda c: c.add_event([0, 0.5], "Left", "Foot Strike")]).read_bytes()
    rng = np.random.default_rng(2026)
    path = tmp_path / "walk01.c3d"
    outcomes = {"read": 0, "refused": 0}
    for _ in range(60):
        raw = bytearray(base)
        for _ in range(int(rng.integers(1, 6))):
            raw[int(rng.integers(0, 2048))] = int(rng.integers(0, 256))
        path.write_bytes(bytes(raw))
        try:
            _, trial = read_c3d(path)
        except DataFileError as exc:
            assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)
            outcomes["refused"] += 1
        else:
            assert trial.markers.ndim == 3
            outcomes["read"] += 1
    assert outcomes["refused"] > 0 and outcomes["read"] > 0


def test_an_exported_c3d_exports_under_its_subjects_name(tmp_path, capsys):
    """A C3D that mocaplab exported (exports/S07_squat01.c3d) once became
    exports_S07_squat01.trc, named after its folder; its subject is in the file
    (SUBJECTS:NAMES), so it is S07_squat01.trc. A subject workbook asked for MOT says where the
    angles are; a note common to every trial is printed once."""
    from mocaplab.processing.cli.export import export_command

    subject = make_subject("S07", seed=3, duration_s=1.0, activities=("squat", "gait"))
    write_subject_workbook(tmp_path / "S07.xlsx", subject.record)
    assert export_command([str(tmp_path / "S07.xlsx"), "--to", "c3d", "--out", str(tmp_path / "exports")]) == 0
    err = capsys.readouterr().err
    assert all(err.count(line) == 1 for line in err.splitlines() if line.startswith("note: "))
    assert export_command([str(tmp_path / "exports" / "S07_squat01.c3d"), "--to", "trc", "--out",
                           str(tmp_path / "again")]) == 0
    assert [p.name for p in (tmp_path / "again").iterdir()] == ["S07_squat01.trc"]
    assert export_command([str(tmp_path / "S07.xlsx"), "--to", "mot", "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err.strip()
    assert "S07_kinematics.xlsx --to mot" in err and "\n" not in err


def test_the_tidy_tables_lines_are_what_savetxt_writes():
    """results.csv and kinetics.csv are formatted in one operation per block: character for
    character numpy's ``savetxt`` of the same rows (frame numbers, NaN, signs, rounding)."""
    import io

    from mocaplab.processing.formats.results import _lines

    rng = np.random.default_rng(5)
    block = np.column_stack([np.arange(7.0), rng.normal(0, 100, (7, 3)), rng.normal(0, 1e-7, 7)])
    block[2, 1], block[4, 3] = np.nan, -0.0
    fmt = "S01,gait01,%d,%.6f,RKnee,flexion,%.5f,%.4f,%.6g"
    want = io.StringIO()
    np.savetxt(want, block, fmt=fmt)
    assert _lines(fmt, block) == want.getvalue()
    assert _lines(fmt, block[:0]) == ""
