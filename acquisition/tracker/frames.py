"""BX replies as the one frame type, many at a time: the bodies of consecutive replies, sorted
by layout (:func:`~..protocol.tracking.bx_groups`), become a
:class:`~..protocol.frame.FrameBlock`: each tool a body of the lab with its markers in order, and
the digitised landmarks the frames carry, computed for the whole block at once.

For each layout of reply a :class:`Plan` says once where every value goes (which bytes are
which float of the block, which are port statuses and frame numbers); a block is then one
gather of bytes per layout, whatever the number of replies.

Markers on tools come from BX option 0x0008 together with 0x0002: the marker-information nibbles
say which of the tool's markers were seen, and the positions are those markers in order. Without
marker information the positions are taken in marker order.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..protocol.frame import FRAME_INTS, POSE, FrameBlock, FrameLayout, quaternion_to_matrix
from ..protocol.tracking import (
    HANDLE_DISABLED,
    HANDLE_VALID,
    BxLayout,
    KnownLayouts,
    ToolLayout,
    bx_groups,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ToolSlot:
    """A port handle as the driver knows it: the body it is, and its marker count if known."""

    handle: int
    name: str
    n_markers: int | None = None


@dataclass(frozen=True)
class Stamps:
    """What the host adds to frames read together: its clocks at reception, the device rate,
    and whether the first of them follows a lost link or a reset."""

    t_host_ns: int
    t_wall_ns: int
    rate_hz: float
    gap: bool = False


class Numbering:
    """The device frame numbers delivered so far. A number below the last one is a counter that
    started again (the device rebooted, or the 32-bit counter wrapped) and is delivered; the last
    one is kept across a recovery, since a device whose link dropped counts on and its first
    frame on the new link may be the one delivered last on the old."""

    def __init__(self, stats) -> None:
        self.stats = stats                # repeated, skipped and frames are counted there
        self.last: int | None = None      # the last frame number delivered
        self.recovered = False            # a recovery since the last frame delivered
        self.restarts: list[int] = []     # where, in the numbers last given, a new count began

    def new(self, numbers: np.ndarray) -> np.ndarray:
        """Which replies of these frame ``numbers`` (-1: a reply without one, always new) are
        frames never delivered; :attr:`restarts` then says which of them begin a new count."""
        keep = np.ones(len(numbers), dtype=bool)
        self.restarts = []
        last = self.last
        for i, number in enumerate(numbers.tolist()):
            if number < 0:
                continue
            if number == last:
                self.stats.repeated += 1
                keep[i] = False
                continue
            if last is not None:
                if number > last:
                    self.stats.skipped += number - last - 1
                else:
                    log.warning("frame counter went from %d to %d%s: a new count", last, number,
                                " after the recovery" if self.recovered else "")
                    self.restarts.append(i)
            last = number
            self.recovered = False
        self.last = last
        self.stats.frames += int(keep.sum())
        return keep


def _markers_of(t: ToolLayout, slot: ToolSlot) -> tuple[int, list[tuple[int, int]]]:
    """A tool's number of markers, and which reported position is which of its markers."""
    reported = t.n_markers if t.markers >= 0 else 0
    n = slot.n_markers
    if t.marker_info is None:                # positions in marker order
        n = reported if n is None else n
        return n, [(j, j) for j in range(min(n, reported))]
    seen = [i for i, v in enumerate(t.marker_info) if v != 0]   # positions of those seen
    if n is None:
        n = max(reported, (seen[-1] + 1) if seen else 0)
    return n, [(j, k) for j, k in enumerate(seen[:reported]) if k < n]


def _bytes(offsets: list[int], width: int) -> np.ndarray:
    return (np.asarray(offsets, dtype=np.intp).reshape(-1, 1) + np.arange(width)).ravel()


