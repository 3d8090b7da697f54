"""The synthetic walker (docs/gait.md, "The synthetic subject walks"): joint angles from
published normative gait (:mod:`.normative`), the pelvis travelling so that the foot in stance
stays on the floor, the feet's heel and toe markers, and two force plates under its stances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .body import Motion, Segments, pose_chain
from .normative import curve
from .numerics.angles import elementary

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
STRIDE_UNITS = (3.55, 3.9)    # the stride time in units of sqrt(leg length / g)
SOLE_MM = ANKLE_HEIGHT_MM + HEEL_MM[1]     # the heel and toe markers' height on the floor


def _smoothstep(x: np.ndarray, a: float, b: float) -> np.ndarray:
    u = np.clip((x - a) / (b - a), 0.0, 1.0)
    return u * u * (3 - 2 * u)


def walking_motion(time_s: np.ndarray, body: Segments, *, rng: np.random.Generator
                   ) -> tuple[Motion, Walk]:
    """A gait trial that walks like people (paper convention): each joint's angles are the
    published normative curves (:mod:`.normative`, Schwartz et al. 2008, free speed) plus a
    subject's smooth deviation within 0.85 SD, over a stride of 3.55 to 3.9 sqrt(leg / g) (1.0
    to 1.25 s) whose stance (foot off at 59.5 to 62 % of the cycle) warps the published phase
    smoothly. The pelvis tilts,
    rises and falls and turns as published, and travels so that the foot in stance stays on the
    floor: its heel, rolling to its toe, is still while it carries the body alone, and the
    body's height keeps the lower of its heel and toe on the floor (both feet weighted in double
    support). The speed and stride length follow from the legs' motion and the subject's size.
    Each foot strikes at 0 % and comes off at the stance's end: the walk's true events."""
    t = np.asarray(time_s, dtype=float)
    n = len(t)
    # dynamically similar walkers (Hof 1996): the stride in units of sqrt(leg / g), so a
    # tall subject strides longer and every leg swings with like mass-normalised moments
    leg_m = (body.femur + body.tibia + ANKLE_HEIGHT_MM) / 1000.0
    stride = float(rng.uniform(*STRIDE_UNITS)) * float(np.sqrt(leg_m / 9.80665))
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
            # right-handed about the back-pointing z: the right foot goes out, the left in
            angles[side + joint] = np.column_stack([flex, add if side == "L" else -add, rot])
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
    pushed = np.zeros((n, 3))          # the feet's velocities the body moves against, weighted
    weights = np.zeros(n)
    height = np.zeros(n)
    for side, phi in phases.items():
        heel, toe = points[f"{side}HEE"], points[f"{side}TOE"]
        roll = _smoothstep(phi, 0.15, 0.45)[:, None]          # the heel rolls onto the toe
        contact = ((1 - roll) * np.gradient(heel, t, axis=0)
                   + roll * np.gradient(toe, t, axis=0))       # the rolling contact's velocity
        w = np.where(phi < stance, np.sin(np.pi * np.minimum(phi / stance, 1.0)) ** 2, 0.0)
        pushed += w[:, None] * contact
        height += w * (SOLE_MM - np.minimum(heel[:, 1], toe[:, 1]))
        weights += w
    velocity = -pushed / weights[:, None]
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
        for name, offset in ((f"{side}HEE", HEEL_MM), (f"{side}TOE", TOE_MM)):
            local = ankle_in_plate + neutral.T @ offset
            out[name] = o + r @ local
    return out


PLATE_SIZE_MM = (400.0, 600.0)           # across and along the walk
PLATE_DEPTH_MM = 40.0                     # the sensor below the surface (C3D ORIGIN z)
ANALOG_PER_FRAME = 10
VPP_MM = 150.0                            # the reaction's aim above the hips
COP_END = 0.85                            # of the stance: the centre of pressure at the forefoot


def cop_roll(tau: np.ndarray) -> np.ndarray:
    """The centre of pressure's way from heel (0) to toe (1) over the stance ``tau`` (0 to 1):
    quickly to the midfoot, then under the forefoot from :data:`COP_END` to the foot off, as
    on people."""
    return 1.0 - (1.0 - np.minimum(tau / COP_END, 1.0)) ** 2


def stance_load(tau: np.ndarray, weight_n: float) -> tuple[np.ndarray, np.ndarray]:
    """A foot's vertical ground reaction over its stance, ``tau`` 0 to 1 (0 outside: the
    double hump of walking, 1.1 body weights at 25 and 75 %, 0.75 at mid-stance), and its free
    moment (N m) about the vertical. :func:`walking_plates` adds the shear that points the
    reaction at a point above the hips."""
    on = (tau > 0) & (tau < 1)
    t = np.where(on, tau, 0.0)
    vertical = weight_n * (1.153 * np.sin(np.pi * t) + 0.403 * np.sin(3 * np.pi * t)) * on
    free = 3.0 * np.sin(2 * np.pi * t) * on
    return vertical, free


def walking_plates(time_s: np.ndarray, walk: Walk, virt: dict, g: np.ndarray,
                   mass_kg: float, *, per_frame: int = ANALOG_PER_FRAME) -> tuple:
    """Two force plates in the walkway of a gait trial, under the first right stance wholly
    inside the trial and the next left one wholly past it, recording each foot's
    :func:`stance_load` with the shear that points the reaction above the hips, at ``per_frame``
    times the frame rate (type 2, the C3D manual's ORIGIN, in the lab's tilted floor: the load
    on each plate is exactly the reaction on its foot, reversed)."""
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
    # the hips, at each analog sample
    hips = np.column_stack([np.interp(ta, t, c) for c in
                            (0.5 * (virt["VRgtrochanter"] + virt["VLgtrochanter"])).T])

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
        vertical, free = stance_load(tau, weight)
        cop = heel + cop_roll(np.clip(tau, 0, 1))[:, None] * (toe - heel)
        # along the walk, the reaction points from the centre of pressure at a point above the
        # hips, as a walker's does at its virtual pivot (Maus et al. 2010): the hips' extensor
        # moment in the loading response, their flexor moment in late stance; its shear is what
        # that direction needs, braking then propulsive (the few per cent of body weight of
        # lateral shear are left out)
        to_aim = hips + VPP_MM * up - cop
        shear = vertical * (to_aim @ fwd) / np.maximum(to_aim @ up, 1.0)
        reaction = vertical[:, None] * up + shear[:, None] * fwd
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
