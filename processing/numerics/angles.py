"""The angle conventions (docs/kinematics.md sections 4 and 5): which entries of the joint
rotation each needs (the compiled angles of :mod:`.kernels` take them from here), and rotations
made from angles, to synthesise motion with known joint angles.

Angles are degrees, columns ``(flexion, abduction, rotation)``; rotations ``(n, 3, 3)``. The
angles from rotations are computed only by the compiled kernels; their numpy reference lives in
the tests (``tests/reference_angles.py``).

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


PAPER_ENTRIES = ((2, 0), (2, 1), (2, 2), (0, 1), (1, 1))  # A31, A32, A33, A12, A22 (0-based)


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
    """The joint rotations whose angles under ``convention`` are ``angles_deg``.

    Parameters
    ----------
    angles_deg : ndarray, shape (..., 3)
        Flexion, abduction and rotation in degrees.
    convention : str
        ``paper`` (the paper's z-x-z route, docs/kinematics.md section 4) or ``cardan:<seq>``
        (``cardan:xyz`` and the other mobile-axis sequences).

    Returns
    -------
    ndarray, shape (..., 3, 3)
        The rotations: what the compiled angles of those rotations give back (the tests'
        oracle for synthetic motion).

    Raises
    ------
    ConfigError
        For a convention that is none of these.
    """
    check_convention(convention, "convention")
    if convention == "paper":
        return paper_rotation(angles_deg)
    return cardan_rotation(angles_deg, convention.split(":", 1)[1])
