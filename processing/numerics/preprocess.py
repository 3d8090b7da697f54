"""Marker preprocessing (docs/kinematics.md section 2): missing samples, error points, spare-marker
rigid fit, not-a-knot spline fill of short interior gaps, optional zero-lag low-pass filter.

Markers are ``(n_frames, n_markers, 3)`` in mm with NaN for missing. Nothing is extrapolated and every
change is recorded in a per-sample method code, so a user can see what was invented.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernels
from .kernels import SENTINEL_ABS
from .signal import lowpass, sample_interval_s

__all__ = ["SENTINEL_ABS", "BodyIndex", "Preprocessed", "clean", "missing_mask", "median",
           "find_error_points", "reference_geometries", "reference_geometry", "fill_gaps",
           "preprocess", "fill_runs"]

SPLINE_REACH = 100  # valid samples either side of a gap that its spline fill goes through

# Per-sample method codes.
MEASURED = 0
RIGID_FIT = 1
SPLINE = 2
LEFT_MISSING = 3
METHOD_NAMES = {RIGID_FIT: "rigid_fit", SPLINE: "spline", LEFT_MISSING: "left_missing"}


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
        MEASURED, RIGID_FIT, SPLINE or LEFT_MISSING per sample.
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


def _trial_array(markers: np.ndarray) -> np.ndarray:
    """``markers`` as the C-contiguous float64 ``(n, k, 3)`` the compiled loops take (no copy
    when it already is one)."""
    m = np.ascontiguousarray(markers, dtype=np.float64)
    if m.ndim != 3 or m.shape[2] != 3:
        raise ValueError(f"markers must be (n_frames, n_markers, 3), not {m.shape}")
    return m


def _clean(markers: np.ndarray, first: np.ndarray, second: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`clean`, with each marker's count of missing samples and the squared distances of
    the marker pairs ``first[p]``, ``second[p]`` ``(n_pairs, n)``, from the same pass."""
    m = _trial_array(markers)
    out = np.empty(m.shape)
    missing = np.empty(m.shape[:2], dtype=bool)
    absent = np.empty(m.shape[1], dtype=np.intp)
    sq_dist = np.empty((len(first), len(m)))
    kernels.clean_copy(m, out, missing, absent, first, second, sq_dist)
    return out, missing, absent, sq_dist


def clean(markers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A copy of ``markers`` ``(n, k, 3)`` with every missing sample NaN, and the missing mask
    ``(n, k)``: a sample is missing when any coordinate is non-finite or beyond NDI's sentinel
    magnitude. One pass; the input is not modified."""
    none = np.empty(0, dtype=np.intp)
    out, missing, *_ = _clean(markers, none, none)
    return out, missing


def missing_mask(markers: np.ndarray) -> np.ndarray:
    """Missing samples ``(n, k)`` of ``markers`` ``(n, k, 3)`` (see :func:`clean`)."""
    return clean(markers)[1]


def _middle(values: np.ndarray, *, count: int | None = None, overwrite: bool = False
            ) -> tuple[float, float]:
    """The two middle order statistics (equal for an odd count) of finite ``values`` ``(n,)``,
    or of its ``count`` numbers when the rest are NaN (a partition puts NaN last), from one
    partition; with ``overwrite``, of ``values`` itself (its order is lost)."""
    n = len(values) if count is None else count
    hi = n // 2
    if overwrite:
        values.partition(hi)
        part = values
    else:
        part = np.partition(values, hi)
    top = float(part[hi])
    return (top if n % 2 else float(part[:hi].max())), top


def median(values: np.ndarray, *, overwrite: bool = False) -> float:
    """The median of finite ``values`` ``(n,)``, exactly as :func:`numpy.median` gives it (the
    mean of the two middle values for an even count), from one partition (of ``values`` itself
    with ``overwrite``)."""
    if len(values) == 0:
        return float("nan")
    lo, hi = _middle(values, overwrite=overwrite)
    return (lo + hi) / 2  # what numpy's mean of the two gives, bit for bit


def _pairs(m: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(m) for j in range(i + 1, m)]


def _rigidity_pairs(bodies: list[BodyIndex]) -> tuple[np.ndarray, np.ndarray, list[slice | None]]:
    """The marker pairs whose distances test each body's rigidity (bodies of three markers or
    more), as two index arrays, and each body's span in them."""
    first: list[int] = []
    second: list[int] = []
    spans: list[slice | None] = []
    for body in bodies:
        if len(body.markers) < 3:
            spans.append(None)
            continue
        start = len(first)
        for i, j in _pairs(len(body.markers)):
            first.append(body.markers[i])
            second.append(body.markers[j])
        spans.append(slice(start, len(first)))
    return np.array(first, dtype=np.intp), np.array(second, dtype=np.intp), spans


