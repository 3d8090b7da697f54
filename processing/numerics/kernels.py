"""Compiled per-frame loops: marker preprocessing, rigid fits, joint angles, spline derivatives,
the zero-lag filter and the legs' inverse dynamics.

Each function makes one pass over a trial's frames, reading each frame's markers where they lie in
the time-first ``(n, k, 3)`` array and writing what it finds into long rows. Written as numpy
expressions, every arithmetic step would be a pass over the whole trial in memory; compiled, a
frame is read once while it is in cache (docs/batch.md, "Speed", gives the figures). They are plain
functions of arrays, compiled by numba on first use and cached beside this file (one process
compiles a kernel while others starting with it wait, then load it: mocaplab.shared.compiling),
without fast-math: every operation rounds as numpy's would, but for a frame's unit axes, scaled by
one reciprocal instead of three divisions (within an ulp). The inverse dynamics' loops divide as numpy
does (``error_model="numpy"``): a segment of no length gives NaN, not an exception.

Arrays must be C-contiguous float64 (``markers``) and the index arrays ``intp``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mocaplab.shared.compiling import kernel

# The loops over frames are vectorised by LLVM as far as its overlap checks allow; the commands
# that run them raise that limit first, by an explicit call (:mod:`.compiler`).

MIN_LENGTH_MM = 1e-6  # shorter than this, a direction (or the plane of three markers) is undefined
SENTINEL_ABS = 1e10  # beyond this a coordinate is missing (NDI reports about -3.7e28)
# Jacobi sweeps of a 3x3 SVD: convergence is quadratic, so a handful reach full precision; the
# cap stops rotations that only stir the rounding noise of a zero singular value (3 markers).
JACOBI_SWEEPS = 10
BIGGEST = 1.7976931348623157e308   # the largest finite float64 (numpy.nan_to_num's infinity)


# --- the kernels' arguments, grouped as what they are (numba compiles a NamedTuple's fields as a
# struct's: reading one costs what reading a plain argument does) -----------------------------

class AnglePlan(NamedTuple):
    """A layout's joints for :func:`joint_angles`: body ``b``'s technical frame is markers
    ``frames[b]`` (origin, x, plane); joint ``j`` is body ``moving[j]`` relative to body
    ``reference[j]``, through the five entries ``A[entries[e]]`` of ``A = R_r^T R_b`` its
    convention needs: the paper's closed forms (``paper``) or a Cardan sequence of the given
    ``parity``; each component times ``signs[j]``."""

    frames: np.ndarray
    reference: np.ndarray
    moving: np.ndarray
    entries: np.ndarray
    paper: bool
    parity: float
    signs: np.ndarray


class Filling(NamedTuple):
    """The arrays a fill writes: marker positions ``(n, k, 3)``, whether each sample is present
    ``(n, k)`` and how it was had (its method code, ``(n, k)`` int8)."""

    markers: np.ndarray
    present: np.ndarray
    method: np.ndarray


class BodyShape(NamedTuple):
    """A rigid body's geometry for a fill: ``geom`` ``(len(idx), 3)`` the body-frame positions
    of markers ``idx`` (NaN where unknown), the first ``n_phys`` of them physical markers, the
    rest virtual."""

    idx: np.ndarray
    n_phys: int
    geom: np.ndarray


class Samples(NamedTuple):
    """A trial's points: ``t`` ``(n,)`` s, ``points`` ``(n, P, 3)`` mm, and ``extra``
    ``(n, X, 3)`` mm, where a place from ``P`` on lies (points the first array does not hold)."""

    t: np.ndarray
    points: np.ndarray
    extra: np.ndarray


class Legs(NamedTuple):
    """``S`` legs of three segments (foot, shank, thigh; ``Q = 3 S``, side by side, foot
    first). Segment ``q`` runs from the mean of places ``ends[q, :counts[q]]`` (proximal) to
    that of ``ends[Q + q, :counts[Q + q]]`` (distal); its row of ``table`` ``(Q, 5)`` is its mass
    (kg), centre of mass (fraction from the proximal end) and three radii of gyration
    (sagittal, transverse, long: fractions of its length). Body ``b``'s technical frame is
    places ``frames[b]`` (origin, x, plane); segment ``q`` is carried by body ``body[q]``, and
    its joint's reference is body ``above[q]``."""

    ends: np.ndarray
    counts: np.ndarray
    frames: np.ndarray
    body: np.ndarray
    above: np.ndarray
    table: np.ndarray


class MomentAxes(NamedTuple):
    """The axes a joint moment is resolved along: ``kind`` 0 the moving (distal) body's, 1 the
    reference (proximal) body's, 2 the joint's own; ``order`` the axes of the flexion,
    abduction and rotation components; ``signs`` ``(Q, 3)`` each joint's."""

    kind: int
    order: np.ndarray
    signs: np.ndarray


class LegLoads(NamedTuple):
    """What the legs' inverse dynamics write: each joint's internal moment ``(n, Q, 3)`` N m/kg
    and power ``(n, Q)`` W/kg."""

    moment: np.ndarray
    power: np.ndarray


class PlateFrame(NamedTuple):
    """A force plate in the lab: its axes (columns ``(3, 3)``: x, y, and z into the plate), the
    centre of its surface ``(3,)`` mm and a type 3 plate's 12 centre-of-pressure correction
    coefficients (empty for the others)."""

    axes: np.ndarray
    centre: np.ndarray
    poly: np.ndarray


class PlateLoads(NamedTuple):
    """A plate's load per frame ``(n, 3)``: force N and moment N mm (lab axes), centre of
    pressure mm and free moment N mm."""

    force: np.ndarray
    moment: np.ndarray
    cop: np.ndarray
    free: np.ndarray


class PlateOutline(NamedTuple):
    """A plate's surface for a foot to stand on: its axes (columns), the centre of its surface,
    the normal pointing up, and its half-widths along its x and y axes (mm)."""

    axes: np.ndarray
    centre: np.ndarray
    normal: np.ndarray
    half_x: float
    half_y: float


@kernel(nogil=True)
def clean_copy(markers: np.ndarray, out: np.ndarray, missing: np.ndarray, absent: np.ndarray,
               first: np.ndarray, second: np.ndarray, sq_dist: np.ndarray) -> None:
    """Copy ``markers`` ``(n, k, 3)`` into ``out`` with every missing sample NaN, mark
    ``missing`` ``(n, k)``, count each marker's missing samples into ``absent`` ``(k,)``, and
    write the squared distance between markers ``first[p]`` and ``second[p]`` of each frame
    into ``sq_dist[p]`` ``(n,)`` (NaN where either is missing).

    A sample is missing when any coordinate is non-finite or beyond :data:`SENTINEL_ABS` (NaN
    compares false, so one test per coordinate covers both).
    """
    n, k, _ = markers.shape
    absent[:] = 0
    for f in range(n):
        for j in range(k):
            x = markers[f, j, 0]
            y = markers[f, j, 1]
            z = markers[f, j, 2]
            if abs(x) < SENTINEL_ABS and abs(y) < SENTINEL_ABS and abs(z) < SENTINEL_ABS:
                out[f, j, 0] = x
                out[f, j, 1] = y
                out[f, j, 2] = z
                missing[f, j] = False
            else:
                out[f, j, 0] = np.nan
                out[f, j, 1] = np.nan
                out[f, j, 2] = np.nan
                missing[f, j] = True
                absent[j] += 1
        for p in range(len(first)):
            i = first[p]
            j = second[p]
            dx = out[f, i, 0] - out[f, j, 0]
            dy = out[f, i, 1] - out[f, j, 1]
            dz = out[f, i, 2] - out[f, j, 2]
            sq_dist[p, f] = dx * dx + dy * dy + dz * dz


@kernel(nogil=True)
def inconsistent_frames(sq_dist: np.ndarray, ref: np.ndarray, tol_mm: float,
                        out: np.ndarray) -> int:
    """Mark in ``out`` ``(n,)`` the frames where some pair's distance (``sqrt(sq_dist[p])``)
    differs from ``ref[p]`` by more than ``tol_mm``; returns how many. A NaN distance or
    reference is never inconsistent.

    Squared distances inside a band a little narrower than ``(ref - tol)^2 .. (ref + tol)^2``
    are consistent without a square root; only those near or outside it take the exact test.
    """
    n = sq_dist.shape[1]
    for f in range(n):
        out[f] = False
    for p in range(sq_dist.shape[0]):
        r = ref[p]
        if r != r:
            continue
        inner = max(r - tol_mm, 0.0)
        low = inner * inner * (1.0 + 1e-9)
        high = (r + tol_mm) * (r + tol_mm) * (1.0 - 1e-9)
        row = sq_dist[p]
        for f in range(n):
            v = row[f]
            if (v < low or v > high) and abs(np.sqrt(v) - r) > tol_mm:
                out[f] = True
    count = 0
    for f in range(n):
        count += out[f]
    return count


