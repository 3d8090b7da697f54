"""Inverse dynamics of a leg: bottom-up Newton-Euler over foot, shank and thigh
(docs/kinetics.md).

SI units throughout this module (m, kg, s, N, N m), time first: points ``(n, 3)``, rotations
``(n, 3, 3)`` whose columns are a body's axes in the lab, inertia tensors ``(n, 3, 3)`` in the lab.
NaN propagates: a frame without a segment's data has no joint load above it.

For each segment, distal to proximal, with the load its distal neighbour puts on it known (for
the foot: the ground reaction at the centre of pressure and the free moment), Newton's and
Euler's laws give the force and moment its proximal neighbour puts on it at the joint::

    F_p = m a - m g - F_d
    M_p = I alpha + omega x (I omega) - M_d - (r_d - c) x F_d - (r_p - c) x F_p

``M_p`` is the net internal moment at the proximal joint, acting on the distal segment (the
muscles' moment, which balances the external one), and the joint's power is
``M_p . (omega_distal - omega_proximal)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .signal import derivatives

G = 9.80665                               # standard gravity, m/s^2


@dataclass(frozen=True)
class SegmentParameters:
    """A segment's inertial parameters as a table gives them, fractions of body mass and of the
    segment's length (proximal to distal end, as the table defines the ends): its mass, its
    centre of mass from the proximal end, and its radii of gyration about the centre of mass
    about the antero-posterior (sagittal), the medio-lateral (transverse) and the long axis."""

    mass: float
    com: float
    radii: tuple[float, float, float]


# de Leva (1996), Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters, J Biomech
# 29(9):1223-1230, Table 4. Thigh: hip joint centre to knee joint centre; shank: knee joint
# centre to lateral malleolus; foot: heel to the tip of the longest toe.
DE_LEVA_1996 = {
    "male_thigh": SegmentParameters(0.1416, 0.4095, (0.329, 0.329, 0.149)),
    "male_shank": SegmentParameters(0.0433, 0.4459, (0.255, 0.249, 0.103)),
    "male_foot": SegmentParameters(0.0137, 0.4415, (0.257, 0.245, 0.124)),
    "female_thigh": SegmentParameters(0.1478, 0.3612, (0.369, 0.364, 0.162)),
    "female_shank": SegmentParameters(0.0481, 0.4416, (0.271, 0.267, 0.093)),
    "female_foot": SegmentParameters(0.0129, 0.4014, (0.299, 0.279, 0.139)),
}


@dataclass(frozen=True)
class SegmentMotion:
    """What Newton-Euler needs of one segment over a trial (SI units, lab axes).

    ``proximal`` is the joint where its proximal neighbour holds it, ``distal`` the point where
    its distal load acts (the next joint down; unused for the foot, whose distal load is the
    ground's)."""

    mass: float
    com: np.ndarray
    com_acceleration: np.ndarray
    inertia: np.ndarray
    omega: np.ndarray
    alpha: np.ndarray
    proximal: np.ndarray
    distal: np.ndarray


@dataclass(frozen=True)
class JointLoad:
    """The load on a segment from its proximal neighbour, at the joint, and the joint's power."""

    force: np.ndarray          # (n, 3) N
    moment: np.ndarray         # (n, 3) N m
    power: np.ndarray          # (n,) W


def inertia_tensor(mass: np.ndarray | float, length: np.ndarray,
                   radii: tuple[np.ndarray | float, np.ndarray | float, np.ndarray | float],
                   long_axis: np.ndarray) -> np.ndarray:
    """Lab inertia tensors ``(..., 3, 3)`` about the centre of mass of segments whose radii of
    gyration (fractions of ``length`` ``(...)`` m) are taken as symmetric about their long axis
    ``(..., 3)`` unit: the mean of the two transverse radii about any transverse axis (they
    differ by at most 5 % in de Leva's table). ``mass`` and the radii are scalars or one per
    segment, broadcasting against ``length``'s last axis (several segments at once)."""
    transverse = 0.5 * (np.asarray(radii[0]) + np.asarray(radii[1])) * length
    along = np.asarray(radii[2]) * length
    e = long_axis
    outer = e[..., :, None] * e[..., None, :]
    eye = np.eye(3)
    return np.asarray(mass)[..., None, None] * ((transverse ** 2)[..., None, None] * (eye - outer)
                                                + (along ** 2)[..., None, None] * outer)


def angular_velocity(rotation: np.ndarray, time_s: np.ndarray, *, method: str = "spline"
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Bodies' angular velocities and accelerations ``(n, ..., 3)`` in the lab (rad/s,
    rad/s^2) from their rotations ``(n, ..., 3, 3)`` (one body, or several at once): ``omega``
    from the skew part of ``dR/dt R^T``, ``alpha`` its time derivative, both by the spline
    derivatives of the batch (:func:`signal.derivatives`)."""
    d_rot, _ = derivatives(rotation, time_s, method=method)
    w = d_rot @ np.swapaxes(rotation, -1, -2)
    omega = 0.5 * np.stack([w[..., 2, 1] - w[..., 1, 2], w[..., 0, 2] - w[..., 2, 0],
                            w[..., 1, 0] - w[..., 0, 1]], axis=-1)
    alpha, _ = derivatives(omega, time_s, method=method)
    return omega, alpha


def chains_dynamics(mass: np.ndarray, com: np.ndarray, com_acceleration: np.ndarray,
                    inertia: np.ndarray, omega: np.ndarray, alpha: np.ndarray,
                    joint: np.ndarray, ground: np.ndarray, omega_above: np.ndarray, *,
                    gravity: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Newton-Euler over ``S`` chains of ``G`` segments each, distal first, written in numpy:
    the statement of the method that :func:`mocaplab.processing.numerics.kernels.leg_kinetics`
    compiles (the test oracle of that pass). For each segment, its distal load ``(F_d, p_d, M_d)`` given,

        F = m (a_c - g) - F_d
        M = I alpha + omega x (I omega) - M_d - (p_d - c) x F_d - (j - c) x F
        P = M . (omega - omega_above)

    and the next segment's distal load is ``(-F, j, -M)``, at the joint ``j``.

    ``mass`` ``(S, G)`` kg; ``com``, ``com_acceleration``, ``omega``, ``alpha`` ``(n, S, G, 3)``;
    ``inertia`` ``(n, S, G, 3, 3)``; ``joint`` ``(n, S, G, 3)`` each segment's proximal joint;
    ``ground`` ``(n, S, 3, 3)`` the force on each chain's first segment, its point of
    application and the free moment; ``omega_above`` ``(n, S, G, 3)`` the angular velocity of the
    body above each segment (for the power). Returns the force and moment ``(n, S, G, 3)`` each
    segment's proximal neighbour puts on it at its joint, and the joint power ``(n, S, G)``."""
    n, ns, ng = com.shape[:3]
    force, moment, power = np.empty((n, ns, ng, 3)), np.empty((n, ns, ng, 3)), np.empty((n, ns, ng))
    f_d, p_d, m_d = ground[:, :, 0], ground[:, :, 1], ground[:, :, 2]
    for g in range(ng):
        c, w, tensor = com[:, :, g], omega[:, :, g], inertia[:, :, g]
        f = np.asarray(mass)[None, :, g, None] * (com_acceleration[:, :, g] - gravity) - f_d
        spin = np.einsum("nsij,nsj->nsi", tensor, alpha[:, :, g]) \
            + np.cross(w, np.einsum("nsij,nsj->nsi", tensor, w))
        m = spin - m_d - np.cross(p_d - c, f_d) - np.cross(joint[:, :, g] - c, f)
        force[:, :, g], moment[:, :, g] = f, m
        power[:, :, g] = np.sum(m * (w - omega_above[:, :, g]), axis=-1)
        f_d, p_d, m_d = -f, joint[:, :, g], -m
    return force, moment, power


def leg_dynamics(foot: SegmentMotion, shank: SegmentMotion, thigh: SegmentMotion,
                 ground_force: np.ndarray, cop: np.ndarray, free_moment: np.ndarray,
                 pelvis_omega: np.ndarray, *, gravity: np.ndarray) -> dict[str, JointLoad]:
    """The ankle, knee and hip loads of one leg, bottom up (:func:`chains_dynamics`).

    ``ground_force`` ``(n, 3)`` N is the ground's reaction on the foot, applied at ``cop``
    ``(n, 3)`` m, with the free moment ``(n, 3)`` N m; zero force (and any finite ``cop``)
    where the foot carries no load. ``pelvis_omega`` is the pelvis's angular velocity, for the
    hip's power; ``gravity`` ``(3,)`` m/s^2 the lab's."""
    segs = (foot, shank, thigh)

    def per_segment(field: str) -> np.ndarray:
        return np.stack([getattr(s, field) for s in segs], axis=1)[:, None]

    above = np.stack([shank.omega, thigh.omega, pelvis_omega], axis=1)[:, None]
    ground = np.stack([ground_force, cop, free_moment], axis=1)[:, None]
    force, moment, power = chains_dynamics(
        np.array([[s.mass for s in segs]]), per_segment("com"), per_segment("com_acceleration"),
        per_segment("inertia"), per_segment("omega"), per_segment("alpha"),
        per_segment("proximal"), ground, above, gravity=gravity)
    return {name: JointLoad(force[:, 0, g], moment[:, 0, g], power[:, 0, g])
            for g, name in enumerate(("ankle", "knee", "hip"))}