def find_error_points(markers: np.ndarray, sq_dist: np.ndarray, body: BodyIndex, *,
                      tol_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples of ``body``'s markers that break its rigidity, as (frame, marker) index arrays.

    ``markers`` ``(n, k, 3)`` hold NaN where missing and ``sq_dist`` ``(n_pairs, n)`` the squared
    distances of the body's marker pairs in :func:`_pairs` order (as :func:`preprocess` computes
    them while cleaning), NaN where a marker is missing. A pair whose distance differs from its
    median over the trial by more than ``tol_mm`` is inconsistent; per frame, the marker with the
    largest total excess is removed until the rest agree. Two markers that disagree with nothing
    else to tell them apart are both removed. Only the frames with an inconsistent pair are
    iterated over.
    """
    idx = np.asarray(body.markers, dtype=np.intp)
    m = len(idx)
    pairs = _pairs(m)
    pi = np.array([i for i, _ in pairs], dtype=np.intp)
    pj = np.array([j for _, j in pairs], dtype=np.intp)
    ref = np.full(len(pairs), np.nan)
    for p in range(len(pairs)):
        count = len(sq_dist[p]) - int(np.count_nonzero(np.isnan(sq_dist[p])))
        if count:
            # sqrt keeps the order, so the middle distances are the roots of the middle squares
            lo, hi = _middle(sq_dist[p], count=count)
            ref[p] = (math.sqrt(lo) + math.sqrt(hi)) / 2
    flagged = np.empty(sq_dist.shape[1], dtype=bool)
    if kernels.inconsistent_frames(sq_dist, ref, float(tol_mm), flagged) == 0:
        return np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp)
    rows = np.flatnonzero(flagged)
    with np.errstate(invalid="ignore"):
        excess = (np.abs(np.sqrt(sq_dist[:, rows]) - ref[:, None]) - tol_mm).T
        over = excess > 0
    ok = ~np.isnan(markers[rows][:, idx, 0])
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
    r, c = np.nonzero(removed)
    return rows[r], idx[c]


def reference_geometries(markers: np.ndarray, bodies: list[BodyIndex], wanted: list[np.ndarray],
                         known_local: dict[int, np.ndarray] | None = None) -> list[np.ndarray]:
    """Body-frame positions ``(len(markers) + len(virtual), 3)`` of each body's markers, in one
    pass over the trial.

    ``markers`` ``(n, k, 3)`` hold NaN where missing; ``wanted[b]`` ``(len(idx),)`` bool says
    which of body ``b``'s markers to place (the others are NaN). A marker's position is the
    median, per axis, over the frames where it and the frame markers are present (and not
    collinear); NaN for a marker never seen together with the frame markers. The frame's own
    markers lie where the frame puts them: the origin at 0, the x marker on the x axis, the
    plane marker in the x-y plane, so those coordinates are 0 rather than the median of their
    rounding errors. ``known_local`` gives body-frame positions (digitised landmarks) by marker
    index, used where the trial never reports that marker.
    """
    markers = _trial_array(markers)
    idx = [list(b.markers) + list(b.virtual) for b in bodies]
    geoms = [np.full((len(ids), 3), np.nan) for ids in idx]
    # (body, place in its markers, marker, coordinates to find): a frame marker's others are 0
    # by the frame's construction, and the origin is 0 wherever the frame is defined, which is
    # wherever the x marker has an offset
    targets = []
    for b, (body, ids, want) in enumerate(zip(bodies, idx, wanted)):
        for k, j in enumerate(ids):
            free = 0 if j == body.frame[0] else 1 if j == body.frame[1] else \
                2 if j == body.frame[2] else 3
            if want[k] and free:
                targets.append((b, k, j, free))
    axes_of = np.array([free for *_, free in targets], dtype=np.intp)
    local = np.empty((int(axes_of.sum()), len(markers)))
    counts = np.empty(len(targets), dtype=np.intp)
    kernels.local_offsets(markers, np.array([b.frame for b in bodies], dtype=np.intp).reshape(-1, 3),
                          np.array([j for _, _, j, _ in targets], dtype=np.intp),
                          np.array([b for b, *_ in targets], dtype=np.intp), axes_of, local, counts)
    row = 0
    for (b, k, j, free), used in zip(targets, counts):
        if used:
            geoms[b][k] = [median(local[row + a, :used], overwrite=True) if a < free else 0.0
                           for a in range(3)]
            if j == bodies[b].frame[1] and bodies[b].frame[0] in idx[b]:
                geoms[b][idx[b].index(bodies[b].frame[0])] = 0.0
        row += free
    for geom, ids in zip(geoms, idx):
        for j, pos in (known_local or {}).items():
            if j in ids and np.isnan(geom[ids.index(j)]).any():
                geom[ids.index(j)] = pos
    return geoms


def reference_geometry(markers: np.ndarray, body: BodyIndex,
                       known_local: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """Body-frame positions of all of ``body``'s markers (see :func:`reference_geometries`)."""
    every = np.ones(len(body.markers) + len(body.virtual), dtype=bool)
    return reference_geometries(markers, [body], [every], known_local)[0]


