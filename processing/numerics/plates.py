"""Force plates: from a plate's analog channels to the load on it in the lab (docs/kinetics.md).

A plate is described as a C3D file describes it (``FORCE_PLATFORM``): four corners in the lab, an
``ORIGIN`` in the plate's own axes, a type, and for type 4 a calibration matrix. The plate's axes
follow the C3D numbering of the corners (corner 1 in the +x+y quadrant, 2 in -x+y, 3 in -x-y,
4 in +x-y): x from corner 2 to corner 1, y from corner 4 to corner 1, z = x cross y.

Every function here works on whole recordings at once, time first, in N and mm; nothing reads a
file. The load is kept as the file gives it, the force *on the plate* in lab axes and its moment
about the plate's surface centre (the mean of the corners); which way is the reaction on the foot
is decided where the contacts are (:mod:`.contacts`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

CHANNELS = {1: 6, 2: 6, 3: 8, 4: 6}      # analog channels a plate of each type reads
COP_POLY_TERMS = 12                       # FORCE_PLATFORM:FPCOPPOLY, a type 3 plate's


@dataclass(frozen=True)
class PlateGeometry:
    """Where a plate is and how its channels make a load.

    ``corners`` ``(4, 3)`` lab mm; ``origin`` ``(3,)`` mm in the plate's axes as the file gives it;
    ``calibration`` ``(6, 6)`` for type 4; ``cop_poly`` the 12 coefficients of a Kistler plate's
    centre-of-pressure correction (type 3), or None."""

    kind: int
    corners: np.ndarray
    origin: np.ndarray
    calibration: np.ndarray | None = None
    cop_poly: np.ndarray | None = None

    @cached_property
    def centre(self) -> np.ndarray:
        return self.corners.mean(axis=0)

    @cached_property
    def axes(self) -> np.ndarray:
        """``(3, 3)`` whose columns are the plate's x, y and z axes in the lab: a plate vector
        ``v`` is ``axes @ v`` in the lab."""
        return plate_axes(self.corners)

    @cached_property
    def half_sizes(self) -> tuple[float, float]:
        """Half the plate's extent along its x and y axes (mm), from its centre."""
        rel = self.corners - self.centre
        return float(np.abs(rel @ self.axes[:, 0]).max()), float(np.abs(rel @ self.axes[:, 1]).max())

    @property
    def sensor(self) -> np.ndarray:
        """The vector from the sensor's origin to the surface centre, in the plate's axes (mm).

        Files disagree on the sign of ``ORIGIN``: the C3D specification has it from the surface
        centre to the sensor, some exporters write it the other way. A sensor is always below
        the surface, which is -z in the plate's axes only for the vector from the sensor up;
        so, as btk and ezc3d do, a positive z flips the whole vector (docs/kinetics.md)."""
        o = np.array(self.origin, dtype=float)
        if self.kind == 1:
            o[:2] = 0.0                    # a type 1 plate reports its centre of pressure itself
        return -o if o[2] > 0 else o


def plate_axes(corners: np.ndarray) -> np.ndarray:
    """The plate's axes from its corners (x from corner 2 to 1, y from corner 4 to 1, made
    orthogonal to x), as the columns of a rotation matrix."""
    c = np.asarray(corners, dtype=float)
    x = c[0] - c[1]
    y = c[0] - c[3]
    z = np.cross(x, y)
    y = np.cross(z, x)
    return np.column_stack([v / np.linalg.norm(v) for v in (x, y, z)])


def corner_problem(corners: np.ndarray) -> str | None:
    """Why four points are not a plate's corners, or None: every side 50 mm to 10 m, the four
    within 5 % of a side of one plane, the two diagonals within 10 % of each other's length."""
    c = np.asarray(corners, dtype=float)
    if c.shape != (4, 3) or not np.isfinite(c).all():
        return "they are not four finite points"
    sides = np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)
    if sides.min() < 50.0 or sides.max() > 10_000.0:
        return (f"its sides are {', '.join(f'{s:.6g}' for s in sides)} mm (a plate's are 50 mm "
                f"to 10 m)")
    x, y = c[0] - c[1], c[0] - c[3]
    if np.linalg.norm(np.cross(x, y)) < 0.1 * np.linalg.norm(x) * np.linalg.norm(y):
        return "they are collinear (corners 2, 1 and 4 make no corner of a plate)"
    normal = plate_axes(c)[:, 2]
    off = np.abs((c - c.mean(axis=0)) @ normal)
    if not off.max() <= 0.05 * sides.min():           # NaN fails this too
        return f"they are not in one plane (a corner {off.max():.3g} mm off it)"
    d1, d2 = np.linalg.norm(c[0] - c[2]), np.linalg.norm(c[1] - c[3])
    if abs(d1 - d2) > 0.1 * max(d1, d2):
        return f"they are not a rectangle (diagonals {d1:.4g} and {d2:.4g} mm)"
    return None


