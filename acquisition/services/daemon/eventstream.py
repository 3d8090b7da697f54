"""The daemon's events between the threads: posted by the command handlers, published by the
stream (before the next frame, or by the stream keeper when none comes), and kept as published
for ``events`` requests. The one owner of the events waiting, of those published, and of each
poster's wait for its own."""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Iterator

from ...bus.schema import AnyEvent, EventsPage


class EventStream:
    KEPT = 100_000          # events kept for ``events`` requests (a session has hundreds)
    PER_PAGE = 1_000        # events in one reply to ``events``, at most

    def __init__(self, gone: Callable[[], bool]) -> None:
        self._gone = gone                    # whether the stream that publishes is gone
        self._waiting: collections.deque = collections.deque()   # (event, waiter or None)
        self.posted = threading.Event()      # set when an event waits to go out
        self._lock = threading.Lock()
        self._kept: collections.deque = collections.deque(maxlen=self.KEPT)
        self._last = 0

    def post(self, event: AnyEvent, *, wait_s: float = 0.0) -> AnyEvent | None:
        """Hand ``event`` to the stream; with ``wait_s``, wait until it is published and return
        it as published (None if it was not in time, or the stream is gone)."""
        waiter = _Waiter() if wait_s else None
        self._waiting.append((event, waiter))
        self.posted.set()
        if waiter is None:
            return None
        deadline = time.monotonic() + wait_s
        while not waiter.done.wait(0.05):
            if self._gone() or time.monotonic() > deadline:
                return None
        return waiter.event

    def waiting(self) -> Iterator[tuple[AnyEvent, "_Waiter | None"]]:
        """The events waiting to go out, in the order posted (the stream, under its lock)."""
        while self._waiting:
            yield self._waiting.popleft()

    def published(self, event: AnyEvent, waiter: "_Waiter | None") -> None:
        """``event`` is out, as published (its sequence number set); its poster is told."""
        with self._lock:
            self._kept.append(event)
            self._last = event.seq or self._last
        if waiter is not None:
            waiter.event = event
            waiter.done.set()

    def page(self, after: int) -> EventsPage:
        """The events published after event ``after``, a page of them."""
        with self._lock:
            kept = list(self._kept)
            last = self._last
        found = [e for e in kept if (e.seq or 0) > after][:self.PER_PAGE]
        return EventsPage(events=found, first_kept=kept[0].seq if kept else None, last=last)


class _Waiter:
    __slots__ = ("done", "event")

    def __init__(self) -> None:
        self.done = threading.Event()
        self.event: AnyEvent | None = None
