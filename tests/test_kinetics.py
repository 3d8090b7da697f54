"""Kinetics through the batch: a C3D of a leg standing bent on a plate, read and processed like
any trial, gives the joint moments of statics worked by hand; contacts that must be left out
are, with their reason; a trial without mass fails its kinetics alone."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from plate_files import channels, corners, plate_c3d
from python_calamine import CalamineWorkbook
from scipy.optimize import brentq

from mocaplab.processing.analysis.kinetics import kinetic_plates
from mocaplab.processing.analysis.pipeline import Layout, process_subject, process_trial
from mocaplab.processing.cli.batch import batch_command
from mocaplab.processing.cli.export import export_command
from mocaplab.processing.cli.sample import sample_command
from mocaplab.processing.config import Gait, default_config, parse_config
from mocaplab.processing.formats.c3d import read_c3d, read_c3d_subject, write_c3d
from mocaplab.processing.numerics.dynamics import DE_LEVA_1996, G
from mocaplab.processing.synthetic import make_subject
from mocaplab.processing.walker import stance_load
from mocaplab.shared.errors import KineticsError

pytestmark = pytest.mark.processes       # C3D files are read in a reader process

LEG_LAB = """
name = "leg"
[bodies.Pelvis]
markers = ["PA", "PB", "PC", "PD"]
[bodies.RThigh]
markers = ["RTA", "RTB", "RTC", "RTD"]
[bodies.RShank]
markers = ["RSA", "RSB", "RSC", "RSD"]
[bodies.RFoot]
markers = ["RFA", "RFB", "RFC", "RFD"]
[virtual_markers]
VRgtrochanter = "RThigh"
VRLKnee = "RThigh"
VRMKnee = "RThigh"
VRLAnkle = "RShank"
VRMAnkle = "RShank"
[joints.RHip]
reference = "Pelvis"
moving = "RThigh"
[joints.RKnee]
reference = "RThigh"
moving = "RShank"
[joints.RAnkle]
reference = "RShank"
moving = "RFoot"
[kinetics]
cutoff_hz = 1000.0          # no filter: the statics are exact
feet = { R = "RFoot" }
[kinetics.segments.RFoot]
body = "RFoot"
proximal = "RHEE"
distal = "RTOE"
table = "foot"
[kinetics.segments.RShank]
body = "RShank"
proximal = ["VRLKnee", "VRMKnee"]
distal = ["VRLAnkle", "VRMAnkle"]
table = "shank"
[kinetics.segments.RThigh]
body = "RThigh"
proximal = "VRgtrochanter"
distal = ["VRLKnee", "VRMKnee"]
table = "thigh"
"""

MASS = 80.0
HIP, KNEE, ANKLE = np.array([0.0, 0, 900]), np.array([100.0, 0, 520]), np.array([0.0, 0, 80])
HEEL, TOE = np.array([-50.0, 0, 30]), np.array([150.0, 0, 30])
COP, WEIGHT, FREE = np.array([60.0, 0, 0]), 700.0, 2.0        # mm, N, N m on the foot
FRAMES, LOADED = 30, slice(5, 25)


def cluster(origin):
    """A body's four markers, its technical frame x = lab +y, y = lab +z (so z = lab +x)."""
    o = np.asarray(origin, float)
    return [o, o + (0, 60, 0), o + (0, 0, 60), o + (0, 60, 60)]


def standing_leg_points():
    labels, pts = [], []
    for _body, prefix, origin in (("Pelvis", "P", (0, 50, 950)), ("RThigh", "RT", (50, 60, 700)),
                                 ("RShank", "RS", (50, 60, 300)), ("RFoot", "RF", (50, 60, 60))):
        labels += [f"{prefix}{c}" for c in "ABCD"]
        pts += cluster(origin)
    named = {"VRgtrochanter": HIP, "VRLKnee": KNEE + (0, 50, 0), "VRMKnee": KNEE - (0, 50, 0),
             "VRLAnkle": ANKLE + (0, 35, 0), "VRMAnkle": ANKLE - (0, 35, 0), "RHEE": HEEL,
             "RTOE": TOE}
    labels += list(named)
    pts += list(named.values())
    return labels, np.tile(np.array(pts), (FRAMES, 1, 1))


def standing_trial(tmp_path, *, mass=MASS, centre=(50.0, 0.0, 0.0), name="stand01", extra=None):
    m = FRAMES * 10
    load = np.zeros(m)
    load[LOADED.start * 10:LOADED.stop * 10] = 1.0         # loaded from frame 5 to 24
    force = -WEIGHT * load[:, None] * np.array([0.0, 0.0, 1.0])   # on the plate: down
    point = np.tile(COP, (m, 1))
    free = -FREE * 1000.0 * load                            # on the plate, N mm about +z
    origin = np.array([0.0, 0.0, 40.0])
    centre = np.asarray(centre)
    plate = (2, corners(centre), origin, channels(2, force, point, free, origin, centre=centre),
             None)
    labels, pts = standing_leg_points()
    folder = tmp_path / "S01"
    folder.mkdir(parents=True, exist_ok=True)
    return plate_c3d(folder / f"{name}.c3d", [plate], labels=labels, points=pts, frames=FRAMES,
                     mass_kg=mass, extra=extra)


