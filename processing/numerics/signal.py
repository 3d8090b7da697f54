"""Time-series tools (docs/kinematics.md section 6): zero-lag low-pass, unwrapping and derivatives.

Every function takes time-first arrays, treats NaN as missing and works on each run of finite
samples on its own, so no value is invented across a gap.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from mocaplab.shared.rates import rate_problem

from . import kernels


def _finite_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _columns(x: np.ndarray) -> np.ndarray:
    return x.reshape(x.shape[0], -1)


def _by_mask(x2: np.ndarray):
    """Group the columns of a 2-D array by their pattern of finite samples: (columns, pattern)."""
    finite = np.isfinite(x2)
    if finite.all():
        yield slice(None), finite[:, 0]
        return
    groups: dict[bytes, list[int]] = {}
    for c in range(finite.shape[1]):
        groups.setdefault(np.packbits(finite[:, c]).tobytes(), []).append(c)
    for cols in groups.values():
        yield np.asarray(cols), finite[:, cols[0]]


def sample_interval_s(time_s: np.ndarray) -> float:
    """The sampling interval of a time column (s): the median step, so a dropped frame or a
    repeated time stamp does not change it. 1.0 for fewer than two samples."""
    t = np.asarray(time_s, dtype=float)
    if t.ndim != 1 or t.size < 2:
        return 1.0 if t.size < 2 else float(np.median(np.diff(t)))
    return float(kernels.median_step(np.ascontiguousarray(t)))


def sample_rate_hz(time_s: np.ndarray) -> float:
    """The sample rate of a time column (Hz), from :func:`sample_interval_s`; raises
    ``ValueError`` when the time stamps do not advance."""
    dt = sample_interval_s(time_s)
    if not dt > 0:
        raise ValueError(f"time stamps do not advance (median step {dt} s)")
    problem = rate_problem(1.0 / dt)
    if problem:
        raise ValueError(f"the time stamps give a rate of {problem}")
    return 1.0 / dt


@lru_cache(maxsize=64)
def _butterworth(n_pass: int, wn: float) -> tuple[np.ndarray, np.ndarray]:
    """A low-pass Butterworth's sections and their steady state for a unit step (one design
    per cut-off and rate, kept: a batch filters thousands of columns with the same few)."""
    from scipy.signal import butter, sosfilt_zi  # here: it costs a process 1.3 s to import

    sos = butter(n_pass, wn, btype="low", output="sos")
    return sos, np.ascontiguousarray(sosfilt_zi(sos))


MAX_CUTOFF_FRACTION = 0.4   # a low-pass cut-off at most this fraction of the sampling rate


def cutoff_applies(cutoff_hz: float, rate_hz: float) -> bool:
    """Whether a low-pass at ``cutoff_hz`` is applied to samples at ``rate_hz``: the one rate
    rule (:func:`cutoff_problem` says why not)."""
    return cutoff_hz <= MAX_CUTOFF_FRACTION * rate_hz


def cutoff_problem(cutoff_hz: float, rate_hz: float) -> str | None:
    """Why a low-pass at ``cutoff_hz`` is not applied to samples at ``rate_hz`` (None when it
    is): the one rate rule of every filter mocaplab runs (the markers', the kinetics' markers
    and the force plates'). Above :data:`MAX_CUTOFF_FRACTION` of the rate a zero-lag
    Butterworth's pre-warped cut-off nears Nyquist, where it no longer low-passes."""
    if cutoff_applies(cutoff_hz, rate_hz):
        return None
    return (f"cut-off {cutoff_hz:g} Hz is above {MAX_CUTOFF_FRACTION:.0%} of the {rate_hz:g} Hz "
            f"rate")


def lowpass(x: np.ndarray, rate_hz: float, *, cutoff_hz: float = 6.0, order: int = 4) -> np.ndarray:
    """Zero-lag Butterworth low-pass along axis 0.

    Each run of finite samples is filtered as ``scipy.signal.sosfiltfilt`` filters it (odd
    padding of ``3 (2 sections + 1)`` samples), by one compiled pass over its columns
    (:func:`kernels.sos_filtfilt`); runs too short for the padding are left unfiltered.

    Parameters
    ----------
    x : ndarray, shape (n, ...)
        Samples, time first; NaN where missing.
    rate_hz : float
        The sample rate.
    cutoff_hz : float
        Where the combined (forward and backward) response is -3 dB: the cut-off of each pass
        is corrected for it (Winter).
    order : int
        The order of the combined response, even: each pass is of ``order / 2``.

    Returns
    -------
    ndarray
        The filtered samples, the shape of ``x``.

    Raises
    ------
    ValueError
        For an odd order, or a cut-off not between 0 and the Nyquist frequency.
    """
    if order < 2 or order % 2:
        raise ValueError(f"order must be even and at least 2, got {order}")
    if not 0 < cutoff_hz < rate_hz / 2:
        raise ValueError(f"cutoff {cutoff_hz} Hz must lie between 0 and Nyquist ({rate_hz / 2} Hz)")
    n_pass = order // 2
    # Each pass gives |H|^2 = 1 / (1 + (w / wc)^(2 n)) in the pre-warped domain; two passes multiply.
    correction = (np.sqrt(2.0) - 1.0) ** (1.0 / (2 * n_pass))
    warped = np.tan(np.pi * cutoff_hz / rate_hz) / correction
    wn = 2.0 * np.arctan(warped) / np.pi
    if wn >= 1.0:
        raise ValueError(f"cutoff {cutoff_hz} Hz is too close to Nyquist for a zero-lag filter")
    sos, zi = _butterworth(n_pass, float(wn))
    padlen = 3 * (2 * len(sos) + 1)
    x = np.asarray(x, dtype=float)
    x2 = _columns(x)
    groups = list(_by_mask(x2))
    if len(x) > padlen and len(groups) == 1 and isinstance(groups[0][0], slice):
        out = np.empty(x.shape)             # every sample finite: one pass, straight into out
        kernels.sos_filtfilt(sos, zi, np.ascontiguousarray(x2), padlen, _columns(out))
        return out
    out = x.copy()
    o2 = _columns(out)
    for cols, pattern in groups:
        for a, b in _finite_runs(pattern):
            if b - a > padlen:
                run = np.array(x2[a:b, cols], order="C")      # a copy: x is the caller's
                kernels.sos_filtfilt(sos, zi, run, padlen, run)
                o2[a:b, cols] = run
    return out


def unwrap_deg(x: np.ndarray) -> np.ndarray:
    """Unwrap angles in degrees along axis 0, across NaN gaps (finite samples taken in order)."""
    x = np.asarray(x, dtype=float)
    out = x.copy()
    x2, o2 = _columns(x), _columns(out)
    for j in range(x2.shape[1]):
        ok = np.isfinite(x2[:, j])
        if ok.sum() > 1:
            o2[ok, j] = np.unwrap(x2[ok, j], period=360.0)
    return out


def derivatives(x: np.ndarray, time_s: np.ndarray, *, method: str = "spline"
                ) -> tuple[np.ndarray, np.ndarray]:
    """First and second time derivatives along axis 0.

    Parameters
    ----------
    x : ndarray, shape (n, ...)
        Samples, time first; NaN where missing.
    time_s : ndarray, shape (n,)
        Their times, increasing (possibly uneven).
    method : str
        ``spline``: a not-a-knot cubic spline through each run of finite samples (at least 4),
        differentiated at the sample times (the paper's). ``central``: second-order central
        differences, one-sided second-order at run ends (runs of at least 3).

    Returns
    -------
    velocity, acceleration : ndarray
        The shape of ``x``; NaN on runs too short for the method.

    Raises
    ------
    ValueError
        For samples and times of different lengths, or an unknown method.
    """
    t = np.asarray(time_s, dtype=float)
    x = np.asarray(x, dtype=float)
    if x.shape[0] != t.shape[0]:
        raise ValueError(f"{x.shape[0]} samples but {t.shape[0]} times")
    n = x.shape[0]
    x2 = x.reshape(n, -1)
    if method not in ("spline", "central"):
        raise ValueError(f"unknown derivative method {method!r}")
    if method == "spline" and n >= 4 and np.isfinite(x2).all():  # the common case, in one go
        d1, d2 = spline_derivatives(t, x2)
        return d1.reshape(x.shape), d2.reshape(x.shape)
    v2 = np.full(x2.shape, np.nan, order="F")
    a2 = np.full(x2.shape, np.nan, order="F")
    for cols, pattern in _by_mask(x2):
        for a, b in _finite_runs(pattern):
            seg_t, seg = t[a:b], x2[a:b, cols]
            if method == "spline":
                if b - a < 4:
                    continue
                d1, d2 = spline_derivatives(seg_t, seg)
            else:
                if b - a < 3:
                    continue
                d1 = np.gradient(seg, seg_t, axis=0, edge_order=2)
                d2 = _second_difference(seg, seg_t)
            v2[a:b, cols] = d1
            a2[a:b, cols] = d2
    return v2.reshape(x.shape), a2.reshape(x.shape)


def _second_difference(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Three-point second derivative on uneven samples; the end points take their neighbour's."""
    h1 = (t[1:-1] - t[:-2])[:, None]
    h2 = (t[2:] - t[1:-1])[:, None]
    inner = 2.0 * (h1 * y[2:] - (h1 + h2) * y[1:-1] + h2 * y[:-2]) / (h1 * h2 * (h1 + h2))
    return np.concatenate([inner[:1], inner, inner[-1:]], axis=0)


def spline_derivatives(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and second derivatives, at the knots, of the not-a-knot cubic spline through
    ``(t, y)``: the same curve as ``scipy.interpolate.CubicSpline(t, y, bc_type="not-a-knot")``.

    Evaluating only at the knots, the slopes come straight from the spline's tridiagonal system
    (one elimination for every column, :func:`kernels.spline_derivatives`) and the second
    derivatives from each interval's Hermite cubic, with no piecewise polynomial built or
    evaluated, which makes this many times faster than ``CubicSpline`` for long series.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Strictly increasing, n >= 4.
    y : ndarray, shape (n, c)
        Finite values.
    """
    n = len(t)
    if n < 4:
        raise ValueError(f"a not-a-knot cubic spline needs at least 4 samples, got {n}")
    y = np.ascontiguousarray(y, dtype=np.float64)
    slope = np.empty_like(y)
    second = np.empty_like(y)
    kernels.spline_derivatives(np.ascontiguousarray(t, dtype=np.float64), y, slope, second)
    return slope, second


def resample_between(time_s: np.ndarray, values: np.ndarray, start: float, end: float,
                     points: int) -> np.ndarray:
    """``values`` (time first) at ``points`` instants from ``start`` to ``end``: linear between
    valid samples, NaN where the nearest sample is missing (a gap is never bridged into a
    curve)."""
    t = np.asarray(time_s, dtype=float)
    grid = np.linspace(start, end, points)
    flat = values.reshape(len(t), -1)
    out = np.full((points, flat.shape[1]), np.nan)
    nearest = np.clip(np.searchsorted(t, grid), 0, len(t) - 1)
    for c in range(flat.shape[1]):
        ok = np.isfinite(flat[:, c])
        if ok.sum() >= 2:
            col = np.interp(grid, t[ok], flat[ok, c])
            col[~ok[nearest]] = np.nan
            out[:, c] = col
    return out.reshape((points,) + values.shape[1:])