MAX_TILT_DEG = 10.0       # a plate's surface normal, at most this far from the lab's vertical


def level_problem(normal: np.ndarray, up: np.ndarray) -> str | None:
    """Why a plate whose z axis is ``normal`` does not lie in a floor whose vertical is ``up``,
    or None. A plate's z points down into the floor (C3D, and every public test file): a z
    that points up is corners numbered the other way round, which also swaps the plate's x and
    y, so every channel would be read along the wrong axis."""
    cos = float(np.clip(np.dot(normal, up), -1.0, 1.0))
    if cos >= np.cos(np.radians(MAX_TILT_DEG)):
        return ("its corners are numbered the wrong way round (mirrored): its z axis points "
                "up, where a plate's points down into the floor")
    tilt = float(np.degrees(np.arccos(-cos)))
    if tilt > MAX_TILT_DEG:
        return (f"its surface is {tilt:.0f} degrees off the lab's floor (at most "
                f"{MAX_TILT_DEG:g})")
    return None


MAX_FORCE_N = 20_000.0          # beyond any plate's range (an AMTI OR6-7 or a Kistler 9281
MAX_MOMENT_NMM = 5_000_000.0    # reads 20 kN at most): 20 kN, and 5 kN m about its centre


def origin_problem(corners: np.ndarray, origin: np.ndarray) -> str | None:
    """Why a plate's sensor ``origin`` (mm, from the surface centre) is not its sensor's, or
    None: it is finite and no farther from the surface centre than the plate is across."""
    o = np.asarray(origin, dtype=float)
    if not np.isfinite(o).all():
        return f"is not finite ({o.tolist()})"
    across = float(np.linalg.norm(corners[0] - corners[2]))
    if np.linalg.norm(o) > across:
        return (f"is {np.linalg.norm(o):.6g} mm from the surface centre, farther than the plate "
                f"is across ({across:.6g} mm)")
    return None


def load_problem(force: np.ndarray, moment: np.ndarray) -> str | None:
    """Why a plate's load (force N, moment about its surface centre N mm, per sample) is no
    load a force plate measures, or None: finite, the force at most :data:`MAX_FORCE_N` and
    the moment :data:`MAX_MOMENT_NMM` (a scale of 1e30 gave moments of 6e38 N m/kg)."""
    for what, values, limit, unit, said in (
            ("force", force, MAX_FORCE_N, "N", f"{MAX_FORCE_N / 1e3:g} kN"),
            ("moment about its centre", moment, MAX_MOMENT_NMM, "N mm",
             f"{MAX_MOMENT_NMM / 1e6:g} kN m")):
        size = np.linalg.norm(values, axis=1) if len(values) else np.zeros(0)
        bad = ~(size <= limit)                      # NaN is beyond every limit too
        if bad.any():
            first = int(np.flatnonzero(bad)[0])
            return (f"its {what} reaches {size[first]:.3g} {unit} at sample {first + 1:,}, "
                    f"beyond any plate's range ({said})")
    return None