def statics(joint):
    """The hand-worked moment about +y at a joint, N m: M = sum of x lever times vertical force
    over the ground reaction and the weights of the segments below (all forces vertical)."""
    segments = {"foot": (HEEL, TOE), "shank": (KNEE, ANKLE), "thigh": (HIP, KNEE)}
    below = {"ankle": ["foot"], "knee": ["foot", "shank"], "hip": ["foot", "shank", "thigh"]}
    centre = {"ankle": ANKLE, "knee": KNEE, "hip": HIP}[joint] / 1000.0
    m = (COP[0] / 1000.0 - centre[0]) * WEIGHT
    for seg in below[joint]:
        p = DE_LEVA_1996[f"male_{seg}"]
        prox, dist = (v / 1000.0 for v in segments[seg])
        com = prox + p.com * (dist - prox)
        m += (com[0] - centre[0]) * (-p.mass * MASS * G)
    return m


def test_a_leg_standing_bent_on_a_plate_has_the_moments_of_statics(tmp_path):
    path = standing_trial(tmp_path)
    lab = parse_config(LEG_LAB, source="leg.toml")
    record = read_c3d_subject(path.parent, [str(path)])
    result = process_subject(record, lab, path=str(path.parent))
    assert result.failures == [] and result.warnings == []
    k = result.trials[0].kinetics
    assert [c.side for c in k.contacts] == ["R"]
    assert (k.contacts[0].start, k.contacts[0].end) == (LOADED.start, LOADED.stop)
    rows = np.arange(FRAMES)[LOADED]
    for joint, name in (("ankle", "RAnkle"), ("knee", "RKnee"), ("hip", "RHip")):
        expected = np.array([statics(joint), 0.0, -FREE]) / MASS   # flexion, abduction, rotation
        np.testing.assert_allclose(k.moments[name][rows], np.tile(expected, (len(rows), 1)),
                                   rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(k.powers[name][rows], 0.0, atol=1e-9)
    np.testing.assert_allclose(k.grf["R"][rows], np.tile([0, 0, WEIGHT / MASS], (len(rows), 1)),
                               atol=1e-5)
    np.testing.assert_allclose(k.cop["R"][rows], np.tile(COP, (len(rows), 1)), atol=1e-3)
    assert (k.grf["R"][:LOADED.start] == 0).all() and np.isnan(k.cop["R"][:LOADED.start]).all()
    # the ankle's moment is the body weight's lever arm less the foot's weight's
    assert statics("ankle") == pytest.approx(0.060 * WEIGHT - 0.0383 * 0.0137 * MASS * G)


def test_a_foot_partly_off_the_plate_leaves_its_contact_out(tmp_path):
    # the plate moved so that the toe (x = 150 mm) lies beyond its front edge
    path = standing_trial(tmp_path, centre=(-90.0, 0.0, 0.0))
    lab = parse_config(LEG_LAB, source="leg.toml")
    result = process_subject(read_c3d_subject(path.parent, [str(path)]), lab,
                             path=str(path.parent))
    assert len(result.trials) == 1 and result.trials[0].kinetics is None
    (trial, failure), = result.failures
    assert trial == "stand01" and "\n" not in failure
    assert failure.endswith("kinetics: no valid contact (plate 1 frames 6-25: a foot partly off "
                            "the plate)")


def test_a_subject_without_a_mass_has_angles_but_no_kinetics(tmp_path):
    path = standing_trial(tmp_path, mass=None)
    lab = parse_config(LEG_LAB, source="leg.toml")
    result = process_subject(read_c3d_subject(path.parent, [str(path)]), lab,
                             path=str(path.parent))
    assert len(result.trials) == 1 and np.isfinite(result.trials[0].angles).all()
    (_, failure), = result.failures
    assert failure.endswith("kinetics: the subject has no body mass (subject info mass_kg)")


def test_the_batch_writes_moments_powers_and_ground_reactions_in_the_trial_sheet(tmp_path):
    path = standing_trial(tmp_path / "in")
    lab = tmp_path / "leg.toml"
    lab.write_text(LEG_LAB)
    assert batch_command([str(path.parent.parent), "--out", str(tmp_path / "out"), "--quiet",
                          "--no-plots", "--jobs", "1", "--config", str(lab)]) == 0
    book = CalamineWorkbook.from_path(str(tmp_path / "out" / "S01_kinematics.xlsx"))
    rows = book.get_sheet_by_name("stand01").to_python()
    header = rows[0]
    assert header[-18:] == [f"{j}_moment_{c}" for j in ("RAnkle", "RKnee", "RHip")
                            for c in ("flexion", "abduction", "rotation")] + [
        "RAnkle_power", "RKnee_power", "RHip_power", "R_grf_x", "R_grf_y", "R_grf_z",
        "R_cop_x", "R_cop_y", "R_cop_z"]
    row = dict(zip(header, rows[1 + 10]))
    assert row["RKnee_moment_flexion"] == pytest.approx(statics("knee") / MASS, rel=1e-5)
    assert row["R_grf_z"] == pytest.approx(WEIGHT / MASS, rel=1e-6)
    first = dict(zip(header, rows[1]))
    assert first["R_grf_z"] == 0 and first["R_cop_x"] in ("", None)
    # the angles' exports leave the moments out
    assert export_command([str(tmp_path / "out" / "S01_kinematics.xlsx"), "--to", "mot",
                           "--out", str(tmp_path / "mot")]) == 0
    header = (tmp_path / "mot" / "S01_stand01.mot").read_text().splitlines()[6].split("\t")
    assert header[0] == "time" and len(header) == 1 + 9
    assert not [h for h in header if "moment" in h]


@pytest.mark.parametrize("bad, message", [
    ("TYPE", "its type (FORCE_PLATFORM:TYPE entry 1) is nan, not a whole number"),
    ("CHANNEL", "FORCE_PLATFORM:CHANNEL entry 6 is inf, not a whole number"),
    ("CHANNEL3", "FORCE_PLATFORM:CHANNEL has 3 dimensions (a plate's channels by the plates: "
                 "two)"),
])
def test_a_plate_parameter_that_is_no_number_costs_that_trials_kinetics_alone(tmp_path, capsys,
                                                                             bad, message):
    # issue 39, item 6: a NaN TYPE or CHANNEL raised out of the reader, losing the whole subject
    # (the standing trial's angles too), and export printed a 40-line traceback
    values = {"TYPE": np.array([np.nan]),
              "CHANNEL": np.array([[1.0], [2.0], [3.0], [4.0], [5.0], [np.inf]]),
              "CHANNEL3": np.arange(1.0, 7.0).reshape(6, 1, 1)}[bad]
    name = bad.rstrip("3")
    good = standing_trial(tmp_path / "in")
    broken = standing_trial(tmp_path / "in", name="stand02", extra=[
        lambda c: c.add_parameter("FORCE_PLATFORM", name, values)])
    lab = tmp_path / "leg.toml"
    lab.write_text(LEG_LAB)
    code = batch_command([str(good.parent.parent), "--out", str(tmp_path / "out"), "--quiet",
                          "--no-plots", "--jobs", "1", "--config", str(lab)])
    assert code == 1                              # a trial's kinetics failed, said in the table
    book = CalamineWorkbook.from_path(str(tmp_path / "out" / "S01_kinematics.xlsx"))
    assert {"stand01", "stand02"} <= set(book.sheet_names)
    rows = book.get_sheet_by_name("stand01").to_python()
    row = dict(zip(rows[0], rows[1 + 10]))
    assert row["RKnee_moment_flexion"] == pytest.approx(statics("knee") / MASS, rel=1e-5)
    population = CalamineWorkbook.from_path(str(tmp_path / "out" / "population.xlsx"))
    failures = population.get_sheet_by_name("failures").to_python()
    said = [r for r in failures[1:] if r[1] == "stand02"]
    assert len(said) == 1 and said[0][2].endswith(f"{broken}: force plate 1: {message}")
    capsys.readouterr()
    assert export_command([str(broken), "--to", "trc,mot", "--out", str(tmp_path / "x"),
                           "--config", str(lab)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"mocaplab export: {broken}: no external loads: kinetics: force plate 1: "
                   f"{message}"]
    assert (tmp_path / "x" / "S01_stand02.trc").is_file()        # the markers are exported


def walking_with_plates(cutoff_hz=None):
    subject = make_subject("S02", seed=3, activities=("gait",), duration_s=6.0, plates=True,
                           noise_mm=0.0, gaps=False)
    lab = replace(default_config(), gait=Gait(pelvis=("Pelvis",)))
    if cutoff_hz:
        lab = replace(lab, kinetics=replace(lab.kinetics, cutoff_hz=cutoff_hz))
    return subject, process_subject(subject.record, lab, path="S02")


def test_a_walk_over_two_plates_puts_each_load_on_its_foot():
    subject, result = walking_with_plates(cutoff_hz=1000.0)      # unfiltered: exact
    assert result.failures == [] and result.warnings == []
    trial, tr = subject.record.trials[-1], result.trials[-1]
    k = tr.kinetics
    assert [(c.plate, c.side) for c in k.contacts] == [(0, "R"), (1, "L")]
    walk = subject.walks[trial.name]
    stance = walk.stance * walk.stride_s
    weight = subject.record.info["mass_kg"] * G
    for c in k.contacts:
        strike = min((w for s, e, w in walk.events if s == c.side and e == "foot_strike"),
                     key=lambda w: abs(w - trial.time_s[c.start]))
        rows = np.arange(c.start, c.end)
        vertical, _ = stance_load((trial.time_s[rows] - strike) / stance, weight)
        up = lab_vertical(trial)
        np.testing.assert_allclose(k.grf[c.side][rows] @ up * subject.record.info["mass_kg"],
                                   vertical, rtol=1e-9, atol=1e-6)
    # off the contacts: no load in swing (zero), and an unknown one where the foot stands on
    # the floor off the plates (blank, issue 41, item 5), by the walk's own stance phases
    t = trial.time_s
    for side in ("L", "R"):
        on = np.zeros(len(t), dtype=bool)
        for c in k.contacts:
            if c.side == side:
                on[c.start:c.end] = True
        strikes = sorted(w for s_, e, w in walk.events if s_ == side and e == "foot_strike")
        stance_mid = np.zeros(len(t), dtype=bool)
        swing_mid = np.zeros(len(t), dtype=bool)
        for w in strikes:
            stance_mid |= (t > w + 0.08) & (t < w + stance - 0.08)
            swing_mid |= (t > w + stance + 0.08) & (t < w + walk.stride_s - 0.08)
        grf = k.grf[side]
        assert (stance_mid & ~on).any() and (swing_mid & ~on).any()
        assert np.isnan(grf[stance_mid & ~on]).all()
        assert np.isnan(k.moments[f"{side}Knee"][stance_mid & ~on]).all()
        assert (grf[swing_mid & ~on] == 0).all()
        assert np.isfinite(k.moments[f"{side}Knee"][swing_mid | on]).all()


def _replan(trial, number, corners_of):
    """The trial with plate ``number``'s corners replaced (its load, in lab axes, unchanged)."""
    from mocaplab.processing.numerics.plates import PlateGeometry

    plates = [replace(p, geometry=PlateGeometry(p.geometry.kind, corners_of(p.geometry),
                                                p.geometry.origin))
              if p.number == number else p for p in trial.plates]
    return replace(trial, plates=tuple(plates))


def _tilted(g, degrees=30.0):
    a = np.radians(degrees)
    x = g.axes[:, 0]                                     # about the plate's own x axis
    k = np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])
    r = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
    return (g.corners - g.centre) @ r.T + g.centre