@kernel(nogil=True, inline="always")
def _frame_axes(markers, f, origin, x_point, plane_point):  # noqa: ANN001, ANN202
    """The origin and the unit axes x, y, z of the technical frame of markers ``origin``,
    ``x_point``, ``plane_point`` in frame ``f``, as twelve numbers after a flag that is False
    where a marker is missing or the three are collinear (the numbers then meaningless); the
    axes are those of :func:`mocaplab.processing.numerics.rigid.technical_axes` (x towards the
    second marker, y in the plane of the third, z = x cross y), to an ulp."""
    ox = markers[f, origin, 0]
    oy = markers[f, origin, 1]
    oz = markers[f, origin, 2]
    x0 = markers[f, x_point, 0] - ox
    x1 = markers[f, x_point, 1] - oy
    x2 = markers[f, x_point, 2] - oz
    y0 = markers[f, plane_point, 0] - ox
    y1 = markers[f, plane_point, 1] - oy
    y2 = markers[f, plane_point, 2] - oz
    # no branch, so that a loop over frames keeps them side by side in the vector lanes (a
    # select picks a safe divisor where a length is none: callers may raise on a division by 0)
    norm = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    ok = norm > MIN_LENGTH_MM
    inv = 1.0 / (norm if ok else 1.0)   # one division, three products: within an ulp of three
    x0 *= inv
    x1 *= inv
    x2 *= inv
    along = y0 * x0 + y1 * x1 + y2 * x2
    y0 -= along * x0
    y1 -= along * x1
    y2 -= along * x2
    norm_y = np.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    ok = ok & (norm_y > MIN_LENGTH_MM)
    inv = 1.0 / (norm_y if ok else 1.0)
    y0 *= inv
    y1 *= inv
    y2 *= inv
    return (ok, ox, oy, oz, x0, x1, x2, y0, y1, y2,
            x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0)


@kernel(nogil=True, inline="always")
def _store_axes(axes, b, frame):  # noqa: ANN001, ANN202
    """Row ``b`` of ``axes`` ``(B, 12)`` from a :func:`_frame_axes` result; its flag."""
    ok, o0, o1, o2, x0, x1, x2, y0, y1, y2, z0, z1, z2 = frame
    axes[b, 0], axes[b, 1], axes[b, 2] = o0, o1, o2
    axes[b, 3], axes[b, 4], axes[b, 5] = x0, x1, x2
    axes[b, 6], axes[b, 7], axes[b, 8] = y0, y1, y2
    axes[b, 9], axes[b, 10], axes[b, 11] = z0, z1, z2
    return ok


@kernel(nogil=True)
def local_offsets(markers: np.ndarray, frames: np.ndarray, targets: np.ndarray,
                  target_body: np.ndarray, axes_of: np.ndarray, out: np.ndarray,
                  counts: np.ndarray) -> None:
    """Offsets of markers along their bodies' technical axes, frame by frame, packed.

    ``frames`` ``(B, 3)`` are the bodies' (origin, x, plane) markers, whose axes are those of
    :func:`mocaplab.processing.numerics.rigid.technical_axes` (x towards the second, y in the plane of
    the third, z = x cross y). Target ``t`` is marker ``targets[t]`` of body ``target_body[t]``;
    in each frame where the body's three frame markers and the target are present and the axes
    defined, the first ``axes_of[t]`` coordinates of ``R^T (p - o)`` go to the rows of ``out``
    ``(sum(axes_of), n)`` that follow those of the targets before it, at column ``counts[t]``,
    which then counts on: the frames in order, packed.
    """
    n = markers.shape[0]
    nb = frames.shape[0]
    first_row = np.empty(len(targets), dtype=np.intp)
    row = 0
    for t in range(len(targets)):
        counts[t] = 0
        first_row[t] = row
        row += axes_of[t]
    axes = np.empty((nb, 12))   # origin, x, y, z
    defined = np.empty(nb, dtype=np.bool_)
    for f in range(n):
        for b in range(nb):
            defined[b] = _store_axes(axes, b, _frame_axes(markers, f, frames[b, 0], frames[b, 1],
                                                           frames[b, 2]))
        for t in range(len(targets)):
            b = target_body[t]
            if not defined[b]:
                continue
            j = targets[t]
            d0 = markers[f, j, 0] - axes[b, 0]
            d1 = markers[f, j, 1] - axes[b, 1]
            d2 = markers[f, j, 2] - axes[b, 2]
            if not (d0 == d0 and d1 == d1 and d2 == d2):
                continue
            c = counts[t]
            r = first_row[t]
            for a in range(axes_of[t]):
                out[r + a, c] = (axes[b, 3 + 3 * a] * d0 + axes[b, 4 + 3 * a] * d1
                                 + axes[b, 5 + 3 * a] * d2)
            counts[t] = c + 1


@kernel(nogil=True, inline="always")
def _jacobi(ai, aj, vi, vj):  # noqa: ANN001, ANN202
    """One Hestenes rotation making columns ``a_i`` and ``a_j`` (3 each) orthogonal, the same
    rotation applied to ``v_i``, ``v_j``: with ``alpha = |a_i|^2``, ``beta = |a_j|^2``,
    ``gamma = a_i . a_j``, ``zeta = (beta - alpha) / (2 gamma)``, ``t = sign(zeta) / (|zeta| +
    sqrt(1 + zeta^2))``, ``c = 1 / sqrt(1 + t^2)``, ``s = c t``: ``a_i' = c a_i - s a_j``,
    ``a_j' = s a_i + c a_j`` (Golub and Van Loan, one-sided Jacobi). Returns whether a rotation
    was needed, and the four columns."""
    ai0, ai1, ai2 = ai
    aj0, aj1, aj2 = aj
    vi0, vi1, vi2 = vi
    vj0, vj1, vj2 = vj
    alpha = ai0 * ai0 + ai1 * ai1 + ai2 * ai2
    beta = aj0 * aj0 + aj1 * aj1 + aj2 * aj2
    gamma = ai0 * aj0 + ai1 * aj1 + ai2 * aj2
    # Orthogonal to rounding, or one column null (three markers): a rotation would be < 1e-13.
    if (not abs(gamma) > 1e-15 * np.sqrt(alpha * beta) or alpha < 1e-26 * beta
            or beta < 1e-26 * alpha):
        return False, ai, aj, vi, vj
    zeta = (beta - alpha) / (2.0 * gamma)
    t = (1.0 if zeta >= 0 else -1.0) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
    c = 1.0 / np.sqrt(1.0 + t * t)
    s = c * t
    return (True, (c * ai0 - s * aj0, c * ai1 - s * aj1, c * ai2 - s * aj2),
            (s * ai0 + c * aj0, s * ai1 + c * aj1, s * ai2 + c * aj2),
            (c * vi0 - s * vj0, c * vi1 - s * vj1, c * vi2 - s * vj2),
            (s * vi0 + c * vj0, s * vi1 + c * vj1, s * vi2 + c * vj2))


