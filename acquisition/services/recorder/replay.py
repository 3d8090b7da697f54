"""A daemon's journal replayed through a recorder: every trial in it rebuilt and written as
when it was recorded (after a lost recorder, or a disk that was full). The journal's messages
go through the recorder's public intake, as live ones do."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Protocol

from ...bus.journal import JournalTail, journal_event, read_messages
from ...bus.messages import TOPIC_EVENT, TOPIC_FRAME, frame_count
from ...bus.schema import AnyEvent
from .capture import OpenTrial


class Intake(Protocol):
    """What a replay feeds: the recorder's public intake of live messages."""

    @property
    def saved(self) -> list[Path]: ...
    @property
    def open_trial(self) -> OpenTrial | None: ...
    def take_frames(self, header: dict, parts: list[bytes]) -> None: ...
    def take_event(self, ev: AnyEvent) -> Path | None: ...
    def end_open_trial(self, last_seq: int | None, reason: str) -> Path | None: ...

log = logging.getLogger(__name__)


def replay_journal(rec: Intake, journal: str | Path) -> tuple[list[Path], JournalTail]:
    """The workbooks written from ``journal`` and what was passed over in it (damage, a torn
    tail). A trial the journal ends inside (the daemon died) is saved with the frames it has."""
    before = len(rec.saved)
    last_seq = 0
    tail = JournalTail()
    reported = 0                 # skipped ranges already reported
    for parts, header in read_messages(journal, tail):
        seq = header["seq"]
        if parts[0] == TOPIC_FRAME:
            if reported < len(tail.skipped):     # damage since the last frame
                log.error("%s: damaged, passed over %s: %d frame(s) lost (frames %d to %d "
                          "of the bus sequence)", journal, tail.describe(reported),
                          seq - last_seq - 1, last_seq + 1, seq - 1)
                reported = len(tail.skipped)
            last_seq = seq + frame_count(header) - 1
            rec.take_frames(header, parts)
        elif parts[0] == TOPIC_EVENT:
            ev = journal_event(journal, header)
            if ev is not None:
                rec.take_event(ev)
    if reported < len(tail.skipped):
        log.error("%s: damaged, passed over %s after the last frame", journal,
                  tail.describe(reported))
    if tail.bytes_left:
        log.warning("%s: the last %d bytes were left (%s): the torn tail of a crash",
                    journal, tail.bytes_left, tail.reason)
    trial = rec.open_trial
    if trial is not None:
        log.warning("the journal ends inside %s of %s; saving the %d frames it has",
                    trial.name, trial.subject, len(trial.buffer))
        rec.end_open_trial(last_seq, "the journal ends inside the trial (the daemon stopped "
                                     "without closing it)")
    return [p for p in rec.saved[before:] if p.suffix == ".xlsx"], tail