# issue 39, item 8: a plate that does not lie in the floor (mirrored corners, a tilted surface)
# decided the lab's vertical with the others, turning the other leg's kinetics wrong; now it
# never decides it, its load is left out by name, and the other plates' kinetics are as before
@pytest.mark.parametrize("how, number, reason", [
    ("mirrored", 2, "its corners are numbered the wrong way round (mirrored): its z axis points "
                    "up, where a plate's points down into the floor"),
    ("tilted", 2, "its surface is 30 degrees off the lab's floor (at most 10)"),
    ("tilted", 1, "its surface is 30 degrees off the lab's floor (at most 10)"),
], ids=["mirrored", "tilted", "first-tilted"])
def test_a_plate_out_of_the_floor_is_refused_and_the_others_kinetics_unchanged(how, number,
                                                                               reason):
    subject, result = walking_with_plates(cutoff_hz=1000.0)
    trial = subject.record.trials[-1]
    fix = (lambda g: g.corners[[0, 3, 2, 1]]) if how == "mirrored" else _tilted
    subject.record.trials[-1] = _replan(trial, number, fix)
    lab = replace(default_config(), gait=Gait(pelvis=("Pelvis",)))
    lab = replace(lab, kinetics=replace(lab.kinetics, cutoff_hz=1000.0))
    again = process_subject(subject.record, lab, path="S02")
    before, after = result.trials[-1].kinetics, again.trials[-1].kinetics
    sides = {1: "R", 2: "L"}
    kept, lost = sides[3 - number], sides[number]
    assert sorted((c.plate, c.side, c.reason) for c in after.contacts) == sorted(
        [(number - 1, None, f"the plate is refused: {reason}"), (2 - number, kept, "")],
        key=str)
    for joint in ("Ankle", "Knee", "Hip"):
        np.testing.assert_allclose(after.moments[kept + joint], before.moments[kept + joint],
                                   atol=1e-9)
    np.testing.assert_allclose(after.grf[kept], before.grf[kept], atol=1e-9)
    # no load applied to the other foot; on the refused plate it is unknown, so blank
    assert not np.nan_to_num(after.grf[lost]).any()
    refused = next(c for c in after.contacts if c.side is None)
    # (its middle half, where the foot stands still: a heel lands moving, a toe leaves so)
    quarter = (refused.end - refused.start) // 4
    assert np.isnan(after.grf[lost][refused.start + quarter:refused.end - quarter]).all()
    said = [w for w in again.warnings if f"force plate {number}" in w]
    assert len(said) == 1 and reason in said[0]