def plate_load(geometry: PlateGeometry, channels: np.ndarray, *, moment_mm: np.ndarray | float = 1.0,
               position_mm: np.ndarray | float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The load on the plate from its channels ``(m, CHANNELS[kind])``, in the order of the C3D
    specification for its type, already scaled to physical units.

    ``moment_mm`` scales a type 2 or 4 plate's moment channels to N mm (1000 for N m),
    ``position_mm`` a type 1 plate's centre-of-pressure channels to mm. Returns the force on the
    plate ``(m, 3)`` N and its moment about the surface centre ``(m, 3)`` N mm, both in lab
    axes."""
    kind = geometry.kind
    ch = np.asarray(channels, dtype=float)
    if ch.ndim != 2 or ch.shape[1] != CHANNELS[kind]:
        raise ValueError(f"a type {kind} plate reads {CHANNELS[kind]} channels, got "
                         f"{ch.shape[-1] if ch.ndim else 0}")
    s = geometry.sensor
    if kind == 1:                          # Fx Fy Fz, COP x y on the surface, Tz
        force = ch[:, 0:3]
        p = np.zeros_like(force)
        p[:, :2] = ch[:, 3:5] * position_mm
        moment = np.cross(p, force)
        moment[:, 2] += ch[:, 5] * moment_mm
    elif kind == 3:                        # Kistler: fx12 fx34 fy14 fy23 fz1 fz2 fz3 fz4
        a, b, z0 = s
        fz = ch[:, 4:8]
        force = np.column_stack([ch[:, 0] + ch[:, 1], ch[:, 2] + ch[:, 3], fz.sum(axis=1)])
        moment = np.column_stack([
            b * (fz[:, 0] + fz[:, 1] - fz[:, 2] - fz[:, 3]),
            a * (fz[:, 1] + fz[:, 2] - fz[:, 0] - fz[:, 3]),
            b * (ch[:, 1] - ch[:, 0]) + a * (ch[:, 2] - ch[:, 3])])
        moment += np.cross(force, np.array([0.0, 0.0, z0]))
    else:                                  # Fx Fy Fz Mx My Mz about the sensor (type 4: calibrated)
        fm = ch @ geometry.calibration.T if kind == 4 and geometry.calibration is not None else ch
        force = fm[:, 0:3]
        moment = fm[:, 3:6] * moment_mm + np.cross(force, s)
    r = geometry.axes
    return force @ r.T, moment @ r.T


def centre_of_pressure(geometry: PlateGeometry, force: np.ndarray, moment: np.ndarray, *,
                       threshold_n: float) -> tuple[np.ndarray, np.ndarray]:
    """The centre of pressure ``(m, 3)`` lab mm on the plate's surface and the free moment
    ``(m, 3)`` N mm (about the plate's normal, in lab axes), from :func:`plate_load`'s force and
    moment: the load is the force at the centre of pressure plus the free moment.

    Both are NaN where the force normal to the plate is below ``threshold_n``: a centre of
    pressure is a moment divided by that force, and near zero load it is noise (never a
    division by a near-zero force). A type 3 plate's correction polynomial (``FPCOPPOLY``) is
    applied as Kistler documents it, subtracted from the raw point."""
    r = geometry.axes
    f = force @ r                          # plate axes
    m = moment @ r
    fz = f[:, 2]
    loaded = np.abs(fz) >= threshold_n
    safe = np.where(loaded, fz, 1.0)
    px, py = -m[:, 1] / safe, m[:, 0] / safe
    if geometry.kind == 3 and geometry.cop_poly is not None:
        c = geometry.cop_poly
        px, py = (px - ((c[0] * py ** 4 + c[1] * py ** 2 + c[2]) * px ** 3
                        + (c[3] * py ** 4 + c[4] * py ** 2 + c[5]) * px),
                  py - ((c[6] * px ** 4 + c[7] * px ** 2 + c[8]) * py ** 3
                        + (c[9] * px ** 4 + c[10] * px ** 2 + c[11]) * py))
    free = m[:, 2] - (px * f[:, 1] - py * f[:, 0])
    cop = geometry.centre + np.column_stack([px, py, np.zeros_like(px)]) @ r.T
    cop[~loaded] = np.nan
    free_lab = np.where(loaded, free, np.nan)[:, None] * r[:, 2]
    return cop, free_lab


def frame_samples(values: np.ndarray, samples_per_frame: int) -> np.ndarray:
    """Each point frame's value from analog samples (time first): the sample taken at the
    frame's instant, the first of the frame's ``samples_per_frame`` (C3D stores a frame's
    analog samples from its own instant on). Filter before, not after: this is a decimation."""
    return np.asarray(values)[::samples_per_frame]
