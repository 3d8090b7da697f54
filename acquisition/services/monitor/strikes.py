"""Foot strikes found live, frame by frame, by the batch's rule (Zeni et al. 2008, docs/gait.md):
a foot strikes when its heel is furthest ahead of the pelvis centre along the direction of
progression.

The batch sees the whole trial; live, the direction of progression is the pelvis's over the last
:attr:`LiveStrikes.WINDOW_S` seconds (its principal direction, signed by where it went), and a
maximum of the heel's lead counts once the signal has risen to it and fallen from it by the
batch's prominence (:data:`~mocaplab.processing.numerics.gait.PROMINENCE` of the signal's 5-95 %
range over the same window), at least a stride's minimum
(:data:`~mocaplab.processing.numerics.gait.MIN_STRIDE_S`) after the foot's last strike. The strike
is reported when it is confirmed (a fraction of a stride later) with the time of the maximum
itself, which is the batch's event. Nothing is reported before the window holds
:attr:`LiveStrikes.SPAN_S` of a foot's lead (more than a stride), so that the range it is
measured against is a stride's.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from mocaplab.processing.numerics.gait import MIN_STRIDE_S, MIN_TRAVEL_MM, PROMINENCE


@dataclass(frozen=True)
class Strike:
    side: str
    frame: int          # the device frame of the heel's furthest lead
    t_device_s: float   # and its time


class _Side:
    def __init__(self) -> None:
        self.rising = False                 # first a trough must be seen, then a rise
        self.best: tuple[float, float, int] | None = None   # (value, t, frame) of the extremum
        self.last_strike_t = -np.inf


class LiveStrikes:
    """Call once per frame with its number, device time, pelvis centre and heels (``side ->
    (3,)``, NaN where unseen): the strikes confirmed at this frame."""

    WINDOW_S = 3.0        # of pelvis travel for the direction, of signal for its range
    SPAN_S = 1.5          # the least of it that says what a stride's range is (over a stride)
    REFRESH_S = 0.1       # how often the direction and the range are worked out again

    def __init__(self, sides: tuple[str, ...] = ("L", "R")) -> None:
        self._start(sides)

    def _start(self, sides) -> None:
        """Everything learnt so far forgotten: at start, and when the device's clock starts
        again (a tracker rebooted or reconnected: a new count, whose times are not comparable
        with the old ones)."""
        self._t: float | None = None
        self.sides = {s: _Side() for s in sides}
        self._pelvis: deque[tuple[float, np.ndarray]] = deque()
        self._lead: dict[str, deque[tuple[float, float]]] = {s: deque() for s in sides}
        self._direction: np.ndarray | None = None
        self._prominence: dict[str, float] = {}
        self._refreshed = -np.inf

    def _refresh(self, t: float) -> None:
        self._refreshed = t
        pts = np.array([p for _, p in self._pelvis])
        self._direction = None
        if len(pts) >= 2:
            travel = pts[-1] - pts[0]
            if np.linalg.norm(travel) >= MIN_TRAVEL_MM:
                d = np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)[2][0]
                self._direction = d if d @ travel > 0 else -d
        for side, values in self._lead.items():
            if len(values) >= 3 and values[-1][0] - values[0][0] >= self.SPAN_S:
                lo, hi = np.percentile(np.array([a for _, a in values]), [5, 95])
                self._prominence[side] = PROMINENCE * (hi - lo)

    def __call__(self, frame: int, t: float, pelvis: np.ndarray,
                 heels: dict[str, np.ndarray]) -> list[Strike]:
        if self._t is not None and t < self._t:
            self._start(tuple(self.sides))    # the device's clock went back: a new count
        self._t = t
        if np.isfinite(pelvis).all():
            self._pelvis.append((t, np.asarray(pelvis, dtype=float)))
        while self._pelvis and self._pelvis[0][0] < t - self.WINDOW_S:
            self._pelvis.popleft()
        if t - self._refreshed >= self.REFRESH_S:
            self._refresh(t)
        d = self._direction
        if d is None or not np.isfinite(pelvis).all():
            return []
        found = []
        for side, heel in heels.items():
            if side not in self.sides or not np.isfinite(heel).all():
                continue
            lead = float((np.asarray(heel) - pelvis) @ d)
            values = self._lead[side]
            values.append((t, lead))
            while values and values[0][0] < t - self.WINDOW_S:
                values.popleft()
            strike = self._step(side, self.sides[side], frame, t, lead)
            if strike is not None:
                found.append(strike)
        return found

    def _step(self, side: str, s: _Side, frame: int, t: float, lead: float) -> Strike | None:
        prominence = self._prominence.get(side)
        if not prominence or prominence <= 0:
            return None
        if s.best is None:
            s.best = (lead, t, frame)
            return None
        best, best_t, best_frame = s.best
        if s.rising:
            if lead > best:
                s.best = (lead, t, frame)
            elif lead < best - prominence:        # risen to it and fallen from it: a strike
                s.rising, s.best = False, (lead, t, frame)
                if best_t - s.last_strike_t >= MIN_STRIDE_S:
                    s.last_strike_t = best_t
                    return Strike(side, best_frame, best_t)
        else:
            if lead < best:
                s.best = (lead, t, frame)
            elif lead > best + prominence:        # out of a trough: the next maximum counts
                s.rising, s.best = True, (lead, t, frame)
        return None