def test_collinear_corners_are_refused_by_name():
    from mocaplab.processing.numerics.plates import corner_problem

    line = np.array([[0.0, 0, 0], [300.0, 0, 0], [600.0, 0, 0], [900.0, 0, 0]])
    # before: their normal was NaN, so every comparison was false and the corners passed
    assert corner_problem(line) == "they are collinear (corners 2, 1 and 4 make no corner of a plate)"
    assert corner_problem(corners()) is None


def lab_vertical(trial):
    n = np.mean([p.geometry.axes[:, 2] for p in trial.plates], axis=0)
    return -n / np.linalg.norm(n)                       # the plates' z points down


def test_force_plate_events_lie_at_the_plates_crossings_and_every_event_near_the_truth():
    subject, result = walking_with_plates()
    trial, gait = subject.record.trials[-1], result.trials[-1].gait
    assert gait.source == "force_plate"
    walk = subject.walks[trial.name]
    stance = walk.stance * walk.stride_s
    weight = subject.record.info["mass_kg"] * G
    frame_s = 1.0 / subject.record.meta["rate_hz"]
    plate = [e for e in gait.events if e.source == "force_plate"]
    assert sorted((e.side, e.event) for e in plate) == [
        ("L", "foot_off"), ("L", "foot_strike"), ("R", "foot_off"), ("R", "foot_strike")]
    for e in plate:
        strike = min((w for s, kind, w in walk.events if s == e.side and kind == "foot_strike"
                      and w <= e.time_s + 0.05), key=lambda w: abs(w - e.time_s + (
                          stance if e.event == "foot_off" else 0)))
        # the plate's own crossing of the event threshold (10 N), from the load's formula
        tau = brentq(lambda x: stance_load(np.array([x]), weight)[0][0] - 10.0,
                     *((1e-9, 0.5) if e.event == "foot_strike" else (0.5, 1 - 1e-9)))
        assert abs(e.time_s - (strike + tau * stance)) <= frame_s
    others = [e for e in gait.events if e.source != "force_plate"]
    assert others and {e.source for e in others} == {"calibrated"}
    for e in gait.events:           # every event within 20 ms of the walk's own
        truth = min(abs(w - e.time_s) for s, kind, w in walk.events
                    if s == e.side and kind == e.event)
        assert truth <= 0.020, (e, truth)