@kernel(nogil=True)
def kabsch(p: np.ndarray, q: np.ndarray, count: int, rot: np.ndarray, trans: np.ndarray,
           v: np.ndarray, warm: bool) -> float:
    """Least-squares proper rotation and translation taking the first ``count`` rows of ``p``
    ``(>= count, 3)`` onto those of ``q``: ``q ~ rot @ p + trans``; returns the RMS residual.

    The SVD ``H = U S V^T`` of ``H = P^T Q`` (centred) is found by one-sided Jacobi rotations
    (Hestenes), and ``rot = v1 u1^T + v2 u2^T + (v1 x v2)(u1 x u2)^T`` from the two largest
    singular directions, which is Kabsch's ``V diag(1, 1, det(V U^T)) U^T`` and well defined for
    three markers (``H`` of rank 2). Markers on one line (a second singular value of zero) or a
    NaN give NaN. ``v`` ``(3, 3)`` keeps ``V``: with ``warm``, the rotations start from the
    previous call's (the last frame's, nearly the answer for a body moving smoothly).
    """
    pm0 = pm1 = pm2 = qm0 = qm1 = qm2 = 0.0
    for k in range(count):
        pm0 += p[k, 0]
        pm1 += p[k, 1]
        pm2 += p[k, 2]
        qm0 += q[k, 0]
        qm1 += q[k, 1]
        qm2 += q[k, 2]
    pm0 /= count
    pm1 /= count
    pm2 /= count
    qm0 /= count
    qm1 /= count
    qm2 /= count
    h00 = h01 = h02 = h10 = h11 = h12 = h20 = h21 = h22 = 0.0
    for k in range(count):
        x = p[k, 0] - pm0
        y = p[k, 1] - pm1
        z = p[k, 2] - pm2
        u = q[k, 0] - qm0
        w = q[k, 1] - qm1
        r = q[k, 2] - qm2
        h00 += x * u
        h01 += x * w
        h02 += x * r
        h10 += y * u
        h11 += y * w
        h12 += y * r
        h20 += z * u
        h21 += z * w
        h22 += z * r
    if warm:  # re-orthonormalise the kept V, so that rounding cannot build up frame to frame
        v00, v10, v20 = v[0, 0], v[1, 0], v[2, 0]
        v01, v11, v21 = v[0, 1], v[1, 1], v[2, 1]
        n0 = np.sqrt(v00 * v00 + v10 * v10 + v20 * v20)
        v00 /= n0
        v10 /= n0
        v20 /= n0
        d = v01 * v00 + v11 * v10 + v21 * v20
        v01 -= d * v00
        v11 -= d * v10
        v21 -= d * v20
        n1 = np.sqrt(v01 * v01 + v11 * v11 + v21 * v21)
        v01 /= n1
        v11 /= n1
        v21 /= n1
        v02 = v10 * v21 - v20 * v11
        v12 = v20 * v01 - v00 * v21
        v22 = v00 * v11 - v10 * v01
    else:
        v00, v01, v02, v10, v11, v12, v20, v21, v22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    # a = H V, column by column
    a00 = h00 * v00 + h01 * v10 + h02 * v20
    a10 = h10 * v00 + h11 * v10 + h12 * v20
    a20 = h20 * v00 + h21 * v10 + h22 * v20
    a01 = h00 * v01 + h01 * v11 + h02 * v21
    a11 = h10 * v01 + h11 * v11 + h12 * v21
    a21 = h20 * v01 + h21 * v11 + h22 * v21
    a02 = h00 * v02 + h01 * v12 + h02 * v22
    a12 = h10 * v02 + h11 * v12 + h12 * v22
    a22 = h20 * v02 + h21 * v12 + h22 * v22
    for _ in range(JACOBI_SWEEPS):
        r01, (a00, a10, a20), (a01, a11, a21), (v00, v10, v20), (v01, v11, v21) = _jacobi(
            (a00, a10, a20), (a01, a11, a21), (v00, v10, v20), (v01, v11, v21))
        r02, (a00, a10, a20), (a02, a12, a22), (v00, v10, v20), (v02, v12, v22) = _jacobi(
            (a00, a10, a20), (a02, a12, a22), (v00, v10, v20), (v02, v12, v22))
        r12, (a01, a11, a21), (a02, a12, a22), (v01, v11, v21), (v02, v12, v22) = _jacobi(
            (a01, a11, a21), (a02, a12, a22), (v01, v11, v21), (v02, v12, v22))
        if not (r01 or r02 or r12):
            break
    v[0, 0], v[1, 0], v[2, 0] = v00, v10, v20
    v[0, 1], v[1, 1], v[2, 1] = v01, v11, v21
    v[0, 2], v[1, 2], v[2, 2] = v02, v12, v22
    s0 = np.sqrt(a00 * a00 + a10 * a10 + a20 * a20)
    s1 = np.sqrt(a01 * a01 + a11 * a11 + a21 * a21)
    s2 = np.sqrt(a02 * a02 + a12 * a12 + a22 * a22)
    # the two largest singular directions, (u1, v1) and (u2, v2)
    if s0 >= s1 and s0 >= s2:
        big, u10, u11, u12, w10, w11, w12 = s0, a00, a10, a20, v00, v10, v20
        if s1 >= s2:
            sec, u20, u21, u22, w20, w21, w22 = s1, a01, a11, a21, v01, v11, v21
        else:
            sec, u20, u21, u22, w20, w21, w22 = s2, a02, a12, a22, v02, v12, v22
    elif s1 >= s2:
        big, u10, u11, u12, w10, w11, w12 = s1, a01, a11, a21, v01, v11, v21
        if s0 >= s2:
            sec, u20, u21, u22, w20, w21, w22 = s0, a00, a10, a20, v00, v10, v20
        else:
            sec, u20, u21, u22, w20, w21, w22 = s2, a02, a12, a22, v02, v12, v22
    else:
        big, u10, u11, u12, w10, w11, w12 = s2, a02, a12, a22, v02, v12, v22
        if s0 >= s1:
            sec, u20, u21, u22, w20, w21, w22 = s0, a00, a10, a20, v00, v10, v20
        else:
            sec, u20, u21, u22, w20, w21, w22 = s1, a01, a11, a21, v01, v11, v21
    if not sec > 1e-12 * big:
        for i in range(3):
            trans[i] = np.nan
            for j in range(3):
                rot[i, j] = np.nan
        return np.nan
    u10 /= big
    u11 /= big
    u12 /= big
    u20 /= sec
    u21 /= sec
    u22 /= sec
    u30 = u11 * u22 - u12 * u21
    u31 = u12 * u20 - u10 * u22
    u32 = u10 * u21 - u11 * u20
    w30 = w11 * w22 - w12 * w21
    w31 = w12 * w20 - w10 * w22
    w32 = w10 * w21 - w11 * w20
    rot[0, 0] = w10 * u10 + w20 * u20 + w30 * u30
    rot[0, 1] = w10 * u11 + w20 * u21 + w30 * u31
    rot[0, 2] = w10 * u12 + w20 * u22 + w30 * u32
    rot[1, 0] = w11 * u10 + w21 * u20 + w31 * u30
    rot[1, 1] = w11 * u11 + w21 * u21 + w31 * u31
    rot[1, 2] = w11 * u12 + w21 * u22 + w31 * u32
    rot[2, 0] = w12 * u10 + w22 * u20 + w32 * u30
    rot[2, 1] = w12 * u11 + w22 * u21 + w32 * u31
    rot[2, 2] = w12 * u12 + w22 * u22 + w32 * u32
    trans[0] = qm0 - (rot[0, 0] * pm0 + rot[0, 1] * pm1 + rot[0, 2] * pm2)
    trans[1] = qm1 - (rot[1, 0] * pm0 + rot[1, 1] * pm1 + rot[1, 2] * pm2)
    trans[2] = qm2 - (rot[2, 0] * pm0 + rot[2, 1] * pm1 + rot[2, 2] * pm2)
    total = 0.0
    for k in range(count):
        for i in range(3):
            d = rot[i, 0] * p[k, 0] + rot[i, 1] * p[k, 1] + rot[i, 2] * p[k, 2] + trans[i] - q[k, i]
            total += d * d
    return np.sqrt(total / count)


@kernel(nogil=True)
def rigid_fits(reference: np.ndarray, observed: np.ndarray, rot: np.ndarray, trans: np.ndarray,
               rms: np.ndarray) -> None:
    """:func:`kabsch` of ``reference`` ``(m, 3)`` onto every frame of ``observed`` ``(n, m, 3)``,
    into ``rot`` ``(n, 3, 3)``, ``trans`` ``(n, 3)`` and ``rms`` ``(n,)``."""
    m = reference.shape[0]
    work = np.empty((3, 3))
    warm = np.bool_(False)     # not the literal False: kabsch would be compiled for it too
    for f in range(observed.shape[0]):
        rms[f] = kabsch(reference, observed[f], m, rot[f], trans[f], work, warm)
        warm = rms[f] == rms[f]


@kernel(nogil=True)
def rigid_fill(fill: Filling, body: BodyShape, tol_mm: float, rms_out: np.ndarray, column: int,
               code: int, frames: np.ndarray) -> np.ndarray:
    """Rebuild one body's absent markers by the rigid fit (:func:`kabsch`, ``q ~ R p + t``) of
    its ``geom`` onto its present physical markers, ``x = R g + t``, in each of ``frames`` where
    three or more of them remain. Returns the frames among them that still have a marker to
    rebuild (too few markers, or on a line): the only ones a later pass need look at.

    A fit whose residual exceeds ``tol_mm`` with more than three markers is refitted without the
    marker farthest from its fitted place. Rebuilt samples are written into ``fill`` (their
    method ``code``); ``rms_out[:, column]`` gets the fit's residual in each frame rebuilt.
    Frames are independent: a frame's fill reads only its own present markers. In numpy, per
    frame: ``R, t = rigid_fit(geom[seen], markers[f, idx[seen]])`` then ``to_lab(R, t,
    geom[absent])`` (:mod:`mocaplab.processing.numerics.rigid`); its test oracle is ground truth,
    a marker of a synthetic rigid motion hidden over a long gap and rebuilt exactly.
    """
    markers, present, method = fill
    idx, n_phys, geom = body
    m = len(idx)
    usable = np.empty(m, dtype=np.bool_)
    for t in range(m):
        usable[t] = not np.isnan(geom[t, 0])
    cols = np.empty(n_phys, dtype=np.intp)
    p = np.empty((n_phys, 3))
    q = np.empty((n_phys, 3))
    rot = np.empty((3, 3))
    trans = np.empty(3)
    work = np.empty((3, 3))
    # not the literals False and 0: numba types a call with literal arguments first, and
    # kabsch would be compiled for them as well (2 s)
    warm = np.bool_(False)
    left = np.empty(len(frames), dtype=np.intp)
    n_left = 0
    for f in frames:
        needed = False
        for t in range(m):
            if usable[t] and not present[f, idx[t]]:
                needed = True
                break
        if not needed:
            continue
        count = np.intp(0)
        for t in range(n_phys):
            if usable[t] and present[f, idx[t]]:
                cols[count] = t
                count += 1
        if count < 3:
            left[n_left] = f
            n_left += 1
            continue
        for c in range(count):          # element by element: a row assigned from an array
            for i in range(3):            # compiles numba's shape-mismatch error, 2.7 s
                p[c, i] = geom[cols[c], i]
                q[c, i] = markers[f, idx[cols[c]], i]
        rms = kabsch(p, q, count, rot, trans, work, warm)
        warm = rms == rms
        if rms > tol_mm and count > 3:
            worst = 0
            far = -1.0
            for c in range(count):
                e = 0.0
                for i in range(3):
                    d = (rot[i, 0] * p[c, 0] + rot[i, 1] * p[c, 1] + rot[i, 2] * p[c, 2]
                         + trans[i] - q[c, i])
                    e += d * d
                if e > far:
                    far = e
                    worst = c
            for c in range(worst, count - 1):
                for i in range(3):
                    p[c, i] = p[c + 1, i]
                    q[c, i] = q[c + 1, i]
            count -= 1
            rms = kabsch(p, q, count, rot, trans, work, warm)
            warm = rms == rms
        if rms != rms:
            left[n_left] = f
            n_left += 1
            continue
        rms_out[f, column] = rms
        for t in range(m):
            j = idx[t]
            if usable[t] and not present[f, j]:
                for i in range(3):
                    markers[f, j, i] = (rot[i, 0] * geom[t, 0] + rot[i, 1] * geom[t, 1]
                                        + rot[i, 2] * geom[t, 2] + trans[i])
                present[f, j] = True
                method[f, j] = code
    return left[:n_left]


