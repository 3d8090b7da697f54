"""A trial as the recorder captures and assembles it: frame messages turned into rows of
float64 arrays as they arrive, with no Python object per frame, so a trial's memory is its size
in numbers; at its end, the frames the bus lost taken from the daemon's journal, and the whole
trial in sequence order."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import InitVar, dataclass, field

import numpy as np

from mocaplab.processing.records import Trial
from mocaplab.shared.errors import MocapError

from ...bus.journal import journal_event, read_messages
from ...bus.messages import TOPIC_EVENT, TOPIC_FRAME, frame_count
from ...bus.rows import FrameRows
from ...bus.schema import TrialRef, TrialStart
from ...protocol.frame import FrameBlock

log = logging.getLogger(__name__)


class TrialBuffer:
    """A trial's frames as arrays, grown in chunks: ``(seq, frame, t_host_ns)`` int64 and
    ``(t_device_s, markers...)`` float64 per row. Memory is the trial's size in numbers."""

    CHUNK = 4096

    def __init__(self, width: int) -> None:
        self.width = width
        self._ints: list[np.ndarray] = []
        self._floats: list[np.ndarray] = []
        self._fill = self.CHUNK
        self.last_seq = 0

    def __len__(self) -> int:
        return (len(self._ints) - 1) * self.CHUNK + self._fill if self._ints else 0

    def append(self, seqs: np.ndarray, block: FrameBlock, rows: np.ndarray) -> None:
        """The frames of ``block`` with sequence numbers ``seqs``, their marker ``rows``."""
        done = 0
        while done < len(seqs):
            if self._fill == self.CHUNK:
                self._ints.append(np.empty((self.CHUNK, 3), dtype=np.int64))
                self._floats.append(np.empty((self.CHUNK, 1 + self.width)))
                self._fill = 0
            k = self._fill
            take = min(self.CHUNK - k, len(seqs) - done)
            part = slice(done, done + take)
            ints, floats = self._ints[-1], self._floats[-1]
            ints[k:k + take, 0] = seqs[part]
            ints[k:k + take, 1] = block.frame_number[part]
            ints[k:k + take, 2] = block.t_host_ns[part]
            floats[k:k + take, 0] = block.t_device_s[part]
            floats[k:k + take, 1:] = rows[part]
            self._fill += take
            done += take
        if len(seqs):
            self.last_seq = max(self.last_seq, int(seqs.max()))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Every row, in sequence order, each sequence number once."""
        if not self._ints:
            return np.empty((0, 3), dtype=np.int64), np.empty((0, 1 + self.width))
        ints = np.concatenate(self._ints)[:len(self)]
        floats = np.concatenate(self._floats)[:len(self)]
        _, first = np.unique(ints[:, 0], return_index=True)   # sorted by seq
        return ints[first], floats[first]

    def seqs(self) -> np.ndarray:
        """The sequence numbers held (in arrival order), without copying the rows."""
        if not self._ints:
            return np.empty(0, dtype=np.int64)
        return np.concatenate([c[:, 0] for c in self._ints])[:len(self)]


@dataclass
class OpenTrial:
    subject: str
    name: str
    after_seq: int                    # frames with a larger seq belong to the trial
    journal: str | None
    t_wall_ns: int
    width: InitVar[int]               # numbers per row: the buffer's
    journal_offset: int = 0           # where its start event stands in the journal
    buffer: TrialBuffer = field(init=False)
    # the force plates' samples of its frames (a tracker that streams plates): (seqs, values,
    # the plates' layout) per block
    plate_blocks: list = field(default_factory=list)

    def __post_init__(self, width: int) -> None:
        self.buffer = TrialBuffer(width)

    def take(self, seq: int, block: FrameBlock, rows: FrameRows) -> None:
        """The frames of a message (the first with sequence number ``seq``) that come after
        the trial's start, as ``rows`` makes them."""
        seqs = seq + np.arange(len(block))
        if seqs[0] <= self.after_seq:
            keep = seqs > self.after_seq
            block, seqs = block.rows(keep), seqs[keep]
        if len(block):
            self.buffer.append(seqs, block, rows.rows(block))
            if block.layout.plates:
                self.plate_blocks.append((seqs, block.plate_values().copy(),
                                          block.layout.plates))


def trial_times(t_device_s: np.ndarray, t_host_ns: np.ndarray) -> np.ndarray:
    """Seconds from the first frame on the device clock, bridged by the host clock where the
    device clock restarted (a reboot mid-trial: the device time does not increase)."""
    t = np.asarray(t_device_s, dtype=float) - (t_device_s[0] if len(t_device_s) else 0.0)
    breaks = np.flatnonzero(np.diff(t) <= 0) + 1
    for k in breaks:        # each restart: carry on from the frame before, by the host clock
        shift = t[k - 1] + (t_host_ns[k] - t_host_ns[k - 1]) / 1e9 - t[k]
        t[k:] += shift
    return t


