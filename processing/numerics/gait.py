"""Gait events and cycles from marker trajectories (docs/gait.md).

Event detection is the coordinate-based method of Zeni, Richards and Higginson (2008), *Two
simple methods for determining gait events during treadmill and overground walking using
kinematic data*, Gait & Posture 27(4):710-714: along the direction of progression, a foot
strikes when its heel is furthest ahead of the pelvis centre, and comes off the floor when its
toe is furthest behind it. The direction of progression is found from the pelvis trajectory
(its principal direction, signed by where it went), whichever lab axis that is and whichever way
the subject walks.

An extremum counts only where the signal falls away from it on both sides by a stride's share of
its range within the same run of valid samples: a partial stride at a trial's edge or beside a
gap gives no event. Pure numpy and scipy; nothing here reads or writes files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocaplab.shared.errors import GaitError

from .signal import resample_between

FOOT_STRIKE, FOOT_OFF = "foot_strike", "foot_off"
MIN_TRAVEL_MM = 300.0            # a pelvis that moves less is not walking over ground
PROMINENCE = 0.3                 # of the signal's 5-95 % range: a stride's excursion, not noise
MIN_STRIDE_S = 0.5               # two strikes of one foot are at least this far apart



@dataclass(frozen=True)
class GaitEvent:
    side: str            # "L" or "R"
    event: str           # FOOT_STRIKE or FOOT_OFF
    index: int           # the trial's row
    time_s: float
    source: str          # "detected" or "file"


@dataclass(frozen=True)
class Cycle:
    """One complete gait cycle of one side: foot strike to the next foot strike."""

    side: str
    number: int
    start: int                   # row of the first foot strike
    end: int                     # row of the next one
    start_s: float
    end_s: float
    foot_off_pct: float          # the side's foot off, in % of the cycle (NaN if not seen)
    stride_length_mm: float      # the heel's travel along the progression, landed to landed

    @property
    def stride_time_s(self) -> float:
        return self.end_s - self.start_s

    @property
    def speed_m_s(self) -> float:
        return self.stride_length_mm / 1000.0 / self.stride_time_s


def progression(pelvis: np.ndarray) -> np.ndarray:
    """The unit direction of travel ``(3,)`` of a pelvis trajectory ``(n, 3)`` (NaN rows
    allowed). Raises :class:`GaitError` when the pelvis does not travel."""
    ok = np.isfinite(pelvis).all(axis=1)
    if ok.sum() < 2:
        raise GaitError("the pelvis centre is never seen")
    p = pelvis[ok]
    travel = p[-1] - p[0]
    if np.linalg.norm(travel) < MIN_TRAVEL_MM:
        raise GaitError(f"the pelvis travels {np.linalg.norm(travel):.0f} mm over the trial, "
                        f"less than {MIN_TRAVEL_MM:g} mm: no direction of progression (not "
                        f"walking over ground)")
    centred = p - p.mean(axis=0)
    direction = np.linalg.svd(centred, full_matrices=False)[2][0]
    return direction if direction @ travel > 0 else -direction


def _runs(ok: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of each run of True."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def extrema(signal: np.ndarray, rate_hz: float, *, maxima: bool) -> np.ndarray:
    """Rows of the stride extrema of ``signal`` (maxima, or minima), NaN samples splitting it."""
    from scipy.signal import find_peaks  # here: importing scipy.signal costs a live process 1.3 s

    ok = np.isfinite(signal)
    if ok.sum() < 3:
        return np.empty(0, dtype=np.int64)
    lo, hi = np.percentile(signal[ok], [5, 95])
    prominence = PROMINENCE * (hi - lo)
    if prominence <= 0:
        return np.empty(0, dtype=np.int64)
    out = []
    s = signal if maxima else -signal
    for a, b in _runs(ok):
        if b - a < 3:
            continue
        peaks, _ = find_peaks(s[a:b], prominence=prominence,
                              distance=max(1, int(MIN_STRIDE_S * rate_hz)))
        out.extend(a + peaks)
    return np.asarray(out, dtype=np.int64)


def detect_events(time_s: np.ndarray, pelvis: np.ndarray, heel: dict[str, np.ndarray],
                  toe: dict[str, np.ndarray], *, direction: np.ndarray | None = None
                  ) -> list[GaitEvent]:
    """Foot strikes and foot offs of each side (Zeni et al. 2008), in time order. ``pelvis`` is
    the pelvis centre ``(n, 3)``, ``heel`` and ``toe`` map ``"L"``/``"R"`` to ``(n, 3)``;
    ``direction`` is the progression when already known (:func:`progression`)."""
    t = np.asarray(time_s, dtype=float)
    if len(t) < 3:
        return []
    rate = 1.0 / float(np.median(np.diff(t)))
    d = progression(pelvis) if direction is None else direction
    events = []
    for side in sorted(heel):
        ahead = (heel[side] - pelvis) @ d
        for i in extrema(ahead, rate, maxima=True):
            events.append(GaitEvent(side, FOOT_STRIKE, int(i), float(t[i]), "detected"))
        behind = (toe[side] - pelvis) @ d
        for i in extrema(behind, rate, maxima=False):
            events.append(GaitEvent(side, FOOT_OFF, int(i), float(t[i]), "detected"))
    return sorted(events, key=lambda e: (e.time_s, e.side, e.event))


def file_events(time_s: np.ndarray, marks) -> list[GaitEvent]:
    """A trial's own events (a C3D's EVENT group: ``Foot Strike``/``Foot Off`` on ``Left`` or
    ``Right``) as gait events at the nearest row; others, and those outside the trial, are left
    out."""
    t = np.asarray(time_s, dtype=float)
    kinds = {"foot strike": FOOT_STRIKE, "foot off": FOOT_OFF}
    sides = {"left": "L", "right": "R"}
    out = []
    step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    for e in marks:
        kind, side = kinds.get(e.label.strip().lower()), sides.get(e.context.strip().lower())
        if kind is None or side is None or not (t[0] - step / 2 <= e.time_s <= t[-1] + step / 2):
            continue
        i = int(np.clip(np.searchsorted(t, e.time_s), 1, len(t) - 1))
        i = i - 1 if abs(t[i - 1] - e.time_s) <= abs(t[i] - e.time_s) else i
        out.append(GaitEvent(side, kind, i, float(e.time_s), "file"))
    return sorted(out, key=lambda e: (e.time_s, e.side, e.event))


LANDED_S = 0.1                   # a heel's place after a strike: its median over this long


def _landed(heel: np.ndarray, strike: GaitEvent, rate_hz: float | None = None) -> np.ndarray:
    """Where the heel stands after ``strike``: its median position over the first 0.1 s from
    the strike's row (the row itself may be the last of the swing, the heel still moving)."""
    n = max(3, int(round(LANDED_S * (rate_hz or 100.0))))
    return np.nanmedian(heel[strike.index:strike.index + n], axis=0)


