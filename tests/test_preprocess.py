"""Missing samples, error points, spare-marker rigid fit and spline fill (section 2)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocaplab.processing.numerics.preprocess import (
    LEFT_MISSING,
    MEASURED,
    RIGID_FIT,
    SPLINE,
    BodyIndex,
    fill_runs,
    missing_mask,
    preprocess,
)
from mocaplab.processing.numerics.rigid import to_lab

PLATE = np.array([[0, 0, 0], [100, 0, 0], [0, 80, 0], [100, 80, 0.0], [50, 40, 120.0]])
BODY = BodyIndex("B", (0, 1, 2, 3), (0, 1, 2), (4,))


def moving_plate(n=300, rate=100.0):
    """A plate and a carried virtual marker on a smooth rigid motion (known exactly)."""
    t = np.arange(n) / rate
    rotvec = np.column_stack([0.6 * np.sin(2 * np.pi * 0.5 * t), 0.3 * np.cos(2 * np.pi * 0.3 * t),
                              0.2 * t])
    rot = Rotation.from_rotvec(rotvec).as_matrix()
    origin = np.column_stack([300 * np.sin(t), 100 * t, -2000 + 50 * np.cos(2 * t)])
    return t, to_lab(rot, origin, PLATE)


def test_sentinel_blank_and_nonfinite_are_missing():
    m = np.zeros((4, 2, 3))
    m[0, 0, 1] = -3.697314e28
    m[1, 1] = np.nan
    m[2, 0, 2] = np.inf
    assert missing_mask(m).tolist() == [[True, False], [False, True], [True, False], [False, False]]


def test_input_is_not_modified():
    t, m = moving_plate()
    m[50:60, 0] = np.nan
    before = m.copy()
    preprocess(m, t, [BODY])
    np.testing.assert_array_equal(np.isnan(m), np.isnan(before))


def test_long_gap_on_frame_marker_rebuilt_exactly_by_rigid_fit():
    t, truth = moving_plate()
    m = truth.copy()
    m[20:280, 0] = np.nan          # 2.6 s gap on the origin marker, far beyond max_gap_s
    m[20:280, 4] = np.nan          # the virtual marker vanishes with it
    out = preprocess(m, t, [BODY])
    np.testing.assert_allclose(out.markers, truth, atol=1e-9)
    assert (out.method[20:280, 0] == RIGID_FIT).all()
    assert (out.method[:20] == MEASURED).all()


def test_error_point_detected_and_rebuilt():
    t, truth = moving_plate()
    m = truth.copy()
    # A reflection 25 mm off the rigid geometry, away from the origin marker. (Distances are the
    # criterion of docs/kinematics.md: an offset normal to a flat plate changes them only a little.)
    away = (truth[100, 2] - truth[100, 0]) / np.linalg.norm(truth[100, 2] - truth[100, 0])
    m[100, 2] += 25.0 * away
    out = preprocess(m, t, [BODY], rigidity_tol_mm=5.0)
    assert out.error_point[100, 2] and out.error_point.sum() == 1
    np.testing.assert_allclose(out.markers[100, 2], truth[100, 2], atol=1e-9)


def test_spline_fill_is_exact_for_cubic_motion_and_not_a_knot():
    # Two markers of a body missing at once leave fewer than three: the spline fills the gap.
    t = np.arange(100) * 0.01
    cubic = np.column_stack([t**3 - 2 * t, 3 * t**2, 5 - t**3])
    m = np.stack([cubic + k * 100.0 for k in range(4)], axis=1)  # translating plate
    m[:, 1, 0] += 100
    m[:, 2, 1] += 80
    m[40:50, 0] = np.nan
    m[40:50, 1] = np.nan
    body = BodyIndex("B", (0, 1, 2, 3), (0, 1, 2))
    out = preprocess(m, t, [body], max_gap_s=0.2)
    assert (out.method[40:50, :2] == SPLINE).all()
    np.testing.assert_allclose(out.markers[40:50, 0], cubic[40:50], atol=1e-9)


def test_long_gap_left_missing_and_no_extrapolation():
    t = np.arange(200) * 0.01
    m = np.stack([np.column_stack([t, t, t]) + k for k in range(3)], axis=1)
    m[:, 1, 0] += 50
    m[:, 2, 1] += 50
    m[:5, 0] = np.nan              # leading gap
    m[195:, 1] = np.nan            # trailing gap
    m[50:80, 2] = np.nan           # 0.3 s interior gap > 0.2 s
    m[100:110, 2] = np.nan         # 0.1 s interior gap: filled
    body = BodyIndex("B", (0, 1, 2), (0, 1, 2))
    out = preprocess(m, t, [body], max_gap_s=0.2)
    assert (out.method[:5, 0] == LEFT_MISSING).all() and np.isnan(out.markers[:5, 0]).all()
    assert (out.method[195:, 1] == LEFT_MISSING).all()
    assert (out.method[50:80, 2] == LEFT_MISSING).all()
    assert (out.method[100:110, 2] == SPLINE).all()
    runs = fill_runs(out.method, out.error_point, np.arange(200))
    assert (2, "spline", 100, 109) in runs and (2, "left_missing", 50, 79) in runs
    assert (0, "left_missing", 0, 4) in runs


def test_gap_limit_counts_samples():
    t = np.arange(100) * 0.01
    m = np.stack([np.column_stack([t, t**2, t]) + k for k in range(3)], axis=1)
    m[:, 1, 0] += 50
    m[:, 2, 1] += 50
    m[30:50, 0] = np.nan           # 20 samples = 0.2 s: filled
    m[60:81, 1] = np.nan           # 21 samples: not filled
    out = preprocess(m, t, [BodyIndex("B", (0, 1, 2), (0, 1, 2))], max_gap_s=0.2)
    assert (out.method[30:50, 0] == SPLINE).all()
    assert (out.method[60:81, 1] == LEFT_MISSING).all()


def test_landmark_geometry_gives_virtual_marker_never_reported():
    t, truth = moving_plate()
    m = truth.copy()
    m[:, 4] = np.nan               # the tracker never reported it; the landmark sheet knows it
    out = preprocess(m, t, [BODY], known_local={4: PLATE[4]})
    np.testing.assert_allclose(out.markers[:, 4], truth[:, 4], atol=1e-9)


def test_noisy_fit_residual_reported():
    t, truth = moving_plate()
    m = truth + np.random.default_rng(0).normal(0, 0.3, truth.shape)
    m[100:150, 1] = np.nan
    out = preprocess(m, t, [BODY])
    assert np.nanmax(out.fit_rms_mm[100:150, 0]) < 1.0
    assert np.max(np.abs(out.markers[100:150, 1] - truth[100:150, 1])) < 2.0


@pytest.mark.parametrize("n", [1, 2, 4095, 4096, 4097, 20_000, 100_001])
def test_median_is_numpys_median_exactly(n):
    """The bounded median gives numpy's own figure bit for bit: odd and even counts, ties, and
    a distribution whose middle the sample's bounds miss (the fallback)."""
    from mocaplab.processing.numerics.preprocess import median

    rng = np.random.default_rng(n)
    cases = [rng.normal(size=n), np.round(rng.normal(size=n), 1),          # many ties
             np.concatenate([np.zeros(n // 2), rng.uniform(1, 2, n - n // 2)]),
             np.sort(rng.exponential(size=n))]                            # sorted: biased sample
    for values in cases:
        assert median(values) == np.median(values)


def test_reference_geometry_is_the_median_of_each_markers_body_frame_offsets():
    """Against numpy's own nanmedian of the offsets along the technical axes, frames where a
    frame marker or the marker itself is missing left out."""
    from mocaplab.processing.numerics.preprocess import clean, reference_geometry
    from mocaplab.processing.numerics.rigid import technical_frame

    from helpers import to_local

    t, truth = moving_plate(n=9000)
    rng = np.random.default_rng(3)
    m = truth + rng.normal(0, 0.4, truth.shape)
    m[rng.random(m.shape[:2]) < 0.05] = np.nan
    m[100:300, 0] = 3.697314e28            # the sentinel on the origin marker
    cleaned, _ = clean(m)
    rot = technical_frame(cleaned[:, 0], cleaned[:, 1], cleaned[:, 2])
    expected = np.nanmedian(to_local(rot, cleaned[:, 0], cleaned), axis=0)
    np.testing.assert_allclose(reference_geometry(cleaned, BODY), expected, atol=1e-9)


def test_rigidity_test_agrees_with_its_definition_at_the_band_edges():
    """The compiled test skips the square root inside a band; near its edges and beyond, the
    answer is still |sqrt(d2) - ref| > tol exactly."""
    from mocaplab.processing.numerics import kernels

    rng = np.random.default_rng(5)
    ref = np.array([100.0, 3.0, 250.0, np.nan])
    tol = 5.0
    edges = np.array([r + s * tol + e for r in ref[:3] for s in (-1, 1)
                      for e in (-1e-9, -1e-12, 0.0, 1e-12, 1e-9)])
    dist = np.concatenate([edges, rng.uniform(0, 300, 4000)])
    sq = np.stack([np.abs(dist) ** 2] * 4)
    sq[:, 7::11] = np.nan
    out = np.empty(sq.shape[1], dtype=bool)
    count = kernels.inconsistent_frames(sq, ref, tol, out)
    with np.errstate(invalid="ignore"):
        expected = (np.abs(np.sqrt(sq) - ref[:, None]) > tol).any(axis=0)
    np.testing.assert_array_equal(out, expected)
    assert count == expected.sum()


def test_markers_on_a_line_are_not_rebuilt():
    """Three markers on a line fix no rotation about it: the fourth stays missing."""
    t = np.arange(200) * 0.01
    line = np.array([[0, 0, 0], [100, 0, 0], [200, 0, 0], [50, 60, 0.0]])
    m = np.repeat(line[None], 200, axis=0) + np.column_stack([t, t, t])[:, None]
    m[:, 3] += np.array([0, 0, 1.0]) * np.sin(t)[:, None]     # keeps it off the others' line
    m[50:150, 3] = np.nan
    body = BodyIndex("B", (0, 1, 2, 3), (0, 1, 3))
    out = preprocess(m, t, [body], max_gap_s=0.0, error_points=False)
    assert (out.method[50:150, 3] == LEFT_MISSING).all() and np.isnan(out.markers[50:150, 3]).all()


def test_spline_fill_of_a_long_trial_equals_the_spline_through_every_sample():
    """Each gap's spline goes through the samples near it only; against SciPy's spline through
    all valid samples of the trial, the fills agree far below 1e-9 mm."""
    from scipy.interpolate import CubicSpline

    rng = np.random.default_rng(11)
    n = 30_000
    t = np.arange(n) / 100.0
    walk = np.cumsum(rng.normal(0, 1.0, (n, 3)), axis=0) + 500.0   # rough, so far samples matter
    m = walk[:, None, :].copy()
    gaps = [(0, 5), (40, 45), (200, 220), (230, 231), (5_000, 5_020), (15_000, 15_003),
            (29_990, n)]                                  # leading, close pairs, trailing
    for a, b in gaps:
        m[a:b, 0] = np.nan
    body = BodyIndex("B", (0,), (0, 0, 0))
    out = preprocess(m, t, [body], max_gap_s=0.2, error_points=False)
    ok = ~np.isnan(m[:, 0, 0])
    whole = CubicSpline(t[ok], m[ok, 0], axis=0, bc_type="not-a-knot")
    for a, b in gaps[1:-1]:
        assert (out.method[a:b, 0] == SPLINE).all()
        np.testing.assert_allclose(out.markers[a:b, 0], whole(t[a:b]), rtol=0, atol=1e-9)
    assert (out.method[:5, 0] == LEFT_MISSING).all() and (out.method[29_990:, 0] == LEFT_MISSING).all()
