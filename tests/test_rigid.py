"""Technical frames and rigid fits against hand-worked and independently generated transforms."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mocaplab.processing.numerics.rigid import rigid_fit, technical_frame, to_lab

from helpers import to_local


def test_technical_frame_hand_worked():
    a = np.array([[10.0, 20.0, 30.0]])
    b = a + [0, 50.0, 0]          # x axis along lab +y
    c = a + [7.0, 3.0, 0]         # in-plane point: y = +x lab after removing the x part
    r = technical_frame(a, b, c)[0]
    np.testing.assert_allclose(r[:, 0], [0, 1, 0])
    np.testing.assert_allclose(r[:, 1], [1, 0, 0])
    np.testing.assert_allclose(r[:, 2], [0, 0, -1])


def test_collinear_markers_give_nan():
    a = np.zeros((1, 3))
    r = technical_frame(a, a + [1, 0, 0], a + [2, 0, 0])
    assert np.isnan(r).all()


def test_rigid_fit_recovers_transform():
    ref = np.array([[0, 0, 0], [100, 0, 0], [0, 80, 0], [100, 80, 5.0]])
    rot = Rotation.random(20, random_state=3).as_matrix()
    trans = np.random.default_rng(0).uniform(-1000, 1000, (20, 3))
    obs = np.einsum("nij,kj->nki", rot, ref) + trans[:, None]
    r, t, rms = rigid_fit(ref, obs)
    np.testing.assert_allclose(r, rot, atol=1e-12)
    np.testing.assert_allclose(t, trans, atol=1e-9)
    assert rms.max() < 1e-9


def test_rigid_fit_never_reflects():
    ref = np.array([[0, 0, 0], [100, 0, 0], [0, 80, 0.0]])
    mirrored = ref * [1, 1, -1]
    r, _, _ = rigid_fit(ref, mirrored[None])
    np.testing.assert_allclose(np.linalg.det(r), 1.0)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_local_lab_round_trip_preserves_distances(seed):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-500, 500, (1, 5, 3))
    rot = Rotation.random(1, random_state=seed).as_matrix()
    origin = rng.uniform(-100, 100, (1, 3))
    local = to_local(rot, origin, pts)
    d_lab = np.linalg.norm(pts[0, :, None] - pts[0, None], axis=-1)
    d_loc = np.linalg.norm(local[0, :, None] - local[0, None], axis=-1)
    np.testing.assert_allclose(d_loc, d_lab, atol=1e-9)
    np.testing.assert_allclose(to_lab(rot, origin, local), pts, atol=1e-9)


def _align(ref, obs):
    """SciPy's own least-squares rotation (Kabsch) of the centred reference onto the centred
    observation, frame by frame: an independent implementation to compare with."""
    return np.stack([Rotation.align_vectors(o - o.mean(axis=0), ref - ref.mean(axis=0))[0]
                     .as_matrix() for o in obs])


def test_rigid_fit_matches_scipy_on_noisy_clusters_of_four_and_three():
    rng = np.random.default_rng(7)
    ref = np.array([[0, 0, 0], [95, 0, 0], [0, 70, 0], [90, 75, 20.0]])
    rot = Rotation.random(400, random_state=8).as_matrix()
    trans = rng.uniform(-2000, 2000, (400, 3))
    obs = np.einsum("nij,kj->nki", rot, ref) + trans[:, None] + rng.normal(0, 0.5, (400, 4, 3))
    for cols in ([0, 1, 2, 3], [0, 1, 3], [1, 2, 3]):  # three markers: H of rank two
        r, t, rms = rigid_fit(ref[cols], obs[:, cols])
        np.testing.assert_allclose(r, _align(ref[cols], obs[:, cols]), atol=1e-12)
        fitted = np.einsum("nij,kj->nki", r, ref[cols]) + t[:, None]
        np.testing.assert_allclose(rms, np.sqrt(((fitted - obs[:, cols]) ** 2).sum(-1).mean(-1)),
                                   rtol=1e-12)
        np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)


def test_rigid_fit_of_smooth_motion_frame_after_frame():
    """Each fit starts from the last frame's singular vectors; over a long smooth motion the
    answers stay those of a fit from scratch."""
    ref = np.array([[0, 0, 0], [100, 0, 0], [0, 80, 0], [100, 80, 5.0]])
    t = np.linspace(0, 60, 20_000)
    rot = Rotation.from_rotvec(np.column_stack([np.sin(t), np.cos(0.7 * t), 0.3 * t])).as_matrix()
    obs = np.einsum("nij,kj->nki", rot, ref) + 500.0
    r, _, rms = rigid_fit(ref, obs)
    np.testing.assert_allclose(r, rot, atol=1e-12)
    assert rms.max() < 1e-9


def test_rigid_fit_of_markers_on_a_line_is_nan():
    ref = np.array([[0, 0, 0], [100, 0, 0], [250, 0, 0.0]])
    r, t, rms = rigid_fit(ref, ref[None] + 10.0)
    assert np.isnan(r).all() and np.isnan(t).all() and np.isnan(rms).all()
