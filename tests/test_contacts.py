"""Contacts judged as a lab judges them (docs/kinetics.md section 2): one foot wholly on a
plate and the load inside the trial, or the contact is left out with its reason; the swing
foot passing low and fast over the plate does not count; a lab file's assignment by hand."""

from __future__ import annotations

import numpy as np

from mocaplab.processing.numerics.contacts import (
    CUT_AT_END,
    CUT_AT_START,
    NO_FOOT,
    PARTLY_OFF,
    SECOND_PLATE,
    TWO_FEET,
    assign_contacts,
    foot_loads,
    reaction_sign,
)
from mocaplab.processing.numerics.plates import PlateGeometry

UP = np.array([0.0, 0.0, 1.0])
N = 100
T = np.arange(N) / 100.0


def plate(cx=0.0, cy=0.0):
    """A 400 x 600 mm plate in the floor (z = 0), its axes z down."""
    quad = np.array([(200, 300, 0), (-200, 300, 0), (-200, -300, 0), (200, -300, 0)], float)
    return PlateGeometry(2, quad * [1, -1, -1] + [cx, cy, 0], np.array([0.0, 0.0, 40.0]))


def still_foot(x, y, height=30.0):
    """A foot's three points, standing still: heel, toe and ankle (80 mm up)."""
    pts = np.array([(x, y - 60, height), (x, y + 150, height), (x, y, 80.0)])
    return np.tile(pts, (N, 1, 1))


def away():
    return still_foot(2000.0, 0.0)


def load(a, b):
    f = np.zeros(N)
    f[a:b] = 700.0
    return f


def judge(feet, normal, **kw):
    return assign_contacts([plate()], [normal], feet, T, up=UP, threshold_n=20.0,
                           height_mm=80.0, speed_mm_s=500.0, **kw)


def test_one_foot_wholly_on_the_plate_takes_its_load():
    (c,) = judge({"L": still_foot(0, 0), "R": away()}, load(10, 60))
    assert (c.side, c.start, c.end, c.reason) == ("L", 10, 60, "")


def test_two_feet_on_the_plate_leave_the_contact_out():
    (c,) = judge({"L": still_foot(0, -100), "R": still_foot(100, 0)}, load(10, 60))
    assert c.side is None and c.reason == TWO_FEET


def test_a_foot_partly_off_the_plate_is_left_out():
    (c,) = judge({"L": still_foot(0, 200), "R": away()}, load(10, 60))   # toe at y = 350
    assert c.side is None and c.reason == PARTLY_OFF


def test_a_contact_cut_by_the_trial_is_left_out():
    feet = {"L": still_foot(0, 0), "R": away()}
    (c,) = judge(feet, load(0, 40))
    assert c.reason == CUT_AT_START
    (c,) = judge(feet, load(50, N))
    assert c.reason == CUT_AT_END


def test_no_foot_on_a_loaded_plate():
    (c,) = judge({"L": away(), "R": away()}, load(10, 60))
    assert c.side is None and c.reason == NO_FOOT


def test_the_swing_foot_passing_low_and_fast_does_not_stand_on_the_plate():
    swing = still_foot(0, 0, height=40.0)
    swing[:, :, 1] += np.linspace(-1500, 1500, N)[:, None]     # 3 m/s along the walkway
    (c,) = judge({"L": still_foot(0, 0), "R": swing}, load(10, 60))
    assert c.side == "L"
    slow = still_foot(0, 0, height=40.0)
    slow[:, :, 1] += np.linspace(-100, 100, N)[:, None]        # 0.2 m/s: it stands there
    (c,) = judge({"L": still_foot(0, -150), "R": slow}, load(10, 60))
    assert c.reason in (TWO_FEET, PARTLY_OFF)


def test_the_lab_file_can_assign_by_hand_even_a_cut_contact():
    (c,) = judge({"L": away(), "R": away()}, load(0, 40), by_hand={0: "R"})
    assert (c.side, c.by_hand) == ("R", True)
    (c,) = judge({"L": still_foot(0, 0), "R": away()}, load(10, 60), by_hand={0: "none"})
    assert c.side is None and c.by_hand


