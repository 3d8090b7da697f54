"""Marker preprocessing (docs/kinematics.md section 2): missing samples, error points, spare-marker
rigid fit, not-a-knot spline fill of short interior gaps, optional zero-lag low-pass filter.

Markers are ``(n_frames, n_markers, 3)`` in mm with NaN for missing. Nothing is extrapolated and every
change is recorded in a per-sample method code, so a user can see what was invented.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from .rigid import rigid_fit, technical_axes, to_lab
from .signal import lowpass, sample_interval_s

SENTINEL_ABS = 1e10

# Per-sample method codes.
MEASURED = 0
RIGID_FIT = 1
SPLINE = 2
MISSING = 3
METHOD_NAMES = {RIGID_FIT: "rigid_fit", SPLINE: "spline", MISSING: "left_missing"}


@dataclass(frozen=True)
class BodyIndex:
    """Where a rigid body's markers sit in the marker array.

    ``markers`` are the physical markers, ``frame`` the three of them (origin, x, plane) as indices
    into the marker array, ``virtual`` the virtual markers the body carries.
    """

    name: str
    markers: tuple[int, ...]
    frame: tuple[int, int, int]
    virtual: tuple[int, ...] = ()


@dataclass(frozen=True)
class Preprocessed:
    """Result of :func:`preprocess`.

    Attributes
    ----------
    markers : ndarray (n, k, 3)
        Filled marker positions, NaN where still missing.
    method : ndarray (n, k) int8
        MEASURED, RIGID_FIT, SPLINE or MISSING per sample.
    originally_missing : ndarray (n, k) bool
        Missing in the input (blank, non-finite or sentinel).
    error_point : ndarray (n, k) bool
        Present in the input but removed as an error point.
    fit_rms_mm : ndarray (n, n_bodies)
        RMS residual of the rigid fit where one was made, NaN elsewhere.
    """

    markers: np.ndarray
    method: np.ndarray
    originally_missing: np.ndarray
    error_point: np.ndarray
    fit_rms_mm: np.ndarray


def missing_mask(markers: np.ndarray, *, block: int = 8192) -> np.ndarray:
    """Missing samples ``(n, k)``: any coordinate non-finite or beyond NDI's sentinel magnitude
    (a NaN compares false, so one test per coordinate covers both). Block by block, so every
    temporary stays small (a fresh array the size of a long trial costs more in page faults
    than the test itself)."""
    out = np.empty(markers.shape[:2], dtype=bool)
    with np.errstate(invalid="ignore"):
        for s in range(0, len(markers), block):
            m = markers[s:s + block]
            inside = np.abs(m[..., 0]) < SENTINEL_ABS
            inside &= np.abs(m[..., 1]) < SENTINEL_ABS
            inside &= np.abs(m[..., 2]) < SENTINEL_ABS
            np.logical_not(inside, out=out[s:s + block])
    return out


def median(values: np.ndarray) -> float:
    """The median of finite ``values`` ``(n,)``, exactly as :func:`numpy.median` gives it (the
    mean of the two middle values for an even count), found without sorting them all: bounds
    taken from a sample are checked by counting, and only the values between them are
    partitioned (the whole array only when the bounds miss)."""
    n = len(values)
    if n < 4096:
        return float(np.median(values))
    lo_rank, hi_rank = (n - 1) // 2, n // 2           # the middle order statistics, 0-based
    sample = np.sort(values[:: max(1, n // 1024)])
    m = len(sample)
    lo = sample[max(0, int(m * 0.45) - 1)]
    hi = sample[min(m - 1, int(m * 0.55) + 1)]
    below = np.count_nonzero(values < lo)
    inside = values[(values >= lo) & (values <= hi)]
    if below <= lo_rank and hi_rank < below + len(inside):
        k = (lo_rank - below, hi_rank - below)
        part = np.partition(inside, k)
        pick = part[list(k)]
    else:
        part = np.partition(values, (lo_rank, hi_rank))
        pick = part[[lo_rank, hi_rank]]
    return float(np.mean(pick))


def _median_where(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Median over axis 0 of ``values`` ``(n,)`` or ``(n, c)`` at the rows where ``valid``
    ``(n,)``; NaN when there is none."""
    if not valid.any():
        return np.full(values.shape[1:], np.nan)
    kept = values[valid]
    if kept.ndim == 1:
        return np.asarray(median(kept))
    return np.array([median(np.ascontiguousarray(kept[:, j])) for j in range(kept.shape[1])])