@kernel(nogil=True)
def fillable_gaps(present: np.ndarray, columns: np.ndarray, max_gap: int, reach: int
                  ) -> np.ndarray:
    """The interior gaps of at most ``max_gap`` samples in the given ``columns`` of ``present``
    ``(n, k)``, one row each: (column, first frame, end frame, window start, window end). The
    window holds the ``reach`` present samples either side of the gap (fewer at the trial's
    ends): the samples its spline fill goes through."""
    n = present.shape[0]
    rows = []
    for j in columns:
        f = 0
        while f < n and not present[f, j]:
            f += 1                                  # a leading gap is never filled
        while f < n:
            while f < n and present[f, j]:
                f += 1
            start = f
            while f < n and not present[f, j]:
                f += 1
            if f == n or f - start > max_gap:
                continue
            lo = start
            seen = 0
            while lo > 0 and seen < reach:
                lo -= 1
                seen += present[lo, j]
            hi = f
            seen = 0
            while hi < n and seen < reach:
                seen += present[hi, j]
                hi += 1
            rows.append((j, start, f, lo, hi))
    out = np.empty((len(rows), 5), dtype=np.intp)
    for r in range(len(rows)):
        for c in range(5):
            out[r, c] = rows[r][c]
    return out


@kernel(nogil=True, inline="always")
def _axis_dot(r, i, m, j):  # noqa: ANN001, ANN202
    """``A_ij = e_r,i . e_m,j`` of two rows of :func:`_frame_axes`."""
    return (r[3 + 3 * i] * m[3 + 3 * j] + r[4 + 3 * i] * m[4 + 3 * j]
            + r[5 + 3 * i] * m[5 + 3 * j])


@kernel(nogil=True)
def joint_angles(markers: np.ndarray, plan: AnglePlan, out: np.ndarray) -> None:
    """Joint angles of every frame, in degrees, into ``out`` ``(n, J, 3)``: each body's axes as
    :func:`mocaplab.processing.numerics.rigid.technical_axes` makes them, ``A = R_r^T R_b`` per
    joint, and its angles by :mod:`mocaplab.processing.numerics.angles`: the paper's
    ``flexion = 2 asin(A32 / sqrt(2 (1 + A33)))``, ``abduction = atan2(-A12, A22)`` (folded into
    (-90, 90]), ``rotation = 2 asin(A31 / sqrt(2 (1 + A33)))``, or a Cardan sequence's
    (docs/kinematics.md section 5); NaN where a frame is undefined or the paper's angles have no
    answer. Its oracles: the same formulas in numpy (the tests' ``reference_angles``, on
    :func:`.rigid.technical_frame`'s rotations), and rotations made from known angles by
    :func:`.angles.rotation_from_angles`, whose angles it gives back."""
    frames, reference, moving, entries, paper, parity, signs = plan
    nb = frames.shape[0]
    axes = np.empty((nb, 12))   # origin, then axes x, y, z of body b, in lab coordinates
    deg = 180.0 / np.pi
    half_pi = np.pi / 2
    for f in range(markers.shape[0]):
        for b in range(nb):
            if not _store_axes(axes, b, _frame_axes(markers, f, frames[b, 0], frames[b, 1],
                                                    frames[b, 2])):
                axes[b, 3:] = np.nan
        for j in range(len(reference)):
            r = axes[reference[j]]
            m = axes[moving[j]]
            e0 = _axis_dot(r, entries[0, 0], m, entries[0, 1])
            e1 = _axis_dot(r, entries[1, 0], m, entries[1, 1])
            e2 = _axis_dot(r, entries[2, 0], m, entries[2, 1])
            e3 = _axis_dot(r, entries[3, 0], m, entries[3, 1])
            e4 = _axis_dot(r, entries[4, 0], m, entries[4, 1])
            first = np.nan
            second = np.nan
            third = np.nan
            if paper:       # e0..e4 = A31, A32, A33, A12, A22
                den = np.sqrt(2.0 * (1.0 + e2))
                if den > 1e-9:
                    first = 2.0 * np.arcsin(min(max(e1 / den, -1.0), 1.0))
                    third = 2.0 * np.arcsin(min(max(e0 / den, -1.0), 1.0))
                    second = np.arctan2(-e3, e4)
                    if second > half_pi:
                        second -= np.pi
                    elif second <= -half_pi:
                        second += np.pi
            elif e0 == e0 and e1 == e1 and e2 == e2 and e3 == e3 and e4 == e4:
                # e0..e4 = A_ik, A_jk, A_kk, A_ij, A_ii of the sequence i, j, k
                second = np.arcsin(min(max(parity * e0, -1.0), 1.0))
                first = np.arctan2(-parity * e1, e2)
                third = np.arctan2(-parity * e3, e4)
            out[f, j, 0] = first * deg * signs[j, 0]
            out[f, j, 1] = second * deg * signs[j, 1]
            out[f, j, 2] = third * deg * signs[j, 2]


@kernel(nogil=True, inline="always")
def _spline_rows(t):  # noqa: ANN001, ANN202
    """What :func:`spline_derivatives`' elimination needs of the times alone (n >= 4): each
    row's weights ``a`` and ``b`` of the differences around it, the multiple ``w`` of the row
    before taken from it, its pivot's reciprocal ``inv`` and the entry ``right`` of its
    diagonal."""
    n = t.shape[0]
    # row i's right-hand side is a (y_i - y_{i-1}) + b (y_{i+1} - y_i), for rows 0 and n-1 of
    # the differences next to them
    a = np.empty(n)
    b = np.empty(n)
    w = np.zeros(n)          # the multiple of row i-1 taken from row i
    inv = np.empty(n)        # 1 / pivot
    right = np.empty(n)      # the entry right of row i's diagonal
    # row 0, not-a-knot: h1 s0 + (h0 + h1) s1 = ((h0 + 2 (h0 + h1)) h1 m0 + h0^2 m1) / (h0 + h1)
    h0 = t[1] - t[0]
    h1 = t[2] - t[1]
    a[0] = (h0 + 2.0 * (h0 + h1)) * h1 / (h0 + h1) / h0
    b[0] = h0 * h0 / (h0 + h1) / h1
    pivot = h1
    inv[0] = 1.0 / pivot
    right[0] = h0 + h1
    for i in range(1, n - 1):
        hp = t[i] - t[i - 1]
        hi = t[i + 1] - t[i]
        # row i: h_i s_{i-1} + 2 (h_{i-1} + h_i) s_i + h_{i-1} s_{i+1}
        w[i] = hi * inv[i - 1]
        pivot = 2.0 * (hp + hi) - w[i] * right[i - 1]
        inv[i] = 1.0 / pivot
        right[i] = hp
        a[i] = 3.0 * hi / hp
        b[i] = 3.0 * hp / hi
    # last row, not-a-knot: (hl + hp) s_{n-2} + hp s_{n-1}
    #                       = (hl^2 m_{n-3} + (2 (hp + hl) + hl) hp m_{n-2}) / (hp + hl)
    hl = t[n - 1] - t[n - 2]
    hp = t[n - 2] - t[n - 3]
    w[n - 1] = (hl + hp) * inv[n - 2]
    inv[n - 1] = 1.0 / (hp - w[n - 1] * right[n - 2])
    a[n - 1] = hl * hl / (hp + hl) / hp          # of y_{n-2} - y_{n-3}
    b[n - 1] = (2.0 * (hp + hl) + hl) * hp / (hp + hl) / hl
    return a, b, w, inv, right


@kernel(nogil=True)
def spline_derivatives(t: np.ndarray, y: np.ndarray, slope: np.ndarray, second: np.ndarray
                       ) -> None:
    """First and second derivatives at the knots of the not-a-knot cubic spline through each
    column of ``y`` ``(n, c)`` at times ``t`` ``(n,)`` (n >= 4, strictly increasing, finite),
    into ``slope`` and ``second`` ``(n, c)``.

    The slopes solve the spline's tridiagonal system, the same for every column, so it is
    eliminated once and every column carried along (Thomas' algorithm: the interior rows are
    diagonally dominant, and the not-a-knot rows leave a pivot of ``h0 + h1``); a knot's second
    derivative comes from its interval's Hermite cubic. Every coefficient that depends on the
    times alone (the rows' weights, the pivots' reciprocals) is worked out once, so a column's
    values meet only products and sums. A ``second`` of no rows asks for the slopes alone.
    """
    n, c = y.shape
    a, b, w, inv, right = _spline_rows(t)
    hl = t[n - 1] - t[n - 2]
    for k in range(c):
        slope[0, k] = a[0] * (y[1, k] - y[0, k]) + b[0] * (y[2, k] - y[1, k])
    for i in range(1, n - 1):
        ai, bi, wi = a[i], b[i], w[i]
        for k in range(c):
            slope[i, k] = (ai * (y[i, k] - y[i - 1, k]) + bi * (y[i + 1, k] - y[i, k])
                           - wi * slope[i - 1, k])
    al, bl, wl, il = a[n - 1], b[n - 1], w[n - 1], inv[n - 1]
    for k in range(c):
        slope[n - 1, k] = (al * (y[n - 2, k] - y[n - 3, k]) + bl * (y[n - 1, k] - y[n - 2, k])
                           - wl * slope[n - 2, k]) * il
    for i in range(n - 2, -1, -1):
        ri, ii = right[i], inv[i]
        for k in range(c):
            slope[i, k] = (slope[i, k] - ri * slope[i + 1, k]) * ii
    if second.shape[0] == 0:
        return
    for i in range(n - 1):
        h = t[i + 1] - t[i]
        d, e, f = 6.0 / (h * h), 4.0 / h, 2.0 / h
        for k in range(c):
            second[i, k] = d * (y[i + 1, k] - y[i, k]) - e * slope[i, k] - f * slope[i + 1, k]
    d, e, f = 6.0 / (hl * hl), 2.0 / hl, 4.0 / hl
    for k in range(c):
        second[n - 1, k] = -d * (y[n - 1, k] - y[n - 2, k]) + e * slope[n - 2, k] + f * slope[n - 1, k]


