"""From clean markers to joint angles, angular velocities and accelerations
(docs/kinematics.md sections 4 to 6).

Markers ``(n, k, 3)`` in mm, times ``(n,)`` in s; angles ``(n, n_joints, 3)`` in degrees
with components (flexion, abduction, rotation). A trial's angles come from one compiled pass over
its frames (:func:`kernels.joint_angles`); its numpy reference is ``tests/reference_angles.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..config import check_convention
from . import kernels
from .angles import PAPER_ENTRIES, cardan_entries, cardan_parity
from .preprocess import BodyIndex
from .signal import derivatives, unwrap_deg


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


def _unwrap_cardan(out: np.ndarray, convention: str) -> np.ndarray:
    """Cardan first and third angles unwrapped along time, so a crossing of +-180 degrees stays
    continuous (the paper's angles never need it)."""
    if convention.startswith("cardan:"):
        for c in (0, 2):
            out[:, c] = unwrap_deg(out[:, c].T).T
    return out


@lru_cache(maxsize=32)
def _angle_plan(bodies: tuple[BodyIndex, ...], joints: tuple[JointIndex, ...], convention: str
                ) -> kernels.AnglePlan:
    """The :class:`kernels.AnglePlan` of a layout and convention."""
    check_convention(convention, "convention")
    seq = convention.split(":", 1)[1] if convention != "paper" else ""
    entries = PAPER_ENTRIES if not seq else cardan_entries(seq)
    return kernels.AnglePlan(
        np.array([b.frame for b in bodies], dtype=np.intp).reshape(-1, 3),
        np.array([j.reference for j in joints], dtype=np.intp),
        np.array([j.moving for j in joints], dtype=np.intp),
        np.array(entries, dtype=np.intp), not seq, cardan_parity(seq) if seq else 1.0,
        np.array([j.signs for j in joints], dtype=np.float64).reshape(-1, 3))


def joint_angles_cm(markers: np.ndarray, bodies: list[BodyIndex], joints: list[JointIndex], *,
                    convention: str, unwrap: bool = True) -> np.ndarray:
    """Joint angles component-major ``(J, 3, n)`` from markers ``(n, k, 3)``, in one compiled
    pass over the frames (:func:`kernels.joint_angles`, the formulas of docs/kinematics.md
    section 5): a view of a time-first array, whose transpose
    ``(n, J, 3)`` is contiguous. ``unwrap=False`` leaves each frame's Cardan angles in their
    principal range (the live monitor: a frame's angles never depend on the frames read with
    it)."""
    plan = _angle_plan(tuple(bodies), tuple(joints), convention)
    m = np.ascontiguousarray(markers, dtype=np.float64)
    out = np.empty((m.shape[0], len(joints), 3))       # time first in memory: a view of it
    kernels.joint_angles(m, plan, out)
    cm = out.transpose(1, 2, 0)
    return _unwrap_cardan(cm, convention) if unwrap else cm


def joint_kinematics(markers: np.ndarray, time_s: np.ndarray, bodies: list[BodyIndex],
                     joints: list[JointIndex], *, convention: str = "paper",
                     derivative_method: str = "spline") -> Kinematics:
    """Angles and their first two time derivatives for every joint of a trial, ``(n, J, 3)``."""
    ang = joint_angles_cm(markers, bodies, joints, convention=convention)
    time_first = ang.transpose(2, 0, 1)                       # a view: (n, J, 3)
    vel, acc = derivatives(time_first, time_s, method=derivative_method)
    return Kinematics(time_first, vel, acc)
