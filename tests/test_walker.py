"""The synthetic walker walks like people: against published normative gait (Schwartz et al.
2008, free speed; processing/normative.py), each sagittal angle the batch computes from its
markers lies inside the published mean +- 2 SD at every 2 % of every cycle, over 100 seeds;
and the plausibility check of the legs (processing/numerics/posture.py), which the batch runs
on every subject, passes each of them and names the leg of a subject broken on purpose."""

from __future__ import annotations

import numpy as np
import pytest

from mocaplab.processing.analysis.pipeline import process_subject
from mocaplab.processing.body import PLATES, Segments, pose_chain
from mocaplab.processing.config import default_config
from mocaplab.processing.normative import curve
from mocaplab.processing.numerics.posture import segment_problems
from mocaplab.processing.synthetic import make_subject
from mocaplab.processing.walker import walking_motion

SAGITTAL = (("Hip", "hip_flexion"), ("Knee", "knee_flexion"), ("Ankle", "ankle_dorsiflexion"))


def test_a_hundred_walkers_walk_inside_the_published_band_and_pass_the_plausibility_check():
    """The angles the batch computes from each walker's markers, over each of its true cycles
    (foot strike to foot strike as the walker made them: the coordinate method's events fall
    2 to 3 % of a cycle early, docs/gait.md, which alone moves the steep early swing of the
    knee by 2 SD), and the pelvis tilt over the cycles the batch found."""
    from mocaplab.processing.numerics.signal import resample_between

    lab = default_config()
    worst = {name: 0.0 for _, name in SAGITTAL} | {"pelvis_tilt": 0.0}
    cycles = 0
    for seed in range(100):
        s = make_subject(f"W{seed:03d}", seed=seed, activities=("gait",), duration_s=3.5,
                         static_s=1.0)
        result = process_subject(s.record, lab, path=f"W{seed:03d}")
        assert not result.failures, (seed, result.failures)
        assert not [w for w in result.warnings if "implausible" in w], (seed, result.warnings)
        (tr,) = [t for t in result.trials if t.name == "gait01"]
        for side in ("L", "R"):
            strikes = [w for sd, k, w in s.walks["gait01"].events
                       if sd == side and k == "foot_strike"]
            for start, end in zip(strikes, strikes[1:]):
                cycles += 1
                for joint, name in SAGITTAL:
                    j = result.joints.index(side + joint)
                    y = resample_between(tr.time_s, tr.angles[:, j, 0], start, end, 51)
                    assert np.isfinite(y).all(), (seed, side, name)
                    n = curve(name)
                    worst[name] = max(worst[name], float(np.max(np.abs((y - n.mean) / n.sd))))
        g = tr.gait
        tilt = g.segment_names.index("Pelvis_tilt")
        for i in range(len(g.cycles)):
            n = curve("pelvis_tilt")
            y = g.segment_curves[i][::2, tilt]
            assert np.isfinite(y).all(), (seed, "pelvis_tilt")
            worst["pelvis_tilt"] = max(worst["pelvis_tilt"],
                                       float(np.max(np.abs((y - n.mean) / n.sd))))
    assert cycles >= 200
    assert all(z < 2.0 for z in worst.values()), worst
    # and the walkers differ: not the mean each time
    assert min(worst.values()) > 0.3, worst


def test_a_leg_turned_upside_down_is_named_in_the_subjects_warnings():
    """The right ankle's points recorded through the knee, as a shank cluster mounted turned
    and digitised so gives them: the shank as long as it is, its ankle above its knee."""
    from dataclasses import replace

    s = make_subject("B01", seed=5, activities=("gait",), duration_s=3.5, static_s=1.0)
    trials = []
    for t in s.record.trials:
        names = list(t.marker_names)
        m = t.markers.copy()
        knee = m[:, [names.index("VRLKnee"), names.index("VRMKnee")]].mean(axis=1)
        for name in ("VRLAnkle", "VRMAnkle"):
            j = names.index(name)
            m[:, j] = 2 * knee - m[:, j]
        trials.append(replace(t, markers=m))
    s.record.trials[:] = trials
    result = process_subject(s.record, default_config(), path="B01.xlsx")
    said = [w for w in result.warnings if "implausible" in w]
    assert said and all("'RShank'" in w for w in said), result.warnings
    assert any("sheet 'static'" in w and "does not point down in the standing frame" in w
               for w in said)
    assert any("sheet 'gait01'" in w and "points up" in w for w in said)
    assert all(w.startswith("B01.xlsx: sheet ") for w in said)
    # the per-trial step the recorder shares with the batch says it too, of its one trial
    from mocaplab.processing.analysis.pipeline import Layout, known_local, subject_trial

    lab = default_config()
    layout = Layout.from_config(lab)
    known = known_local(s.record, lab, layout, [])
    done = subject_trial(s.record, s.record.trials[0], lab, layout, known=known, path="B01.xlsx")
    assert [w for w in done.warnings if "implausible" in w] == \
        [w for w in said if "sheet 'static'" in w]


