"""Ground truth: synthetic subjects whose joint rotations are known analytically."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocaplab.processing.analysis.pipeline import Layout, process_subject
from mocaplab.processing.body import JOINT_SEGMENTS, Motion, Segments, markers_for, pose_chain
from mocaplab.processing.config import parse_config
from mocaplab.processing.records import SubjectRecord, Trial
from mocaplab.processing.synthetic import activity_motion, make_subject

from reference_angles import body_frames


def _errors(result, subject):
    return {tr.name: np.abs(tr.angles - subject.truth[tr.name]) for tr in result.trials}


def test_exact_without_noise_and_gaps(clean_subject, lab):
    result = process_subject(clean_subject.record, lab)
    assert not result.failures
    assert len(result.trials) == 4
    for name, err in _errors(result, clean_subject).items():
        assert np.nanmax(err) < 1e-6, name
        assert not np.isnan(err).any(), name


def test_default_gaps_filled_within_half_degree(gappy_subject, lab):
    record = gappy_subject.record
    assert any(np.isnan(t.markers).any() for t in record.trials)
    result = process_subject(record, lab)
    assert not result.failures
    for name, err in _errors(result, gappy_subject).items():
        assert np.nanmax(err) < 0.5, name
        assert np.isnan(err).mean() < 0.01, name


def test_long_gap_on_frame_marker_with_spare_is_exact(clean_subject, lab):
    squat = clean_subject.record.trials[1]
    m = squat.markers.copy()
    j = squat.marker_names.index("RTA")   # origin of the right thigh's frame
    m[50:350, j] = np.nan                 # 3 s, fifteen times max_gap_s
    record = replace(clean_subject.record, trials=[replace(squat, markers=m)], trial_errors=[])
    result = process_subject(record, lab)
    err = np.abs(result.trials[0].angles - clean_subject.truth[squat.name])
    assert np.nanmax(err) < 1e-6
    q = {row[0]: row for row in result.trials[0].quality}
    assert q["RTA"][3] == 300 and q["RTA"][5] == 0      # rebuilt by rigid fit, none left


def _single_joint_subject(lab, flexion, t, convention="paper"):
    n = len(t)
    angles = {j: np.zeros((n, 3)) for j, _, _ in JOINT_SEGMENTS}
    angles["RKnee"] = np.column_stack([flexion, np.zeros(n), np.zeros(n)])
    rng = np.random.default_rng(0)
    still = activity_motion("static", t, rng=rng)
    motion = Motion(t, angles, still.pelvis_rotation, still.pelvis_origin)
    poses, virt = pose_chain(motion, Segments(400, 390), convention=convention)
    trial = Trial("knee01", np.arange(n), t, lab.marker_names, markers_for(lab, poses, virt))
    return SubjectRecord("K1", meta={"schema_version": 1}, trials=[trial])


@pytest.mark.parametrize("method", ["spline", "central"])
def test_derivatives_of_known_motion(lab, method):
    t = np.arange(300) / 100.0
    w = 2 * np.pi
    record = _single_joint_subject(lab, 40 + 40 * np.sin(w * t), t)
    cfg = replace(lab, derivatives=replace(lab.derivatives, method=method))
    tr = process_subject(record, cfg).trials[0]
    k = [j.name for j in lab.joints].index("RKnee")
    inner = slice(5, -5)
    np.testing.assert_allclose(tr.angles[:, k, 0], 40 + 40 * np.sin(w * t), atol=1e-6)
    v_err = np.abs(tr.velocity[inner, k, 0] - 40 * w * np.cos(w * t[inner]))
    a_err = np.abs(tr.acceleration[inner, k, 0] + 40 * w**2 * np.sin(w * t[inner]))
    assert v_err.max() < 0.005 * 40 * w
    assert a_err.max() < 0.02 * 40 * w**2
    # the other joints do not move
    assert np.nanmax(np.abs(np.delete(tr.angles, k, axis=1))) < 1e-6


def test_pure_components_through_the_whole_chain(lab):
    t = np.arange(200) / 100.0
    ramp = 60 * t / t[-1]
    for comp in range(3):
        n = len(t)
        angles = {j: np.zeros((n, 3)) for j, _, _ in JOINT_SEGMENTS}
        angles["RHip"][:, comp] = ramp * (0.5 if comp else 1.0)
        still = activity_motion("static", t, rng=np.random.default_rng(0))
        poses, virt = pose_chain(Motion(t, angles, still.pelvis_rotation, still.pelvis_origin),
                                 Segments(400, 390))
        trial = Trial("hip01", np.arange(n), t, lab.marker_names, markers_for(lab, poses, virt))
        tr = process_subject(SubjectRecord("H", trials=[trial]), lab).trials[0]
        hip = tr.angles[:, 0]
        np.testing.assert_allclose(hip[:, comp], angles["RHip"][:, comp], atol=1e-6)
        np.testing.assert_allclose(np.delete(hip, comp, axis=1), 0.0, atol=1e-6)


@pytest.mark.parametrize("seq", ["xzy", "zxy", "yxz"])
def test_cardan_conventions_against_scipy(lab, seq):
    conv = f"cardan:{seq}"
    subject = make_subject("C1", seed=5, noise_mm=0.0, gaps=False, duration_s=3.0,
                           convention=conv, activities=("gait",))
    cfg = lab.with_convention(conv)
    result = process_subject(subject.record, cfg)
    layout = Layout.from_config(cfg)
    for tr, trial in zip(result.trials, subject.record.trials):
        np.testing.assert_allclose(tr.angles, subject.truth[tr.name], atol=1e-6)
        rot, _ = body_frames(trial.select(layout.names), layout.bodies)
        for k, joint in enumerate(layout.joints):
            rel = np.einsum("nji,njk->nik", rot[:, joint.reference], rot[:, joint.moving])
            expected = Rotation.from_matrix(rel).as_euler(seq.upper(), degrees=True)
            np.testing.assert_allclose(tr.angles[:, k], expected, atol=1e-6)


def test_anthropometry_with_true_hip_offset(clean_subject, lab):
    sides = tuple(replace(s, hip_offset_mm=clean_subject.hip_offset_mm[s.name])
                  for s in lab.anthropometry.sides)
    cfg = replace(lab, anthropometry=replace(lab.anthropometry, sides=sides))
    result = process_subject(clean_subject.record, cfg)
    assert result.anthropometry_trial == "static"
    got = {(p, s): v for p, s, v, _ in result.anthropometry}
    for side in "RL":
        assert got[("femur_length", side)] == pytest.approx(clean_subject.femur_length_mm, abs=1e-6)
        assert got[("tibia_length", side)] == pytest.approx(clean_subject.tibia_length_mm, abs=1e-6)
        assert got[("knee_width", side)] == pytest.approx(90.0, abs=1e-6)
        assert got[("ankle_width", side)] == pytest.approx(68.0, abs=1e-6)
    assert got[("pelvis_width", "")] == pytest.approx(240.0, abs=1e-6)


OTHER_LAB = """
name = "two-segment"
convention = "cardan:xzy"
[bodies.Thigh]
markers = ["T1", "T2", "T3", "T4"]
frame = ["T1", "T2", "T3"]
[bodies.Shank]
markers = ["S1", "S2", "S3"]
[joints.Knee]
reference = "Thigh"
moving = "Shank"
signs = [-1, 1, 1]
"""


def test_another_labs_marker_set_by_file_only(lab):
    cfg = parse_config(OTHER_LAB, source="two.toml", base=lab)
    subject = make_subject("O1", seed=8, noise_mm=0.0, gaps=False, duration_s=2.0,
                           convention="cardan:xzy", activities=("gait",))
    rename = {f"RT{c}": f"T{i + 1}" for i, c in enumerate("ABCD")}
    rename |= {f"RS{c}": f"S{i + 1}" for i, c in enumerate("ABC")}
    gait = subject.record.trials[1]
    keep = [i for i, m in enumerate(gait.marker_names) if m in rename]
    trial = Trial("walk01", gait.frame, gait.time_s, tuple(rename[gait.marker_names[i]] for i in keep),
                  gait.markers[:, keep])
    result = process_subject(SubjectRecord("O1", trials=[trial]), cfg)
    assert result.joints == ("Knee",)
    expected = subject.truth["gait01"][:, 1] * [-1, 1, 1]     # RKnee, with the flexion sign flipped
    np.testing.assert_allclose(result.trials[0].angles[:, 0], expected, atol=1e-6)


def test_lowpass_filter_option_reduces_noise(lab):
    noisy = make_subject("F1", seed=9, noise_mm=1.0, gaps=False, duration_s=4.0, activities=("gait",))
    plain = process_subject(noisy.record, lab).trials[1]
    cfg = replace(lab, filter=replace(lab.filter, enabled=True, cutoff_hz=6.0))
    filtered = process_subject(noisy.record, cfg).trials[1]
    truth = noisy.truth["gait01"][20:-20]
    rms = lambda a: float(np.sqrt(np.nanmean((a[20:-20] - truth) ** 2)))  # noqa: E731
    assert rms(filtered.angles) < 0.5 * rms(plain.angles)


def test_synthetic_markers_move_continuously():
    # The paper's angles fix a rotation only up to a half turn about z; the generator must pick
    # the continuous one, or markers jump by a leg's length between frames.
    s = make_subject("J1", seed=9, noise_mm=0.0, gaps=False, duration_s=6.0)
    for trial in s.record.trials:
        step = np.linalg.norm(np.diff(trial.markers, axis=0), axis=-1)
        assert step.max() < 80.0, trial.name   # mm per 10 ms: under 8 m/s


def test_no_generated_subject_has_a_leg_pointing_up():
    """Issue 41, item 2: in two subjects of the default cohort (S006, S012) a whole right leg
    pointed upwards, its markers 1.6 m above the other foot, while its angles looked normal:
    the first frame of a joint's rotation took the half turn the paper's angles leave open
    (and on the stairs, a first frame near 90 degrees of knee flexion). Over 100 seeds, in
    every static, stair and gait trial, each ankle lies below its knee and each knee below its
    hip along the lab's vertical (the generator keeps it +y). Before: 52 stair and 12 gait
    trials failed. (Squats pass the hip through 90 degrees of flexion, where the generator's
    rotations still take the other half turn: left for the walkers of issue 41, item 2.)"""
    from mocaplab.processing.synthetic import make_subject

    up = np.array([0.0, 1.0, 0.0])
    for seed in range(100):
        s = make_subject(f"P{seed:03d}", seed=seed, duration_s=2.0, static_s=0.5,
                         activities=("stairs", "gait"), noise_mm=0.0, gaps=False)
        for trial in s.record.trials:
            names = list(trial.marker_names)

            def at(*points, markers=trial.markers, names=names):
                return sum(markers[:, names.index(p)] for p in points) / len(points)

            for side in "RL":
                hip, knee = at(f"V{side}gtrochanter"), at(f"V{side}LKnee", f"V{side}MKnee")
                ankle = at(f"V{side}LAnkle", f"V{side}MAnkle")
                assert ((knee - ankle) @ up > 0).all(), (seed, trial.name, side, "shank")
                assert ((hip - knee) @ up > 0).all(), (seed, trial.name, side, "thigh")