class Plan:
    """Where the values of BX bodies of one layout go in a block (for given tools and
    landmarks)."""

    def __init__(self, bx: BxLayout, slots: Mapping[int, ToolSlot], virtual: tuple[str, ...]
                 ) -> None:
        names, counts, maps = [], [], []
        for t in bx.tools:
            slot = slots.get(t.handle) or ToolSlot(t.handle, f"tool{t.handle:02X}")
            n, pairs = _markers_of(t, slot)
            names.append(slot.name)
            counts.append(n)
            maps.append(pairs)
        self.layout = lay = FrameLayout(tuple(names), tuple(t.handle for t in bx.tools),
                                   tuple(counts), virtual)
        b = len(names)
        self.ints = np.zeros(lay.n_ints, dtype=np.int64)          # a row's constant part
        floats: list[int] = []
        fdst: list[int] = []
        words: list[int] = []
        wdst: list[int] = []
        self.frame_word = -1
        at = 1 + POSE * b
        for j, (t, pairs) in enumerate(zip(bx.tools, maps)):
            self.ints[FRAME_INTS + j] = 0 if t.status == HANDLE_VALID else \
                2 if t.status == HANDLE_DISABLED else 1
            if t.status == HANDLE_VALID and t.transform >= 0:
                floats += range(t.transform, t.transform + 32, 4)
                fdst += range(1 + POSE * j, 1 + POSE * (j + 1))
            if t.port_frame >= 0:
                first = self.frame_word < 0       # the frame number: the first tool's
                if first:
                    self.frame_word = len(words) + 1
                words += (t.port_frame, t.port_frame + 4)
                wdst += (FRAME_INTS + b + j, 0 if first else -1)
            for src, dst in pairs:
                floats += range(t.markers + 12 * src, t.markers + 12 * src + 12, 4)
                fdst += range(at + 3 * dst, at + 3 * dst + 3)
            at += 3 * counts[j]
        self.float_bytes, self.float_dst = _bytes(floats, 4), np.asarray(fdst, dtype=np.intp)
        self.word_bytes = _bytes(words, 4)
        keep = [i for i, d in enumerate(wdst) if d >= 0]
        self.word_src, self.word_dst = np.asarray(keep, dtype=np.intp), \
            np.asarray([wdst[i] for i in keep], dtype=np.intp)
        self.system_bytes = _bytes([bx.system], 2)
        self.n_strays = bx.n_strays if bx.strays >= 0 else 0
        self.stray_bytes = _bytes(list(range(bx.strays, bx.strays + 12 * self.n_strays, 4)), 4)

    def frame_numbers(self, rows: np.ndarray) -> np.ndarray | None:
        """The frame numbers of bodies of this layout (None: the replies carry none)."""
        if self.frame_word < 0:
            return None
        at = self.word_bytes[4 * self.frame_word:4 * self.frame_word + 4]
        return np.ascontiguousarray(rows[:, at]).view("<u4")[:, 0].astype(np.int64)


class FrameMaker:
    """BX bodies to frame blocks, the layouts and their plans kept from one call to the next
    (reset when the tools change)."""

    PLANS = 64

    def __init__(self, options: int, *, bit_order: str = "first") -> None:
        self.options, self.bit_order = options, bit_order
        self.known = KnownLayouts()
        self.plans: dict[tuple, Plan] = {}

    def groups(self, bodies: list[bytes]) -> list[tuple[BxLayout, np.ndarray, np.ndarray]]:
        return bx_groups(bodies, self.options, bit_order=self.bit_order, known=self.known)

    def plan(self, bx: BxLayout, slots: Mapping[int, ToolSlot], virtual: tuple[str, ...]
             ) -> Plan:
        key = (bx, tuple(slots.items()), virtual)
        plan = self.plans.get(key)
        if plan is None:
            if len(self.plans) >= self.PLANS:
                self.plans.clear()
            plan = self.plans[key] = Plan(bx, slots, virtual)
        return plan

    def numbers(self, groups, n: int, slots: Mapping[int, ToolSlot], virtual: tuple[str, ...]
                ) -> np.ndarray:
        """The frame numbers of the ``n`` bodies of ``groups`` (-1 for a body without one)."""
        out = np.full(n, -1, dtype=np.int64)
        for bx, at, rows in groups:
            got = self.plan(bx, slots, virtual).frame_numbers(rows)
            if got is not None:
                out[at] = got
        return out

    def blocks(self, groups, n: int, slots: Mapping[int, ToolSlot],
               landmarks: Mapping[str, tuple[str, Sequence[float]]], stamps: Stamps,
               keep: np.ndarray | None = None) -> list[FrameBlock]:
        """The ``n`` bodies of ``groups`` (those ``keep`` selects) as frame blocks in their
        order: one block, or a new one wherever the bodies or their marker counts change."""
        virtual = tuple(landmarks)
        parts = []
        if keep is not None:
            position = np.cumsum(keep) - 1
            n = int(keep.sum())
        for bx, at, rows in groups:
            if keep is not None:
                chosen = keep[at]
                if not chosen.all():
                    at, rows = at[chosen], rows[chosen]
                at = position[at]
            if len(at):
                parts.append((self.plan(bx, slots, virtual), at, rows))
        layouts = []
        label = np.empty(n, dtype=np.intp)
        for plan, at, _ in parts:
            if plan.layout not in layouts:
                layouts.append(plan.layout)
            label[at] = layouts.index(plan.layout)
        if len(layouts) == 1:
            return [_block(layouts[0], n, parts, landmarks, stamps)]
        cuts = np.flatnonzero(np.diff(label)) + 1
        out = []
        for start, end in zip(np.r_[0, cuts], np.r_[cuts, n]):
            run = []
            for plan, at, rows in parts:
                inside = (at >= start) & (at < end)
                if inside.any():
                    run.append((plan, at[inside] - start, rows[inside]))
            first = stamps if start == 0 else Stamps(stamps.t_host_ns, stamps.t_wall_ns,
                                                     stamps.rate_hz)
            out.append(_block(layouts[label[start]], int(end - start), run, landmarks, first))
        return out


