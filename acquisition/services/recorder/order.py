"""The order of the daemon's events as the recorder handles them: each once, whichever way it
came (the bus, the daemon's ``events`` request, the journal), and the gaps the bus left.

Events carry their own sequence numbers and ``status`` (once a second) the last one, so an
event the bus lost is noticed at the next event or status; this part is the one owner of the
last event handled, its place in the journal and the journal the daemon writes."""

from __future__ import annotations

import logging

from mocaplab.shared.errors import MocapError

from ...bus.journal import read_messages
from ...bus.messages import TOPIC_EVENT
from ...bus.schema import AnyEvent, Status, event_of

log = logging.getLogger(__name__)


class EventOrder:
    """``seq`` the last event handled (None until the daemon says where it stands), ``offset``
    its place in the journal, ``journal`` the daemon's journal."""

    def __init__(self) -> None:
        self.seq: int | None = None
        self.offset = 0
        self.journal: str | None = None

    def admit(self, ev: AnyEvent) -> bool:
        """Whether ``ev`` is to be handled (not handled already); it is then the last one."""
        if ev.seq is not None:
            if self.seq is not None and ev.seq <= self.seq:
                return False                       # handled already (asked for, then came)
            self.seq = ev.seq
        if ev.journal_offset is not None:
            self.offset = ev.journal_offset
        return True

    def behind(self, upto: int) -> bool:
        """Whether events up to ``upto`` are yet to be handled."""
        return self.seq is not None and upto > self.seq

    def settle(self, upto: int, found: int) -> None:
        """After asking for the events up to ``upto`` (``found`` of them came): those still
        missing are reported and passed over."""
        if self.seq is not None and self.seq < upto:
            log.error("events %d to %d were lost on the bus and cannot be had from the daemon "
                      "or its journal", self.seq + 1, upto)
            self.seq = upto
        elif found:
            log.warning("%d event(s) lost on the bus were taken from the daemon", found)

    def from_journal(self, after: int, upto: int) -> list[AnyEvent]:
        """The events numbered ``after + 1`` to ``upto`` read from the daemon's journal, from
        the last event's place."""
        found: list[AnyEvent] = []
        if self.journal:
            try:
                for parts, h in read_messages(self.journal, start=self.offset):
                    if parts[0] == TOPIC_EVENT and after < h["seq"] <= upto:
                        ev = event_of(h)
                        if ev is not None:
                            found.append(ev)
            except (OSError, ValueError, MocapError) as exc:
                log.error("cannot read the journal %s: %s", self.journal, exc)
        return found

    def restarted(self, status: Status) -> bool:
        """Take the daemon's ``status``: whether it is a new daemon (another journal), which
        counts its events afresh."""
        new = bool(self.journal) and status.journal != self.journal
        if new:
            self.seq = None
        self.journal = status.journal
        return new

    def start_at(self, seq: int | None) -> None:
        """Where the daemon's events stand when the recorder first hears of it."""
        self.seq = seq