def test_a_sample_cohort_of_c3d_trials_has_kinetics_in_its_gait_trials(tmp_path):
    assert sample_command([str(tmp_path / "in"), "--subjects", "1", "--format", "c3d",
                           "--duration", "4", "--activities", "squat,gait", "--jobs", "1"]) == 0
    assert sorted(p.name for p in (tmp_path / "in" / "S001").iterdir()) == [
        "gait01.c3d", "squat01.c3d", "static.c3d"]
    _, gait = read_c3d(tmp_path / "in" / "S001" / "gait01.c3d")
    assert len(gait.plates) == 2
    lab = tmp_path / "gait.toml"
    lab.write_text('[gait]\npelvis = "Pelvis"\n')
    assert batch_command([str(tmp_path / "in"), "--out", str(tmp_path / "out"), "--quiet",
                          "--jobs", "1", "--config", str(lab)]) == 0
    out = tmp_path / "out"
    book = CalamineWorkbook.from_path(str(out / "S001_kinematics.xlsx"))
    sheet = book.get_sheet_by_name("gait01").to_python()
    gait_header = sheet[0]
    squat_header = book.get_sheet_by_name("squat01").to_python()[0]
    assert "RKnee_moment_flexion" in gait_header and "L_grf_z" in gait_header
    assert not [h for h in squat_header if "moment" in h or "grf" in h]
    # the tidy table holds the sheet's moments and powers, one quantity a row
    rows = [line.split(",") for line in (out / "kinetics.csv").read_text().splitlines()]
    assert rows[0] == ["subject", "trial", "frame", "time_s", "joint", "quantity", "value"]
    col = gait_header.index("RKnee_power")
    tidy = [float(r[6]) for r in rows[1:] if r[4] == "RKnee" and r[5] == "power" and r[6]]
    sheet_values = [r[col] for r in sheet[1:] if r[col] not in ("", None)]
    assert len(tidy) == len(sheet_values) > 0
    np.testing.assert_allclose(tidy, sheet_values, rtol=1e-5, atol=1e-9)
    # population.xlsx: per-cycle moment and power bands over the cycles on a plate
    pop = CalamineWorkbook.from_path(str(out / "population.xlsx"))
    kin = pop.get_sheet_by_name("cycles_gait").to_python()
    first = kin[0].index("LAnkle_moment_flexion_mean")
    assert len(kin) == 1 + 101 and kin[0][first:first + 3] == [
        "LAnkle_moment_flexion_mean", "LAnkle_moment_flexion_sd", "LAnkle_moment_flexion_n"]
    n_col = kin[0].index("RKnee_power_n")
    # one subject, up to the cycle's end: its next strike lands off the plates, where the
    # foot's load is unknown and its moments blank (docs/kinetics.md)
    assert {r[n_col] for r in kin[1:98]} == {1}
    assert (out / "plots" / "kinetics_gait.png").stat().st_size > 10_000


