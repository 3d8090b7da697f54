"""Derivatives, filter and unwrapping against analytic results (docs/kinematics.md section 6)."""

import numpy as np
import pytest

from mocaplab.processing.numerics.signal import derivatives, lowpass, unwrap_deg


@pytest.mark.parametrize("method", ["spline", "central"])
def test_sinusoid_derivative_accuracy(method):
    t = np.arange(0, 3, 0.01)
    w = 2 * np.pi
    x = 40 * np.sin(w * t)
    v, a = derivatives(x[:, None], t, method=method)
    inner = slice(5, -5)
    v_true, a_true = 40 * w * np.cos(w * t), -40 * w**2 * np.sin(w * t)
    assert np.max(np.abs(v[inner, 0] - v_true[inner])) < 0.005 * 40 * w
    assert np.max(np.abs(a[inner, 0] - a_true[inner])) < 0.02 * 40 * w**2


def test_spline_derivative_exact_on_cubic():
    t = np.linspace(0, 2, 50) ** 1.3  # uneven sampling
    x = 2 * t**3 - t**2 + 4 * t - 1
    v, a = derivatives(x[:, None], t)
    np.testing.assert_allclose(v[:, 0], 6 * t**2 - 2 * t + 4, atol=1e-9)
    np.testing.assert_allclose(a[:, 0], 12 * t - 2, atol=1e-8)


def test_derivatives_respect_gaps():
    t = np.arange(20) * 0.01
    x = np.sin(t)[:, None].copy()
    x[8:10] = np.nan
    x[15:17] = np.nan       # leaves a run of 5 (10..14) and a run of 3 (17..19)
    v, a = derivatives(x, t)
    assert np.isnan(v[8:10]).all() and np.isfinite(v[:8]).all() and np.isfinite(v[10:15]).all()
    assert np.isnan(v[17:]).all()  # a run shorter than four samples has no spline


def test_lowpass_is_minus_3db_at_cutoff_and_zero_lag():
    fs, fc = 100.0, 6.0
    t = np.arange(0, 20, 1 / fs)
    x = np.sin(2 * np.pi * fc * t)
    y = lowpass(x[:, None], fs, cutoff_hz=fc, order=4)[:, 0]
    mid = slice(500, -500)
    gain = np.max(np.abs(y[mid])) / np.max(np.abs(x[mid]))
    assert gain == pytest.approx(1 / np.sqrt(2), abs=2e-3)
    # zero lag: the filtered wave is in phase with the input
    assert np.corrcoef(y[mid], x[mid])[0, 1] > 0.9999


def test_lowpass_passes_slow_motion_and_keeps_nan():
    fs = 100.0
    t = np.arange(0, 10, 1 / fs)
    x = np.column_stack([np.sin(2 * np.pi * 0.5 * t)])
    x[400:410] = np.nan
    y = lowpass(x, fs, cutoff_hz=6.0)
    assert np.isnan(y[400:410]).all()
    assert np.nanmax(np.abs(y[50:350] - x[50:350])) < 1e-3


def test_unwrap_across_crossing_and_gap():
    x = np.array([170.0, 178.0, -176.0, np.nan, -170.0, 175.0])
    np.testing.assert_allclose(unwrap_deg(x), [170, 178, 184, np.nan, 190, 175], equal_nan=True)


@pytest.mark.parametrize("n", [4, 5, 7, 200])
def test_knot_derivatives_equal_scipy_cubicspline(n):
    from scipy.interpolate import CubicSpline

    from mocaplab.processing.numerics.signal import spline_derivatives

    rng = np.random.default_rng(n)
    t = np.cumsum(rng.uniform(0.5, 1.5, n))
    y = rng.normal(size=(n, 3))
    ref = CubicSpline(t, y, bc_type="not-a-knot")
    d1, d2 = spline_derivatives(t, y)
    np.testing.assert_allclose(d1, ref(t, 1), atol=1e-9)
    np.testing.assert_allclose(d2, ref(t, 2), atol=1e-9)


@pytest.mark.parametrize("n", [4, 5, 7, 64, 3000])
def test_spline_derivatives_are_scipys_on_uneven_times(n):
    """The compiled elimination of the spline's system against SciPy's CubicSpline, the curve
    it claims to differentiate, on uneven sample times and several columns at once."""
    from scipy.interpolate import CubicSpline

    from mocaplab.processing.numerics.signal import spline_derivatives

    rng = np.random.default_rng(n)
    t = np.cumsum(rng.uniform(0.004, 0.016, n))
    y = np.cumsum(rng.normal(0, 5.0, (n, 6)), axis=0)
    slope, second = spline_derivatives(t, y)
    spline = CubicSpline(t, y, axis=0, bc_type="not-a-knot")
    np.testing.assert_allclose(slope, spline(t, 1), rtol=1e-10, atol=1e-9 * np.abs(slope).max())
    np.testing.assert_allclose(second, spline(t, 2), rtol=1e-10, atol=1e-9 * np.abs(second).max())


