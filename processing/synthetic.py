"""Synthetic subjects with known joint motion, for the tests, the benchmarks and the sample cohort.

A subject is a seven-segment lower-limb chain in the default lab's marker set: pelvis, thighs,
shanks, feet, each carrying a four-marker plate, plus the twelve virtual markers. Joint rotations are
built from prescribed angles with the exact inverse of the chosen convention, so the angles the
batch recovers can be compared with the truth. The shank plates are mounted turned half a turn about
the segment's antero-posterior axis (x to the left, y down the shank), which makes every anatomical
flexion positive in the ``paper`` convention without changing any paper angle.

Lab frame: X to the subject's right, Y up, Z backwards (the subject faces -Z), millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import LabConfig, default_config
from .numerics.angles import elementary, rotation_from_angles
from .records import SubjectRecord, Trial

ACTIVITIES = ("squat", "stairs", "gait")
JOINT_SEGMENTS = (("RHip", "Pelvis", "RThigh"), ("RKnee", "RThigh", "RShank"),
                  ("RAnkle", "RShank", "RFoot"), ("LHip", "Pelvis", "LThigh"),
                  ("LKnee", "LThigh", "LShank"), ("LAnkle", "LShank", "LFoot"))
PLATES = {"Pelvis": (110.0, 80.0), "RThigh": (70.0, 110.0), "RShank": (60.0, 100.0),
          "RFoot": (55.0, 50.0), "LThigh": (70.0, 110.0), "LShank": (60.0, 100.0),
          "LFoot": (55.0, 50.0)}


@dataclass(frozen=True)
class Motion:
    """Joint angles per joint ``(n, 3)`` in degrees, and the pelvis pose, over ``time_s``."""

    time_s: np.ndarray
    angles: dict[str, np.ndarray]
    pelvis_rotation: np.ndarray
    pelvis_origin: np.ndarray


@dataclass
class SyntheticSubject:
    """A generated subject and its ground truth (angles per trial in the generation convention)."""

    record: SubjectRecord
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    convention: str = "paper"
    hip_offset_mm: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    femur_length_mm: float = 0.0
    tibia_length_mm: float = 0.0
    walks: dict[str, "Walk"] = field(default_factory=dict)   # gait trials' true events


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


GAIT_POINTS = ("LHEE", "RHEE", "LTOE", "RTOE")     # markers of no body: the feet's heel and toe
HEEL_MM = np.array([0.0, -50.0, 60.0])    # from the ankle centre, standing: below and behind
TOE_MM = np.array([0.0, -50.0, -150.0])   # below and ahead (the subject faces -Z)
ANKLE_HEIGHT_MM = 80.0


@dataclass(frozen=True)
class Walk:
    """A walking trial's design: its true events, stride and speed (what detection is tested
    against)."""

    events: tuple[tuple[str, str, float], ...]     # (side, "foot_strike"/"foot_off", time s)
    stride_s: float
    speed_mm_s: float
    stance: float                                  # foot off, fraction of the cycle


# the walker's joint angles (paper order: flexion, abduction, rotation): the sagittal curves and
# the hip's adduction as published; the published knee ab/adduction and the hips' and knees'
# rotations are mostly the cross-talk of a misplaced knee axis, and the paper's angles are not
# Plug-in Gait's outside the sagittal plane, so they are left at zero
WALK_CURVES = {
    "Hip": ("hip_flexion", "hip_adduction", None),
    "Knee": ("knee_flexion", None, None),
    "Ankle": ("ankle_dorsiflexion", None, None)}
PELVIS_CURVES = ("pelvis_tilt", "pelvis_obliquity", "pelvis_rotation")
NORMAL_FOOT_OFF = 0.60        # the published curves' foot off, of the cycle
SPREAD_SD = 0.25              # a subject's deviation from the mean: SDs of each harmonic's weight
SPREAD_MAX = 0.35             # ... clipped, so a subject stays within 0.85 SD of the mean
SOLE_MM = ANKLE_HEIGHT_MM + HEEL_MM[1]     # the heel and toe markers' height on the floor


def _smoothstep(x: np.ndarray, a: float, b: float) -> np.ndarray:
    u = np.clip((x - a) / (b - a), 0.0, 1.0)
    return u * u * (3 - 2 * u)


def walking_motion(time_s: np.ndarray, body: "Segments", *, rng: np.random.Generator
                   ) -> tuple[Motion, Walk]:
    """A gait trial that walks like people (paper convention): each joint's angles are the
    published normative curves (:mod:`.normative`, Schwartz et al. 2008, free speed) plus a
    subject's smooth deviation within 0.85 SD, over a stride of 1.0 to 1.2 s whose stance (foot
    off at 59.5 to 62 % of the cycle) warps the published phase smoothly. The pelvis tilts,
    rises and falls and turns as published, and travels so that the foot in stance stays on the
    floor: its heel, rolling to its toe, is still while it carries the body alone, and the
    body's height keeps the lower of its heel and toe on the floor (both feet weighted in double
    support). The speed and stride length follow from the legs' motion and the subject's size.
    Each foot strikes at 0 % and comes off at the stance's end: the walk's true events."""
    from .normative import curve

    t = np.asarray(time_s, dtype=float)
    n = len(t)
    stride = float(rng.uniform(1.0, 1.2))
    stance = float(rng.uniform(0.595, 0.62))
    first = float(rng.uniform(0.15, 0.35))
    warp = (NORMAL_FOOT_OFF - stance) / np.sin(2 * np.pi * stance)
    curves = {name: (curve(name), np.clip(SPREAD_SD * rng.standard_normal(3), -SPREAD_MAX,
                                          SPREAD_MAX))
              for names in (*WALK_CURVES.values(), PELVIS_CURVES) for name in names if name}

    def value(name: str, psi: np.ndarray) -> np.ndarray:
        c, z = curves[name]
        dev = z[0] + z[1] * np.cos(2 * np.pi * psi) + z[2] * np.sin(2 * np.pi * psi)
        return c.at(psi, dev)

    angles: dict[str, np.ndarray] = {}
    phases: dict[str, np.ndarray] = {}
    events = []
    for side, shift in (("R", 0.0), ("L", 0.5)):
        t0 = first + shift * stride
        phi = ((t - t0) / stride) % 1.0
        phases[side] = phi
        psi = phi + warp * np.sin(2 * np.pi * phi)          # the published phase
        for joint, names in WALK_CURVES.items():
            flex, add, rot = (value(m, psi) if m else np.zeros(n) for m in names)
            angles[side + joint] = np.column_stack([flex, -add, rot])
        if side == "R":
            tilt, obliquity, turn = (value(m, psi) for m in PELVIS_CURVES)
        for j in range(int(np.floor((t[0] - t0) / stride)) - 1, int((t[-1] - t0) / stride) + 2):
            for kind, when in (("foot_strike", t0 + j * stride),
                               ("foot_off", t0 + (j + stance) * stride)):
                if t[0] <= when <= t[-1]:
                    events.append((side, kind, float(when)))
    # the progression frame is the walk's: x right, y up, z back; tilt anterior is -x
    rot = (elementary("x", -tilt) @ elementary("z", obliquity) @ elementary("y", turn))
    still = Motion(t, angles, rot, np.zeros((n, 3)))
    poses, _ = pose_chain(still, body)
    points = foot_points(poses, np.eye(3))
    up = np.zeros((n, 3))
    weights = np.zeros(n)
    height = np.zeros(n)
    for side, phi in phases.items():
        heel, toe = points[f"{side}HEE"], points[f"{side}TOE"]
        roll = _smoothstep(phi, 0.15, 0.45)[:, None]          # the heel rolls onto the toe
        still = ((1 - roll) * np.gradient(heel, t, axis=0)
                 + roll * np.gradient(toe, t, axis=0))         # what the body moves against
        w = np.where(phi < stance, np.sin(np.pi * np.minimum(phi / stance, 1.0)) ** 2, 0.0)
        up += w[:, None] * still
        height += w * (SOLE_MM - np.minimum(heel[:, 1], toe[:, 1]))
        weights += w
    velocity = -up / weights[:, None]
    velocity[:, 0] -= velocity[:, 0].mean()         # sway from side to side, no drift sideways
    origin = np.concatenate([np.zeros((1, 3)), np.cumsum(
        0.5 * (velocity[1:] + velocity[:-1]) * np.diff(t)[:, None], axis=0)])
    origin[:, 1] = height / weights
    whole = int((t[-1] - t[0]) / stride)                      # strides inside the trial
    if whole:          # the motion repeats each stride: its travel over whole strides
        speed = float((origin[0, 2] - np.interp(t[0] + whole * stride, t, origin[:, 2]))
                      / (whole * stride))
    else:
        speed = float(-np.mean(velocity[:, 2]))
    motion = Motion(t, angles, rot, origin)
    return motion, Walk(tuple(sorted(events, key=lambda e: e[2])), stride, speed, stance)


def foot_points(poses: dict[str, tuple[np.ndarray, np.ndarray]], neutral: np.ndarray
                ) -> dict[str, np.ndarray]:
    """The heel and toe markers ``(n, 3)`` of each foot (:data:`GAIT_POINTS`), fixed on the
    foot plate where the foot at zero joint angles (its plate turned ``neutral`` in the lab)
    has them below, behind and ahead of its ankle."""
    out = {}
    for side in ("L", "R"):
        r, o = poses[f"{side}Foot"]
        ankle_in_plate = -np.array([-25.0, -30.0, -70.0])     # pose_chain's plate offset
        ref = neutral
        for name, offset in ((f"{side}HEE", HEEL_MM), (f"{side}TOE", TOE_MM)):
            local = ankle_in_plate + ref.T @ offset
            out[name] = o + r @ local
    return out


PLATE_SIZE_MM = (400.0, 600.0)           # across and along the walk
PLATE_DEPTH_MM = 40.0                     # the sensor below the surface (C3D ORIGIN z)
ANALOG_PER_FRAME = 10
COP_END = 0.85                            # of the stance: the centre of pressure at the forefoot


def cop_roll(tau: np.ndarray) -> np.ndarray:
    """The centre of pressure's way from heel (0) to toe (1) over the stance ``tau`` (0 to 1):
    quickly to the midfoot, then under the forefoot from :data:`COP_END` to the foot off, as
    on people."""
    return 1.0 - (1.0 - np.minimum(tau / COP_END, 1.0)) ** 2


def stance_load(tau: np.ndarray, weight_n: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A foot's ground reaction over its stance, ``tau`` 0 to 1 (0 outside): vertical (the
    double hump of walking, 1.1 body weights at 25 and 75 %, 0.75 at mid-stance), braking then
    propulsive shear (0.2 body weights) and a free moment (N m) about the vertical."""
    on = (tau > 0) & (tau < 1)
    t = np.where(on, tau, 0.0)
    vertical = weight_n * (1.153 * np.sin(np.pi * t) + 0.403 * np.sin(3 * np.pi * t)) * on
    shear = -0.2 * weight_n * np.sin(2 * np.pi * t) * on
    free = 3.0 * np.sin(2 * np.pi * t) * on
    return vertical, shear, free


