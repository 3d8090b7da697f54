"""The numpy reference of the joint angles (docs/kinematics.md sections 4 and 5): the formulas the
compiled kernels implement, written as plain array expressions over whole trials, to check the
kernels against and to measure them by (bench/batch.py).
"""

from __future__ import annotations

import numpy as np

from mocaplab.processing.config import check_convention
from mocaplab.processing.numerics.angles import PAPER_ENTRIES, cardan_entries, cardan_parity
from mocaplab.processing.numerics.kinematics import JointIndex, _unwrap_cardan
from mocaplab.processing.numerics.preprocess import BodyIndex
from mocaplab.processing.numerics.rigid import technical_axes

Axes = tuple[np.ndarray, np.ndarray, np.ndarray]


def joint_rotation(reference: np.ndarray, moving: np.ndarray) -> np.ndarray:
    """``A = R_r^T R_b`` (eq. 4, ``A_ij = e_r,i . e_b,j``), shape (n, 3, 3)."""
    return np.einsum("nji,njk->nik", reference, moving)


def _paper(a31: np.ndarray, a32: np.ndarray, a33: np.ndarray, a12: np.ndarray, a22: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    with np.errstate(invalid="ignore", divide="ignore"):
        den = np.sqrt(2.0 * (1.0 + a33))
        ok = den > 1e-9
        den = np.where(ok, den, np.nan)
        flex = 2.0 * np.arcsin(np.clip(a32 / den, -1.0, 1.0))
        rot = 2.0 * np.arcsin(np.clip(a31 / den, -1.0, 1.0))
        abd = np.arctan2(-a12, a22)
    # atan fixes the angle only modulo 180 degrees: report it in (-90, 90].
    abd = np.where(abd > np.pi / 2, abd - np.pi, abd)
    abd = np.where(abd <= -np.pi / 2, abd + np.pi, abd)
    abd = np.where(ok, abd, np.nan)
    return np.degrees(flex), np.degrees(abd), np.degrees(rot)


def paper_angles(a: np.ndarray) -> np.ndarray:
    """The paper's flexion, abduction and rotation from joint rotations ``(n, 3, 3)``."""
    return np.stack(_paper(*(a[..., r, c] for r, c in PAPER_ENTRIES)), axis=-1)


def _cardan(seq: str, aik, ajk, akk, aij, aii) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    e = cardan_parity(seq)
    beta = np.arcsin(np.clip(e * aik, -1.0, 1.0))
    alpha = np.arctan2(-e * ajk, akk)
    gamma = np.arctan2(-e * aij, aii)
    return np.degrees(alpha), np.degrees(beta), np.degrees(gamma)


def cardan_angles(a: np.ndarray, seq: str) -> np.ndarray:
    """Angles of ``A = R_seq[0](alpha) R_seq[1](beta) R_seq[2](gamma)`` in degrees, shape (n, 3)."""
    return np.stack(_cardan(seq, *(a[..., r, c] for r, c in cardan_entries(seq))), axis=-1)


def joint_angles(a: np.ndarray, convention: str = "paper") -> np.ndarray:
    """Joint angles ``(n, 3)`` in degrees under ``convention`` (``paper`` or ``cardan:<seq>``)."""
    check_convention(convention, "convention")
    if convention == "paper":
        return paper_angles(a)
    return cardan_angles(a, convention.split(":", 1)[1])


def angles_from_axes(reference: tuple[np.ndarray, np.ndarray, np.ndarray],
                     moving: tuple[np.ndarray, np.ndarray, np.ndarray], convention: str = "paper"
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint angles from frame axes held component-major.

    ``reference[i]`` is axis i (x, y, z) of the reference frames with the three lab coordinates on
    axis 0, shape ``(3, ...)``; likewise ``moving``. Only the five entries of
    ``A_ij = e_r,i . e_b,j`` that the convention needs are computed. Returns (flexion, abduction,
    rotation), each of shape ``(...)``, in degrees: the same as
    ``joint_angles(joint_rotation(R_r, R_b), convention)``.
    """
    check_convention(convention, "convention")
    seq = convention.split(":", 1)[1] if convention != "paper" else ""
    entries = PAPER_ENTRIES if not seq else cardan_entries(seq)
    vals = [np.einsum("i...,i...->...", reference[i], moving[j]) for i, j in entries]
    return _paper(*vals) if not seq else _cardan(seq, *vals)


def body_axes(markers: np.ndarray, bodies: list[BodyIndex]) -> Axes:
    """Technical frame axes x, y, z of every body, each ``(3, n_bodies, n)`` (coordinate first,
    frames along the last, contiguous axis)."""
    idx = np.array([b.frame for b in bodies], dtype=np.intp)
    comp = np.take(markers, idx.ravel(), axis=1).transpose(2, 1, 0).copy()  # (3, 3 B, n)
    return technical_axes(comp[:, 0::3], comp[:, 1::3], comp[:, 2::3])


def body_frames(markers: np.ndarray, bodies: list[BodyIndex]) -> tuple[np.ndarray, np.ndarray]:
    """Technical frames of every body: rotations ``(n, B, 3, 3)`` and origins ``(n, B, 3)``."""
    axes = body_axes(markers, bodies)
    rot = np.stack([np.moveaxis(a, 0, -1) for a in axes], axis=-1).transpose(1, 0, 2, 3)
    origin = markers[:, [b.frame[0] for b in bodies]]
    return rot, origin


def _axes_of(rotations: np.ndarray) -> Axes:
    """Axes ``(3, B, n)`` (coordinate first) of time-first rotations ``(n, B, 3, 3)``."""
    return tuple(rotations[..., k].transpose(2, 1, 0) for k in range(3))  # type: ignore


def _angles_block(axes: Axes, joints: list[JointIndex], convention: str, out: np.ndarray) -> None:
    """Signed joint angles of one block of frames into ``out`` ``(J, 3, m)``."""
    ref = np.array([j.reference for j in joints], dtype=np.intp)
    mov = np.array([j.moving for j in joints], dtype=np.intp)
    angles = angles_from_axes(tuple(a[:, ref] for a in axes),  # type: ignore[arg-type]
                              tuple(a[:, mov] for a in axes), convention)
    signs = np.array([j.signs for j in joints])
    for c in range(3):
        np.multiply(angles[c], signs[:, c:c + 1], out=out[:, c])


def angles_from_frames(rotations: np.ndarray, joints: list[JointIndex], *, convention: str
                       ) -> np.ndarray:
    """Joint angles ``(n, J, 3)`` from body rotations ``(n, B, 3, 3)``."""
    out = np.empty((len(joints), 3, rotations.shape[0]))
    _angles_block(_axes_of(rotations), joints, convention, out)
    return _unwrap_cardan(out, convention).transpose(2, 0, 1)
