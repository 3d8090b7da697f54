"""The daemon's stream: everything it sends out, in one order. Frames, events and the status are
journaled, then published, under one lock, so events go out before the next frame and a trial
holds exactly the frames published between its start and stop events.

:class:`Stream` is the one owner of what goes out: the publisher, the journal, whether a trial
is open and the frame numbers it holds, the last frame, the frame counters, and the recent frames kept for
digitising. The reader thread hands it each block read; the stream keeper its idle ticks; the
daemon reads its figures for the status."""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ...bus import schema
from ...bus.journal import JournalWriter
from ...bus.messages import TOPIC_EVENT, TOPIC_FRAME, encode_frames
from ...bus.sockets import Publisher
from ...protocol.frame import FrameBlock
from .commands import stop_event
from .eventstream import EventStream
from .trials import JOURNAL, TrialBook

log = logging.getLogger(__name__)


def give_sinks(sinks: list, frames: list) -> None:
    """Each frame to each sink; a sink that fails is dropped from ``sinks`` (and said), never
    the stream."""
    for sink in tuple(sinks):
        try:
            for frame in frames:
                sink(frame)
        except Exception as exc:  # a sink's failure must not stop the stream
            sinks.remove(sink)    # (a copy is iterated: the next sink still runs)
            log.error("frame sink %s failed and is dropped: %s", sink, exc)


class RecentFrames:
    """The last frames, for digitisation: two still windows and a second more (``span_ns``), as
    the blocks they came in (arrays: nothing for the garbage collector to walk)."""

    def __init__(self, span_ns: int) -> None:
        self.span_ns = span_ns
        self.blocks: collections.deque = collections.deque(maxlen=20_000)

    def add(self, block: FrameBlock) -> None:
        self.blocks.append(block)
        newest = int(block.t_host_ns[-1])
        while newest - int(self.blocks[0].t_host_ns[-1]) > self.span_ns:
            self.blocks.popleft()

    def silent_for(self) -> float | None:
        """Seconds since the newest frame was received (host monotonic clock; None before the
        first)."""
        blocks = self.blocks
        if not blocks:
            return None
        return (time.monotonic_ns() - int(blocks[-1].t_host_ns[-1])) / 1e9

    def since(self, since_ns: int) -> list:
        """The frames received since ``since_ns`` (host monotonic clock), for a landmark's
        capture (from any thread: the blocks are copied first)."""
        return [f for block in list(self.blocks) if int(block.t_host_ns[-1]) >= since_ns
                for f in block.frames() if f.t_host_ns >= since_ns]


class TrialFrames:
    """The device numbers of the frames an open trial holds, in the order published (8 bytes a
    frame, in chunks), after bus sequence number ``after_seq``: where a stop at a frame already
    past cuts it."""

    def __init__(self, after_seq: int) -> None:
        self.after_seq = after_seq
        self._chunks: list[np.ndarray] = []

    def add(self, numbers: np.ndarray) -> None:
        self._chunks.append(np.array(numbers, dtype=np.int64))

    def cut(self, at_frame: int | None) -> tuple[int, int | None, int | None]:
        """Where the trial ends when its last frame is numbered at most ``at_frame`` (None: all
        it holds): the bus sequence number of its last frame (``after_seq`` when it holds none),
        its first and last device numbers (None when none)."""
        numbers = np.concatenate(self._chunks) if self._chunks else np.empty(0, dtype=np.int64)
        held = len(numbers)
        if at_frame is not None:
            past = np.flatnonzero(numbers > at_frame)
            held = int(past[0]) if len(past) else held
        if not held:
            return self.after_seq, None, None
        return self.after_seq + held, int(numbers[0]), int(numbers[held - 1])