def test_external_loads_go_to_opensim_as_computed(tmp_path):
    opensim = pytest.importorskip("opensim")
    subject = make_subject("S03", seed=4, activities=("gait",), duration_s=5.0, plates=True)
    trial = subject.record.trials[-1]
    folder = tmp_path / "S03"
    folder.mkdir()
    write_c3d(folder / "gait01.c3d", trial, rate_hz=100.0, info=subject.record.info)
    assert export_command([str(folder / "gait01.c3d"), "--to", "mot", "--out",
                           str(tmp_path / "o")]) == 0
    # what the batch computes of the same file: the ground's reaction on each foot
    record = read_c3d_subject(folder, [str(folder / "gait01.c3d")])
    lab = default_config()
    layout = Layout.from_config(lab)
    _, clean = process_trial(record.trials[0], lab, layout, path="x", known_local={})
    plates = kinetic_plates(record.trials[0], clean, layout.names, lab, where="x", max_gap_s=0.2)
    table = opensim.TimeSeriesTable(str(tmp_path / "o" / "S03_gait01_grf.mot"))
    labels = list(table.getColumnLabels())
    got = table.getMatrix().to_numpy()
    assert table.getTableMetaDataAsString("inDegrees") == "no"
    np.testing.assert_allclose(np.asarray(table.getIndependentColumn()), record.trials[0].time_s)
    for side in ("L", "R"):
        load = plates.loads[side]
        s = side.lower()
        cols = [labels.index(f"{s}_ground_force_v{a}") for a in "xyz"]
        np.testing.assert_allclose(got[:, cols], load.force, rtol=1e-12, atol=1e-9)
        cols = [labels.index(f"{s}_ground_force_p{a}") for a in "xyz"]
        np.testing.assert_allclose(got[load.loaded][:, cols], load.cop[load.loaded] / 1000.0,
                                   rtol=1e-12, atol=1e-12)
        cols = [labels.index(f"{s}_ground_torque_{a}") for a in "xyz"]
        np.testing.assert_allclose(got[:, cols], load.free_moment / 1000.0, atol=1e-12)
        assert load.loaded.sum() > 50 and np.abs(load.force[load.loaded]).max() > 500
    # OpenSim reads the setup that applies them to the feet
    loads = opensim.ExternalLoads(str(tmp_path / "o" / "S03_gait01_grf.xml"), True)
    assert loads.getSize() == 2
    assert {loads.get(i).get_applied_to_body() for i in range(2)} == {"calcn_l", "calcn_r"}


# A leg moving in the sagittal plane (x forward, z up, turning about +y) over a plate, on
# analytic trajectories: the hip translates, thigh, shank and foot turn by known angles.
SWING_N, SWING_LOADED = 300, slice(30, 270)
SWING_LAB = LEG_LAB + '\n[kinetics.assign]\nswing01 = ["R"]\n'


def r_y(phi):
    """Rotations about +y, ``(n, 3, 3)``, and their first and second derivatives in phi."""
    c, s, z, o = np.cos(phi), np.sin(phi), 0 * phi, 0 * phi + 1
    rot = np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], 1)
    d1 = np.stack([np.stack([-s, z, c], -1), np.stack([z, z, z], -1), np.stack([-c, z, -s], -1)], 1)
    d2 = np.stack([np.stack([-c, z, -s], -1), np.stack([z, z, z], -1), np.stack([s, z, -c], -1)], 1)
    return rot, d1, d2