def test_the_reaction_pushes_up_whichever_sign_the_file_stores():
    down = np.tile([0.0, 0.0, -700.0], (N, 1))
    assert reaction_sign(down, UP) == -1.0 and reaction_sign(-down, UP) == 1.0
    contacts = judge({"L": still_foot(0, 0), "R": away()}, load(10, 60))
    cop = np.tile([0.0, 50.0, 0.0], (N, 1))
    free = np.zeros((N, 3))
    for stored in (down, -down):
        loads, applied = foot_loads(contacts, [stored * (load(10, 60)[:, None] > 0)], [cop],
                                    [free], ("L", "R"), N, up=UP)
        assert (loads["L"].force[10:60] == [0.0, 0.0, 700.0]).all()
        assert (loads["R"].force == 0).all() and not loads["R"].loaded.any()
        assert loads["L"].loaded.sum() == 50


def test_a_second_plate_under_a_loaded_foot_is_left_out():
    two = [plate(), plate(cx=500.0)]
    contacts = assign_contacts(two, [load(10, 60), load(20, 70)], {"L": away(), "R": away()},
                               T, up=UP, threshold_n=20.0, height_mm=80.0, speed_mm_s=500.0,
                               by_hand={0: "L", 1: "L"})
    f = np.tile([0.0, 0.0, 700.0], (N, 1))
    _, applied = foot_loads(contacts, [f, f], [np.zeros((N, 3))] * 2, [np.zeros((N, 3))] * 2,
                            ("L",), N, up=UP)
    assert [c.side for c in applied] == ["L", None] and applied[1].reason == SECOND_PLATE


def _resolve(m, ref, body, convention, resolution, signs):
    from mocaplab.processing.analysis.kinetics import RESOLUTIONS, component_axes
    from mocaplab.processing.numerics import kernels

    out = np.empty_like(m)
    kernels.resolve_moments(m[:, None], ref[:, None].copy(), body[:, None].copy(),
                            kernels.MomentAxes(RESOLUTIONS.index(resolution),
                                               component_axes(convention),
                                               np.array([signs], dtype=float)), out[:, None])
    return out


def test_a_moment_is_resolved_in_the_frame_the_lab_file_chooses():
    ref = np.eye(3)[None]                                   # the reference body: lab axes
    quarter = np.array([[[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]])   # the moving body: 90 deg about x
    m = np.array([[2.0, 3.0, 5.0]])
    # paper convention: flexion about x, abduction about z, rotation about y
    assert _resolve(m, ref, quarter, "paper", "proximal", (1, 1, 1)).tolist() == [[2, 5, 3]]
    # the moving body's axes (the matrix's columns): x, y = lab +z, z = lab -y
    assert _resolve(m, ref, quarter, "paper", "distal", (1, 1, 1)).tolist() == [[2, -3, 5]]
    # the joint's axes: the reference's x, the moving body's y (lab z), and the floating axis
    # perpendicular to both (lab y); a joint's signs multiply the components
    joint = _resolve(m, ref, quarter, "paper", "joint", (1, -1, 1))
    np.testing.assert_allclose(joint, [[2, -3, 5]])
    cardan = _resolve(m, ref, quarter, "cardan:zxy", "proximal", (1, 1, 1))
    assert cardan.tolist() == [[5, 2, 3]]


def test_point_speeds_are_numpys_gradient_on_uneven_times_and_the_weights_shared():
    """The compiled speeds against numpy.gradient's second-order differences (one-sided at
    the ends) on uneven times, a point unseen for a while, with the weights worked out by the
    call and given to it."""
    from mocaplab.processing.numerics import kernels
    from mocaplab.processing.numerics.contacts import point_speeds

    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.008, 0.012, 50))
    points = rng.normal(0, 100.0, (50, 4, 3)).cumsum(axis=0)
    points[20:23, 1] = np.nan
    want = np.linalg.norm(np.gradient(points, t, axis=0), axis=2)
    weights = np.empty((50, 3))
    kernels.gradient_weights(t, weights)
    for got in (point_speeds(points, t), point_speeds(points, t, weights=weights)):
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        np.testing.assert_allclose(got, want, rtol=1e-12, equal_nan=True)
    assert np.isnan(want[19:24, 1]).all() and np.isfinite(want[:, 0]).all()