class Stream:
    """What goes out, in order (see the module's doc). ``frame_sinks`` are given each frame
    after it is out (LSL); ``recent`` keeps the last frames."""

    def __init__(self, publisher: Publisher, journal: JournalWriter, journal_path: Path, *,
                 trials: TrialBook, events: EventStream, recent: RecentFrames,
                 frame_sinks: list) -> None:
        self.publisher = publisher
        self.journal = journal
        self.journal_path = journal_path
        self.trials = trials
        self.events = events
        self.recent = recent
        self.frame_sinks = frame_sinks
        self._lock = threading.Lock()
        self._closed = False                  # the journal is closed: nothing more goes out
        self._trial: TrialFrames | None = None    # between trial_start and trial_stop
        self.last_frame: int | None = None
        self.frames = 0
        self.journal_errors = 0

    def take(self, blocks: list[FrameBlock]) -> bool:
        """Blocks the reader read: the events posted before them, then each block; False once
        the stream is closed (the reader stops)."""
        with self._lock:
            if self._closed:
                return False
            self._events_out()               # posted before these frames: out before them
            for block in blocks:
                self._frames(block)
            return True

    def tick(self, status: Callable[[], schema.Status] | None) -> None:
        """The stream keeper's turn: events posted while no frame comes, and ``status()`` when
        one is due."""
        with self._lock:
            self._events_out()
            if status is not None:
                self.publisher.status(status())

    def close(self) -> None:
        """What is left goes out; the journal closed, flushed. Nothing goes out after."""
        with self._lock:
            self._closed = True
            try:
                self._events_out()
            finally:
                self.journal.close()

    def _emit(self, parts: list[bytes], *, flush: bool = False) -> None:
        """Journal (and with ``flush`` write it to disk), then publish. The journal reaches the
        disk in fsynced chunks, written by the journal's own thread so that the stream never
        waits for the disk; a SIGKILL can lose the chunks not yet on disk (at most 200 records
        or 0.25 s each, normally the last one) after subscribers saw them; with ``flush``
        (events) nothing published before is lost."""
        try:
            self.journal.append(parts)
            if flush:
                self.journal.flush()
        except OSError as exc:
            self.journal_errors += 1
            reason = f"cannot write the journal {self.journal_path}: {exc}"
            self.trials.refuse(JOURNAL, reason)
            log.error("%s", reason)
        self.publisher.send(parts)

    def _frames(self, block: FrameBlock) -> None:
        """Frames read together out as one message: split where a scheduled stop falls inside
        them, the stop published between the two parts."""
        due = self.trials.due(block.frame_number) if self._trial is not None else None
        if due is not None:                     # the scheduled stop: before the first past it
            first_past, trial = due
            if first_past:
                self._frames_out(block.rows(slice(0, first_past)))
            self._event_out(stop_event(trial), None)
            block = block.rows(slice(first_past, None))
        self._frames_out(block)

    def _frames_out(self, block: FrameBlock) -> None:
        """Journaled and published, then given to the frame sinks."""
        n = len(block)
        self.frames += n
        self.last_frame = int(block.frame_number[-1])
        self.recent.add(block)
        if self._trial is not None:
            self._trial.add(block.frame_number)
        self._emit(encode_frames(block, self.publisher.next_seq(TOPIC_FRAME, n)))
        if self.frame_sinks:                     # LSL: after the bus, never in its way
            give_sinks(self.frame_sinks, block.frames())

    def _events_out(self) -> None:
        """Events go out in sequence with the frames: each names the last frame published
        before it (``frame_seq``, ``after_frame``) and the journal that holds them. A trial holds
        exactly the frames published between its start and stop events, so its boundaries are
        decided here, in stream order: ``trial_stop`` carries the trial's ``first_frame`` and
        ``last_frame`` (None when it holds no frame), and so does the reply to ``stop_trial``.
        A stop at a frame already past (``at_frame``) ends the trial there: its ``frame_seq``
        and ``after_frame`` are the trial's last frame, not the last published."""
        for event, waiter in self.events.waiting():
            self._event_out(event, waiter)

    def _event_out(self, event: schema.AnyEvent, waiter) -> None:
        pub = self.publisher
        stamps = {"frame_seq": pub.seq[TOPIC_FRAME], "after_frame": self.last_frame}
        if isinstance(event, schema.TrialStart):
            self._trial = TrialFrames(pub.seq[TOPIC_FRAME])
        elif isinstance(event, schema.TrialStop):
            if self._trial is not None:
                end_seq, first, last = self._trial.cut(event.at_frame)
                if event.at_frame is not None:
                    stamps = {"frame_seq": end_seq, "after_frame": last}
            else:
                first = last = None
            stamps.update(first_frame=first, last_frame=last)
            self._trial = None
        seq = pub.next_seq(TOPIC_EVENT)
        out = schema.published(event, v=schema.EVENTS_VERSION, seq=seq,
                               journal=str(self.journal_path),
                               journal_offset=self.journal.size, **stamps)
        # flushed: a trial's frames are on disk before anyone hears of its end
        self._emit([TOPIC_EVENT, schema.encode_event(out)], flush=True)
        self.events.published(out, waiter)