def _ends(rise_mm, length_mm=400.0, n=5):
    prox = np.zeros((n, 3))
    dist = np.tile([np.sqrt(max(length_mm ** 2 - rise_mm ** 2, 0.0)), rise_mm, 0.0], (n, 1))
    return {"RShank": ("shank", prox, dist)}


@pytest.mark.parametrize("rise, standing, upright, expected", [
    (-400.0, True, True, None),              # straight down
    (-200.0, True, True, None),              # 60 degrees from the vertical: half the length down
    (-150.0, True, True, "does not point down"),
    (0.0, False, True, None),                # level, in a walk: passes
    (300.0, False, True, "points up"),
    (300.0, False, False, None),             # a squat's: its direction is not checked
])
def test_the_posture_rule_by_hand(rise, standing, upright, expected):
    up = np.array([0.0, 1.0, 0.0])
    got = segment_problems(_ends(rise), up, standing=standing, upright=upright)
    if expected is None:
        assert got == []
    else:
        assert len(got) == 1 and expected in got[0] and "'RShank'" in got[0]


def test_a_segment_no_person_has_is_named_by_its_length():
    up = np.array([0.0, 1.0, 0.0])
    (line,) = segment_problems(_ends(-900.0, length_mm=900.0), up, standing=True)
    assert "is 900 mm long, outside a person's 250 to 650 mm" in line


def test_the_legs_mirror_each_other_in_the_pelvis():
    """Each leg's ankle, seen in the pelvis and half a stride apart, is the other's mirror
    image: the published adduction turns the right leg and the left one each inward (one
    convention for both legs, right-handed about the lab's back-pointing axis, would carry both
    feet to the same side, up to 15 cm apart from their mirror in the loading response)."""
    t = np.arange(0.0, 4.0, 0.01)
    motion, walk = walking_motion(t, Segments.from_height(170.0), rng=np.random.default_rng(4))
    poses, virt = pose_chain(motion, Segments.from_height(170.0))
    rp, op = poses["Pelvis"]
    centre_x = PLATES["Pelvis"][0] / 2
    lateral = {side: np.einsum("nij,ni->nj", rp, 0.5 * (virt[f"V{side}LAnkle"]
                                                         + virt[f"V{side}MAnkle"]) - op)[:, 0]
               - centre_x for side in ("L", "R")}
    inside = t + walk.stride_s / 2 <= t[-1]
    left_same_phase = np.interp(t[inside] + walk.stride_s / 2, t, lateral["L"])
    assert np.max(np.abs(lateral["R"][inside] + left_same_phase)) < 2.0      # mm
    assert np.ptp(lateral["R"]) > 20.0          # the leg does swing in and out


def test_the_walkers_joint_powers_are_a_persons():
    """Over 20 walkers across two force plates (the batch's kinetics on the cycles a plate
    measured): the ankle's push-off power peaks at 2.5 to 4.5 W/kg, and the knee's and the hip's
    generation peaks lie inside the published mean +- 2 SD at the published peak (Schwartz et
    al. 2008)."""
    lab = default_config()
    ankle, knee, hip = [], [], []
    for seed in range(20):
        s = make_subject(f"K{seed:03d}", seed=seed, activities=("gait",), duration_s=6.0,
                         plates=True)
        (tr,) = [t for t in process_subject(s.record, lab).trials if t.name == "gait01"]
        k = tr.kinetics
        order = list(k.moments)                 # the cycle curves' joints, in this order
        for c in range(k.cycle_curves.shape[0]):
            for side in ("L", "R"):
                p = k.cycle_curves[c, :, order.index(side + "Ankle"), 3]
                if np.isfinite(p).any():
                    ankle.append(float(np.nanmax(p[40:70])))    # push-off: 40 to 70 %
                    for joint, peaks in (("Knee", knee), ("Hip", hip)):
                        peaks.append(float(np.nanmax(
                            k.cycle_curves[c, :, order.index(side + joint), 3])))
    assert len(ankle) >= 30
    assert 2.5 <= min(ankle) and max(ankle) <= 4.5, (min(ankle), max(ankle))
    for name, peaks in (("knee_power", knee), ("hip_power", hip)):
        n = curve(name)
        i = int(np.argmax(n.mean))
        low, high = n.mean[i] - 2 * n.sd[i], n.mean[i] + 2 * n.sd[i]
        assert low <= min(peaks) and max(peaks) <= high, (name, min(peaks), max(peaks), low,
                                                          high)
