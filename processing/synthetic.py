"""Synthetic subjects with known joint motion, for the tests, the benchmarks and the sample cohort:
a body (:mod:`.body`) doing a static trial, squats, stairs and walks (:mod:`.walker`), with marker
noise, occlusions and error points, and the digitised landmarks a recording has.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .body import JOINT_SEGMENTS, Motion, Segments, markers_for, pose_chain
from .config import LabConfig, default_config
from .numerics.angles import elementary
from .records import SubjectRecord, Trial
from .walker import GAIT_POINTS, Walk, foot_points, walking_motion, walking_plates

ACTIVITIES = ("squat", "stairs", "gait")


@dataclass
class SyntheticSubject:
    """A generated subject and its ground truth (angles per trial in the generation convention)."""

    record: SubjectRecord
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    convention: str = "paper"
    hip_offset_mm: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    femur_length_mm: float = 0.0
    tibia_length_mm: float = 0.0
    walks: dict[str, Walk] = field(default_factory=dict)   # gait trials' true events


def _smooth_cycle(phase: np.ndarray, harmonics: tuple[tuple[float, float, float], ...]
                  ) -> np.ndarray:
    """Sum of harmonics ``(order, cosine, sine)`` of a phase in cycles."""
    out = np.zeros_like(phase)
    for k, c, s in harmonics:
        out += c * np.cos(2 * np.pi * k * phase) + s * np.sin(2 * np.pi * k * phase)
    return out


def activity_motion(activity: str, time_s: np.ndarray, *, rng: np.random.Generator,
                    scale: float = 1.0) -> Motion:
    """Prescribed lower-limb motion of one activity (degrees), plus a pelvis trajectory (mm)."""
    t = np.asarray(time_s, dtype=float)
    n = len(t)
    angles: dict[str, np.ndarray] = {}

    def amp(mean: float, sd: float) -> float:
        return float(mean + sd * rng.standard_normal()) * scale

    if activity == "static":
        sway = 0.3 * np.sin(2 * np.pi * 0.3 * t)
        for joint, _, _ in JOINT_SEGMENTS:
            angles[joint] = np.zeros((n, 3))
        rot = elementary("x", sway)
        origin = np.column_stack([np.zeros(n), 950.0 + 0 * t, np.zeros(n)])
        return Motion(t, angles, rot, origin)
    if activity == "squat":
        period = float(rng.uniform(3.5, 4.5))
        peaks = {"Hip": amp(100, 8), "Knee": amp(118, 8), "Ankle": amp(30, 4)}
        for side, shift in (("R", 0.0), ("L", 0.02)):
            s = 0.5 * (1 - np.cos(2 * np.pi * (t / period - shift)))
            for seg in ("Hip", "Knee", "Ankle"):
                angles[side + seg] = np.column_stack([peaks[seg] * s, 4.0 * s, 3.0 * s])
        s = 0.5 * (1 - np.cos(2 * np.pi * t / period))
        rot = elementary("x", -25.0 * s)        # the trunk leans forward: anterior tilt
        origin = np.column_stack([np.zeros(n), 950.0 - 380.0 * s, 60.0 * s])
        return Motion(t, angles, rot, origin)
    if activity == "stairs":
        period = float(rng.uniform(1.3, 1.6))
        hip, knee, ank = amp(58, 5), amp(88, 6), amp(25, 3)
        for side, shift in (("R", 0.0), ("L", 0.5)):
            ph = t / period - shift
            g = 0.5 * (1 + _smooth_cycle(ph, ((1, 0.8, 0.0), (2, 0.2, 0.1))))
            angles[side + "Hip"] = np.column_stack([5 + hip * g, 3 * np.sin(2 * np.pi * ph),
                                                    4 * np.cos(2 * np.pi * ph)])
            angles[side + "Knee"] = np.column_stack([5 + knee * g, 2 * np.sin(2 * np.pi * ph),
                                                     5 * g])
            angles[side + "Ankle"] = np.column_stack([-10 + ank * g, 3 * np.cos(2 * np.pi * ph),
                                                      2 * np.sin(2 * np.pi * ph)])
        rot = elementary("y", 3 * np.sin(2 * np.pi * t / period))
        origin = np.column_stack([np.zeros(n), 950.0 + 170.0 * t / (period / 2), -280.0 * t /
                                  (period / 2)])
        return Motion(t, angles, rot, origin)
    if activity == "gait":
        period = float(rng.uniform(1.0, 1.2))
        hip, knee, ank = amp(20, 3), amp(60, 4), amp(12, 2)
        for side, shift in (("R", 0.0), ("L", 0.5)):
            ph = t / period - shift
            angles[side + "Hip"] = np.column_stack([
                10 + hip * _smooth_cycle(ph, ((1, 1.0, 0.0), (2, 0.1, 0.05))),
                4 * np.sin(2 * np.pi * ph), 5 * np.sin(2 * np.pi * ph + 0.5)])
            k = 0.5 * (1 - _smooth_cycle(ph, ((1, 0.6, 0.5), (2, 0.4, -0.1))))
            angles[side + "Knee"] = np.column_stack([3 + knee * np.clip(k, 0, None) ** 1.5,
                                                     2 * np.sin(2 * np.pi * ph), 4 * k])
            angles[side + "Ankle"] = np.column_stack([
                ank * _smooth_cycle(ph, ((1, 0.6, 0.8), (2, -0.3, 0.2))),
                3 * np.cos(2 * np.pi * ph), 3 * np.sin(2 * np.pi * ph)])
        rot = elementary("y", 5 * np.sin(2 * np.pi * t / period))
        origin = np.column_stack([20 * np.sin(2 * np.pi * t / period),
                                  950.0 + 15 * np.cos(4 * np.pi * t / period), -1300.0 * t])
        return Motion(t, angles, rot, origin)
    raise ValueError(f"unknown activity {activity!r}; known: static, {', '.join(ACTIVITIES)}")


def add_occlusions(markers: np.ndarray, config: LabConfig, rng: np.random.Generator, *,
                   rate_hz: float, short_gaps: int = 6, max_short_s: float = 0.15,
                   long_gap_s: float = 1.5, outliers: int = 2) -> np.ndarray:
    """Blank realistic gaps: short interior occlusions, one long gap on a frame-defining marker
    (the spare stays visible), a few single-sample error points; virtual markers vanish with their
    body (fewer than three plate markers visible), as the tracker reports them."""
    out = markers.copy()
    n = out.shape[0]
    names = config.marker_names
    body_idx = [[names.index(m) for m in b.markers] for b in config.bodies]
    edge = max(5, int(0.1 * rate_hz))
    max_len = max(1, int(max_short_s * rate_hz))
    for _ in range(short_gaps):
        j = rng.choice([i for grp in body_idx for i in grp])
        length = int(rng.integers(2, max_len + 1))
        if n - 2 * edge - length <= 0:
            continue
        start = int(rng.integers(edge, n - edge - length))
        out[start:start + length, j] = np.nan
    long_len = int(long_gap_s * rate_hz)
    if long_len and n > long_len + 2 * edge:
        b = int(rng.integers(len(config.bodies)))
        frame_marker = names.index(config.bodies[b].frame[int(rng.integers(3))])
        start = int(rng.integers(edge, n - edge - long_len))
        others = [i for i in body_idx[b] if i != frame_marker]
        out[start:start + long_len, others] = markers[start:start + long_len, others]
        out[start:start + long_len, frame_marker] = np.nan
    for _ in range(outliers):
        j = rng.choice([i for grp in body_idx for i in grp])
        f = int(rng.integers(edge, n - edge))
        if np.isfinite(out[f, j]).all():
            out[f, j] += rng.normal(0, 1, 3) / np.sqrt(3) * 40.0
    for body, grp in zip(config.bodies, body_idx):
        visible = np.isfinite(out[:, grp, 0]).sum(axis=1)
        for v in config.carried_markers(body.name):
            out[visible < 3, names.index(v)] = np.nan
    return out


def make_subject(subject_id: str, *, seed: int = 0, activities: tuple[str, ...] = ACTIVITIES,
                 repetitions: int = 1, duration_s: float = 8.0, static_s: float = 2.0,
                 rate_hz: float = 100.0, noise_mm: float = 0.3, gaps: bool = True,
                 convention: str = "paper", config: LabConfig | None = None,
                 landmarks: bool = True, plates: bool = False) -> SyntheticSubject:
    """One synthetic subject with known joint motion: a static trial, then each activity
    ``repetitions`` times.

    Parameters
    ----------
    subject_id : str
        Its id.
    seed : int
        The subject's build, motion, noise and gaps (the same seed, the same subject).
    activities : tuple of str
        Of ``squat``, ``stairs`` and ``gait``.
    repetitions : int
        Trials of each activity.
    duration_s, static_s : float
        Each activity trial's and the static trial's length.
    rate_hz : float
        The frame rate.
    noise_mm : float
        Marker noise (standard deviation).
    gaps : bool
        Occlusions (gaps to fill) in the markers.
    convention : str
        The angle convention the truth is stated in.
    config : LabConfig, optional
        The lab whose markers are made (default: the paper's).
    landmarks : bool
        The digitised landmarks, as a recording has them.
    plates : bool
        Two force plates under a walking trial's feet (:func:`walking_plates`).

    Returns
    -------
    SyntheticSubject
        ``record`` (the subject, as read from a workbook) and ``truth``: each trial's true
        joint angles ``(n, joints, 3)`` in degrees, in the lab's joint order.
    """
    cfg = config or default_config()
    rng = np.random.default_rng(seed)
    sex = "M" if rng.random() < 35 / 55 else "F"
    height = float(np.clip(rng.normal(172 if sex == "M" else 161, 6), 150, 185))
    mass = float(np.clip(rng.normal(21.0, 2.5) * (height / 100) ** 2, 41, 91))
    body = Segments.from_height(height)
    heading = float(rng.uniform(-30, 30))
    g = elementary("y", np.array(heading)) @ elementary("x", np.array(float(rng.uniform(-4, 4))))
    lab_offset = np.array([rng.uniform(-200, 200), -1000.0, -2600.0 + rng.uniform(-100, 100)])
    scale = float(rng.uniform(0.9, 1.05))
    record = SubjectRecord(subject_id=subject_id,
                           info={"id": subject_id, "sex": sex, "age": int(rng.integers(22, 26)),
                                 "height_cm": round(height, 1), "mass_kg": round(mass, 1)},
                           meta={"schema_version": 1, "tracker": "synthetic", "rate_hz": rate_hz,
                                 "lab": cfg.name, "software": "mocaplab synthetic"})
    subject = SyntheticSubject(record=record, convention=convention,
                               femur_length_mm=body.femur, tibia_length_mm=body.tibia)
    plan = [("static", "static", static_s)] + [
        (f"{a}{r + 1:02d}", a, duration_s) for a in activities for r in range(repetitions)]
    names = cfg.marker_names
    for trial_name, activity, dur in plan:
        n = int(round(dur * rate_hz))
        t = np.arange(n) / rate_hz
        walking = activity == "gait" and convention == "paper"
        if walking:
            motion, subject.walks[trial_name] = walking_motion(t, body, rng=rng)
        else:
            motion = activity_motion(activity, t, rng=rng, scale=scale)
        poses, virt = pose_chain(motion, body, convention=convention, lab_rotation=g,
                                 lab_offset_mm=lab_offset)
        clean = markers_for(cfg, poses, virt)
        m = clean + rng.normal(0.0, noise_mm, clean.shape) if noise_mm > 0 else clean.copy()
        if gaps and activity != "static":
            m = add_occlusions(m, cfg, rng, rate_hz=rate_hz)
        columns = names
        if walking:        # the heel and toe markers gait events are found from (no body's)
            points = foot_points(poses, g)
            extra = np.stack([points[p] for p in GAIT_POINTS], axis=1)
            if noise_mm > 0:
                extra = extra + rng.normal(0.0, noise_mm, extra.shape)
            m = np.concatenate([m, extra], axis=1)
            columns = names + GAIT_POINTS
        on_plates = walking_plates(t, subject.walks[trial_name], virt, g,
                                   record.info["mass_kg"]) if walking and plates else ()
        record.trials.append(Trial(trial_name, np.arange(n, dtype=np.int64), t, columns, m,
                                   plates=on_plates))
        subject.truth[trial_name] = np.stack([motion.angles[j] for j, _, _ in JOINT_SEGMENTS],
                                             axis=1)
        record.meta[f"start_{trial_name}"] = "2026-01-01T09:00:00"
        if trial_name == "static":
            _record_landmarks(subject, cfg, poses, virt, clean)
    if not landmarks:
        record.landmarks = {}
    return subject


def _record_landmarks(subject: SyntheticSubject, cfg: LabConfig,
                      poses: dict[str, tuple[np.ndarray, np.ndarray]],
                      virt: dict[str, np.ndarray], clean: np.ndarray) -> None:
    """Digitised landmarks in their carrier's technical frame, and the true hip-centre offsets."""
    for v, carrier in cfg.virtual_markers.items():
        r, o = poses[carrier]
        local = r[0].T @ (virt[v][0] - o[0])
        subject.record.landmarks[v] = (carrier, local)
    for side in ("R", "L"):
        r, o = poses[f"{side}Thigh"]
        gt = virt[f"V{side}gtrochanter"][0]
        # Hip centre = knee centre + femur along the thigh's y axis (pose_chain's construction).
        knee = 0.5 * (virt[f"V{side}LKnee"][0] + virt[f"V{side}MKnee"][0])
        hip = knee + r[0] @ np.array([0, subject.femur_length_mm, 0])
        subject.hip_offset_mm[side] = tuple((r[0].T @ (hip - gt)).tolist())
