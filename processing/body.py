"""The synthetic subjects' body: a seven-segment lower-limb chain in the default lab's marker
set (pelvis, thighs, shanks, feet, each carrying a four-marker plate, and the twelve virtual
markers), posed from prescribed joint angles with the exact inverse of the chosen convention, so
that the angles the batch recovers can be compared with the truth. The shank plates are mounted
turned half a turn about the segment's antero-posterior axis (x to the left, y down the shank),
which makes every anatomical flexion positive in the ``paper`` convention without changing any
paper angle.

Lab frame: X to the subject's right, Y up, Z backwards (the subject faces -Z), millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import LabConfig
from .numerics.angles import elementary, rotation_from_angles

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
