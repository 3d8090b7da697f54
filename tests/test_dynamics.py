"""Inverse dynamics against closed forms: a three-segment leg swinging in the sagittal plane on
known trajectories with a known ground load, solved by the planar equations written out here
in scalars; a foot standing still (body weight times the lever arm); and the angular velocity
of a known rotation."""

from __future__ import annotations

import numpy as np
import pytest

from mocaplab.processing.config import SEGMENT_ROWS
from mocaplab.processing.numerics.dynamics import (
    DE_LEVA_1996,
    G,
    SegmentMotion,
    angular_velocity,
    inertia_tensor,
    leg_dynamics,
)

EY = np.array([0.0, 1.0, 0.0])
GRAVITY = np.array([0.0, 0.0, -G])         # x forward, z up; planar motion turns about +y


def unit(phi):
    """The direction of a segment hanging at angle ``phi`` about +y: R_y(phi) (0, 0, -1)."""
    return np.column_stack([-np.sin(phi), 0 * phi, -np.cos(phi)])


def unit_rates(phi, dphi, ddphi):
    """First and second time derivatives of :func:`unit`, by the chain rule."""
    du = dphi[:, None] * np.column_stack([-np.cos(phi), 0 * phi, np.sin(phi)])
    ddu = (ddphi[:, None] * np.column_stack([-np.cos(phi), 0 * phi, np.sin(phi)])
           + (dphi ** 2)[:, None] * np.column_stack([np.sin(phi), 0 * phi, np.cos(phi)]))
    return du, ddu


def angle(t, mean, amp, freq, phase):
    w = 2 * np.pi * freq
    return (mean + amp * np.sin(w * t + phase), amp * w * np.cos(w * t + phase),
            -amp * w * w * np.sin(w * t + phase))


def swinging_leg(n=201):
    """Hip trajectory, three segment angles and the ground load, all analytic; returns the
    inputs of :func:`leg_dynamics` and the planar closed-form answer."""
    t = np.linspace(0.0, 1.0, n)
    hip = np.column_stack([1.2 * t, 0 * t, 0.9 + 0.02 * np.sin(2 * np.pi * t)])
    hip_acc = np.column_stack([0 * t, 0 * t, -0.02 * (2 * np.pi) ** 2 * np.sin(2 * np.pi * t)])
    # lengths (m), masses (kg), COM fraction from the proximal end, radius of gyration (m)
    segs = {"thigh": (0.42, 8.0, 0.41, 0.14), "shank": (0.40, 3.2, 0.45, 0.10),
            "foot": (0.20, 1.0, 0.44, 0.05)}
    phis = {"thigh": angle(t, 0.1, 0.4, 1.0, 0.0), "shank": angle(t, -0.2, 0.6, 1.0, 0.7),
            "foot": angle(t, 1.4, 0.3, 1.0, 1.3)}
    points, accs = {"hip": hip}, {"hip": hip_acc}
    top, top_acc = hip, hip_acc
    coms, com_accs = {}, {}
    for name, joint in (("thigh", "knee"), ("shank", "ankle"), ("foot", "toe")):
        length, _, c, _ = segs[name]
        u = unit(phis[name][0])
        _, ddu = unit_rates(*phis[name])
        coms[name], com_accs[name] = top + c * length * u, top_acc + c * length * ddu
        points[joint], accs[joint] = top + length * u, top_acc + length * ddu
        top, top_acc = points[joint], accs[joint]
    ground = np.column_stack([60 * np.sin(3 * t), 0 * t, 500 + 300 * np.sin(np.pi * t)])
    cop = np.column_stack([points["ankle"][:, 0] + 0.05 + 0.1 * t, 0 * t, 0 * t])
    free_z = 4.0 * np.cos(2 * t)
    free = np.column_stack([0 * t, 0 * t, free_z])

    def motion(name, proximal, distal):
        length, mass, _, k = segs[name]
        phi, dphi, ddphi = phis[name]
        inertia = np.broadcast_to(mass * k * k * np.eye(3), (n, 3, 3)).copy()
        return SegmentMotion(mass, coms[name], com_accs[name], inertia,
                             dphi[:, None] * EY, ddphi[:, None] * EY, points[proximal],
                             points[distal])

    inputs = (motion("foot", "ankle", "toe"), motion("shank", "knee", "ankle"),
              motion("thigh", "hip", "knee"))

    # the planar closed form, in scalars: (r x F)_y = r_z F_x - r_x F_z
    def cross_y(r, f):
        return r[:, 2] * f[:, 0] - r[:, 0] * f[:, 2]

    expected = {}
    f_d, m_d, at_d = ground, np.zeros(n), cop
    above = {"foot": "shank", "shank": "thigh", "thigh": None}
    for name, joint, prox in (("foot", "ankle", "ankle"), ("shank", "knee", "knee"),
                              ("thigh", "hip", "hip")):
        length, mass, _, k = segs[name]
        f_p = mass * com_accs[name] - mass * GRAVITY - f_d
        m_p = (mass * k * k * phis[name][2] - m_d - cross_y(at_d - coms[name], f_d)
               - cross_y(points[prox] - coms[name], f_p))
        rate_above = phis[above[name]][1] if above[name] else 0.25 * np.cos(t)
        expected[joint] = (f_p, m_p, m_p * (phis[name][1] - rate_above))
        f_d, m_d, at_d = -f_p, -m_p, points[prox]
    pelvis_omega = (0.25 * np.cos(t))[:, None] * EY
    return inputs, (ground, cop, free, pelvis_omega), expected, free_z