@kernel(nogil=True)
def _slopes_rows(rows, y, slope):  # noqa: ANN001, ANN202
    """:func:`spline_derivatives`' slopes, equal to the last bit, given its coefficients
    ``rows`` (:func:`_spline_rows`): the layout of :func:`leg_kinetics`, whose other passes
    run along time. A row's elimination is a chain of
    steps each waiting on the one before, so eight rows are taken side by side, their chains
    interleaved (the last eight overlap those before them when ``c`` is not a multiple of
    eight: a row solved twice is given the same slopes)."""
    c, n = y.shape
    a, b, w, inv, right = rows
    if c < 8:
        _end_slopes(rows, y, slope, 0, c, 0)
        for k in range(c):
            y0, s0 = y[k], slope[k]
            p0 = s0[0]
            for i in range(1, n - 1):
                p0 = s0[i] = a[i] * (y0[i] - y0[i - 1]) + b[i] * (y0[i + 1] - y0[i]) - w[i] * p0
        _end_slopes(rows, y, slope, 0, c, n - 1)
        for k in range(c):
            s0 = slope[k]
            p0 = s0[n - 1]
            for i in range(n - 2, -1, -1):
                p0 = s0[i] = (s0[i] - right[i] * p0) * inv[i]
        return
    for g in range(0, c, 8):
        k = min(g, c - 8)
        y0, y1, y2, y3, y4, y5, y6, y7 = (y[k], y[k + 1], y[k + 2], y[k + 3], y[k + 4], y[k + 5],
                                          y[k + 6], y[k + 7])
        s0, s1, s2, s3, s4, s5, s6, s7 = (slope[k], slope[k + 1], slope[k + 2], slope[k + 3],
                                          slope[k + 4], slope[k + 5], slope[k + 6], slope[k + 7])
        _end_slopes(rows, y, slope, k, k + 8, 0)
        p0, p1, p2, p3, p4, p5, p6, p7 = s0[0], s1[0], s2[0], s3[0], s4[0], s5[0], s6[0], s7[0]
        for i in range(1, n - 1):
            ai, bi, wi = a[i], b[i], w[i]
            p0 = s0[i] = ai * (y0[i] - y0[i - 1]) + bi * (y0[i + 1] - y0[i]) - wi * p0
            p1 = s1[i] = ai * (y1[i] - y1[i - 1]) + bi * (y1[i + 1] - y1[i]) - wi * p1
            p2 = s2[i] = ai * (y2[i] - y2[i - 1]) + bi * (y2[i + 1] - y2[i]) - wi * p2
            p3 = s3[i] = ai * (y3[i] - y3[i - 1]) + bi * (y3[i + 1] - y3[i]) - wi * p3
            p4 = s4[i] = ai * (y4[i] - y4[i - 1]) + bi * (y4[i + 1] - y4[i]) - wi * p4
            p5 = s5[i] = ai * (y5[i] - y5[i - 1]) + bi * (y5[i + 1] - y5[i]) - wi * p5
            p6 = s6[i] = ai * (y6[i] - y6[i - 1]) + bi * (y6[i + 1] - y6[i]) - wi * p6
            p7 = s7[i] = ai * (y7[i] - y7[i - 1]) + bi * (y7[i + 1] - y7[i]) - wi * p7
        _end_slopes(rows, y, slope, k, k + 8, n - 1)
        p0, p1, p2 = s0[n - 1], s1[n - 1], s2[n - 1]
        p3, p4, p5, p6, p7 = s3[n - 1], s4[n - 1], s5[n - 1], s6[n - 1], s7[n - 1]
        for i in range(n - 2, -1, -1):
            ri, ii = right[i], inv[i]
            p0 = s0[i] = (s0[i] - ri * p0) * ii
            p1 = s1[i] = (s1[i] - ri * p1) * ii
            p2 = s2[i] = (s2[i] - ri * p2) * ii
            p3 = s3[i] = (s3[i] - ri * p3) * ii
            p4 = s4[i] = (s4[i] - ri * p4) * ii
            p5 = s5[i] = (s5[i] - ri * p5) * ii
            p6 = s6[i] = (s6[i] - ri * p6) * ii
            p7 = s7[i] = (s7[i] - ri * p7) * ii


@kernel(nogil=True, inline="always")
def _end_slopes(rows, y, slope, k0, k1, i):  # noqa: ANN001, ANN202
    """:func:`_slopes_rows`' forward sweep at the first knot (``i`` 0) or the last (n - 1) of
    rows ``k0`` to ``k1`` of ``y``: the not-a-knot rows, which start and close a chain."""
    a, b, w, inv, _ = rows
    n = y.shape[1]
    for k in range(k0, k1):
        if i == 0:
            slope[k, 0] = a[0] * (y[k, 1] - y[k, 0]) + b[0] * (y[k, 2] - y[k, 1])
        else:
            slope[k, n - 1] = (a[n - 1] * (y[k, n - 2] - y[k, n - 3])
                               + b[n - 1] * (y[k, n - 1] - y[k, n - 2])
                               - w[n - 1] * slope[k, n - 2]) * inv[n - 1]


@kernel(nogil=True)
def sos_filtfilt(sos: np.ndarray, zi: np.ndarray, x: np.ndarray, pad: int, out: np.ndarray
                 ) -> None:
    """``scipy.signal.sosfiltfilt(sos, x, axis=0, padtype="odd", padlen=pad)`` of each column
    of ``x`` ``(m, c)`` (finite, ``m > pad``) into ``out``, ``zi`` being
    ``scipy.signal.sosfilt_zi(sos)``: the odd extension by ``pad`` samples each end, a forward
    pass of the second-order sections from the steady state of the first sample, a backward one
    from that of the last, the extension cut off. Each section is scipy's direct form II
    transposed, term by term in scipy's order, so the result is scipy's to the last bit."""
    m, c = x.shape
    ns = sos.shape[0]
    length = m + 2 * pad
    ext = np.empty((length, c))
    for i in range(pad):
        for k in range(c):
            ext[i, k] = 2.0 * x[0, k] - x[pad - i, k]
            ext[pad + m + i, k] = 2.0 * x[m - 1, k] - x[m - 2 - i, k]
    for i in range(m):
        for k in range(c):
            ext[pad + i, k] = x[i, k]
    z = np.empty((ns, 2, c))
    for direction in range(2):
        first = 0 if direction == 0 else length - 1
        step = 1 if direction == 0 else -1
        for s in range(ns):
            for k in range(c):
                z[s, 0, k] = zi[s, 0] * ext[first, k]
                z[s, 1, k] = zi[s, 1] * ext[first, k]
        i = first
        for _ in range(length):
            # a sample's sections one after another, each over every column at once (the
            # columns innermost, in the vector lanes; each column's terms as before)
            row = ext[i]
            for s in range(ns):
                b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
                z0, z1 = z[s, 0], z[s, 1]
                for k in range(c):
                    xc = row[k]
                    xn = b0 * xc + z0[k]
                    z0[k] = b1 * xc - a1 * xn + z1[k]
                    z1[k] = b2 * xc - a2 * xn
                    row[k] = xn
            i += step
    for i in range(m):
        for k in range(c):
            out[i, k] = ext[pad + i, k]


@kernel(nogil=True)
def gather_points(points: np.ndarray, take: np.ndarray, out: np.ndarray, into: np.ndarray
                  ) -> None:
    """``out[:, into[j]] = points[:, take[j]]`` for every ``j``: points of ``(n, k, 3)`` arrays
    (numpy's fancy indexing along a middle axis costs many times this)."""
    for f in range(points.shape[0]):
        src, dst = points[f], out[f]        # a frame's rows: half the time of 3-d indexing
        for j in range(take.shape[0]):
            t, i = take[j], into[j]
            dst[i, 0] = src[t, 0]
            dst[i, 1] = src[t, 1]
            dst[i, 2] = src[t, 2]


@kernel(nogil=True)
def gather_clean(points: np.ndarray, take: np.ndarray, out: np.ndarray, into: np.ndarray
                 ) -> int:
    """:func:`gather_points` of raw markers, each missing sample (as :func:`clean_copy`
    judges it) NaN; the count of missing samples."""
    missing = 0
    for f in range(points.shape[0]):
        src, dst = points[f], out[f]
        for j in range(take.shape[0]):
            t, i = take[j], into[j]
            x, y, z = src[t, 0], src[t, 1], src[t, 2]
            if not (abs(x) < SENTINEL_ABS and abs(y) < SENTINEL_ABS and abs(z) < SENTINEL_ABS):
                x = y = z = np.nan
                missing += 1
            dst[i, 0], dst[i, 1], dst[i, 2] = x, y, z
    return missing


@kernel(nogil=True)
def loaded_runs(normal: np.ndarray, threshold: float, starts: np.ndarray, ends: np.ndarray
                ) -> int:
    """The runs ``[starts[r], ends[r])`` of samples whose magnitude is at least ``threshold``
    (NaN never is), into ``starts`` and ``ends`` (room for ``len(normal) // 2 + 1``); their
    count."""
    runs = 0
    on = False
    for i in range(normal.shape[0]):
        now = abs(normal[i]) >= threshold
        if now and not on:
            starts[runs] = i
        elif on and not now:
            ends[runs] = i
            runs += 1
        on = now
    if on:
        ends[runs] = normal.shape[0]
        runs += 1
    return runs