def find_error_points(markers: np.ndarray, present: np.ndarray, body: BodyIndex, *, tol_mm: float
                      ) -> np.ndarray:
    """Samples of ``body``'s markers that break its rigidity, shape (n, k) bool.

    A pair of markers whose distance differs from its median over the trial by more than ``tol_mm``
    is inconsistent; per frame, the marker with the largest total excess is removed until the rest
    agree. Two markers that disagree with nothing else to tell them apart are both removed.
    Only the frames with an inconsistent pair are iterated over.
    """
    idx = np.asarray(body.markers)
    m = len(idx)
    ok = present[:, idx]
    pairs = [(i, j) for i in range(m) for j in range(i + 1, m)]
    excess = np.empty((len(ok), len(pairs)))
    for p, (i, j) in enumerate(pairs):
        d = markers[:, idx[i]] - markers[:, idx[j]]
        dist = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
        ref = _median_where(dist, ok[:, i] & ok[:, j])
        excess[:, p] = np.abs(dist - ref) - tol_mm
    with np.errstate(invalid="ignore"):
        over = excess > 0
    pi = np.array([i for i, _ in pairs], dtype=np.intp)
    pj = np.array([j for _, j in pairs], dtype=np.intp)
    rows = np.flatnonzero((over & ok[:, pi] & ok[:, pj]).any(axis=1))
    out = np.zeros(present.shape, dtype=bool)
    if rows.size == 0:
        return out
    ok = ok[rows].copy()
    excess, over = excess[rows], over[rows]
    removed = np.zeros_like(ok)
    for _ in range(m):
        bad = over & ok[:, pi] & ok[:, pj]
        part = np.where(bad, excess, 0.0)
        score = np.zeros(ok.shape)
        for i in range(m):                 # each marker's excess summed over its partners in order
            for p, (a, b) in enumerate(pairs):
                if i in (a, b):
                    score[:, i] += part[:, p]
        frames = np.flatnonzero(score.max(axis=1) > 0)
        if frames.size == 0:
            break
        worst = np.argmax(score[frames], axis=1)
        pair_only = ok[frames].sum(axis=1) == 2
        ok[frames, worst] = False
        removed[frames, worst] = True
        # With two markers left in disagreement neither can be trusted.
        two = frames[pair_only]
        removed[two] |= ok[two]
        ok[two] = False
    out[rows[:, None], idx[None, :]] = removed
    return out


