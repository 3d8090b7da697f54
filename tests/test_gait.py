"""Gait events (Zeni et al. 2008) and cycles from trajectories whose events are known exactly:
the pelvis travels at a known speed along any lab direction, and each heel's and toe's position
ahead of it is a cosine whose extremum is the event."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from mocaplab.processing.numerics.gait import (
    FOOT_OFF,
    FOOT_STRIKE,
    cycles,
    detect_events,
    file_events,
    progression,
)
from mocaplab.processing.records import MarkedEvent
from mocaplab.shared.errors import GaitError

RATE, STRIDE, SPEED = 100.0, 1.1, 1200.0          # Hz, s, mm/s
OFF_PCT = 62.0


def walk(direction, seconds=5.3, first_strike=0.23):
    """Trajectories and the true events: right foot strikes at ``first_strike + k * STRIDE``,
    the left half a stride later, each foot off at 62 % of its cycle."""
    t = np.arange(int(seconds * RATE)) / RATE
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    up = np.array([0.0, 1.0, 0.0])
    lateral = np.cross(up, d)
    pelvis = (np.array([300.0, 950.0, -200.0]) + np.outer(SPEED * t, d)
              + np.outer(15 * np.cos(4 * np.pi * t / STRIDE), up)
              + np.outer(20 * np.sin(2 * np.pi * t / STRIDE), lateral))
    heel, toe, truth = {}, {}, []
    for side, shift, lat in (("R", 0.0, 1.0), ("L", 0.5, -1.0)):
        fs = first_strike + shift * STRIDE
        fo = fs + OFF_PCT / 100 * STRIDE
        ahead = 350 * np.cos(2 * np.pi * (t - fs) / STRIDE)
        behind = -300 * np.cos(2 * np.pi * (t - fo) / STRIDE)
        base = pelvis - 880 * up + lat * 90 * lateral
        heel[side] = base + np.outer(ahead, d)
        toe[side] = base + np.outer(behind + 150, d) + 30 * up
        for k in range(-2, 10):
            for kind, when in ((FOOT_STRIKE, fs + k * STRIDE), (FOOT_OFF, fo + k * STRIDE)):
                if t[0] <= when <= t[-1]:
                    truth.append((side, kind, when))
    return t, pelvis, heel, toe, truth


def check(events, truth, t, *, missing=(), within=1 / RATE):
    """Every detected event is a true one ``within`` seconds (a frame); every true event away
    from the edges (a quarter stride) and from ``missing`` spans is detected."""
    for e in events:
        near = [w for s, k, w in truth if s == e.side and k == e.event and abs(w - e.time_s) <= within]
        assert near, f"invented {e}"
    for side, kind, when in truth:
        if when - t[0] < STRIDE / 4 or t[-1] - when < STRIDE / 4:
            continue
        if any(a <= when <= b for a, b in missing):
            continue
        assert any(e.side == side and e.event == kind and abs(e.time_s - when) <= within
                   for e in events), f"missed {side} {kind} at {when:.3f} s"


@pytest.mark.parametrize("direction", [(0, 0, -1), (0, 0, 1), (1, 0, 0), (-1, 0, 1)])
def test_events_within_a_frame_whichever_way_the_subject_walks(direction):
    t, pelvis, heel, toe, truth = walk(direction)
    events = detect_events(t, pelvis, heel, toe)
    check(events, truth, t)
    assert {e.source for e in events} == {"detected"}
    assert len([e for e in events if e.event == FOOT_STRIKE]) >= 6


def test_no_event_is_invented_at_a_trials_edges():
    # the trial starts just after a right strike and ends just before a left one
    t, pelvis, heel, toe, truth = walk((0, 0, -1), seconds=4.4, first_strike=-0.05)
    events = detect_events(t, pelvis, heel, toe)
    check(events, truth, t)
    assert all(e.time_s > 0.1 and e.time_s < t[-1] - 0.1 for e in events)


def test_gaps_left_cost_only_their_events_and_filled_gaps_cost_none():
    t, pelvis, heel, toe, truth = walk((1, 0, 0))
    right_strikes = [w for s, k, w in truth if s == "R" and k == FOOT_STRIKE]
    hole = right_strikes[2]
    left = {k: v.copy() for k, v in heel.items()}
    a, b = int((hole - 0.15) * RATE), int((hole + 0.15) * RATE)
    left["R"][a:b] = np.nan                          # the strike itself is not seen
    check(detect_events(t, pelvis, left, toe), truth, t, missing=[(t[a] - 0.5, t[b] + 0.5)])
    filled = {k: v.copy() for k, v in heel.items()}
    a, b = int((hole - 0.04) * RATE), int((hole + 0.04) * RATE)
    keep = np.r_[0:a, b:len(t)]
    filled["R"][a:b] = CubicSpline(t[keep], heel["R"][keep])(t[a:b])   # as preprocessing fills
    check(detect_events(t, pelvis, filled, toe), truth, t)


def test_a_pelvis_that_does_not_travel_is_refused():
    t, pelvis, heel, toe, _ = walk((0, 0, -1))
    still = pelvis - np.outer(SPEED * t, [0, 0, -1])        # a treadmill
    with pytest.raises(GaitError, match="not walking over ground"):
        detect_events(t, still, heel, toe)


def test_progression_is_the_direction_travelled():
    t, pelvis, *_ = walk((-1, 0, 1))
    np.testing.assert_allclose(progression(pelvis), np.array([-1, 0, 1]) / np.sqrt(2), atol=2e-3)


def test_cycles_give_stride_time_length_speed_and_foot_off():
    direction = (0, 0, -1)
    t, pelvis, heel, toe, truth = walk(direction)
    events = detect_events(t, pelvis, heel, toe)
    found = cycles(events, heel, progression(pelvis))
    assert {c.side for c in found} == {"L", "R"} and len(found) >= 6
    for c in found:
        assert c.stride_time_s == pytest.approx(STRIDE, abs=2 / RATE)
        assert c.foot_off_pct == pytest.approx(OFF_PCT, abs=2 / RATE / STRIDE * 100)
        assert c.stride_length_mm == pytest.approx(SPEED * STRIDE, rel=0.01)
        assert c.speed_m_s == pytest.approx(SPEED / 1000, rel=0.02)


def test_a_trials_own_events_are_taken_at_their_rows():
    t = np.arange(300) / RATE
    marks = (MarkedEvent("Foot Strike", "Left", 0.504), MarkedEvent("Foot Off", "Right", 1.0),
             MarkedEvent("General", "General", 1.2), MarkedEvent("Foot Strike", "Right", 9.0))
    events = file_events(t, marks)
    assert [(e.side, e.event, e.index, e.source) for e in events] == [
        ("L", FOOT_STRIKE, 50, "file"), ("R", FOOT_OFF, 100, "file")]
    assert events[0].time_s == 0.504


def test_the_gait_section_of_a_lab_file():
    from mocaplab.processing.config import default_config, parse_config
    from mocaplab.shared.errors import ConfigError

    base = default_config()
    # the paper's lab analyses its gait trials (issue 41: the README's gait recipes need no lab
    # file); a lab of its own marker set states its own [gait], and enabled = false turns it off
    assert base.gait.trial_types == ("gait",) and base.gait.pelvis == ("Pelvis",)
    assert base.gait.pelvis_body == "Pelvis" and dict(base.gait.feet) == {"L": "LFoot",
                                                                          "R": "RFoot"}
    assert parse_config("[gait]\nenabled = false\n", source="lab.toml", base=base).gait is None
    with pytest.raises(ConfigError, match=r"lab.toml: gait.trial_types: must list at least one "
                                          r"trial type \(enabled = false turns gait analysis off\)"):
        parse_config("[gait]\ntrial_types = []\n", source="lab.toml", base=base)
    lab = parse_config('[gait]\ntrial_types = ["gait", "walk"]\nevents = "detect"\n'
                       'heel = { L = "LHEEL", R = "RHEEL" }\npelvis = "Pelvis"\n',
                       source="lab.toml", base=base)
    assert lab.gait.trial_types == ("gait", "walk") and lab.gait.events == "detect"
    assert dict(lab.gait.heel) == {"L": "LHEEL", "R": "RHEEL"}
    assert dict(lab.gait.toe) == {"L": "LTOE", "R": "RTOE"} and lab.gait.pelvis == ("Pelvis",)
    for text, key in (('events = "auto"', "gait.events"), ('heel = { L = "A" }', "gait.heel.R"),
                      ("pelvis = []", "gait.pelvis"), ('trial_types = ["7"]', "gait.trial_types"),
                      ("stride = 1", "gait.stride")):
        with pytest.raises(ConfigError, match=rf"lab.toml: {key}"):
            parse_config(f"[gait]\n{text}\n", source="lab.toml", base=base)


def test_a_missing_gait_point_is_one_warning_and_the_kinematics_are_written(tmp_path):
    """A gait trial that holds no heel marker at all (a live NDI trial streams no marker of no
    body) keeps its angles and says, in one warning naming the key, that it has no gait
    analysis (issue 41: the default lab analyses gait, so a failure made every such trial,
    and the README's demo, fail)."""
    from python_calamine import CalamineWorkbook

    from mocaplab.processing.cli.batch import batch_command
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.synthetic import make_subject

    s = make_subject("G1", seed=2, duration_s=3.0, activities=("gait",))
    (tmp_path / "in").mkdir()
    write_subject_workbook(tmp_path / "in" / "G1.xlsx", s.record)
    (tmp_path / "lab.toml").write_text('[gait]\npelvis = "Pelvis"\nheel = { L = "LHEEL", R = "RHEE" }\n')
    assert batch_command([str(tmp_path / "in"), "--out", str(tmp_path / "out"), "--config",
                          str(tmp_path / "lab.toml"), "--quiet", "--no-plots", "--jobs", "1"]) == 0
    wb = CalamineWorkbook.from_path(str(tmp_path / "out" / "G1_kinematics.xlsx"))
    assert "gait01" in wb.sheet_names and "events" in wb.sheet_names
    said = [r for r in wb.get_sheet_by_name("warnings").to_python()[1:]
            if "no gait analysis" in " ".join(map(str, r))]
    assert len(said) == 1 and "gait.heel.L: marker 'LHEEL' is not in the trial" in \
        " ".join(map(str, said[0]))
    failures = CalamineWorkbook.from_path(str(tmp_path / "out" / "population.xlsx")) \
        .get_sheet_by_name("failures").to_python()
    assert failures[1:] == []


# --- against the synthetic subject that walks -----------------------------------------------

def walking_subject(**kw):
    from mocaplab.processing.synthetic import make_subject

    return make_subject("W1", seed=kw.pop("seed", 3), duration_s=kw.pop("duration_s", 6.0),
                        activities=("gait",), **kw)


def gait_lab(events="file"):
    from mocaplab.processing.config import default_config, parse_config

    return parse_config(f'[gait]\nevents = "{events}"\npelvis = "Pelvis"\n', source="lab.toml",
                        base=default_config())


# The walker's feet strike and leave the floor when the published curves say (0 % and the
# stance's end); the coordinate method finds each foot strike 2 to 3 % of a cycle early and
# each foot off as late (the heel is furthest ahead of the pelvis just before it lands, the toe
# furthest behind just after it leaves), as Zeni et al. found on people: within 45 ms
CONTACT_S = 0.045


def coordinate_extrema(trial, direction_of=None):
    """The coordinate method's events computed here, independently: the frames where each heel
    is furthest ahead of the pelvis plate's centre along the walk (strikes) and each toe
    furthest behind it (offs), by scipy's peak finder."""
    from scipy.signal import find_peaks

    names = list(trial.marker_names)
    pelvis = trial.markers[:, [names.index(m) for m in ("PA", "PB", "PC", "PD")]].mean(axis=1)
    walk = pelvis[-1] - pelvis[0]
    up = np.array([0.0, 1.0, 0.0])
    walk = walk - (walk @ up) * up
    walk /= np.linalg.norm(walk)
    out = []
    for side in ("L", "R"):
        for kind, marker, sign in ((FOOT_STRIKE, "HEE", 1.0), (FOOT_OFF, "TOE", -1.0)):
            ahead = sign * (trial.markers[:, names.index(side + marker)] - pelvis) @ walk
            peaks, _ = find_peaks(ahead, prominence=200.0)
            out += [(side, kind, float(trial.time_s[i])) for i in peaks]
    return out


@pytest.mark.parametrize("noise, gaps", [(0.0, False), (0.3, True)])
def test_the_walking_subjects_events_are_the_coordinate_extrema_near_its_contacts(noise, gaps):
    from mocaplab.processing.analysis.pipeline import process_subject

    s = walking_subject(noise_mm=noise, gaps=gaps)
    walk = s.walks["gait01"]
    result = process_subject(s.record, gait_lab())
    assert not result.failures
    (tr,) = [t for t in result.trials if t.name == "gait01"]
    assert tr.gait.source == "detected"
    check(tr.gait.events, list(walk.events), tr.time_s, within=CONTACT_S)
    if noise == 0.0:
        check(tr.gait.events, coordinate_extrema(s.record.trials[-1]), tr.time_s,
              within=1.5 / RATE)           # the nearest frame either side


def test_the_walking_subjects_strides_and_curves():
    from mocaplab.processing.analysis.pipeline import process_subject
    from mocaplab.processing.numerics.signal import resample_between

    s = walking_subject(noise_mm=0.0, gaps=False, duration_s=8.0)
    walk = s.walks["gait01"]
    (tr,) = [t for t in process_subject(s.record, gait_lab()).trials if t.name == "gait01"]
    g = tr.gait
    for side in ("L", "R"):
        mine = [c for c in g.cycles if c.side == side]
        assert len(mine) >= 5
        stride = (mine[-1].end_s - mine[0].start_s) / len(mine)
        assert stride == pytest.approx(walk.stride_s, rel=0.01)
        assert 120 / stride == pytest.approx(120 / walk.stride_s, rel=0.01)      # cadence
        length = np.mean([c.stride_length_mm for c in mine])
        assert length == pytest.approx(walk.speed_mm_s * walk.stride_s, rel=0.01)
        assert np.mean([c.speed_m_s for c in mine]) == pytest.approx(walk.speed_mm_s / 1000,
                                                                    rel=0.01)
        # the coordinate method: foot off late, strike early (CONTACT_S)
        assert np.mean([c.foot_off_pct for c in mine]) == pytest.approx(100 * walk.stance, abs=6.0)
    # the curves are the generator's joint motion over each cycle
    truth = s.truth["gait01"]
    for i, c in enumerate(g.cycles):
        expected = resample_between(tr.time_s, truth, c.start_s, c.end_s, 101)
        np.testing.assert_allclose(g.curves[i], expected, atol=1e-6)
    # double support: twice the stance beyond half the cycle (of the events found: each
    # double support is longer by the strike's earliness and the off's lateness, the stance too)
    ds = np.nanmean([tm.double_support_pct for tm in g.timings])
    assert ds == pytest.approx(2 * (np.mean([c.foot_off_pct for c in g.cycles]) - 50), abs=2.0)


@pytest.mark.processes              # the C3D is read in a reader process
def test_a_trials_own_c3d_events_are_used_with_file_and_passed_over_with_detect(tmp_path):
    import dataclasses

    from mocaplab.processing.analysis.pipeline import process_subject
    from mocaplab.processing.formats.c3d import read_c3d, write_c3d

    s = walking_subject(noise_mm=0.0, gaps=False)
    trial = s.record.trials[1]
    shifted = tuple(MarkedEvent("Foot Strike" if k == FOOT_STRIKE else "Foot Off",
                          "Left" if side == "L" else "Right", when + 0.05)
                    for side, k, when in s.walks["gait01"].events if when + 0.05 < trial.time_s[-1])
    on_file = dataclasses.replace(trial, frame=trial.frame + 1, events=shifted)
    write_c3d(tmp_path / "gait01.c3d", on_file, rate_hz=100.0)
    _, read = read_c3d(tmp_path / "gait01.c3d")
    s.record.trials[1] = read
    by_file = process_subject(s.record, gait_lab("file")).trials[1].gait
    assert by_file.source == "file"
    assert [round(e.time_s, 6) for e in by_file.events] == [round(e.time_s, 6) for e in read.events]
    detected = process_subject(s.record, gait_lab("detect")).trials[1].gait
    assert detected.source == "detected"
    shift = read.time_s[0] - trial.time_s[0]                 # the C3D's clock starts at frame 1
    check(detected.events, [(side, k, w + shift) for side, k, w in s.walks["gait01"].events],
          read.time_s, within=CONTACT_S)


@pytest.mark.processes              # a batch of two subjects, and C3D read back
def test_gait_in_the_batchs_workbooks_population_plots_and_exported_c3d(tmp_path):
    import shutil

    import ezc3d
    from python_calamine import CalamineWorkbook

    from mocaplab.processing.cli.batch import batch_command
    from mocaplab.processing.cli.export import export_command
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.synthetic import make_subject

    src = tmp_path / "in"
    src.mkdir()
    subjects = {}
    for i, sid in enumerate(("W1", "W2")):
        s = make_subject(sid, seed=20 + i, duration_s=6.0, activities=("gait",))
        write_subject_workbook(src / f"{sid}.xlsx", s.record)
        subjects[sid] = s
    (tmp_path / "lab.toml").write_text('[gait]\npelvis = "Pelvis"\n')
    out = tmp_path / "out"
    assert batch_command([str(src), "--out", str(out), "--config", str(tmp_path / "lab.toml"),
                          "--quiet", "--jobs", "2"]) == 0
    book = CalamineWorkbook.from_path(str(out / "W1_kinematics.xlsx"))
    events = book.get_sheet_by_name("events").to_python()
    assert events[0] == ["trial", "side", "event", "frame", "time_s", "source"]
    truth = subjects["W1"].walks["gait01"].events
    for row in events[1:]:
        assert row[0] == "gait01" and row[5] == "detected"
        assert any(s == row[1] and k == row[2] and abs(w - row[4]) <= CONTACT_S
                   for s, k, w in truth)
    cycles = book.get_sheet_by_name("gait_cycles").to_python()
    assert cycles[0][:3] == ["trial", "side", "cycle"] and len(cycles) > 8
    curves = book.get_sheet_by_name("cycle_curves").to_python()
    assert len(curves) == 1 + 101 * (len(cycles) - 1)
    pop = CalamineWorkbook.from_path(str(out / "population.xlsx"))
    rows = pop.get_sheet_by_name("spatiotemporal").to_python()
    assert rows[0] == ["trial_type", "parameter", "side", "mean", "sd", "n"]
    table = {(r[1], r[2]): r[3:] for r in rows[1:]}
    speeds = [subjects[s].walks["gait01"].speed_mm_s / 1000 for s in subjects]
    for side in ("L", "R"):
        mean, sd, n = table[("speed_m_s", side)]
        assert n == 2 and mean == pytest.approx(np.mean(speeds), rel=0.01)
        assert table[("cadence_steps_per_min", side)][0] == pytest.approx(
            np.mean([120 / subjects[s].walks["gait01"].stride_s for s in subjects]), rel=0.01)
    assert {r[1] for r in rows[1:]} == {"cadence_steps_per_min", "stride_time_s", "step_time_s",
                                        "stride_length_m", "speed_m_s", "stance_pct",
                                        "double_support_pct"}
    cyc = pop.get_sheet_by_name("cycles_gait").to_python()
    assert cyc[0][:4] == ["percent", "RHip_flexion_mean", "RHip_flexion_sd", "RHip_flexion_n"]
    assert len(cyc) == 102
    assert (out / "plots" / "cycles_gait.png").stat().st_size > 10_000
    # the subject workbook beside its kinematics: the exported C3D carries the events
    shutil.copy(src / "W1.xlsx", out / "W1.xlsx")
    assert export_command([str(out / "W1.xlsx"), "--to", "c3d", "--out", str(tmp_path / "x")]) == 0
    c = ezc3d.c3d(str(tmp_path / "x" / "W1_gait01.c3d"))["parameters"]["EVENT"]
    times = c["TIMES"]["value"]
    got = sorted(zip(c["CONTEXTS"]["value"], c["LABELS"]["value"],
                     np.round(60 * times[0] + times[1], 4)))
    want = sorted(({"L": "Left", "R": "Right"}[r[1]],
                   {"foot_strike": "Foot Strike", "foot_off": "Foot Off"}[r[2]],
                   round(r[4], 4)) for r in events[1:])
    assert got == want


def test_the_recorders_kinematics_has_the_batchs_gait_sheets(tmp_path):
    """The recorder adds a trial's kinematics one trial at a time; with a [gait] lab its gait
    rows are those the batch writes for the same subject."""
    from python_calamine import CalamineWorkbook

    from mocaplab.processing.analysis.pipeline import process_subject
    from mocaplab.processing.formats.books import add_trial_kinematics, write_kinematics_workbook

    s = walking_subject(noise_mm=0.3, gaps=True)
    lab = gait_lab()
    result = process_subject(s.record, lab)
    write_kinematics_workbook(tmp_path / "batch.xlsx", result, lab, "v")
    for tr in result.trials:
        add_trial_kinematics(tmp_path / "rec.xlsx", tr, joints=result.joints, config=lab,
                             version="v", warnings=[], anthropometry=result.anthropometry,
                             anthropometry_trial=result.anthropometry_trial, max_mb=500.0)
    a = CalamineWorkbook.from_path(str(tmp_path / "batch.xlsx"))
    b = CalamineWorkbook.from_path(str(tmp_path / "rec.xlsx"))
    for sheet in ("events", "gait_cycles", "cycle_curves"):
        assert a.get_sheet_by_name(sheet).to_python() == b.get_sheet_by_name(sheet).to_python()
        assert len(a.get_sheet_by_name(sheet).to_python()) > 1


def test_the_recorder_computes_a_gait_trial_as_the_batch_does(tmp_path):
    """The recorder's kinematics of a saved trial come from the batch's own function: with a
    [gait] lab, its events, cycles and cycle curves are the batch's for the same workbook (the
    recorder once had a copy of the batch's pipeline that left the gait analysis out)."""
    from python_calamine import CalamineWorkbook

    from mocaplab.acquisition.services.recorder.capture import OpenTrial
    from mocaplab.acquisition.services.recorder.saving import TrialFiles
    from mocaplab.processing.batch.runner import run_batch

    s = walking_subject(noise_mm=0.3, gaps=True)
    lab = gait_lab("detect")
    (trial,) = [t for t in s.record.trials if t.name == "gait01"]
    rec = tmp_path / "recordings"
    rec.mkdir()
    files = TrialFiles(rec, lab, version="v", kinematics=True, c3d=False)
    assert files.save_trial(OpenTrial("W1", "gait01", 0, None, 0, 3), trial, None).workbooks == [rec / "W1.xlsx"]
    run_batch(rec, tmp_path / "batch", lab, jobs=1, plots=False)
    a = CalamineWorkbook.from_path(str(tmp_path / "batch" / "W1_kinematics.xlsx"))
    b = CalamineWorkbook.from_path(str(rec / "W1_kinematics.xlsx"))
    for sheet in ("gait01", "events", "gait_cycles", "cycle_curves"):
        assert len(b.get_sheet_by_name(sheet).to_python()) > 1, sheet
        assert a.get_sheet_by_name(sheet).to_python() == b.get_sheet_by_name(sheet).to_python()


def test_pelvis_and_foot_angles_against_the_progression():
    from scipy.spatial.transform import Rotation

    from mocaplab.processing.numerics.gait import foot_progression, pelvis_angles, progression_frame

    # a lab with z up, walking along -x: the progression frame's x (right) is +y, z (back) +x
    frame = progression_frame(np.array([-1.0, 0.0, 0.3]), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(frame[:, 2], [1.0, 0.0, 0.0], atol=1e-12)   # made horizontal
    np.testing.assert_allclose(frame[:, 0], [0.0, 1.0, 0.0], atol=1e-12)
    a, b, c = np.radians([[-8.0, 5.0, 12.0], [3.0, -4.0, -20.0]]).T
    rel = Rotation.from_euler("XZY", np.column_stack([a, b, c])).as_matrix()
    got = pelvis_angles(frame @ rel, frame)
    np.testing.assert_allclose(got, np.degrees(np.column_stack([-a, b, c])), atol=1e-9)
    # anterior tilt: the pelvis's up axis leans forward (against the frame's z)
    tipped = Rotation.from_euler("X", [[-10.0]], degrees=True).as_matrix()
    assert pelvis_angles(frame @ tipped, frame)[0, 0] == pytest.approx(10.0)
    # a foot (forward axis -z) turned 15 degrees out on each side
    right_out = Rotation.from_euler("Y", [[-15.0]], degrees=True).as_matrix()  # -z toward +x
    left_out = Rotation.from_euler("Y", [[15.0]], degrees=True).as_matrix()    # toward -x
    forward = np.array([0.0, 0.0, -1.0])
    assert foot_progression(frame @ right_out, frame, forward, "R")[0] == pytest.approx(15.0)
    assert foot_progression(frame @ left_out, frame, forward, "L")[0] == pytest.approx(15.0)
    assert foot_progression(frame @ left_out, frame, forward, "R")[0] == pytest.approx(-15.0)


def test_a_walks_segment_angles_go_in_the_cycle_curves():
    from dataclasses import replace as _replace

    from mocaplab.processing.analysis.pipeline import process_subject
    from mocaplab.processing.config import Gait, default_config
    from mocaplab.processing.synthetic import make_subject

    subject = make_subject("S05", seed=11, activities=("gait",), duration_s=5.0)
    lab = _replace(default_config(), gait=Gait(pelvis=("Pelvis",), pelvis_body="Pelvis",
                                                feet=(("L", "LFoot"), ("R", "RFoot"))))
    result = process_subject(subject.record, lab, path="S05")
    g = result.trials[-1].gait
    assert g.segment_names == ("Pelvis_tilt", "Pelvis_obliquity", "Pelvis_rotation",
                               "LFoot_progression", "RFoot_progression")
    assert g.segment_curves.shape == (len(g.cycles), 101, 5)
    # the walker's pelvis tilts, rises and turns as the published walkers' do (its lab leans
    # by the subject's floor tilt, which the progression frame takes out): each cycle's curves
    # inside their mean +- 2 SD at every 2 %, read on each cycle's own side; each foot's
    # progression on its own cycles only
    from mocaplab.processing.normative import curve as normal

    for i, c in enumerate(g.cycles):
        curve = g.segment_curves[i]
        for k, name in enumerate(("pelvis_tilt", "pelvis_obliquity", "pelvis_rotation")):
            n = normal(name)
            z = (curve[::2, k] - n.mean) / n.sd
            assert np.abs(z).max() < 2.0, (name, c.side, np.abs(z).max())
        own, other = (4, 3) if c.side == "R" else (3, 4)
        # in stance (in early swing the foot points steeply down, and its heading swings)
        assert np.nanmax(np.abs(curve[:55, own])) < 10.0 and np.isnan(curve[:, other]).all()
