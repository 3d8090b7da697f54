"""From clean markers to joint angles, angular velocities and accelerations (sections 4 to 6).

Pure numpy: markers ``(n, k, 3)`` in mm, times ``(n,)`` in s; angles ``(n, n_joints, 3)`` in degrees
with components (flexion, abduction, rotation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from processing.angles import joint_angles, joint_rotation
from processing.preprocess import BodyIndex
from processing.rigid import technical_frame
from processing.signal import derivatives, unwrap_deg


@dataclass(frozen=True)
class JointIndex:
    """A joint as positions in the body list, with its per-component sign flips."""

    name: str
    reference: int
    moving: int
    signs: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Kinematics:
    angles_deg: np.ndarray
    velocity_dps: np.ndarray
    acceleration_dps2: np.ndarray


def body_frames(markers: np.ndarray, bodies: list[BodyIndex]) -> tuple[np.ndarray, np.ndarray]:
    """Technical frames of every body: rotations ``(n, B, 3, 3)`` and origins ``(n, B, 3)``."""
    rot = np.stack([technical_frame(markers[:, b.frame[0]], markers[:, b.frame[1]],
                                    markers[:, b.frame[2]]) for b in bodies], axis=1)
    origin = np.stack([markers[:, b.frame[0]] for b in bodies], axis=1)
    return rot, origin


def angles_from_frames(rotations: np.ndarray, joints: list[JointIndex], *, convention: str
                       ) -> np.ndarray:
    """Joint angles ``(n, J, 3)`` from body rotations ``(n, B, 3, 3)``; Cardan first and third
    angles are unwrapped along time so that a crossing of +-180 degrees stays continuous."""
    out = np.empty((rotations.shape[0], len(joints), 3))
    for j, joint in enumerate(joints):
        a = joint_rotation(rotations[:, joint.reference], rotations[:, joint.moving])
        out[:, j] = joint_angles(a, convention) * np.asarray(joint.signs)
    if convention.startswith("cardan:"):
        out[:, :, 0] = unwrap_deg(out[:, :, 0])
        out[:, :, 2] = unwrap_deg(out[:, :, 2])
    return out


def joint_kinematics(markers: np.ndarray, time_s: np.ndarray, bodies: list[BodyIndex],
                     joints: list[JointIndex], *, convention: str = "paper",
                     derivative_method: str = "spline") -> Kinematics:
    """Angles and their first two time derivatives for every joint of a trial."""
    rot, _ = body_frames(markers, bodies)
    ang = angles_from_frames(rot, joints, convention=convention)
    vel, acc = derivatives(ang, time_s, method=derivative_method)
    return Kinematics(ang, vel, acc)
