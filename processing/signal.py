"""Time-series tools (docs/kinematics.md section 6): zero-lag low-pass, unwrapping and derivatives.

Every function takes time-first arrays, treats NaN as missing and works on each run of finite
samples on its own, so no value is invented across a gap.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import butter, sosfiltfilt


def _finite_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _columns(x: np.ndarray) -> np.ndarray:
    return x.reshape(x.shape[0], -1)


def _by_mask(x2: np.ndarray):
    """Group the columns of a 2-D array by their pattern of finite samples."""
    finite = np.isfinite(x2)
    patterns, inverse = np.unique(finite.T, axis=0, return_inverse=True)
    for p, pattern in enumerate(patterns):
        yield np.flatnonzero(inverse.ravel() == p), pattern


def lowpass(x: np.ndarray, rate_hz: float, *, cutoff_hz: float = 6.0, order: int = 4) -> np.ndarray:
    """Zero-lag Butterworth low-pass along axis 0.

    ``order`` is the order of the combined response: each of the forward and backward passes is of
    ``order / 2``, and the cut-off is corrected (Winter) so that the combined response is -3 dB at
    ``cutoff_hz``. Runs of finite samples too short for the filter's padding are left unfiltered.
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
    sos = butter(n_pass, wn, btype="low", output="sos")
    padlen = 3 * (2 * len(sos) + 1)
    x = np.asarray(x, dtype=float)
    out = x.copy()
    x2, o2 = _columns(x), _columns(out)
    for cols, pattern in _by_mask(x2):
        for a, b in _finite_runs(pattern):
            if b - a > padlen:
                o2[a:b, cols] = sosfiltfilt(sos, x2[a:b, cols], axis=0)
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

    ``spline``: a not-a-knot cubic spline through each run of finite samples (at least 4),
    differentiated at the sample times. ``central``: second-order central differences on the
    (possibly uneven) sample times, one-sided second-order at run ends (runs of at least 3).
    Shorter runs give NaN.
    """
    t = np.asarray(time_s, dtype=float)
    x = np.asarray(x, dtype=float)
    if x.shape[0] != t.shape[0]:
        raise ValueError(f"{x.shape[0]} samples but {t.shape[0]} times")
    v = np.full_like(x, np.nan)
    acc = np.full_like(x, np.nan)
    x2, v2, a2 = _columns(x), _columns(v), _columns(acc)
    if method not in ("spline", "central"):
        raise ValueError(f"unknown derivative method {method!r}")
    for cols, pattern in _by_mask(x2):
        for a, b in _finite_runs(pattern):
            seg_t, seg = t[a:b], x2[a:b][:, cols]
            if method == "spline":
                if b - a < 4:
                    continue
                spline = CubicSpline(seg_t, seg, axis=0, bc_type="not-a-knot")
                v2[a:b, cols] = spline(seg_t, 1)
                a2[a:b, cols] = spline(seg_t, 2)
            else:
                if b - a < 3:
                    continue
                d1 = np.gradient(seg, seg_t, axis=0, edge_order=2)
                v2[a:b, cols] = d1
                a2[a:b, cols] = _second_difference(seg, seg_t)
    return v, acc


def _second_difference(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Three-point second derivative on uneven samples; the end points take their neighbour's."""
    h1 = (t[1:-1] - t[:-2])[:, None]
    h2 = (t[2:] - t[1:-1])[:, None]
    inner = 2.0 * (h1 * y[2:] - (h1 + h2) * y[1:-1] + h2 * y[:-2]) / (h1 * h2 * (h1 + h2))
    return np.concatenate([inner[:1], inner, inner[-1:]], axis=0)