def fill_from_journal(trial: OpenTrial, last_seq: int,
                      add: Callable[[OpenTrial, dict, list[bytes]], None]) -> int:
    """The trial's frames up to ``last_seq`` that the bus lost, read from the daemon's journal
    from the trial's start (``add(trial, header, parts)`` takes each message that holds one:
    the buffer keeps each sequence number once); how many were found. Frames neither on the
    bus nor in the journal are logged."""
    have = set(trial.buffer.seqs().tolist())
    missing = set(range(trial.after_seq + 1, last_seq + 1)) - have
    if not missing or not trial.journal:
        return 0
    found = 0
    try:
        for parts, h in read_messages(trial.journal, start=trial.journal_offset):
            if parts[0] == TOPIC_FRAME:
                held = missing.intersection(range(h["seq"], h["seq"] + frame_count(h)))
                if held:
                    add(trial, h, parts)
                    missing -= held
                    found += len(held)
                    if not missing:
                        break
    except (OSError, ValueError, MocapError) as exc:
        log.error("cannot read the journal %s: %s", trial.journal, exc)
    if missing:
        log.error("%s of %s: %d frame(s) neither on the bus nor in the journal", trial.name,
                  trial.subject, len(missing))
    return found


def trial_in_journal(journal: str, current: TrialRef, events: list, open_trial: Callable,
                     add: Callable) -> tuple[TrialStart | None, OpenTrial | None]:
    """The daemon's open trial ``current`` rebuilt from its journal: its ``trial_start`` among
    the daemon's ``events`` (for where it stands in the journal), and the trial opened by
    ``open_trial(event)`` with every frame after its start given to ``add(trial, header,
    parts)``; None for the trial if the journal does not hold its start (yet: the journal is
    written in chunks)."""
    def is_start(ev: object) -> bool:
        return isinstance(ev, TrialStart) and ev.subject == current.subject \
            and ev.trial == current.trial

    start = None
    for ev in events:
        if is_start(ev):
            start = ev
    offset = start.journal_offset if start is not None else 0
    opened: OpenTrial | None = None
    for parts, h in read_messages(journal, start=offset if isinstance(offset, int) else 0):
        if parts[0] == TOPIC_EVENT:
            ev = journal_event(journal, h)
            if is_start(ev):
                opened = open_trial(ev)
        elif parts[0] == TOPIC_FRAME and opened is not None:
            add(opened, h, parts)          # its frames after the trial's start
    return start, opened


def whole_trial(trial: OpenTrial, last_seq: int, marker_names: tuple[str, ...],
                n_markers: int | None = None) -> Trial | None:
    """The trial's frames up to ``last_seq``, in sequence order, as a :class:`Trial` with the
    columns ``marker_names`` (the buffer's): the first ``n_markers`` (default all) always, the
    others where some frame has them; None when it holds no frame."""
    n_markers = len(marker_names) if n_markers is None else n_markers
    ints, floats = trial.buffer.arrays()
    keep = ints[:, 0] <= last_seq
    ints, floats = ints[keep], floats[keep]
    if not len(ints):
        return None
    markers = floats[:, 1:].reshape(len(ints), -1, 3)
    # the lab's points past its markers are kept where the tracker named them at all
    cols = [i for i in range(len(marker_names))
            if i < n_markers or np.isfinite(markers[:, i, 0]).any()]
    return Trial(trial.name, ints[:, 1].copy(), trial_times(floats[:, 0], ints[:, 2]),
                 tuple(marker_names[i] for i in cols), markers[:, cols],
                 plates=recorded_plates(trial, ints[:, 0]))


def recorded_plates(trial: OpenTrial, seqs: np.ndarray) -> tuple:
    """The force plates of the trial's frames ``seqs`` (sorted), as the plates of the first
    block that had any (a block with other plates is left out, with a warning); a sample no
    frame brought is missing."""
    if not trial.plate_blocks:
        return ()
    from mocaplab.processing.formats.loads import lab_plate

    layout = trial.plate_blocks[0][2]
    values = np.full((len(seqs), sum(p.n_floats for p in layout)), np.nan)
    others = 0
    for got, v, lay in trial.plate_blocks:
        if lay != layout:
            others += len(got)
            continue
        idx = np.minimum(np.searchsorted(seqs, got), len(seqs) - 1)
        ok = seqs[idx] == got
        values[idx[ok]] = v[ok]
    if others:
        log.warning("%s of %s: %d frame(s) carried other force plates than the trial's first "
                    "and are saved without them", trial.name, trial.subject, others)
    plates, at = [], 0
    for p in layout:
        load = values[:, at:at + p.n_floats].reshape(-1, 6)
        at += p.n_floats
        plates.append(lab_plate(p.number, p.corners_mm, p.rate_hz, p.samples_per_frame,
                                load[:, :3], load[:, 3:]))
    return tuple(plates)