def cycles(events: list[GaitEvent], heel: dict[str, np.ndarray], direction: np.ndarray,
           rate_hz: float | None = None) -> list[Cycle]:
    """Every complete cycle of each side: a foot strike to the side's next foot strike, with the
    side's foot off between them."""
    out = []
    for side in sorted({e.side for e in events}):
        strikes = [e for e in events if e.side == side and e.event == FOOT_STRIKE]
        offs = [e for e in events if e.side == side and e.event == FOOT_OFF]
        for k, (a, b) in enumerate(zip(strikes, strikes[1:]), start=1):
            off = next((o for o in offs if a.time_s < o.time_s < b.time_s), None)
            pct = np.nan if off is None else 100.0 * (off.time_s - a.time_s) / (b.time_s - a.time_s)
            length = float(abs((_landed(heel[side], b, rate_hz) - _landed(heel[side], a, rate_hz))
                               @ direction))
            out.append(Cycle(side, k, a.index, b.index, a.time_s, b.time_s, float(pct), length))
    return out


@dataclass(frozen=True)
class CycleTiming:
    """A cycle's step time and double support, from the other side's events within it."""

    step_time_s: float           # the other foot's strike to this one's (the step this strike ends)
    double_support_pct: float    # both feet on the floor, % of the cycle


def cadence_steps_per_min(stride_time_s: float) -> float:
    """Steps a minute of strides that take ``stride_time_s``: two steps a stride, so
    ``120 / stride_time_s``; NaN for a stride time that is not a positive number."""
    return 120.0 / stride_time_s if stride_time_s > 0 else float("nan")