def _block(lay: FrameLayout, n: int, parts, landmarks, stamps: Stamps) -> FrameBlock:
    ints = np.empty((n, lay.n_ints), dtype=np.int64)
    floats = np.full((n, lay.n_floats), np.nan)
    counts = np.zeros(n, dtype=np.int64)
    strays = []
    whole = len(parts) == 1 and n == len(parts[0][1])    # one layout, in order: no scatter
    for plan, at, rows in parts:
        where = slice(None) if whole else at
        ints[where] = plan.ints                   # frame number 0 where the replies have none
        if len(plan.float_dst):
            values = np.ascontiguousarray(rows[:, plan.float_bytes]).view("<f4")
            if whole:
                floats[:, plan.float_dst] = values
            else:
                floats[np.ix_(at, plan.float_dst)] = values
        if len(plan.word_bytes):
            words = np.ascontiguousarray(rows[:, plan.word_bytes]).view("<u4")
            if whole:
                ints[:, plan.word_dst] = words[:, plan.word_src]
            else:
                ints[np.ix_(at, plan.word_dst)] = words[:, plan.word_src]
        ints[where, 3] = np.ascontiguousarray(rows[:, plan.system_bytes]).view("<u2")[:, 0]
        if plan.n_strays:
            counts[at] = plan.n_strays
            strays.append((at, np.ascontiguousarray(rows[:, plan.stray_bytes]).view("<f4")
                           .reshape(len(at), -1, 3)))
    b = len(lay.names)
    ports = ints[:, FRAME_INTS + b:FRAME_INTS + 2 * b]
    ints[:, FRAME_INTS + 2 * b:] = (ports & 0x40) != 0
    ints[:, 1], ints[:, 2], ints[:, 4], ints[:, 5] = stamps.t_host_ns, stamps.t_wall_ns, 0, counts
    ints[0, 4] = int(stamps.gap)
    floats[:, 0] = ints[:, 0] / stamps.rate_hz
    all_strays = np.empty((int(counts.sum()), 3))
    if strays:
        first = np.cumsum(counts) - counts
        for at, values in strays:
            k = values.shape[1]
            all_strays[(first[at][:, None] + np.arange(k)).ravel()] = values.reshape(-1, 3)
    block = FrameBlock(lay, ints, floats, all_strays)
    if landmarks:
        _carry_landmarks(block, landmarks)
    return block


def _carry_landmarks(block: FrameBlock, marks: Mapping[str, tuple[str, Sequence[float]]]
                     ) -> None:
    """Digitised landmarks (``marks``: landmark -> carrying body, position in its frame, mm)
    carried by their body's pose, into the block's virtual markers; NaN while the body is not
    visible."""
    lay = block.layout
    at = block.floats.shape[1] - 3 * len(lay.virtual)
    pose, status = block.pose, block.status
    for k, (body, local) in enumerate(marks.values()):
        if body not in lay.names:
            continue                          # stays NaN
        j = lay.names.index(body)
        visible = status[:, j] == 0
        r = quaternion_to_matrix(pose[visible, j, :4])
        xyz = r @ np.asarray(local, dtype=float) + pose[visible, j, 4:7]
        block.floats[np.flatnonzero(visible)[:, None], at + 3 * k + np.arange(3)] = xyz