@pytest.mark.parametrize("rows", [1, 7, 8, 13, 39])
@pytest.mark.parametrize("n", [4, 9, 500])
def test_the_row_spline_slopes_are_the_column_ones_to_the_last_bit(rows, n):
    """kernels._slopes_rows (eight rows' eliminations interleaved, the last eight
    overlapping) against kernels.spline_derivatives on the same values by columns, which
    test_spline_derivatives_are_scipys_on_uneven_times checks against SciPy: fewer rows than
    eight, exactly eight, and counts that are not multiples of eight."""
    from mocaplab.processing.numerics import kernels

    rng = np.random.default_rng(rows * 1000 + n)
    t = np.cumsum(rng.uniform(0.004, 0.016, n))
    y = np.cumsum(rng.normal(0, 5.0, (n, rows)), axis=0)
    want = np.empty_like(y)
    kernels.spline_derivatives(t, y, want, np.empty((0, rows)))
    got = np.full((rows, n), np.nan)
    kernels._slopes_rows(kernels._spline_rows(t), np.ascontiguousarray(y.T), got)
    np.testing.assert_array_equal(got, want.T)


@pytest.mark.parametrize("sections,padlen", [(1, 9), (2, 15), (3, 4)])
def test_the_compiled_zero_lag_filter_is_scipys_to_the_last_bit(sections, padlen):
    from scipy.signal import butter, sosfilt_zi, sosfiltfilt

    from mocaplab.processing.numerics import kernels

    rng = np.random.default_rng(sections)
    x = rng.normal(size=(300, 7)).cumsum(axis=0)
    sos = butter(2 * sections, 0.13, output="sos")
    out = np.empty_like(x)
    kernels.sos_filtfilt(sos, np.ascontiguousarray(sosfilt_zi(sos)), x, padlen, out)
    assert np.array_equal(out, sosfiltfilt(sos, x, axis=0, padlen=padlen))


@pytest.mark.parametrize("gap", [False, True], ids=["all seen", "a gap"])
def test_lowpass_leaves_its_input_as_it_was_and_filters_each_run_as_scipy(gap):
    """Points ``(n, k, 3)`` all seen (one pass straight into the result) or with a gap in one
    (each run apart): every run is scipy's sosfiltfilt of it to the last bit, the input as it
    was."""
    from scipy.signal import sosfiltfilt

    from mocaplab.processing.numerics.signal import _butterworth

    x = np.random.default_rng(3).normal(size=(200, 4, 3)).cumsum(axis=0)
    if gap:
        x[90:95, 2] = np.nan
    before = x.copy()
    got = lowpass(x, 100.0, cutoff_hz=6.0)
    assert np.array_equal(x, before, equal_nan=True)
    correction = (np.sqrt(2.0) - 1.0) ** 0.25
    wn = 2.0 * np.arctan(np.tan(np.pi * 6.0 / 100.0) / correction) / np.pi
    sos, _ = _butterworth(2, float(wn))
    pad = 3 * (2 * len(sos) + 1)
    runs = [(0, 90), (95, 200)] if gap else [(0, 200)]
    for j in range(4):
        for a, b in (runs if j == 2 else [(0, 200)]):
            want = sosfiltfilt(sos, x[a:b, j], axis=0, padtype="odd", padlen=pad)
            np.testing.assert_array_equal(got[a:b, j], want)
    assert np.isnan(got[90:95, 2]).all() == gap


def test_compiled_derivatives_by_runs_are_the_batchs_derivatives():
    from mocaplab.processing.numerics import kernels

    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.008, 0.012, 120))
    y = rng.normal(size=(120, 5)).cumsum(axis=0)
    y[10:13, 1] = np.nan                     # a gap
    y[60:62, 2] = np.nan                     # a gap leaving a run of 3 (no derivative) after it
    y[65:, 2] = np.nan
    y[:, 4] = np.nan                         # never seen
    slope, second = np.empty_like(y), np.empty_like(y)
    kernels.derivatives_by_runs(t, y, slope, second)
    d1, d2 = derivatives(y, t)
    np.testing.assert_array_equal(np.isnan(slope), np.isnan(d1))
    np.testing.assert_allclose(slope, d1, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(second, d2, rtol=1e-12, atol=1e-9)
    assert np.isnan(slope[62:65, 2]).all() and np.isfinite(slope[13:, 1]).all()


@pytest.mark.parametrize("n", [2, 3, 4, 101, 1000])
def test_the_sample_interval_is_numpys_median_step(n):
    """The compiled median step against numpy's on uneven times of odd and even counts, with
    a dropped frame and a repeated stamp; NaN where a stamp is NaN, as numpy's."""
    from mocaplab.processing.numerics.signal import sample_interval_s

    rng = np.random.default_rng(n)
    t = np.cumsum(rng.uniform(0.008, 0.012, n))
    if n > 4:
        t[n // 2:] += 0.01                   # a dropped frame
        t[3] = t[2]                          # a repeated stamp
    assert sample_interval_s(t) == float(np.median(np.diff(t)))
    t[1] = np.nan
    assert np.isnan(sample_interval_s(t))