def _rigid_fill(markers: np.ndarray, present: np.ndarray, method: np.ndarray, body: BodyIndex,
                geom: np.ndarray, *, tol_mm: float, rms_out: np.ndarray, body_col: int,
                frames: np.ndarray) -> np.ndarray:
    """Rebuild a body's missing markers by rigid fit wherever three physical markers remain,
    among ``frames`` (:func:`kernels.rigid_fill`); returns the frames still missing some."""
    idx = np.asarray(list(body.markers) + list(body.virtual), dtype=np.intp)
    return kernels.rigid_fill(kernels.Filling(markers, present, method),
                              kernels.BodyShape(idx, len(body.markers),
                                                np.ascontiguousarray(geom, dtype=np.float64)),
                              float(tol_mm), rms_out, body_col, RIGID_FIT, frames)


def pose_from_three(markers: np.ndarray, bodies: list[BodyIndex],
                    geoms: list[np.ndarray | None], *, tol_mm: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Each body's missing physical markers rebuilt by rigid fit of its known geometry onto the
    three or more of its markers that are present, in every frame: how a tracker poses a tool
    from any three of its markers, and the batch's own rigid fill (:func:`preprocess`), with
    the geometry known beforehand (``geoms[b]``, body-frame positions of body ``b``'s markers
    then its virtual markers, as :func:`reference_geometries` gives them, NaN where unknown;
    None: not known yet, left as it is).

    ``markers`` ``(n, k, 3)`` (NaN where missing) is not modified. Returns the filled markers
    and ``reduced`` ``(n, len(bodies))``: where a body was posed from fewer markers than it has.
    """
    out = np.array(markers, dtype=np.float64, copy=True)
    present = np.asarray(np.isfinite(out).all(axis=2))
    reduced = np.zeros((len(out), len(bodies)), dtype=bool)
    method = _method_codes(present)
    rms = np.full((len(out), len(bodies)), np.nan)
    for col, (body, geom) in enumerate(zip(bodies, geoms)):
        lacking = ~present[:, list(body.markers)].all(axis=1)
        if geom is None or not lacking.any():
            continue
        frames = np.flatnonzero(lacking)
        left = _rigid_fill(out, present, method, body, geom, tol_mm=tol_mm, rms_out=rms,
                           body_col=col, frames=frames)
        reduced[frames, col] = True
        reduced[left, col] = False
    return out, reduced


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) of the runs of True in a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _spline_fill(markers: np.ndarray, present: np.ndarray, method: np.ndarray, time_s: np.ndarray,
                 *, max_gap_samples: int, markers_with_gaps: np.ndarray | None = None) -> None:
    """Not-a-knot spline through all valid samples, at interior gaps no longer than the limit,
    of every marker or of ``markers_with_gaps`` (the others have no gap to fill).

    A gap is filled from the spline through the :data:`SPLINE_REACH` valid samples either side
    of it (to the trial's ends where they are nearer), gaps whose samples overlap by one spline:
    a cubic spline's dependence on a sample decays by at least half per knot, so farther samples
    change the fill by less than 1e-30 of the data's scale, and a long trial costs no more per
    gap than a short one.
    """
    from scipy.interpolate import CubicSpline  # here: the live monitor never fills a gap

    if markers_with_gaps is None:
        markers_with_gaps = np.flatnonzero(~present.all(axis=0))
    gaps = kernels.fillable_gaps(present, np.asarray(markers_with_gaps, dtype=np.intp),
                                 max_gap_samples, SPLINE_REACH)
    g = 0
    while g < len(gaps):
        j, _, _, lo, hi = gaps[g]
        last = g
        while last + 1 < len(gaps) and gaps[last + 1, 0] == j and gaps[last + 1, 3] < hi:
            last += 1
            hi = max(hi, gaps[last, 4])
        knots = lo + np.flatnonzero(present[lo:hi, j])
        if len(knots) >= 4:
            fill = np.concatenate([np.arange(a, b) for a, b in gaps[g:last + 1, 1:3]])
            spline = CubicSpline(time_s[knots], markers[knots, j], axis=0, bc_type="not-a-knot")
            markers[fill, j] = spline(time_s[fill])
            present[fill, j] = True
            method[fill, j] = SPLINE
        g = last + 1


def fill_gaps(markers: np.ndarray, time_s: np.ndarray, *, max_gap_s: float) -> np.ndarray:
    """A copy of ``markers`` ``(n, k, 3)`` with missing samples NaN (sentinels too) and interior
    gaps up to ``max_gap_s`` filled by the same not-a-knot spline as :func:`preprocess` (points
    of no rigid body, such as the heel and toe markers gait events are found from)."""
    time_s = np.asarray(time_s, dtype=float)
    out, missing = clean(markers)
    if len(time_s) < 2 or not missing.any():        # nothing to fill
        return out
    present = ~missing
    method = _method_codes(present)
    gap = int(np.floor(max_gap_s / sample_interval_s(time_s) + 1e-9))
    if gap > 0:
        _spline_fill(out, present, method, time_s, max_gap_samples=gap)
    return out


def _method_codes(present: np.ndarray) -> np.ndarray:
    """MEASURED where ``present``, LEFT_MISSING elsewhere, as int8 (MEASURED is 0)."""
    return np.multiply(~present, np.int8(LEFT_MISSING), dtype=np.int8)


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
    first, second, spans = _rigidity_pairs(bodies if error_points else [])
    out, missing, absent, sq_dist = _clean(markers, first, second)
    found = [find_error_points(out, sq_dist[span], body, tol_mm=rigidity_tol_mm)
             for body, span in zip(bodies, spans) if span is not None]
    del sq_dist
    present = ~missing
    err = np.zeros_like(missing)
    for frames, cols in found:  # applied once every body is tested, as each was on the same data
        err[frames, cols] = True
        out[frames, cols] = np.nan
        present[frames, cols] = False
        np.add.at(absent, cols, 1)
    method = _method_codes(present)
    rms = np.full((len(time_s), len(bodies)), np.nan)
    # Only a body with a marker absent somewhere has anything to rebuild, and of its virtual
    # markers only the absent ones need a place: the others' geometry would go unused.
    complete = absent == 0
    rebuild = [i for i, b in enumerate(bodies)
               if not complete[list(b.markers) + list(b.virtual)].all()]
    wanted = [np.concatenate([np.ones(len(bodies[i].markers), dtype=bool),
                              ~complete[list(bodies[i].virtual)]]) for i in rebuild]
    geoms: list[np.ndarray | None] = [None] * len(bodies)
    for i, geom in zip(rebuild, reference_geometries(out, [bodies[i] for i in rebuild], wanted,
                                                     known_local)):
        geoms[i] = geom

    # the frames each body still has markers missing in: every frame at first
    unfilled = [np.arange(len(out)) for _ in bodies]

    def rigid_fills() -> None:
        for col, (body, geom) in enumerate(zip(bodies, geoms)):
            if geom is not None:
                unfilled[col] = _rigid_fill(out, present, method, body, geom, tol_mm=rigidity_tol_mm,
                                            rms_out=rms, body_col=col, frames=unfilled[col])

    rigid_fills()
    dt = sample_interval_s(time_s)
    max_gap_samples = int(np.floor(max_gap_s / dt + 1e-9))
    if max_gap_samples > 0:
        gappy = np.flatnonzero(~complete)              # of those, the ones rigid fills left gaps in
        gappy = gappy[~present[:, gappy].all(axis=0)]
        _spline_fill(out, present, method, time_s, max_gap_samples=max_gap_samples,
                     markers_with_gaps=gappy)
        rigid_fills()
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