@kernel(nogil=True)
def along_sums(vectors: np.ndarray, axis: np.ndarray) -> tuple[float, float, int]:
    """Of the components of ``vectors`` ``(n, 3)`` along ``axis`` ``(3,)``: their sum with NaN
    taken as 0 and an infinity as the largest finite number (as ``numpy.nan_to_num``), the sum
    of the finite ones, and their count."""
    total = finite = 0.0
    seen = 0
    for f in range(vectors.shape[0]):
        v = vectors[f, 0] * axis[0] + vectors[f, 1] * axis[1] + vectors[f, 2] * axis[2]
        if np.isfinite(v):
            total += v
            finite += v
            seen += 1
        elif v > 0:
            total += BIGGEST
        elif v < 0:
            total -= BIGGEST
    return total, finite, seen


@kernel(nogil=True, error_model="numpy")
def group_means(points: np.ndarray, extra: np.ndarray, ends: np.ndarray, counts: np.ndarray,
                unit: float, out: np.ndarray) -> None:
    """``out[:, e]`` ``(n, E, 3)``: the mean of points ``ends[e, :counts[e]]``, times
    ``unit``: places in ``points`` ``(n, P, 3)``, those from ``P`` on in ``extra``."""
    first = points.shape[1]
    for e in range(ends.shape[0]):
        scale = unit / counts[e]
        for f in range(out.shape[0]):
            s0 = s1 = s2 = 0.0
            for i in range(counts[e]):
                p = ends[e, i]
                src, j = (points, p) if p < first else (extra, p - first)
                s0 += src[f, j, 0]
                s1 += src[f, j, 1]
                s2 += src[f, j, 2]
            out[f, e, 0], out[f, e, 1], out[f, e, 2] = s0 * scale, s1 * scale, s2 * scale


@kernel(nogil=True)
def median_step(t: np.ndarray) -> float:
    """``numpy.median(numpy.diff(t))`` (n >= 2): NaN where a step is NaN, as numpy's."""
    d = np.empty(t.shape[0] - 1)
    for i in range(d.shape[0]):
        d[i] = t[i + 1] - t[i]
        if np.isnan(d[i]):
            return np.nan
    return np.median(d)


@kernel(nogil=True, error_model="numpy")
def gradient_weights(t: np.ndarray, out: np.ndarray) -> None:
    """``numpy.gradient``'s weights (second-order central on uneven times) of the samples
    before, at and after each inner time of ``t``, into rows 1 to n-2 of ``out`` ``(n, 3)``
    (:func:`point_speeds` takes the ends' one-sided differences from the times)."""
    for f in range(1, t.shape[0] - 1):
        hs = t[f] - t[f - 1]
        hd = t[f + 1] - t[f]
        out[f, 0] = -hd / (hs * (hd + hs))
        out[f, 1] = (hd - hs) / (hd * hs)
        out[f, 2] = hs / (hd * (hd + hs))


@kernel(nogil=True, error_model="numpy")
def point_speeds(points: np.ndarray, t: np.ndarray, weights: np.ndarray, out: np.ndarray
                 ) -> None:
    """Each point's speed ``out`` ``(n, k)`` from ``points`` ``(n, k, 3)`` at times ``t``,
    by ``numpy.gradient``'s differences (inside, the weights :func:`gradient_weights` gives;
    one-sided at the ends); NaN where a point is not seen."""
    n, k = points.shape[0], points.shape[1]
    for f in range(n):
        if f == 0 or f == n - 1:
            a, b = (0, 1) if f == 0 else (n - 2, n - 1)
            h = t[b] - t[a]
            for j in range(k):
                acc = 0.0
                for c in range(3):
                    v = (points[b, j, c] - points[a, j, c]) / h
                    acc += v * v
                out[f, j] = np.sqrt(acc)
            continue
        wa, wb, wc = weights[f, 0], weights[f, 1], weights[f, 2]
        for j in range(k):
            acc = 0.0
            for c in range(3):
                v = wa * points[f - 1, j, c] + wb * points[f, j, c] + wc * points[f + 1, j, c]
                acc += v * v
            out[f, j] = np.sqrt(acc)




@kernel(nogil=True, error_model="numpy", inline="always")
def _segment_load(segment, motion, gravity, distal):  # noqa: ANN001, ANN202
    """Newton-Euler of one segment at one frame (SI units), in scalars: ``segment`` its mass,
    inertia tensor about its centre of mass (9, row-major), centre of mass and that one's
    acceleration; ``motion`` its angular velocity ``w`` and acceleration ``a``, its proximal
    joint and the angular velocity of the body above it (each 3); ``distal`` its distal load
    (force, point of application, moment: 9). Returns the force and moment its proximal
    neighbour puts on it at the joint (6),

        F = m (acc - g) - F_d;  M = I a + w x (I w) - M_d - (p_d - com) x F_d - (joint - com) x F

    the joint's power ``M . (w - w_above)``, and the next segment's distal load: those two
    reversed, at the joint (9)."""
    m, tensor, com, acc = segment
    w, a, joint, w_above = motion
    fd0, fd1, fd2, pd0, pd1, pd2, md0, md1, md2 = distal
    t00, t01, t02, t10, t11, t12, t20, t21, t22 = tensor
    w0, w1, w2 = w
    a0, a1, a2 = a
    c0, c1, c2 = com
    f0 = m * (acc[0] - gravity[0]) - fd0
    f1 = m * (acc[1] - gravity[1]) - fd1
    f2 = m * (acc[2] - gravity[2]) - fd2
    iw0 = t00 * w0 + t01 * w1 + t02 * w2
    iw1 = t10 * w0 + t11 * w1 + t12 * w2
    iw2 = t20 * w0 + t21 * w1 + t22 * w2
    ch0 = (t00 * a0 + t01 * a1 + t02 * a2) + (w1 * iw2 - w2 * iw1)
    ch1 = (t10 * a0 + t11 * a1 + t12 * a2) + (w2 * iw0 - w0 * iw2)
    ch2 = (t20 * a0 + t21 * a1 + t22 * a2) + (w0 * iw1 - w1 * iw0)
    rd0, rd1, rd2 = pd0 - c0, pd1 - c1, pd2 - c2
    rp0, rp1, rp2 = joint[0] - c0, joint[1] - c1, joint[2] - c2
    m0 = ch0 - md0 - (rd1 * fd2 - rd2 * fd1) - (rp1 * f2 - rp2 * f1)
    m1 = ch1 - md1 - (rd2 * fd0 - rd0 * fd2) - (rp2 * f0 - rp0 * f2)
    m2 = ch2 - md2 - (rd0 * fd1 - rd1 * fd0) - (rp0 * f1 - rp1 * f0)
    power = m0 * (w0 - w_above[0]) + m1 * (w1 - w_above[1]) + m2 * (w2 - w_above[2])
    above = (-f0, -f1, -f2, joint[0], joint[1], joint[2], -m0, -m1, -m2)
    return (f0, f1, f2), (m0, m1, m2), power, above


@kernel(nogil=True, inline="always")
def _triple(a, i):  # noqa: ANN001, ANN202
    """``a[i:i + 3]`` as a tuple (no array view)."""
    return a[i], a[i + 1], a[i + 2]


@kernel(nogil=True)
def derivatives_by_runs(t: np.ndarray, y: np.ndarray, slope: np.ndarray, second: np.ndarray
                        ) -> None:
    """:func:`spline_derivatives` of each run of finite samples of each column of ``y``
    ``(n, c)``, as :func:`mocaplab.processing.numerics.signal.derivatives` takes them: NaN in
    runs shorter than 4 samples and where ``y`` is NaN. All columns at once where all is
    finite. A ``second`` of no rows asks for the slopes alone."""
    n, c = y.shape
    finite = True
    for i in range(n):
        for k in range(c):
            if not np.isfinite(y[i, k]):
                finite = False
                break
        if not finite:
            break
    if n >= 4 and finite:
        spline_derivatives(t, y, slope, second)
        return
    want = second.shape[0] > 0
    for k in range(c):
        i = 0
        while i < n:
            if not np.isfinite(y[i, k]):
                slope[i, k] = np.nan
                if want:
                    second[i, k] = np.nan
                i += 1
                continue
            j = i
            while j < n and np.isfinite(y[j, k]):
                j += 1
            size = j - i
            col = np.empty((size, 1))
            d1 = np.empty((size, 1))
            d2 = np.empty((size if want else 0, 1))
            for r in range(size):
                col[r, 0] = y[i + r, k]
                d1[r, 0] = np.nan
                if want:
                    d2[r, 0] = np.nan
            if size >= 4:
                spline_derivatives(t[i:j], col, d1, d2)
            for r in range(size):
                slope[i + r, k] = d1[r, 0]
                if want:
                    second[i + r, k] = d2[r, 0]
            i = j