def swing():
    """Every point (m) with its acceleration, each body's angle and its rates, and the feet's
    load, all analytic."""
    t = np.arange(SWING_N) / 100.0
    w = 2 * np.pi * 0.8

    def sine(mean, amp, phase):
        return (mean + amp * np.sin(w * t + phase), amp * w * np.cos(w * t + phase),
                -amp * w * w * np.sin(w * t + phase))

    hip = np.column_stack([0.2 + 0.3 * t, 0 * t, 0.9 + 0.01 * np.sin(2 * np.pi * t)])
    hip_acc = np.column_stack([0 * t, 0 * t, -0.01 * (2 * np.pi) ** 2 * np.sin(2 * np.pi * t)])
    angles = {"RThigh": sine(0.1, 0.3, 0.0), "RShank": sine(-0.2, 0.4, 0.7),
              "RFoot": sine(0.0, 0.2, 1.3), "Pelvis": (0 * t, 0 * t, 0 * t)}
    pts, accs = {}, {}

    def attach(name, base, base_acc, body, local):
        """A point fixed in ``body`` at ``local`` (m) from ``base``."""
        phi, dphi, ddphi = angles[body]
        rot, d1, d2 = r_y(phi)
        pts[name] = base + rot @ local
        accs[name] = base_acc + ((ddphi[:, None, None] * d1 + (dphi ** 2)[:, None, None] * d2)
                                 @ local)
        return pts[name], accs[name]

    pts["hip"], accs["hip"] = hip, hip_acc
    knee, knee_acc = attach("knee", hip, hip_acc, "RThigh", np.array([0, 0, -0.42]))
    ankle, ankle_acc = attach("ankle", knee, knee_acc, "RShank", np.array([0, 0, -0.40]))
    attach("heel", ankle, ankle_acc, "RFoot", np.array([-0.05, 0, -0.05]))
    attach("toe", ankle, ankle_acc, "RFoot", np.array([0.15, 0, -0.05]))
    markers = {}
    for body, prefix, base, base_acc in (("Pelvis", "P", hip, hip_acc),
                                         ("RThigh", "RT", hip, hip_acc),
                                         ("RShank", "RS", knee, knee_acc),
                                         ("RFoot", "RF", ankle, ankle_acc)):
        for c, off in zip("ABCD", ((0, 0, 0), (0, 0.06, 0), (0, 0, 0.06), (0, 0.06, 0.06))):
            local = np.array([0.05, 0.06, -0.1]) + off
            markers[f"{prefix}{c}"] = attach(f"{prefix}{c}", base, base_acc, body, local)[0]
    for name, point, side in (("VRLKnee", "knee", 0.05), ("VRMKnee", "knee", -0.05),
                              ("VRLAnkle", "ankle", 0.035), ("VRMAnkle", "ankle", -0.035)):
        markers[name] = pts[point] + np.array([0, side, 0])
    markers.update({"VRgtrochanter": pts["hip"], "RHEE": pts["heel"], "RTOE": pts["toe"]})
    on = np.zeros(SWING_N)
    on[SWING_LOADED] = 1.0
    force = on[:, None] * np.column_stack([80 * np.sin(3 * t), 0 * t, 500 + 200 * np.sin(2 * t)])
    cop = np.column_stack([0.05 + 0.1 * t, 0 * t, 0 * t])         # in the leg's plane
    free = on * 3.0 * np.cos(2 * t)
    return t, pts, accs, angles, markers, (force, cop, free)


def swing_closed_form():
    """The planar Newton-Euler of the lab's segments (de Leva's rows by body mass, the inertia
    about the sagittal axis from the mean transverse radius), in scalars: each joint's moment
    about +y and its power; every joint carries the free moment about +z reversed."""
    t, pts, accs, angles, _, (force, cop, free) = swing()
    gravity = np.array([0.0, 0.0, -G])

    def cross_y(r, f):
        return r[:, 2] * f[:, 0] - r[:, 0] * f[:, 2]

    out = {}
    f_d, m_d, at_d = force, np.zeros(len(t)), cop
    for row, body, prox, dist, joint, above in (
            ("foot", "RFoot", "heel", "toe", "ankle", "RShank"),
            ("shank", "RShank", "knee", "ankle", "knee", "RThigh"),
            ("thigh", "RThigh", "hip", "knee", "hip", "Pelvis")):
        p = DE_LEVA_1996[f"male_{row}"]
        m = p.mass * MASS
        length = np.linalg.norm(pts[dist][0] - pts[prox][0])
        inertia = m * (0.5 * (p.radii[0] + p.radii[1]) * length) ** 2
        com = pts[prox] + p.com * (pts[dist] - pts[prox])
        com_acc = accs[prox] + p.com * (accs[dist] - accs[prox])
        f_p = m * (com_acc - gravity) - f_d
        m_p = (inertia * angles[body][2] - m_d - cross_y(at_d - com, f_d)
               - cross_y(pts[joint] - com, f_p))
        out[joint] = (m_p, m_p * (angles[body][1] - angles[above][1]), angles[body][0])
        f_d, m_d, at_d = -f_p, -m_p, pts[joint]
    return out, free


def swing_c3d(tmp_path):
    t, _, _, _, markers, (force, cop, free) = swing()
    labels = list(markers)
    points = np.stack([markers[m] for m in labels], axis=1) * 1000.0
    per = 10
    up = np.repeat(np.arange(SWING_N), per)                 # each frame's load held 10 samples
    origin = np.array([0.0, 0.0, 40.0])
    centre = np.array([300.0, 0.0, 0.0])
    plate = (2, corners(centre), origin,
             channels(2, -force[up], cop[up] * 1000.0, -free[up] * 1000.0, origin,
                      centre=centre), None)
    folder = tmp_path / "S09"
    folder.mkdir()
    path = plate_c3d(folder / "swing01.c3d", [plate], labels=labels, points=points,
                     frames=SWING_N, mass_kg=MASS)
    return path, labels, points