def timing(cycle: Cycle, events: list[GaitEvent]) -> CycleTiming:
    """Step time and double support of ``cycle`` (NaN where an event is not seen)."""
    other = "L" if cycle.side == "R" else "R"
    strikes = [e.time_s for e in events if e.side == other and e.event == FOOT_STRIKE]
    offs = [e.time_s for e in events if e.side == other and e.event == FOOT_OFF]
    own_off = cycle.start_s + cycle.foot_off_pct / 100.0 * cycle.stride_time_s
    before = [s for s in strikes if s < cycle.start_s]
    step = cycle.start_s - before[-1] if before else np.nan
    # initial double support: this strike to the other foot's off; terminal: the other foot's
    # strike to this foot's off
    first_off = next((o for o in offs if cycle.start_s < o < own_off), np.nan)
    mid_strike = next((s for s in strikes if first_off < s < own_off), np.nan)
    support = (first_off - cycle.start_s) + (own_off - mid_strike)
    return CycleTiming(float(step), float(100.0 * support / cycle.stride_time_s))


def joint_side(joint: str) -> str | None:
    """The side a joint belongs to by its name (``RKnee`` -> ``R``), or None for both."""
    return joint[0] if len(joint) > 1 and joint[0] in "LR" and joint[1].isupper() else None


@dataclass
class GaitResult:
    """A gait trial's events, complete cycles, their timing and the joint curves per cycle
    ``(cycles, 101, joints, 3)``; the segment angles per cycle ``(cycles, 101, variables)``
    where the lab names the segments (:func:`segment_cycles`)."""

    events: list[GaitEvent]
    cycles: list[Cycle]
    timings: list[CycleTiming]
    curves: np.ndarray
    source: str                  # where the events came from: "file" or "detected"
    direction: np.ndarray | None = None      # the progression (unit, lab axes)
    segment_names: tuple[str, ...] = ()
    segment_curves: np.ndarray | None = None


UNIT_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
             "+z": (0, 0, 1), "-z": (0, 0, -1)}