def reference_geometry(markers: np.ndarray, present: np.ndarray, body: BodyIndex,
                       known_local: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """Body-frame positions ``(len(markers) + len(virtual), 3)`` of a body's markers.

    The median over frames where the frame markers are present, taken per marker over the frames
    where that marker is present; NaN for a marker never seen together with the frame markers.
    ``known_local`` gives body-frame positions (digitised landmarks) by marker index, used where the
    trial never reports that marker.
    """
    idx = list(body.markers) + list(body.virtual)
    a, b, c = body.frame
    frame_ok = present[:, a] & present[:, b] & present[:, c]
    geom = np.full((len(idx), 3), np.nan)
    if frame_ok.any():
        # coordinate-first views of the frame's markers (no copy of the trial), axes over all
        # frames: NaN where a frame marker is missing, and such frames are left out below
        origin = np.moveaxis(markers[:, a], -1, 0)
        axes = technical_axes(origin, np.moveaxis(markers[:, b], -1, 0),
                              np.moveaxis(markers[:, c], -1, 0))
        for k, j in enumerate(idx):
            use = frame_ok & present[:, j]
            if not use.any():
                continue
            d = np.moveaxis(markers[:, j], -1, 0) - origin
            # R^T d: the offset along each technical axis
            local = [ax[0] * d[0] + ax[1] * d[1] + ax[2] * d[2] for ax in axes]
            use &= ~np.isnan(local[0])
            if use.any():
                geom[k] = [median(v[use]) for v in local]
    for k, pos in (known_local or {}).items():
        if k not in idx:
            continue
        j = idx.index(k)
        if np.isnan(geom[j]).any():
            geom[j] = pos
    return geom


def _rigid_fill(markers: np.ndarray, present: np.ndarray, method: np.ndarray, body: BodyIndex,
                geom: np.ndarray, *, tol_mm: float, rms_out: np.ndarray, body_col: int) -> None:
    """Rebuild a body's missing markers by rigid fit wherever three physical markers remain."""
    idx = np.asarray(list(body.markers) + list(body.virtual))
    n_phys = len(body.markers)
    usable = ~np.isnan(geom[:, 0])
    phys_ok = present[:, idx[:n_phys]] & usable[:n_phys]
    need = (~present[:, idx]) & usable
    frames = np.flatnonzero((phys_ok.sum(axis=1) >= 3) & need.any(axis=1))
    if frames.size == 0:
        return
    patterns, inverse = np.unique(phys_ok[frames], axis=0, return_inverse=True)
    for p, pattern in enumerate(patterns):
        fr = frames[inverse.ravel() == p]
        cols = np.flatnonzero(pattern)
        rot, trans, rms = rigid_fit(geom[cols], markers[fr][:, idx[cols]])
        # A residual beyond the rigidity tolerance means one marker is off: drop the worst, refit.
        bad = rms > tol_mm
        if bad.any() and len(cols) > 3:
            fb = fr[bad]
            fitted = to_lab(rot[bad], trans[bad], geom[cols])
            err = np.linalg.norm(fitted - markers[fb][:, idx[cols]], axis=-1)
            worst = np.argmax(err, axis=1)
            for w in np.unique(worst):
                sel = worst == w
                keep = np.delete(cols, w)
                r2, t2, rms2 = rigid_fit(geom[keep], markers[fb[sel]][:, idx[keep]])
                rot[np.flatnonzero(bad)[sel]] = r2
                trans[np.flatnonzero(bad)[sel]] = t2
                rms[np.flatnonzero(bad)[sel]] = rms2
        rms_out[fr, body_col] = rms
        rebuilt = to_lab(rot, trans, geom)
        miss = need[fr]
        for j in np.flatnonzero(miss.any(axis=0)):
            rows = fr[miss[:, j]]
            markers[rows, idx[j]] = rebuilt[miss[:, j], j]
            present[rows, idx[j]] = True
            method[rows, idx[j]] = RIGID_FIT


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) of the runs of True in a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _spline_fill(markers: np.ndarray, present: np.ndarray, method: np.ndarray, time_s: np.ndarray,
                 *, max_gap_samples: int) -> None:
    """Not-a-knot spline through all valid samples, at interior gaps no longer than the limit."""
    n = len(time_s)
    for j in range(markers.shape[1]):
        ok = present[:, j]
        n_ok = int(ok.sum())
        if n_ok < 4 or n_ok == n:
            continue
        starts, ends = _runs(~ok)
        interior = (starts > 0) & (ends < n) & ((ends - starts) <= max_gap_samples)
        if not interior.any():
            continue
        fill = np.concatenate([np.arange(s, e) for s, e in zip(starts[interior], ends[interior])])
        spline = CubicSpline(time_s[ok], markers[ok, j], axis=0, bc_type="not-a-knot")
        markers[fill, j] = spline(time_s[fill])
        present[fill, j] = True
        method[fill, j] = SPLINE