@kernel(nogil=True, error_model="numpy")
def resolve_moments(moment: np.ndarray, r_ref: np.ndarray, r_body: np.ndarray,
                    axes: MomentAxes, out: np.ndarray) -> None:
    """:func:`leg_kinetics`' resolution (:func:`_resolve_rows`) of joint moments ``(n, J, 3)``
    given the joints' reference and moving bodies' rotations ``(n, J, 3, 3)``, into ``out``."""
    n = moment.shape[0]
    rows = np.empty((18, n))                # the two rotations, row-major, as rows along time
    lab = np.empty((3, n))
    for j in range(moment.shape[1]):
        for f in range(n):
            for e in range(9):
                rows[e, f] = r_ref[f, j, e // 3, e % 3]
                rows[9 + e, f] = r_body[f, j, e // 3, e % 3]
            for k in range(3):
                lab[k, f] = moment[f, j, k]
        _resolve_rows(lab, rows, (0, 9), axes, j, 1.0, out[:, j])


@kernel(nogil=True, error_model="numpy")
def leg_kinetics(samples: Samples, legs: Legs, ground: np.ndarray, gravity: np.ndarray,
                 body_mass: float, axes: MomentAxes, out: LegLoads) -> None:
    """The inverse dynamics of the :class:`Legs` from their points, in one compiled pass per
    stage: the bodies' rotations ``R`` from their technical frames, the segments' ends and
    centres of mass ``c`` (mm to m), their spline derivatives (``omega`` from the skew part of
    ``dR/dt R^T``, ``alpha`` its derivative, ``a_c`` the velocity's), each segment's inertia
    about its centre of mass from its radii of gyration (de Leva), and Newton-Euler distal
    first, per segment (:func:`_segment_load`)

        F = m (a_c - g) - F_d;  M = I alpha + omega x (I omega) - M_d - (p_d - c) x F_d - (j - c) x F

    the joint's moment resolved along ``axes`` (:func:`_resolve_rows`) and its power
    ``M . (omega - omega_above)``, both per kg of ``body_mass``, into ``out``.

    ``ground`` ``(n, S, 3, 3)`` is each foot's ground reaction (N), its point (mm) and free
    moment (N mm), as the plates give them; ``gravity`` ``(3,)`` m/s^2. The numpy statement of
    the same method, and the test oracle of this pass, is
    :func:`mocaplab.processing.numerics.dynamics.leg_dynamics` with :func:`.rigid.technical_frame`
    and :func:`.signal.derivatives` (:mod:`mocaplab.processing.analysis.kinetics` documents
    each step)."""
    t, points, extra = samples
    ends, counts, frames, body, above, table = legs
    moment, power = out
    n = points.shape[0]
    nb = frames.shape[0]
    nq = body.shape[0]
    ne = 2 * nq
    nv = 9 * nb + 3 * nq
    # Every stage runs along time (frames innermost), its arrays one row per quantity, so
    # that a frame's arithmetic meets its neighbours' in the processor's vector lanes.
    # What is differentiated once: the bodies' rotations (row-major, columns the axes x, y, z)
    # and the segments' centres of mass (m); ``bad`` counts what is not finite in them.
    values = np.empty((nv, n))
    ends_m = np.empty((3 * ne, n))          # each group's mean point, m
    bad = 0
    for b in range(nb):
        o, xp, pp = frames[b, 0], frames[b, 1], frames[b, 2]
        r = values[9 * b:9 * b + 9]
        for f in range(n):
            ok, _, _, _, x0, x1, x2, y0, y1, y2, z0, z1, z2 = _frame_axes(points, f, o, xp, pp)
            if not ok:                      # taken as a select: the lanes stay together
                x0 = x1 = x2 = y0 = y1 = y2 = z0 = z1 = z2 = np.nan
            bad += 0 if ok else 1
            r[0, f], r[1, f], r[2, f] = x0, y0, z0
            r[3, f], r[4, f], r[5, f] = x1, y1, z1
            r[6, f], r[7, f], r[8, f] = x2, y2, z2
    for e in range(ne):
        m = ends_m[3 * e:3 * e + 3]
        m[:] = 0.0
        for i in range(counts[e]):
            pt = ends[e, i]
            src, j = (points, pt) if pt < points.shape[1] else (extra, pt - points.shape[1])
            for f in range(n):
                m[0, f] += src[f, j, 0]
                m[1, f] += src[f, j, 1]
                m[2, f] += src[f, j, 2]
        scale = 0.001 / counts[e]
        for k in range(3):
            for f in range(n):
                m[k, f] *= scale
    for q in range(nq):
        c = table[q, 1]
        for k in range(3):
            prox, dist, com = ends_m[3 * q + k], ends_m[3 * (nq + q) + k], values[9 * nb + 3 * q + k]
            for f in range(n):
                p = prox[f]
                com[f] = p + c * (dist[f] - p)
                bad += 0 if np.isfinite(com[f]) else 1
    # the times' spline coefficients, once for both passes (fewer than 4 frames: none, and
    # the runs give NaN)
    rows = _spline_rows(t if n >= 4 else np.arange(4.0))
    slope = _row_slopes(t, rows, values, bad == 0)
    # the second pass differentiates the first's: the bodies' angular velocities and the
    # centres of mass's velocities (each then a first derivative, to h^4 at the knots where a
    # knot's second derivative is only to h^2)
    rates = np.empty((3 * nb + 3 * nq, n))
    bad = 0
    for b in range(nb):
        r, d = values[9 * b:9 * b + 9], slope[9 * b:9 * b + 9]
        for f in range(n):
            # w = dR R^T; omega is its skew part
            w21 = d[6, f] * r[3, f] + d[7, f] * r[4, f] + d[8, f] * r[5, f]
            w12 = d[3, f] * r[6, f] + d[4, f] * r[7, f] + d[5, f] * r[8, f]
            w02 = d[0, f] * r[6, f] + d[1, f] * r[7, f] + d[2, f] * r[8, f]
            w20 = d[6, f] * r[0, f] + d[7, f] * r[1, f] + d[8, f] * r[2, f]
            w10 = d[3, f] * r[0, f] + d[4, f] * r[1, f] + d[5, f] * r[2, f]
            w01 = d[0, f] * r[3, f] + d[1, f] * r[4, f] + d[2, f] * r[5, f]
            u0, u1, u2 = 0.5 * (w21 - w12), 0.5 * (w02 - w20), 0.5 * (w10 - w01)
            rates[3 * b, f], rates[3 * b + 1, f], rates[3 * b + 2, f] = u0, u1, u2
            bad += 0 if np.isfinite(u0 + u1 + u2) else 1
    for j in range(3 * nq):
        src, dst = slope[9 * nb + j], rates[3 * nb + j]
        for f in range(n):
            dst[f] = src[f]
            bad += 0 if np.isfinite(dst[f]) else 1
    accel = _row_slopes(t, rows, rates, bad == 0)
    down = _triple(gravity, 0)
    scale_kg = 1.0 / body_mass
    # each segment's distal load (rows 0-8), then what it gives: the next segment's distal load
    # (0-8), its joint's moment in the lab (9-11) and power (12); read from one, written to the
    # other, then swapped
    given, found = np.empty((13, n)), np.empty((13, n))
    for q in range(nq):
        g = q % 3
        if g == 0:                          # the foot: the ground's, N, mm and N mm to SI
            for f in range(n):
                gr = ground[f, q // 3]
                given[0, f], given[1, f], given[2, f] = gr[0, 0], gr[0, 1], gr[0, 2]
                for i in range(1, 3):
                    for k in range(3):
                        given[3 * i + k, f] = gr[i, k] / 1000.0
        # the joints are where the segments meet: the ankle at the shank's distal end, the
        # knee at the thigh's, the hip at the thigh's proximal end
        # rows of the segment's proximal end, distal end, joint, centre of mass (in ``values``
        # and its acceleration in ``accel``), its body's rates and the body above's
        at = (3 * q, 3 * (nq + q), 3 * (nq + q + 1) if g < 2 else 3 * q, 9 * nb + 3 * q,
              3 * nb + 3 * q, 3 * body[q], 3 * above[q])
        _segment_rows(table[q], (ends_m, values, accel, rates), at, down, body_mass, given, found)
        given, found = found, given
        for f in range(n):
            power[f, q] = given[12, f]
        _resolve_rows(given[9:12], values, (9 * above[q], 9 * body[q]), axes, q, scale_kg,
                      moment[:, q])


@kernel(nogil=True, error_model="numpy")
def _segment_rows(row, rows, at, down, body_mass, given, found):  # noqa: ANN001, ANN202
    """:func:`leg_kinetics`' Newton-Euler of one segment at every frame: its table ``row``;
    ``rows`` the stage arrays ``(ends_m, values, accel, rates)``; ``at`` the rows in them of its
    proximal and distal ends and its joint (of ``ends_m``), its centre of mass (of ``values``)
    and that one's acceleration (of ``accel``), its body's angular velocity (of ``rates``, its
    acceleration the same rows of ``accel``) and the body above's (of ``rates``); its distal
    load, rows 0-8 of ``given``. Writes :func:`_segment_load`'s next distal load, moment and
    power (per kg) into ``found``."""
    ends_m, values, accel, rates = rows
    ip, idd, ij, ic, ia, iw, iu = at
    m, radial, along = row[0], 0.5 * (row[2] + row[3]), row[4]
    for f in range(ends_m.shape[1]):
        lx = ends_m[ip, f] - ends_m[idd, f]
        ly = ends_m[ip + 1, f] - ends_m[idd + 1, f]
        lz = ends_m[ip + 2, f] - ends_m[idd + 2, f]
        length = np.sqrt(lx * lx + ly * ly + lz * lz)
        e0, e1, e2 = lx / length, ly / length, lz / length
        transverse = radial * length
        axial = along * length
        tt, aa = transverse * transverse, axial * axial
        t00 = m * (tt * (1.0 - e0 * e0) + aa * (e0 * e0))
        t11 = m * (tt * (1.0 - e1 * e1) + aa * (e1 * e1))
        t22 = m * (tt * (1.0 - e2 * e2) + aa * (e2 * e2))
        t01 = m * (tt * (0.0 - e0 * e1) + aa * (e0 * e1))
        t02 = m * (tt * (0.0 - e0 * e2) + aa * (e0 * e2))
        t12 = m * (tt * (0.0 - e1 * e2) + aa * (e1 * e2))
        _, mo, p, up = _segment_load(
            (m, (t00, t01, t02, t01, t11, t12, t02, t12, t22),
             (values[ic, f], values[ic + 1, f], values[ic + 2, f]),
             (accel[ia, f], accel[ia + 1, f], accel[ia + 2, f])),
            ((rates[iw, f], rates[iw + 1, f], rates[iw + 2, f]),
             (accel[iw, f], accel[iw + 1, f], accel[iw + 2, f]),
             (ends_m[ij, f], ends_m[ij + 1, f], ends_m[ij + 2, f]),
             (rates[iu, f], rates[iu + 1, f], rates[iu + 2, f])), down,
            (given[0, f], given[1, f], given[2, f], given[3, f], given[4, f], given[5, f],
             given[6, f], given[7, f], given[8, f]))
        (found[0, f], found[1, f], found[2, f], found[3, f], found[4, f], found[5, f],
         found[6, f], found[7, f], found[8, f]) = up
        found[9, f], found[10, f], found[11, f] = mo
        found[12, f] = p / body_mass


@kernel(nogil=True)
def _row_slopes(t, rows, y, finite):  # noqa: ANN001, ANN202
    """:func:`leg_kinetics`' slopes of the rows of ``y`` ``(c, n)``: all at once (the times'
    coefficients ``rows``) where ``finite`` says every value is, else by runs as
    :func:`derivatives_by_runs` takes them."""
    if finite and y.shape[1] >= 4:
        slope = np.empty_like(y)
        _slopes_rows(rows, y, slope)
        return slope
    by_time = np.ascontiguousarray(y.T)
    out = np.empty_like(by_time)
    derivatives_by_runs(t, by_time, out, np.empty((0, y.shape[0])))
    return np.ascontiguousarray(out.T)


@kernel(nogil=True, error_model="numpy")
def _resolve_rows(lab, values, bodies, axes, q, scale, out):  # noqa: ANN001, ANN202
    """The components of each frame's moment ``lab`` ``(3, n)`` (rows along time) along joint
    ``q``'s :class:`MomentAxes`, into ``out`` ``(n, 3)``, times its signs and ``scale``: the
    rotations of the reference and the moving body are the row-major 9 rows of ``values`` from
    ``bodies = (fa, fb)`` (columns the axes); ``axes.kind`` 1 takes the reference's axes, 0 the
    moving body's, 2 the joint's own: the reference's first, the floating axis perpendicular to
    both, the moving body's third (``M . e`` for each axis ``e``)."""
    fa, fb = bodies
    resolution, order, signs = axes.kind, axes.order, axes.signs[q]
    n = lab.shape[1]
    res = np.empty((3, n))
    o0, o2 = order[0], order[2]
    m0, m1, m2 = lab[0], lab[1], lab[2]
    if resolution == 2:
        a0, a1, a2 = values[fa + o0], values[fa + 3 + o0], values[fa + 6 + o0]
        c0, c1, c2 = values[fb + o2], values[fb + 3 + o2], values[fb + 6 + o2]
        for f in range(n):
            x = c1[f] * a2[f] - c2[f] * a1[f]
            y = c2[f] * a0[f] - c0[f] * a2[f]
            z = c0[f] * a1[f] - c1[f] * a0[f]
            norm = np.sqrt(x * x + y * y + z * z)
            res[0, f] = m0[f] * a0[f] + m1[f] * a1[f] + m2[f] * a2[f]
            res[1, f] = m0[f] * (x / norm) + m1[f] * (y / norm) + m2[f] * (z / norm)
            res[2, f] = m0[f] * c0[f] + m1[f] * c1[f] + m2[f] * c2[f]
    else:
        i = fb if resolution == 0 else fa
        for j in range(3):
            oj = order[j]
            r0, r1, r2 = values[i + oj], values[i + 3 + oj], values[i + 6 + oj]
            row = res[j]
            for f in range(n):
                row[f] = m0[f] * r0[f] + m1[f] * r1[f] + m2[f] * r2[f]
    for f in range(n):
        for k in range(3):
            out[f, k] = res[k, f] * signs[k] * scale


@kernel(nogil=True, error_model="numpy")
def foot_results(ground: np.ndarray, loaded: np.ndarray, body_mass: float, grf: np.ndarray,
                 cop: np.ndarray) -> None:
    """Each foot's ground reaction per kg ``grf`` and centre of pressure ``cop`` ``(n, S, 3)``
    from its loads ``ground`` ``(n, S, 3, 3)`` (N, mm, N mm): the point NaN where ``loaded``
    ``(n, S)`` is not set."""
    for f in range(ground.shape[0]):
        for s in range(ground.shape[1]):
            on = loaded[f, s]
            for k in range(3):
                grf[f, s, k] = ground[f, s, 0, k] / body_mass
                cop[f, s, k] = ground[f, s, 1, k] if on else np.nan


@kernel(nogil=True, error_model="numpy")
def plate_frames(force: np.ndarray, moment: np.ndarray, step: int, plate: PlateFrame,
                 threshold: float, first: int, out: PlateLoads) -> None:
    """A plate's load per frame from its analog samples ``force`` and ``moment`` ``(m, 3)``
    (lab axes, N and N mm), a frame's value the sample at its instant, every ``step``-th: into
    rows ``first`` on of ``out``'s force and moment, and the centre of pressure and free moment
    in the plate's axes, ``x = -M_y / F_z``, ``y = M_x / F_z`` (a type 3 plate's polynomial
    correction applied), ``T_z = M_z - (x F_y - y F_x)``, back in the lab into ``out``'s cop
    and free; 0 where the load normal to the plate is below ``threshold`` or a value is not
    finite. The numpy statement, and the test oracle, is
    :func:`mocaplab.processing.numerics.plates.centre_of_pressure` of
    :func:`~mocaplab.processing.numerics.plates.frame_samples`."""
    axes, centre, poly = plate
    force_out, moment_out, cop_out, free_out = out
    kistler = poly.shape[0] == 12
    for i in range((force.shape[0] + step - 1) // step):
        s, r = i * step, first + i
        g0, g1, g2 = force[s, 0], force[s, 1], force[s, 2]
        n0, n1, n2 = moment[s, 0], moment[s, 1], moment[s, 2]
        force_out[r, 0], force_out[r, 1], force_out[r, 2] = g0, g1, g2
        moment_out[r, 0], moment_out[r, 1], moment_out[r, 2] = n0, n1, n2
        # force and moment in the plate's axes (its columns)
        f0 = g0 * axes[0, 0] + g1 * axes[1, 0] + g2 * axes[2, 0]
        f1 = g0 * axes[0, 1] + g1 * axes[1, 1] + g2 * axes[2, 1]
        fz = g0 * axes[0, 2] + g1 * axes[1, 2] + g2 * axes[2, 2]
        m0 = n0 * axes[0, 0] + n1 * axes[1, 0] + n2 * axes[2, 0]
        m1 = n0 * axes[0, 1] + n1 * axes[1, 1] + n2 * axes[2, 1]
        mz = n0 * axes[0, 2] + n1 * axes[1, 2] + n2 * axes[2, 2]
        if not abs(fz) >= threshold:
            for k in range(3):
                cop_out[r, k] = 0.0
                free_out[r, k] = 0.0
            continue
        px, py = -m1 / fz, m0 / fz
        if kistler:
            c = poly
            qx = px - ((c[0] * py ** 4 + c[1] * py ** 2 + c[2]) * px ** 3
                       + (c[3] * py ** 4 + c[4] * py ** 2 + c[5]) * px)
            qy = py - ((c[6] * px ** 4 + c[7] * px ** 2 + c[8]) * py ** 3
                       + (c[9] * px ** 4 + c[10] * px ** 2 + c[11]) * py)
            px, py = qx, qy
        free = mz - (px * f1 - py * f0)
        for k in range(3):
            v = centre[k] + (px * axes[k, 0] + py * axes[k, 1])
            cop_out[r, k] = v if np.isfinite(v) else 0.0
            w = free * axes[k, 2]
            free_out[r, k] = w if np.isfinite(w) else 0.0


@kernel(nogil=True)
def foot_over_plate(points: np.ndarray, speeds: np.ndarray, start: int, end: int,
                    plate: PlateOutline, height: float, speed: float) -> tuple[bool, bool]:
    """Whether any of a foot's points ``(n, k, 3)`` in frames ``[start, end)`` is low (its
    height ``(p - centre) . normal`` at most ``height``) and slow (its ``speeds`` ``(n, k)`` at
    most ``speed``) inside the plate's outline (``|x| <= half_x`` and ``|y| <= half_y`` along the
    plate's axes), and whether any is low and slow outside it. A point not seen (NaN) is never
    low. Numpy statement: ``low = (h <= height) & (speeds <= speed)``, ``inside = low &
    (abs(x) <= half_x) & (abs(y) <= half_y)``, ``outside = low & ~inside``, each ``.any()``."""
    axes, centre, normal, half_x, half_y = plate
    inside = outside = False
    for f in range(start, end):
        for j in range(points.shape[1]):
            r0 = points[f, j, 0] - centre[0]
            r1 = points[f, j, 1] - centre[1]
            r2 = points[f, j, 2] - centre[2]
            h = r0 * normal[0] + r1 * normal[1] + r2 * normal[2]
            if not (h <= height and speeds[f, j] <= speed):
                continue
            x = r0 * axes[0, 0] + r1 * axes[1, 0] + r2 * axes[2, 0]
            y = r0 * axes[0, 1] + r1 * axes[1, 1] + r2 * axes[2, 1]
            if abs(x) <= half_x and abs(y) <= half_y:
                inside = True
            else:
                outside = True
    return inside, outside