def progression_frame(direction: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The frame segments are measured against ``(3, 3)``, its columns: x to the subject's
    right, y up, z backwards (against the progression, made horizontal)."""
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    ahead = direction - (direction @ up) * up
    z = -ahead / np.linalg.norm(ahead)
    return np.column_stack([np.cross(up, z), up, z])


def pelvis_angles(rotation: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Tilt, obliquity and rotation ``(n, 3)`` in degrees of a pelvis whose technical frame
    stands as the progression frame does (x right, y up, z back) in neutral: the Cardan x-z-y
    angles ``(a, b, c)`` of ``frame^T R`` (``Rx(a) Rz(b) Ry(c)``), signed for the right side as
    clinicians read them: tilt ``-a`` (anterior positive), obliquity ``b`` (the right side up),
    rotation ``c`` (the right side forward). The left side's obliquity and rotation are the
    negatives."""
    rel = np.einsum("ji,njk->nik", frame, rotation)
    b = np.arcsin(np.clip(-rel[:, 0, 1], -1.0, 1.0))
    a = np.arctan2(rel[:, 2, 1], rel[:, 1, 1])
    c = np.arctan2(rel[:, 0, 2], rel[:, 0, 0])
    return np.degrees(np.column_stack([-a, b, c]))


def foot_progression(rotation: np.ndarray, frame: np.ndarray, forward: np.ndarray,
                     side: str) -> np.ndarray:
    """The foot progression angle ``(n,)`` in degrees: the foot's ``forward`` axis (in its own
    technical frame) against the direction of progression in the horizontal plane, positive
    when it points out (to the right for the right foot, to the left for the left)."""
    f = rotation @ np.asarray(forward, dtype=float)          # (n, 3) lab
    p = f @ frame                                            # (x right, y up, z back)
    out = np.degrees(np.arctan2(p[:, 0], -p[:, 2]))
    return out if side == "R" else -out


def segment_cycles(time_s: np.ndarray, result: "GaitResult", names: tuple[str, ...],
                   pelvis: np.ndarray | None, feet: dict[str, np.ndarray]) -> np.ndarray:
    """The segment angles over each cycle ``(cycles, 101, len(names))``: the pelvis's with
    the cycle's side's signs, each foot's progression on its own side's cycles (NaN on the
    other's). ``pelvis`` is :func:`pelvis_angles` of the right side, ``feet`` each side's
    :func:`foot_progression`."""
    out = np.full((len(result.cycles), 101, len(names)), np.nan)
    for i, c in enumerate(result.cycles):
        k = 0
        if pelvis is not None:
            signs = np.array([1.0, 1.0, 1.0]) if c.side == "R" else np.array([1.0, -1.0, -1.0])
            out[i, :, :3] = normalise_cycle(time_s, pelvis * signs, c)
            k = 3
        for j, name in enumerate(names[k:], start=k):
            side = name[0]
            if side == c.side and side in feet:
                out[i, :, j] = normalise_cycle(time_s, feet[side][:, None], c)[:, 0]
    return out


def normalise_cycle(time_s: np.ndarray, angles: np.ndarray, cycle: Cycle, points: int = 101
                    ) -> np.ndarray:
    """``angles`` ``(n, joints, 3)`` over the cycle, from its foot strike to the next, at
    ``points`` instants."""
    return resample_between(time_s, angles, cycle.start_s, cycle.end_s, points)


MATCH_S = 0.25                   # a detected event this close to a plate's is the same event


def calibrated_events(detected: list[GaitEvent], plate: list[GaitEvent], time_s: np.ndarray
                      ) -> list[GaitEvent]:
    """The plate's events, and the detected events calibrated on them: each plate event
    replaces the detected event of its side and kind nearest it (within :data:`MATCH_S`); every
    other detected event moves by the mean offset, plate minus detected, of its kind's matched
    pairs (source ``calibrated``), or stays as detected where no plate event gives its kind
    one."""
    t = np.asarray(time_s, dtype=float)
    matched: set[int] = set()
    offsets: dict[str, list[float]] = {FOOT_STRIKE: [], FOOT_OFF: []}
    for p in plate:
        near = [(abs(d.time_s - p.time_s), k) for k, d in enumerate(detected)
                if d.side == p.side and d.event == p.event and k not in matched]
        if near and min(near)[0] <= MATCH_S:
            k = min(near)[1]
            matched.add(k)
            offsets[p.event].append(p.time_s - detected[k].time_s)
    out = list(plate)
    step = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    for k, d in enumerate(detected):
        if k in matched or any(p.side == d.side and p.event == d.event and
                               abs(p.time_s - d.time_s) <= MATCH_S for p in plate):
            continue
        shift = offsets[d.event]
        if not shift:
            out.append(d)
            continue
        when = d.time_s + float(np.mean(shift))
        if not t[0] <= when <= t[-1]:
            continue
        i = int(np.clip(np.rint((when - t[0]) / step), 0, len(t) - 1))
        out.append(GaitEvent(d.side, d.event, i, when, "calibrated"))
    return sorted(out, key=lambda e: (e.time_s, e.side, e.event))


def analyse(time_s: np.ndarray, angles: np.ndarray, pelvis: np.ndarray,
            heel: dict[str, np.ndarray], toe: dict[str, np.ndarray], *,
            own_events: list[GaitEvent] | None = None,
            plate_events: list[GaitEvent] | None = None) -> GaitResult:
    """A gait trial from its pelvis centre, heel and toe points and joint angles: the trial's own
    events when given (and not empty); else the force plates' events with the detected ones
    calibrated on them (:func:`calibrated_events`) when the plates give any; else detected
    ones."""
    d = progression(pelvis)
    if own_events:
        events, source = own_events, "file"
    else:
        events = detect_events(time_s, pelvis, heel, toe, direction=d)
        source = "detected"
        if plate_events:
            events, source = calibrated_events(events, plate_events, time_s), "force_plate"
    t = np.asarray(time_s, dtype=float)
    rate = 1.0 / float(np.median(np.diff(t))) if len(t) > 1 else None
    found = cycles(events, heel, d, rate)
    curves = np.stack([normalise_cycle(time_s, angles, c) for c in found]) if found else \
        np.empty((0, 101) + angles.shape[1:])
    return GaitResult(events, found, [timing(c, events) for c in found], curves, source,
                      direction=d)