def walking_plates(time_s: np.ndarray, walk: "Walk", poses: dict, virt: dict, g: np.ndarray,
                   mass_kg: float, *, per_frame: int = ANALOG_PER_FRAME) -> tuple:
    """Two force plates in the walkway of a gait trial, under the first right stance wholly
    inside the trial and the left stance after it, recording :func:`stance_load` for each foot
    at ``per_frame`` times the frame rate (type 2, the C3D manual's ORIGIN, in the lab's
    tilted floor: the load on each plate is exactly the reaction on its foot, reversed)."""
    from .numerics.plates import PlateGeometry, plate_load
    from .records import ForcePlate

    t = np.asarray(time_s, dtype=float)
    rate = 1.0 / float(np.median(np.diff(t)))
    ta = t[0] + np.arange(len(t) * per_frame) / (rate * per_frame)
    up, fwd, lat = g @ [0.0, 1.0, 0.0], g @ [0.0, 0.0, -1.0], g @ [1.0, 0.0, 0.0]
    strikes = {side: [w for sd, kind, w in walk.events if sd == side and kind == "foot_strike"]
               for side in ("R", "L")}
    stance = walk.stance * walk.stride_s
    first = next((s for s in strikes["R"] if s > t[0] + 0.1 and s + stance < t[-1] - 0.1), None)
    if first is None:
        return ()
    weight = mass_kg * 9.80665

    def spot(side: str, strike: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = int(np.searchsorted(t, strike + 0.5 * stance))        # mid-stance: the foot still
        ankle = 0.5 * (virt[f"V{side}LAnkle"][i] + virt[f"V{side}MAnkle"][i])
        floor = ankle - ANKLE_HEIGHT_MM * up
        heel = floor + fwd * (-HEEL_MM[2])                      # the walk's forward is -Z
        toe = floor + fwd * (-TOE_MM[2])
        return heel, toe, 0.5 * (heel + toe)

    # the left plate is the next one along the walkway, whole: the first left stance whose
    # plate does not overlap the right one (a short step lands on the right plate's end)
    right_centre = spot("R", first)[2]
    left = next((s for s in strikes["L"] if s > first and s + stance < t[-1] - 0.1
                 and (spot("L", s)[2] - right_centre) @ fwd >= PLATE_SIZE_MM[1] + 10.0), None)
    plates = []
    for number, (side, strike) in enumerate((("R", first), ("L", left)), start=1):
        if strike is None:
            continue
        heel, toe, centre = spot(side, strike)
        # corners in the C3D order for plate axes x = lat, y = -fwd, z = down
        w, length = PLATE_SIZE_MM
        quad = [(w / 2, length / 2), (-w / 2, length / 2), (-w / 2, -length / 2),
                (w / 2, -length / 2)]
        corners = np.array([centre + a * lat - b * fwd for a, b in quad])
        geometry = PlateGeometry(2, corners, np.array([0.0, 0.0, PLATE_DEPTH_MM]))
        tau = (ta - strike) / stance
        vertical, shear, free = stance_load(tau, weight)
        reaction = vertical[:, None] * up + shear[:, None] * fwd
        cop = heel + cop_roll(np.clip(tau, 0, 1))[:, None] * (toe - heel)
        load = -reaction                                         # the foot's push on the plate
        moment_c = np.cross(cop - centre, load) - (1000.0 * free)[:, None] * up
        axes = geometry.axes
        f_p, m_c = load @ axes, moment_c @ axes
        sensor_to_centre = geometry.sensor
        m_s = m_c - np.cross(f_p, sensor_to_centre)              # about the sensor, plate axes
        samples = np.column_stack([f_p, m_s])
        force, moment = plate_load(geometry, samples)
        plates.append(ForcePlate(number, geometry, force, moment, rate * per_frame, per_frame,
                                 tuple(f"FP{number}{c}" for c in
                                       ("Fx", "Fy", "Fz", "Mx", "My", "Mz")),
                                 samples, ("N", "N", "N", "Nmm", "Nmm", "Nmm")))
    return tuple(plates)


@dataclass(frozen=True)
class Segments:
    """Segment dimensions of one subject (mm)."""

    femur: float
    tibia: float

    @classmethod
    def from_height(cls, height_cm: float) -> "Segments":
        return cls(femur=2.45 * height_cm, tibia=2.46 * height_cm)


def _plate(name: str) -> np.ndarray:
    w, h = PLATES[name]
    return np.array([[0, 0, 0], [w, 0, 0], [0, h, 0], [w, h, 0]], dtype=float)


def _neutral(joint: str, convention: str) -> np.ndarray:
    """Mounting of the moving plate relative to the reference plate at zero angles."""
    if convention == "paper" and joint.endswith("Knee"):
        return elementary("z", np.array(180.0))
    if convention == "paper" and joint.endswith("Ankle"):
        return elementary("z", np.array(180.0))
    return np.eye(3)


def _joint_rotation(angles: np.ndarray, convention: str) -> np.ndarray:
    """Joint rotations ``(n, 3, 3)`` with the given angles that also move continuously in time.

    The paper's angles fix a rotation only up to a half turn about the reference z axis (abduction
    is defined modulo 180 degrees), and the pointwise inverse jumps between the two wherever
    flexion crosses zero with some rotation. Each frame takes the one nearer the previous frame's,
    so markers never jump; the angles are the same either way.
    """
    rot = rotation_from_angles(angles, convention)
    if convention != "paper" or len(rot) < 2:
        return rot
    half = elementary("z", np.array(180.0))
    same = np.sum((rot[1:] - rot[:-1]) ** 2, axis=(1, 2))
    flipped = np.sum((half @ rot[1:] - rot[:-1]) ** 2, axis=(1, 2))
    parity = np.concatenate([[0], np.cumsum(flipped < same) % 2]).astype(bool)
    # which of the two the trial follows is anchored where the joint is least flexed: there
    # the one nearer the mounting (the segment below its joint, pointing down), never the
    # half turn; whichever the first frame gave turned a whole leg upwards, 1.6 m above the
    # other foot, in two subjects of the default cohort (issue 41, item 2), and a first frame
    # near 90 degrees of flexion, where the two are alike, a shank on the stairs
    anchor = int(np.argmin(np.abs(angles[:, 0])))
    mine = half @ rot[anchor] if parity[anchor] else rot[anchor]
    if np.sum((half @ mine - np.eye(3)) ** 2) < np.sum((mine - np.eye(3)) ** 2):
        parity = ~parity
    rot[parity] = half @ rot[parity]
    return rot


def pose_chain(motion: Motion, body: Segments, *, convention: str = "paper",
               lab_rotation: np.ndarray | None = None, lab_offset_mm: np.ndarray | None = None
               ) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], dict[str, np.ndarray]]:
    """Plate poses ``{body: (R (n,3,3), origin (n,3))}`` and virtual markers ``{name: (n,3)}``."""
    g = np.eye(3) if lab_rotation is None else lab_rotation
    off = np.zeros(3) if lab_offset_mm is None else lab_offset_mm
    rp = np.einsum("ij,njk->nik", g, motion.pelvis_rotation)
    op = motion.pelvis_origin @ g.T + off
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = {"Pelvis": (rp, op)}
    virt: dict[str, np.ndarray] = {}
    at = lambda r, o, v: o + r @ np.asarray(v, dtype=float)  # noqa: E731
    pw, ph = PLATES["Pelvis"]
    centre = np.array([pw / 2, ph / 2, 0.0])
    virt["VRASIS"] = at(rp, op, centre + [120, 10, -150])
    virt["VLASIS"] = at(rp, op, centre + [-120, 10, -150])
    for side, lat in (("R", 1.0), ("L", -1.0)):
        hip = at(rp, op, centre + [lat * 85, -90, -100])
        r_t = rp @ _neutral(f"{side}Hip", convention) @ _joint_rotation(
            motion.angles[f"{side}Hip"], convention)
        poses[f"{side}Thigh"] = (r_t, at(r_t, hip, [-35, -220, -75]))
        knee = at(r_t, hip, [0, -body.femur, 0])
        virt[f"V{side}gtrochanter"] = at(r_t, hip, [lat * 75, 10, 0])
        virt[f"V{side}LKnee"] = at(r_t, knee, [lat * 45, 0, 0])
        virt[f"V{side}MKnee"] = at(r_t, knee, [-lat * 45, 0, 0])
        r_s = r_t @ _neutral(f"{side}Knee", convention) @ _joint_rotation(
            motion.angles[f"{side}Knee"], convention)
        # The shank plate's y runs down the shank (see the module docstring).
        down = 1.0 if convention == "paper" else -1.0
        xs = -1.0 if convention == "paper" else 1.0
        poses[f"{side}Shank"] = (r_s, at(r_s, knee, [-30 * xs, down * 140, -55]))
        ankle = at(r_s, knee, [0, down * body.tibia, 0])
        virt[f"V{side}LAnkle"] = at(r_s, ankle, [xs * lat * 34, 0, 0])
        virt[f"V{side}MAnkle"] = at(r_s, ankle, [-xs * lat * 34, 0, 0])
        r_f = r_s @ _neutral(f"{side}Ankle", convention) @ _joint_rotation(
            motion.angles[f"{side}Ankle"], convention)
        poses[f"{side}Foot"] = (r_f, at(r_f, ankle, [-25, -30, -70]))
    return poses, virt


def markers_for(config: LabConfig, poses: dict[str, tuple[np.ndarray, np.ndarray]],
                virt: dict[str, np.ndarray]) -> np.ndarray:
    """Marker positions ``(n, k, 3)`` in ``config.marker_names`` order."""
    cols = []
    for b in config.bodies:
        r, o = poses[b.name]
        plate = _plate(b.name)
        cols += [o + r @ plate[i] for i in range(len(b.markers))]
    cols += [virt[v] for v in config.virtual_markers]
    return np.stack(cols, axis=1)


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
        on_plates = walking_plates(t, subject.walks[trial_name], poses, virt, g,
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
