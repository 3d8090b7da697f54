"""Joint angles: hand-worked rotations, the paper's traps, and scipy as an independent check."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocaplab.processing.config import CARDAN_SEQUENCES
from mocaplab.processing.numerics.angles import elementary, paper_rotation, rotation_from_angles

from reference_angles import cardan_angles, joint_angles, joint_rotation, paper_angles


def test_pure_flexion_abduction_rotation_paper():
    a = np.array([35.0])
    # Right-handed turns about x, z give flexion, abduction; about y the paper's rotation is -g.
    np.testing.assert_allclose(paper_angles(elementary("x", a)), [[35, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(paper_angles(elementary("z", a)), [[0, 35, 0]], atol=1e-12)
    np.testing.assert_allclose(paper_angles(elementary("y", a)), [[0, 0, -35]], atol=1e-12)


def test_pure_components_cardan_xzy():
    a = np.array([35.0])
    for axis, expect in (("x", [35, 0, 0]), ("z", [0, 35, 0]), ("y", [0, 0, 35])):
        np.testing.assert_allclose(cardan_angles(elementary(axis, a), "xzy"), [expect], atol=1e-12)


def test_deep_flexion_and_extension_do_not_turn_into_abduction():
    for f in (-60.0, 100.0, 130.0, 170.0):
        ang = paper_angles(elementary("x", np.array([f])))[0]
        np.testing.assert_allclose(ang, [f, 0, 0], atol=1e-9)


def test_closed_forms_equal_paper_euler_formulas_where_defined(rng):
    # The paper's route: z-x-z Euler angles, then its three formulas (with eq. 5 fixed).
    psi, theta, phi = rng.uniform(-1.2, 1.2, 200), rng.uniform(0.2, 1.3, 200), rng.uniform(-1.2, 1.2, 200)
    deg = np.degrees
    a = elementary("z", deg(psi)) @ elementary("x", deg(theta)) @ elementary("z", deg(phi))
    flex = 2 * np.arcsin(np.cos(phi) * np.sin(theta / 2))
    abd = psi + np.arctan(np.tan(phi) / np.cos(theta))
    rot = 2 * np.arcsin(np.sin(phi) * np.sin(theta / 2))
    abd = (abd + np.pi / 2) % np.pi - np.pi / 2  # the same angle reported in (-90, 90]
    got = paper_angles(a)
    np.testing.assert_allclose(got[:, 0], deg(flex), atol=1e-9)
    np.testing.assert_allclose(got[:, 2], deg(rot), atol=1e-9)
    np.testing.assert_allclose(got[:, 1], deg(abd), atol=1e-9)


def test_eq5_corrected_second_row_is_the_zxz_matrix(rng):
    psi, theta, phi = rng.uniform(-3, 3, 3)
    a = (elementary("z", np.degrees([psi])) @ elementary("x", np.degrees([theta]))
         @ elementary("z", np.degrees([phi])))[0]
    s, c = np.sin, np.cos
    row2 = [s(psi) * c(phi) + c(psi) * c(theta) * s(phi), -s(psi) * s(phi) + c(psi) * c(theta) * c(phi),
            -c(psi) * s(theta)]
    np.testing.assert_allclose(a[1], row2, atol=1e-12)


def test_neutral_posture_is_finite_and_continuous():
    # A path through theta = 0, where psi and phi are undefined: flexion from -5 to 5 degrees.
    f = np.linspace(-5, 5, 1001)
    a = elementary("x", f) @ elementary("z", np.full_like(f, 2.0))
    ang = paper_angles(a)
    assert np.all(np.isfinite(ang))
    assert np.max(np.abs(np.diff(ang, axis=0))) < 0.05
    np.testing.assert_allclose(paper_angles(np.eye(3)[None]), [[0, 0, 0]], atol=1e-12)


def test_upside_down_has_no_answer():
    ang = paper_angles(elementary("x", np.array([180.0])))
    assert np.isnan(ang).all()


@pytest.mark.parametrize("seq", CARDAN_SEQUENCES)
def test_cardan_matches_scipy(seq, rng):
    rot = Rotation.random(500, random_state=7)
    mats = rot.as_matrix()
    ours = cardan_angles(mats, seq)
    theirs = rot.as_euler(seq.upper(), degrees=True)  # upper case: intrinsic (mobile) axes
    np.testing.assert_allclose(ours, theirs, atol=1e-9)
    assert np.all(np.abs(ours[:, 1]) <= 90)


@pytest.mark.parametrize("convention", ["paper"] + [f"cardan:{s}" for s in CARDAN_SEQUENCES])
def test_round_trip(convention, rng):
    ang = rng.uniform(-50, 50, (300, 3))
    a = rotation_from_angles(ang, convention)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", a, a), np.broadcast_to(np.eye(3), a.shape),
                               atol=1e-12)
    np.testing.assert_allclose(joint_angles(a, convention), ang, atol=1e-9)


def test_paper_rotation_known_matrix():
    # Pure flexion of 30 degrees is Rx(30); pure abduction of 20 is Rz(20).
    np.testing.assert_allclose(paper_rotation(np.array([[30.0, 0, 0]])), elementary("x", np.array([30.0])),
                               atol=1e-12)
    np.testing.assert_allclose(paper_rotation(np.array([[0, 20.0, 0]])), elementary("z", np.array([20.0])),
                               atol=1e-12)


def test_joint_rotation_is_relative(rng):
    r_ref = Rotation.random(50, random_state=1).as_matrix()
    rel = Rotation.random(50, random_state=2).as_matrix()
    np.testing.assert_allclose(joint_rotation(r_ref, r_ref @ rel), rel, atol=1e-12)


def test_unknown_convention():
    with pytest.raises(Exception, match="not a convention"):
        joint_angles(np.eye(3)[None], "euler:zxz")


@pytest.mark.parametrize("convention", ["paper"] + [f"cardan:{s}" for s in CARDAN_SEQUENCES])
def test_compiled_trial_angles_equal_the_rotation_matrix_route(convention):
    """A trial's angles (one compiled pass over the markers) against numpy's route through
    each body's rotation matrix and the convention's formulas, with missing and collinear
    frame markers and the paper's upside-down case among the frames."""
    from mocaplab.processing.analysis.pipeline import Layout
    from mocaplab.processing.config import default_config
    from mocaplab.processing.numerics.kinematics import joint_angles_cm
    from mocaplab.processing.synthetic import make_subject

    from reference_angles import angles_from_frames, body_frames

    layout = Layout.from_config(default_config())
    markers = make_subject("S01", seed=4, duration_s=3).record.trials[1].select(layout.names)
    markers[10:20, layout.bodies[1].frame[0]] = np.nan                  # a frame marker missing
    a, b, _ = layout.bodies[2].frame
    markers[30, layout.bodies[2].frame[2]] = 2 * markers[30, b] - markers[30, a]   # collinear
    flip = markers[40, list(layout.bodies[3].markers)]                   # a foot upside down
    origin = flip[0]
    markers[40, list(layout.bodies[3].markers)] = origin + (flip - origin) * [1, -1, -1]
    rot, _ = body_frames(markers, layout.bodies)
    expected = angles_from_frames(rot, layout.joints, convention=convention)   # (n, J, 3)
    got = joint_angles_cm(markers, layout.bodies, layout.joints, convention=convention)
    got = got.transpose(2, 0, 1)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
    np.testing.assert_allclose(got, expected, atol=1e-9, equal_nan=True)
    assert np.isnan(got[15, 0]).all() and np.isnan(got[30, 1]).all()
