"""Which foot stands on which plate, and the ground's load on each foot (docs/kinetics.md).

A *contact* is a run of frames during which a plate's load normal to its surface is at least the
threshold. A contact's load is applied to a foot only when exactly that one foot stands on the
plate, wholly, and the contact lies inside the trial (unloaded at its first and last frames);
any other contact is left out with its reason. A foot *stands on* a plate at a frame when one of
its points is lower than ``height_mm`` above the plate's surface, inside its outline and slower
than ``speed_mm_s`` (a swing foot passing low over the plate does not stand on it); it is
*partly off* when one of its low, slow points is outside the outline while the plate is loaded.

Lengths in mm, forces in N, moments in N mm, lab axes; time first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels
from .plates import PlateGeometry

TWO_FEET = "two feet on the plate"
PARTLY_OFF = "a foot partly off the plate"
NO_FOOT = "no foot on the plate"
CUT_AT_START = "the contact begins before the trial"
CUT_AT_END = "the contact ends after the trial"
SECOND_PLATE = "the foot is on another plate at the same time"


@dataclass(frozen=True)
class Contact:
    """One run of load on one plate: frames ``start`` to ``end`` (rows, end excluded), the foot
    it is applied to (``side``) or why it is left out (``reason``)."""

    plate: int
    start: int
    end: int
    side: str | None
    reason: str = ""
    by_hand: bool = False


@dataclass(frozen=True)
class FootLoad:
    """The ground's reaction on one foot, per frame: force (n, 3) N, applied at ``cop`` (n, 3)
    mm, with the free moment (n, 3) N mm; zero force and moment (and the cop at the origin)
    where the foot bears no assigned load. ``loaded`` marks those frames."""

    force: np.ndarray
    cop: np.ndarray
    free_moment: np.ndarray
    loaded: np.ndarray


def loaded_runs(normal_force: np.ndarray, threshold_n: float) -> list[tuple[int, int]]:
    """Runs ``[start, end)`` of frames whose normal force is at least ``threshold_n``."""
    normal = np.ascontiguousarray(normal_force, dtype=np.float64)   # NaN is never loaded
    starts, ends = np.empty((2, len(normal) // 2 + 1), dtype=np.intp)
    runs = kernels.loaded_runs(normal, threshold_n, starts, ends)
    return list(zip(starts[:runs].tolist(), ends[:runs].tolist()))


def _outline(geometry: PlateGeometry, up: np.ndarray) -> kernels.PlateOutline:
    """The plate's surface for :func:`kernels.foot_over_plate`, its normal pointing ``up``."""
    hx, hy = geometry.half_sizes
    axes = geometry.axes
    normal = np.ascontiguousarray(axes[:, 2] if axes[:, 2] @ up > 0 else -axes[:, 2])
    return kernels.PlateOutline(axes, geometry.centre, normal, float(hx), float(hy))


def _judge(outline: kernels.PlateOutline, feet: dict[str, np.ndarray],
           speeds: dict[str, np.ndarray], start: int, end: int, height_mm: float,
           speed_mm_s: float) -> tuple[str | None, str]:
    on: list[str] = []
    for side, points in feet.items():
        inside, outside = kernels.foot_over_plate(points, speeds[side], start, end, outline,
                                                  height_mm, speed_mm_s)
        if inside:
            if outside:
                return None, PARTLY_OFF
            on.append(side)
    if len(on) > 1:
        return None, TWO_FEET
    if not on:
        return None, NO_FOOT
    return on[0], ""


def gradient_weights(time_s: np.ndarray) -> np.ndarray:
    """``numpy.gradient``'s weights at the inner times of ``time_s`` ``(n, 3)``
    (:func:`kernels.gradient_weights`), for :func:`point_speeds`."""
    weights = np.empty((len(time_s), 3))
    if len(time_s) >= 2:
        kernels.gradient_weights(np.ascontiguousarray(time_s, dtype=np.float64), weights)
    return weights


def point_speeds(points: np.ndarray, time_s: np.ndarray, *, weights: np.ndarray | None = None
                 ) -> np.ndarray:
    """Each point's speed ``(n, k)`` mm/s, by central differences (NaN where not seen);
    ``weights`` the differences' (:func:`gradient_weights` of ``time_s``), when several sets of
    points share the times."""
    if len(time_s) < 2:
        return np.zeros(points.shape[:2])
    if weights is None:
        weights = gradient_weights(time_s)
    out = np.empty(points.shape[:2])
    kernels.point_speeds(np.ascontiguousarray(points, dtype=np.float64),
                         np.ascontiguousarray(time_s, dtype=np.float64), weights, out)
    return out


