"""Joint rotations and joint angles (docs/kinematics.md sections 4 and 5).

Angles are degrees, columns ``(flexion, abduction, rotation)``; rotations ``(n, 3, 3)``.

Conventions
-----------
``paper``
    The paper's z-x-z route ``A = Rz(psi) Rx(theta) Rz(phi)`` evaluated through closed forms of A, so
    the neutral posture (theta = 0) is no singularity: flexion ``2 asin(A32 / sqrt(2 (1 + A33)))``,
    rotation ``2 asin(A31 / sqrt(2 (1 + A33)))``, abduction ``atan(-A12 / A22)`` in (-90, 90].
    Note the paper's rotation is positive for a right-handed turn about the *negative* y axis (a
    right-handed turn about +y by g gives rotation -g); flexion and abduction are right-handed about
    x and z. theta = 180 degrees has no answer and gives NaN.
``cardan:<seq>``
    Mobile-axis sequence ``A = R_a(alpha) R_b(beta) R_c(gamma)``; alpha is reported as flexion, beta
    (in [-90, 90]) as abduction, gamma as rotation.
"""

from __future__ import annotations

import numpy as np

from ..config import CARDAN_SEQUENCES, check_convention

_AXIS = {"x": 0, "y": 1, "z": 2}


def joint_rotation(reference: np.ndarray, moving: np.ndarray) -> np.ndarray:
    """``A = R_r^T R_b`` (eq. 4, ``A_ij = e_r,i . e_b,j``), shape (n, 3, 3)."""
    return np.einsum("nji,njk->nik", reference, moving)


PAPER_ENTRIES = ((2, 0), (2, 1), (2, 2), (0, 1), (1, 1))  # A31, A32, A33, A12, A22 (0-based)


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


def cardan_parity(seq: str) -> float:
    """+1 for a cyclic sequence (xyz, yzx, zxy), -1 for the others."""
    i, j, k = (_AXIS[c] for c in seq)
    return 1.0 if (j - i) % 3 == 1 else -1.0


def cardan_entries(seq: str) -> tuple[tuple[int, int], ...]:
    """The entries of A that a sequence's angles need: (i,k), (j,k), (k,k), (i,j), (i,i)."""
    if seq not in CARDAN_SEQUENCES:
        raise ValueError(f"{seq!r} is not a Cardan sequence; use one of {CARDAN_SEQUENCES}")
    i, j, k = (_AXIS[c] for c in seq)
    return (i, k), (j, k), (k, k), (i, j), (i, i)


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


def elementary(axis: str, angle_deg: np.ndarray) -> np.ndarray:
    """Right-handed rotations about a coordinate axis, shape (n, 3, 3)."""
    t = np.radians(np.asarray(angle_deg, dtype=float))
    c, s = np.cos(t), np.sin(t)
    out = np.zeros(t.shape + (3, 3))
    i = _AXIS[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., k, j] = s
    out[..., j, k] = -s
    return out


def paper_rotation(angles_deg: np.ndarray) -> np.ndarray:
    """The joint rotation whose ``paper`` angles are ``angles_deg`` ``(n, 3)``.

    Inverts the closed forms: ``sin(theta/2) = sqrt(sin^2(f/2) + sin^2(r/2))``,
    ``phi = atan2(sin(r/2), sin(f/2))``, ``psi = abduction - atan(tan(phi) / cos(theta))``, then
    ``Rz(psi) Rx(theta) Rz(phi)``. Of the two rotations with the same angles (they differ by a half
    turn about the reference z axis) this gives the one with the angles' natural continuation.
    """
    ang = np.radians(np.asarray(angles_deg, dtype=float))
    f, a, r = ang[:, 0], ang[:, 1], ang[:, 2]
    s = np.sqrt(np.sin(f / 2) ** 2 + np.sin(r / 2) ** 2)
    if np.any(s > 1.0 + 1e-12):
        raise ValueError("flexion and rotation too large together (sin^2(f/2) + sin^2(r/2) > 1)")
    theta = 2.0 * np.arcsin(np.clip(s, 0.0, 1.0))
    phi = np.arctan2(np.sin(r / 2), np.sin(f / 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.arctan(np.sin(phi) / (np.cos(phi) * np.cos(theta)))
    shift = np.where(np.isnan(shift), 0.0, shift)
    psi = a - shift
    deg = np.degrees
    return (elementary("z", deg(psi)) @ elementary("x", deg(theta))) @ elementary("z", deg(phi))


def cardan_rotation(angles_deg: np.ndarray, seq: str) -> np.ndarray:
    """``R_a(alpha) R_b(beta) R_c(gamma)`` for angles ``(n, 3)`` in degrees."""
    ang = np.asarray(angles_deg, dtype=float)
    return (elementary(seq[0], ang[:, 0]) @ elementary(seq[1], ang[:, 1])) @ elementary(
        seq[2], ang[:, 2])


def rotation_from_angles(angles_deg: np.ndarray, convention: str = "paper") -> np.ndarray:
    """Inverse of :func:`joint_angles`, used to synthesise motion with known angles."""
    check_convention(convention, "convention")
    if convention == "paper":
        return paper_rotation(angles_deg)
    return cardan_rotation(angles_deg, convention.split(":", 1)[1])
