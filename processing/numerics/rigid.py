"""Rigid-body geometry: technical frames from three markers and least-squares rigid fits.

Arrays are time-first: points ``(n_frames, 3)``, clusters ``(n_frames, n_markers, 3)``, rotations
``(n_frames, 3, 3)`` whose columns are the body axes in lab coordinates. Lengths are millimetres.
NaN means missing and propagates.
"""

from __future__ import annotations

import numpy as np

from . import kernels
from .kernels import MIN_LENGTH_MM


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Dot products along axis 0 (the three coordinates), in one pass."""
    return np.einsum("i...,i...->...", u, v)


def _normalise(v: np.ndarray) -> np.ndarray:
    """``v`` made unit along axis 0 in place; NaN where too short to have a direction.
    Returns the mask of those too-short vectors."""
    n = np.sqrt(_dot(v, v))
    short = ~(n > MIN_LENGTH_MM)
    n[short] = np.nan
    v /= n
    return short


def technical_axes(origin: np.ndarray, x_point: np.ndarray, plane_point: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axes x, y, z of technical frames, component-major.

    The arrays hold the three coordinates on axis 0 (shape ``(3, ...)``); :func:`technical_frame`
    is the time-first form. Returns new arrays of the same shape.
    """
    x = x_point - origin
    _normalise(x)
    y = plane_point - origin
    y -= _dot(y, x) * x
    flat = _normalise(y)
    if flat.any():  # collinear markers: no plane, so no frame at all
        x[:, flat] = np.nan
    z = np.empty_like(x)
    np.multiply(x[1], y[2], out=z[0])
    z[0] -= x[2] * y[1]
    np.multiply(x[2], y[0], out=z[1])
    z[1] -= x[0] * y[2]
    np.multiply(x[0], y[1], out=z[2])
    z[2] -= x[1] * y[0]
    return x, y, z


def technical_frame(origin: np.ndarray, x_point: np.ndarray, plane_point: np.ndarray
                    ) -> np.ndarray:
    """Rotation of a body's technical frame (docs/kinematics.md section 4).

    ``x = unit(B - A)``, ``y = unit((C - A) - ((C - A).x) x)``, ``z = x cross y``.

    Parameters
    ----------
    origin, x_point, plane_point : ndarray, shape (..., 3)
        Markers A, B and C in lab coordinates (mm).

    Returns
    -------
    ndarray, shape (..., 3, 3)
        Columns x, y, z; NaN where a marker is missing or the three are collinear.
    """
    axes = technical_axes(*(np.moveaxis(p, -1, 0) for p in (origin, x_point, plane_point)))
    return np.stack([np.moveaxis(a, 0, -1) for a in axes], axis=-1)


def to_lab(rotation: np.ndarray, origin: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Body coordinates ``(k, 3)`` or ``(n, k, 3)`` into lab points ``R g + o``, shape (n, k, 3)."""
    if local.ndim == 2:
        return np.einsum("nij,kj->nki", rotation, local) + origin[:, None, :]
    return np.einsum("nij,nkj->nki", rotation, local) + origin[:, None, :]


def rigid_fit(reference: np.ndarray, observed: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray]:
    """Least-squares rigid transform of ``reference`` onto each frame of ``observed``.

    Kabsch / Soderkvist-Wedin: ``observed[n] ~ R[n] @ reference + t[n]``, proper rotations only
    (:func:`kernels.kabsch`). Markers on one line have no rotation: NaN.

    Parameters
    ----------
    reference : ndarray, shape (k, 3)
        Marker positions in the body frame, k >= 3, not collinear.
    observed : ndarray, shape (n, k, 3)
        The same markers in lab coordinates, all present.

    Returns
    -------
    rotation : ndarray, shape (n, 3, 3)
    translation : ndarray, shape (n, 3)
    rms_mm : ndarray, shape (n,)
        Root-mean-square distance between fitted and observed markers.
    """
    reference = np.ascontiguousarray(reference, dtype=np.float64)
    observed = np.ascontiguousarray(observed, dtype=np.float64)
    n = observed.shape[0]
    rotation = np.empty((n, 3, 3))
    translation = np.empty((n, 3))
    rms = np.empty(n)
    kernels.rigid_fits(reference, observed, rotation, translation, rms)
    return rotation, translation, rms