def assign_contacts(geometries: list[PlateGeometry], normal_forces: list[np.ndarray],
                    feet: dict[str, np.ndarray], time_s: np.ndarray, *, up: np.ndarray,
                    threshold_n: float, height_mm: float, speed_mm_s: float,
                    by_hand: dict[int, str] | None = None,
                    refused: dict[int, str] | None = None,
                    speeds: dict[str, np.ndarray] | None = None) -> list[Contact]:
    """Every contact of every plate, assigned to a foot or left out with its reason.

    ``feet`` maps a side to its points ``(n, k, 3)`` (heel, toe, joint centres...); ``up`` is the
    lab's vertical; ``by_hand`` maps a plate's index in ``geometries`` to the side the lab file
    gives it ("none": never applied), which replaces the rule for that plate; ``refused`` maps
    a plate's index to why it cannot be used: its every contact is left out with that reason,
    whatever the lab file assigns; ``speeds`` the feet's points' (:func:`point_speeds`), when
    the caller has them."""
    n = len(normal_forces[0]) if normal_forces else 0
    feet = {side: np.ascontiguousarray(p, dtype=np.float64) for side, p in feet.items()}
    if speeds is None:
        weights = gradient_weights(time_s)
        speeds = {side: point_speeds(p, time_s, weights=weights) for side, p in feet.items()}
    out: list[Contact] = []
    for k, (geometry, fn) in enumerate(zip(geometries, normal_forces)):
        outline = _outline(geometry, up)
        for start, end in loaded_runs(fn, threshold_n):
            if refused and k in refused:
                out.append(Contact(k, start, end, None, f"the plate is refused: {refused[k]}"))
                continue
            if by_hand and k in by_hand:
                side = by_hand[k]
                out.append(Contact(k, start, end, None if side == "none" else side,
                                   "the lab file applies it to no foot" if side == "none"
                                   else "", by_hand=True))
                continue
            if start == 0:
                out.append(Contact(k, start, end, None, CUT_AT_START))
                continue
            if end == n:
                out.append(Contact(k, start, end, None, CUT_AT_END))
                continue
            judged, reason = _judge(outline, feet, speeds, start, end, height_mm, speed_mm_s)
            out.append(Contact(k, start, end, judged, reason))
    return out


def standing(points: np.ndarray, speeds: np.ndarray, up: np.ndarray, floor_mm: float, *,
             height_mm: float, speed_mm_s: float) -> np.ndarray:
    """The frames ``(n,)`` at which a foot stands on the floor anywhere, on a plate or off
    one: one of its points ``(n, k, 3)`` is lower than ``height_mm`` above the floor (the
    height ``floor_mm`` along ``up``) and slower than ``speed_mm_s`` (``speeds`` ``(n, k)``);
    the rule of a foot standing on a plate (the module's doc), without the plate's outline."""
    with np.errstate(invalid="ignore"):
        low = points @ up - floor_mm < height_mm
        slow = speeds < speed_mm_s
    return (low & slow).any(axis=1)


def over_unloaded(points: np.ndarray, geometry: PlateGeometry, up: np.ndarray,
                  normal_force: np.ndarray, *, threshold_n: float, height_mm: float
                  ) -> np.ndarray:
    """The frames ``(n,)`` at which one of a foot's points ``(n, k, 3)`` is over the plate,
    inside its outline and lower than ``height_mm`` above it, while the plate is unloaded
    (``normal_force`` below the threshold): the plate measures that the foot bears nothing."""
    o = _outline(geometry, up)
    rel = points - o.centre
    with np.errstate(invalid="ignore"):
        inside = ((np.abs(rel @ o.axes[:, 0]) <= o.half_x) & (np.abs(rel @ o.axes[:, 1]) <= o.half_y)
                  & (rel @ o.normal < height_mm)).any(axis=1)
    return inside & (np.abs(normal_force) < threshold_n)


def reaction_sign(force: np.ndarray, up: np.ndarray) -> float:
    """+1 or -1: the sign that makes a plate's reading the ground's reaction on the foot, which
    pushes up. Files differ on whether they store the load on the plate or its reaction; the
    physics does not, so the sign is taken from the loaded samples themselves."""
    total, _, _ = kernels.along_sums(np.ascontiguousarray(force, dtype=np.float64),
                                     np.ascontiguousarray(up, dtype=np.float64))
    return 1.0 if total >= 0 else -1.0


def foot_loads(contacts: list[Contact], forces: list[np.ndarray], cops: list[np.ndarray],
               free_moments: list[np.ndarray], sides: tuple[str, ...], n: int, *,
               up: np.ndarray, out: np.ndarray | None = None
               ) -> tuple[dict[str, FootLoad], list[Contact]]:
    """The ground's reaction on each foot from the assigned contacts (plate readings per
    frame: force on the plate, centre of pressure, free moment), and the contacts as applied: a
    contact that would put a second plate under a foot already loaded (only a hand-made
    assignment can) is left out instead. With ``out``, zeros ``(n, len(sides), 3, 3)``, the
    loads are written there, side ``s``'s force, point and free moment ``out[:, s]``."""
    signs = [reaction_sign(f, up) for f in forces]
    block = np.zeros((n, len(sides), 3, 3)) if out is None else out
    loads = {s: FootLoad(block[:, i, 0], block[:, i, 1], block[:, i, 2],
                         np.zeros(n, dtype=bool)) for i, s in enumerate(sides)}
    applied: list[Contact] = []
    for c in contacts:
        load = loads.get(c.side) if c.side else None
        rows = slice(c.start, c.end)
        if load is not None and load.loaded[rows].any():
            c = Contact(c.plate, c.start, c.end, None, SECOND_PLATE, c.by_hand)
            load = None
        if load is not None:
            load.force[rows] = signs[c.plate] * forces[c.plate][rows]
            load.cop[rows] = cops[c.plate][rows]
            load.free_moment[rows] = signs[c.plate] * free_moments[c.plate][rows]
            load.loaded[rows] = True
        applied.append(c)
    return loads, applied