def fill_gaps(markers: np.ndarray, time_s: np.ndarray, *, max_gap_s: float) -> np.ndarray:
    """A copy of ``markers`` ``(n, k, 3)`` with missing samples NaN (sentinels too) and interior
    gaps up to ``max_gap_s`` filled by the same not-a-knot spline as :func:`preprocess` (points
    of no rigid body, such as the heel and toe markers gait events are found from)."""
    time_s = np.asarray(time_s, dtype=float)
    out = np.array(markers, dtype=float, copy=True)
    missing = missing_mask(out)
    out[missing] = np.nan
    if len(time_s) < 2:
        return out
    present = ~missing
    method = np.where(present, MEASURED, MISSING).astype(np.int8)
    gap = int(np.floor(max_gap_s / sample_interval_s(time_s) + 1e-9))
    if gap > 0:
        _spline_fill(out, present, method, time_s, max_gap_samples=gap)
    return out


def preprocess(markers: np.ndarray, time_s: np.ndarray, bodies: list[BodyIndex], *,
               max_gap_s: float = 0.2, rigidity_tol_mm: float = 5.0, error_points: bool = True,
               known_local: dict[int, np.ndarray] | None = None,
               filter_cutoff_hz: float | None = None, filter_order: int = 4) -> Preprocessed:
    """Clean and fill one trial's markers.

    Parameters
    ----------
    markers : ndarray, shape (n, k, 3)
        Marker positions in mm; NaN, non-finite or sentinel values are missing. Not modified.
    time_s : ndarray, shape (n,)
        Strictly increasing sample times.
    bodies : list of BodyIndex
        The rigid bodies and the virtual markers each carries.
    max_gap_s : float
        Longest interior gap (missing samples times the median sample interval) filled by spline.
    rigidity_tol_mm : float
        Error-point and rigid-fit residual tolerance.
    error_points : bool
        Whether to detect and remove error points.
    known_local : dict, optional
        Body-frame positions of virtual markers (digitised landmarks) by marker index.
    filter_cutoff_hz : float, optional
        If given, a zero-lag Butterworth low-pass of ``filter_order`` is applied after filling.
    """
    time_s = np.asarray(time_s, dtype=float)
    out = np.array(markers, dtype=float, copy=True)
    missing = missing_mask(out)
    out[missing] = np.nan
    present = ~missing
    err = np.zeros_like(missing)
    if error_points:
        for body in bodies:
            if len(body.markers) >= 3:
                err |= find_error_points(out, present, body, tol_mm=rigidity_tol_mm)
        out[err] = np.nan
        present &= ~err
    method = np.where(present, MEASURED, MISSING).astype(np.int8)
    rms = np.full((len(time_s), len(bodies)), np.nan)
    geoms = [reference_geometry(out, present, b, known_local) for b in bodies]
    for col, (body, geom) in enumerate(zip(bodies, geoms)):
        _rigid_fill(out, present, method, body, geom, tol_mm=rigidity_tol_mm, rms_out=rms,
                    body_col=col)
    dt = sample_interval_s(time_s)
    max_gap_samples = int(np.floor(max_gap_s / dt + 1e-9))
    if max_gap_samples > 0:
        _spline_fill(out, present, method, time_s, max_gap_samples=max_gap_samples)
        for col, (body, geom) in enumerate(zip(bodies, geoms)):
            _rigid_fill(out, present, method, body, geom, tol_mm=rigidity_tol_mm, rms_out=rms,
                        body_col=col)
    if filter_cutoff_hz is not None:
        out = lowpass(out, 1.0 / dt, cutoff_hz=filter_cutoff_hz, order=filter_order)
    return Preprocessed(markers=out, method=method, originally_missing=missing, error_point=err,
                        fit_rms_mm=rms)


def fill_runs(method: np.ndarray, error_point: np.ndarray, frames: np.ndarray
              ) -> list[tuple[int, str, int, int]]:
    """Runs of invented or removed samples: ``(marker index, method, first frame, last frame)``."""
    runs: list[tuple[int, str, int, int]] = []
    for j in range(method.shape[1]):
        for code, name in (("error", "error_point"),) + tuple(METHOD_NAMES.items()):
            mask = error_point[:, j] if code == "error" else method[:, j] == code
            if not mask.any():
                continue
            s, e = _runs(mask)
            runs.extend((j, name, int(frames[a]), int(frames[b - 1])) for a, b in zip(s, e))
    return runs