def test_a_moving_leg_over_a_plate_has_the_closed_form_moments_and_powers_end_to_end(tmp_path):
    """A synthetic C3D of a leg turning on known trajectories, with a known load at a known
    point of its plate as analog channels, read and processed as any trial: its moments and
    powers are the planar closed form's, to 1e-6 of their peaks with the markers as computed
    (measured: 4e-8 and 2e-7), and to what the C3D's float32 markers allow with its own (3e-5
    mm of rounding on a 60 mm cluster, differentiated twice: measured 3e-5 and 2e-4)."""
    path, labels, exact = swing_c3d(tmp_path)
    lab = parse_config(SWING_LAB, source="leg.toml")
    expected, free = swing_closed_form()
    inner = np.arange(SWING_N)[20:-20]                       # the spline's end knots aside
    contact_end = 270                                        # the load's last frame + 1
    for markers, tol, tol_power in (("computed", 1e-6, 1e-6), ("as stored", 1e-4, 1e-3)):
        record = read_c3d_subject(path.parent, [str(path)])
        trial = record.trials[0]
        assert list(trial.marker_names) == labels
        if markers == "computed":
            trial.markers[:] = exact                         # float64, not the file's float32
        result = process_subject(record, lab, path=str(path.parent))
        assert result.failures == [], result.failures
        k = result.trials[0].kinetics
        # the foot lingers low and slow beside the plate for a few frames after its load ends:
        # standing, by the rule, where no plate measures it, so its kinetics are blank there
        # (issue 41, item 5); everywhere else the closed form's
        blank = np.flatnonzero(np.isnan(k.moments["RAnkle"][:, 0]))
        assert len(blank) <= 10 and (blank >= contact_end).all(), blank
        known = np.setdiff1d(np.arange(SWING_N), blank)
        inner = np.intersect1d(np.arange(SWING_N)[20:-20], known)
        for joint, name in (("ankle", "RAnkle"), ("knee", "RKnee"), ("hip", "RHip")):
            moment, power, phi = (v[inner] for v in expected[joint])
            got = k.moments[name][inner] * MASS
            peak = np.abs(moment).max()
            np.testing.assert_allclose(got[:, 0], moment, rtol=0, atol=tol * peak,
                                       err_msg=f"{name} flexion, markers {markers}")
            # the free moment about +z, reversed, along the moving body's z and y axes
            np.testing.assert_allclose(got[:, 1], free[inner] * np.sin(phi), rtol=0,
                                       atol=tol * peak, err_msg=f"{name} abduction")
            np.testing.assert_allclose(got[:, 2], -free[inner] * np.cos(phi), rtol=0,
                                       atol=tol * peak, err_msg=f"{name} rotation")
            np.testing.assert_allclose(k.powers[name][inner] * MASS, power, rtol=0,
                                       atol=tol_power * np.abs(power).max(),
                                       err_msg=f"{name} power, markers {markers}")


def test_the_heel_and_toe_are_gap_filled_and_a_missing_point_refused_for_its_trial_alone():
    """The points of no body (heel, toe) reach the kinetics gap-filled as the gait events' are,
    whether the trial has a gap or not (one pass when none is missing); a trial without one of
    them is refused in one line naming it, after a trial of the same lab and layout made the
    lab's plan, and the trial after it is not."""
    from mocaplab.processing.numerics.preprocess import fill_gaps

    subject = make_subject("S05", seed=5, activities=("gait",), duration_s=6.0, plates=True,
                           noise_mm=0.0, gaps=False)
    lab = replace(default_config(), kinetics=replace(default_config().kinetics, cutoff_hz=1e3))
    layout = Layout.from_config(lab)
    trial = subject.record.trials[-1]
    _, clean = process_trial(trial, lab, layout, path="S05", known_local={})
    heel = trial.marker_names.index("RHEE")
    gappy = trial.markers.copy()
    gappy[200:205, heel] = np.nan                     # five frames unseen, within max_gap_s
    gappy[300, heel, 2] = -3.7e28                     # NDI's sentinel
    for markers in (trial.markers, gappy):
        t = replace(trial, markers=markers)
        plates = kinetic_plates(t, clean, layout.names, lab, where="S05", max_gap_s=0.2)
        got = plates.point("RHEE")
        want = fill_gaps(markers[:, [heel]], t.time_s, max_gap_s=0.2)[:, 0]
        np.testing.assert_array_equal(got, want)
        assert np.isfinite(got).all()
    kept = kinetic_plates(trial, clean, layout.names, lab, where="S05", max_gap_s=0.2).plan
    lacking = replace(trial, marker_names=tuple("XHEE" if m == "RHEE" else m
                                                for m in trial.marker_names))
    with pytest.raises(KineticsError) as refused:
        kinetic_plates(lacking, clean, layout.names, lab, where="S05", max_gap_s=0.2)
    assert str(refused.value) == (f"S05: sheet {trial.name!r}: kinetics: point 'RHEE' is not "
                                  f"in the trial")
    again = kinetic_plates(trial, clean, layout.names, lab, where="S05", max_gap_s=0.2)
    assert again.plan is kept
    other = replace(lab, kinetics=replace(lab.kinetics, resolution="proximal"))
    assert kinetic_plates(trial, clean, layout.names, other, where="S05",
                        max_gap_s=0.2).plan.axes.kind == 1 and kept.axes.kind == 0