def test_a_swinging_leg_gives_the_planar_closed_form():
    (foot, shank, thigh), (ground, cop, free, pelvis), expected, free_z = swinging_leg()
    loads = leg_dynamics(foot, shank, thigh, ground, cop, free, pelvis, gravity=GRAVITY)
    for joint, (force, moment, power) in expected.items():
        got = loads[joint]
        np.testing.assert_allclose(got.force[:, [0, 2]], force[:, [0, 2]], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(got.moment[:, 1], moment, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(got.power, power, rtol=1e-9, atol=1e-9)
        # the free moment about the vertical is carried up the leg unchanged, reversed
        np.testing.assert_allclose(got.moment[:, 2], -free_z, rtol=1e-9, atol=1e-9)
        assert np.abs(got.force[:, 1]).max() < 1e-9 and np.abs(got.moment[:, 0]).max() < 1e-9


def test_standing_still_the_ankle_holds_body_weight_times_the_lever_arm():
    n = 5
    z = np.zeros((n, 3))
    ankle = np.tile([0.0, 0.0, 0.08], (n, 1))
    foot = SegmentMotion(1.0, np.tile([0.03, 0.0, 0.04], (n, 1)), z, np.zeros((n, 3, 3)), z, z,
                         ankle, ankle)
    # 700 N straight up, 50 mm ahead of the ankle; the foot's own 1 kg 30 mm ahead
    ground = np.tile([0.0, 0.0, 700.0], (n, 1))
    cop = np.tile([0.05, 0.0, 0.0], (n, 1))
    still = leg_dynamics(foot, foot, foot, ground, cop, z, z, gravity=GRAVITY)["ankle"]
    # sum of moments about the ankle: M + (0.05 x 700 up) + (0.03 x 1 kg down) = 0, about +y
    assert np.allclose(still.moment, [0.0, 0.05 * 700.0 - 0.03 * G, 0.0], atol=1e-12)
    assert np.allclose(still.force, [0.0, 0.0, -700.0 + G], atol=1e-12)
    assert np.allclose(still.power, 0.0)


def test_angular_velocity_of_a_known_rotation():
    t = np.linspace(0, 1, 1001)
    a = 0.8 * np.sin(2 * np.pi * t)
    da = 0.8 * 2 * np.pi * np.cos(2 * np.pi * t)
    dda = -0.8 * (2 * np.pi) ** 2 * np.sin(2 * np.pi * t)
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rot = (np.eye(3) + np.sin(a)[:, None, None] * k
           + (1 - np.cos(a))[:, None, None] * (k @ k))            # Rodrigues
    fixed = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    omega, alpha = angular_velocity(rot @ fixed, t)
    inner = slice(5, -5)
    np.testing.assert_allclose(omega[inner], da[inner, None] * axis, atol=1e-6 * da.max())
    np.testing.assert_allclose(alpha[inner], dda[inner, None] * axis, atol=1e-4 * dda.max())


def test_inertia_is_symmetric_about_the_long_axis():
    e = np.array([[0.0, 0.0, 1.0]])
    tensor = inertia_tensor(10.0, np.array([0.5]), (0.3, 0.2, 0.1), e)[0]
    assert np.allclose(tensor, np.diag([10 * 0.125 ** 2, 10 * 0.125 ** 2, 10 * 0.05 ** 2]))


def test_the_lab_file_knows_the_rows_of_the_table():
    assert tuple(DE_LEVA_1996) == SEGMENT_ROWS


def _two_legs(n=240, seed=11, *, gap=True):
    """Points of two legs and a pelvis turning and moving smoothly (mm), each body's three
    frame markers and each segment's ends, a gap in one marker (unless not ``gap``), and the
    feet's loads."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 100.0
    names, tracks = [], []

    def track(base, amp, freq, phase):
        return base + amp * np.sin(2 * np.pi * freq * t[:, None] + phase)

    for i in range(4 * 2 * 3 + 12):                  # frame markers, then segment ends
        names.append(f"P{i}")
        tracks.append(track(rng.uniform(-500, 900, 3), rng.uniform(5, 60, 3),
                            rng.uniform(0.3, 1.5, 3), rng.uniform(0, 6, 3)))
    points = np.stack(tracks, axis=1)
    if gap:
        points[100:104, 2] = np.nan                  # a marker of the first foot's frame unseen
    ground = np.stack([np.stack([track(np.array([10.0, 5.0, 700.0]), 50, 1.0, 0.0),
                                 track(np.array([0.1, 0.05, 0.0]), 0.05, 0.5, 1.0),
                                 track(np.zeros(3), 2.0, 0.7, 2.0)], axis=1)
                       for _ in range(2)], axis=1)   # (n, sides, force/cop/free, 3)
    return t, points, ground


def _kernel_inputs(ends_of):
    t, points, ground = _two_legs()
    frames = np.array([[3 * b, 3 * b + 1, 3 * b + 2] for b in range(7)], dtype=np.intp)
    ends = np.array([[p, p] for p in ends_of], dtype=np.intp)
    rows = [DE_LEVA_1996[f"male_{s}"] for s in ("foot", "shank", "thigh")] * 2
    table = np.array([[r.mass * 75.0, r.com, *r.radii] for r in rows])
    from mocaplab.processing.numerics import kernels

    return (kernels.Samples(t, points, np.empty((len(t), 0, 3))),
            kernels.Legs(ends, np.ones(12, dtype=np.intp), frames, np.arange(6, dtype=np.intp),
                         np.array([1, 2, 6, 4, 5, 6], dtype=np.intp), table),
            ground * np.array([1.0, 1000.0, 1000.0])[:, None],        # N, mm, N mm
            np.array([0.0, 0.0, -G]), 75.0,
            kernels.MomentAxes(0, np.array([0, 2, 1], dtype=np.intp), np.ones((6, 3))),
            kernels.LegLoads(np.empty((len(t), 6, 3)), np.empty((len(t), 6))))


def test_a_segment_of_no_length_gives_nan_not_an_exception():
    from mocaplab.processing.numerics import kernels

    ends = list(range(24, 36))
    ends[6] = ends[0]                      # the first foot's toe is its heel
    args = _kernel_inputs(ends)
    kernels.leg_kinetics(*args)
    moment = args[-1].moment
    assert np.isnan(moment[:, 0]).all() and np.isfinite(moment[:, 3:]).all()


@pytest.mark.parametrize("gap,apart", [(True, False), (False, False), (False, True)],
                         ids=["a marker unseen", "all seen", "the ends in the extra points"])
def test_the_compiled_legs_equal_the_numpy_statement_of_the_method(gap, apart):
    """kernels.leg_kinetics (frames, ends, derivatives, inertia, Newton-Euler, resolution in
    one compiled pass) against the same steps written with this module's numpy functions;
    with a gap (the derivatives by runs) and without (all rows at once); the segments' end
    points in the same array as the frames' markers, or in the extra one."""
    from mocaplab.processing.numerics import kernels
    from mocaplab.processing.numerics.rigid import technical_frame
    from mocaplab.processing.numerics.signal import derivatives

    t, points, ground = _two_legs(gap=gap)
    n = len(t)
    # bodies: per side foot, shank, thigh (markers 0..17), then the pelvis (18..20)
    frames = np.array([[3 * b, 3 * b + 1, 3 * b + 2] for b in range(7)], dtype=np.intp)
    body = np.array([0, 1, 2, 3, 4, 5], dtype=np.intp)
    above = np.array([1, 2, 6, 4, 5, 6], dtype=np.intp)
    e = 24                                            # first segment-end point
    prox = [[e], [e + 1, e + 2], [e + 3], [e + 6], [e + 7, e + 8], [e + 9]]
    dist = [[e + 4], [e + 10, e + 5], [e + 1, e + 2], [e + 11], [e + 10, e + 11], [e + 7, e + 8]]
    groups = prox + dist
    ends = np.zeros((12, 2), dtype=np.intp)
    for i, g in enumerate(groups):
        ends[i, :len(g)] = g
    counts = np.array([len(g) for g in groups], dtype=np.intp)
    rows = [DE_LEVA_1996[f"male_{s}"] for s in ("foot", "shank", "thigh")] * 2
    mass = 75.0
    table = np.array([[r.mass * mass, r.com, *r.radii] for r in rows])
    gravity = np.array([0.0, 0.0, -G])
    order = np.array([0, 2, 1], dtype=np.intp)      # paper: flexion x, abduction z, rotation y
    signs = np.tile([1.0, -1.0, 1.0], (6, 1))
    for resolution in range(3):
        moment, power = np.empty((n, 6, 3)), np.empty((n, 6))
        first = 24 if apart else points.shape[1]        # the ends from 24 on
        kernels.leg_kinetics(kernels.Samples(t, np.ascontiguousarray(points[:, :first]),
                                             np.ascontiguousarray(points[:, first:])),
                             kernels.Legs(ends, counts, frames, body, above, table),
                             ground * np.array([1.0, 1000.0, 1000.0])[:, None],   # N, mm, N mm
                             gravity, mass, kernels.MomentAxes(resolution, order, signs),
                             kernels.LegLoads(moment, power))
        rot = [technical_frame(*(points[:, m] for m in f)) for f in frames]
        omega, alpha = zip(*(angular_velocity(r, t) for r in rot))
        ends_m = [np.mean([points[:, m] for m in g], axis=0) / 1000.0 for g in groups]
        for side in range(2):
            motions = []
            for g in range(3):
                q = 3 * side + g
                p, d = ends_m[q], ends_m[6 + q]
                com = p + rows[q].com * (d - p)
                acc, _ = derivatives(derivatives(com, t)[0], t)     # velocity's derivative
                length = np.linalg.norm(p - d, axis=1)
                inertia = inertia_tensor(table[q, 0], length, rows[q].radii,
                                         (p - d) / length[:, None])
                joint = ends_m[6 + q + 1] if g < 2 else p
                motions.append(SegmentMotion(table[q, 0], com, acc, inertia, omega[body[q]],
                                             alpha[body[q]], joint, d))
            loads = leg_dynamics(*motions, ground[:, side, 0], ground[:, side, 1],
                                 ground[:, side, 2], omega[6], gravity=gravity)
            for g, name in enumerate(("ankle", "knee", "hip")):
                q = 3 * side + g
                r_ref, r_body = rot[above[q]], rot[body[q]]
                if resolution == 2:
                    e1, e3 = r_ref[:, :, order[0]], r_body[:, :, order[2]]
                    e2 = np.cross(e3, e1)
                    e2 /= np.linalg.norm(e2, axis=1, keepdims=True)
                    axes = [e1, e2, e3]
                else:
                    frame = r_body if resolution == 0 else r_ref
                    axes = [frame[:, :, order[c]] for c in range(3)]
                want = np.column_stack([np.sum(loads[name].moment * a, axis=1) for a in axes])
                want = want * signs[q] / mass
                got = moment[:, q]
                np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
                scale = np.nanmax(np.abs(want))
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-11 * scale)
                np.testing.assert_allclose(power[:, q], loads[name].power / mass, rtol=0,
                                           atol=1e-11 * np.nanmax(np.abs(loads[name].power)))
    assert np.isnan(moment[100:104, 0]).all() == gap and np.isfinite(moment[:, 3]).all()
