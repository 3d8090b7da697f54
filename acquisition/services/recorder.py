"""The recorder: trials from the bus into subject workbooks, every frame the tracker delivered.

Receiving and saving are apart. The receiving loop (:meth:`Recorder.run`) only turns each frame
message of an open trial into one row of that trial's arrays (float64 chunks, nothing per frame
but the numbers); a trial that ends goes to the saver thread, so frames keep arriving while an
earlier trial is written, and the subscription never overflows behind a save.

A trial holds the frames published between its start and stop events (the events name the last
frame sequence number before each, the daemon's journal and the offset in it where they stand).
Frames the bus lost are read from the journal from that offset, so the sheet holds every frame
the daemon received. Boundaries never rest on one PUB message: events carry their own sequence
numbers and ``status`` (once a second) the last one, so a lost ``trial_start`` or ``trial_stop``
is noticed at the next event or status and asked of the daemon (``events``), or read from the
journal when there is no control socket. A trial whose daemon goes silent (no message for
:data:`DAEMON_SILENT_S`), restarts (a new journal) or whose recorder stops is saved with what it
has, and the reason goes into the workbook's ``meta`` (``stop_reason_<trial>``) and the log.

Saving adds the trial to ``<subject>.xlsx`` and its kinematics to ``<subject>_kinematics.xlsx``
without rewriting earlier trials (:mod:`processing.append`), so a save costs the same at trial 30
as at trial 1. A workbook that cannot take the trial (unreadable, a name it already holds, the
size limit) is never touched: the trial goes alone into ``recovered/``.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path

import numpy as np

from mocaplab.common import MocapError
from mocaplab.processing.config import LabConfig
from mocaplab.processing.formats.workbook import check_subject_id
from mocaplab.processing.records import Trial

from ..bus.messages import TOPIC_EVENT, TOPIC_FRAME, TOPIC_STATUS, BusError, header_of
from ..bus.sockets import Received, Subscriber
from .capture import FrameRows, OpenTrial, trial_times
from .journal import JournalTail, read_journal

log = logging.getLogger(__name__)
RECOVERED = "recovered"   # trials whose subject workbook could not take them go here, alone
DAEMON_SILENT_S = 5.0     # the daemon sends a status every second; this long without one, it is gone
RECEIVE_HWM = 200_000     # bus messages the subscription holds (500 s of frames at 400 Hz)


class Recorder:
    """Pass ``control`` (the daemon's control endpoint) to rebuild, at start, a trial that was
    already recording (from the journal, up to the frames the bus then brings) and to ask the
    daemon for events the bus lost."""

    def __init__(self, bus: str, out_dir: str | Path, config: LabConfig, *,
                 kinematics: bool = True, version: str = "", context=None,
                 control: str | None = None, on_saved=None, on_landmark=None,
                 curve=None, c3d: bool = False) -> None:
        self.out_dir = Path(out_dir)
        self.journal_damage = JournalTail()   # what replay() passed over in a damaged journal
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.config = config
        self.kinematics = kinematics
        self.c3d = c3d                  # each trial also to OUT/<subject>/<trial>.c3d
        self.version = version
        self.curve = curve              # this client's CURVE keys, for a keyed daemon
        self.rows = FrameRows(config)
        self.subscriber = Subscriber(bus, (TOPIC_FRAME, TOPIC_EVENT, TOPIC_STATUS),
                                     context=context, curve=curve, hwm=RECEIVE_HWM,
                                     decode_frames=False)
        self.control = control
        self.trial: OpenTrial | None = None
        self.saved: list[Path] = []
        self.on_saved = on_saved       # called (subject, trial, frames, path) once a trial is done
        self.on_landmark = on_landmark  # called (subject, landmark, path) once a landmark is saved
        self.from_journal = 0
        self.bad_frames = 0
        self.event_seq: int | None = None   # the last event handled
        self.event_offset = 0               # its place in the journal
        self.daemon_journal: str | None = None
        self.heard_at: float | None = None   # the last message from the daemon (monotonic s)
        self._jobs: queue.Queue | None = None   # the saver's, while run() runs
        self._saver: threading.Thread | None = None
        self.reporter = None
        if control:
            from ..bus.control import Reporter

            self.resume(control)
            self.reporter = Reporter(self.subscriber.context, control, "recorder", curve=curve)

    # --- what the daemon says ---------------------------------------------------------------

    def _request(self, payload: dict, timeout_s: float = 5.0) -> dict | None:
        from ..bus.control import ControlTimeout, request

        if not self.control:
            return None
        try:
            answer = request(self.subscriber.context, self.control, payload,
                             timeout_s=timeout_s, curve=self.curve)
        except ControlTimeout as exc:
            log.error("%s", exc)
            return None
        return answer if answer.get("ok") else None

    def resume(self, control: str, timeout_s: float = 5.0) -> bool:
        """Ask the daemon whether a trial is recording and, if so, rebuild it from the journal
        (its start event and every frame after it). Returns whether a trial was resumed."""
        self.control = control
        status = self._request({"cmd": "status"}, timeout_s)
        if status is None:
            log.error("no status from the daemon at %s; nothing to resume", control)
            return False
        self.event_seq = status.get("event_seq") if isinstance(status.get("event_seq"), int) \
            else None
        self.daemon_journal = status.get("journal")
        current, journal = status.get("trial"), status.get("journal")
        if not current or not journal:
            return False
        start = None
        events = self._request({"cmd": "events", "after": 0}, timeout_s)
        for h in (events or {}).get("events", []):
            if h.get("event") == "trial_start" and h.get("subject") == current["subject"] and \
                    h.get("trial") == current["trial"]:
                start = h
        offset = int(start.get("journal_offset", 0)) if start else 0
        opened: OpenTrial | None = None
        for parts in read_journal(journal, start=offset):
            h = header_of(parts)
            if parts[0] == TOPIC_EVENT and h.get("event") == "trial_start" and \
                    h.get("subject") == current["subject"] and h.get("trial") == current["trial"]:
                opened = self._open(h)
            elif parts[0] == TOPIC_FRAME and opened is not None and h["seq"] > opened.after_seq:
                self._add_frame(opened, h, parts)
        if opened is None:
            return False
        self.trial = opened
        log.info("resumed %s of %s from the journal: %d frames so far", opened.name,
                 opened.subject, len(opened.buffer))
        return True

    def _fetch_events(self, after: int, upto: int) -> list[dict]:
        """The events numbered ``after + 1`` to ``upto``: asked of the daemon, else read from
        the journal from the last event's place."""
        found: list[dict] = []
        if self.control:
            while after < upto:
                answer = self._request({"cmd": "events", "after": after})
                got = [e for e in (answer or {}).get("events", []) if isinstance(e, dict)
                       and isinstance(e.get("seq"), int) and after < e["seq"] <= upto]
                if not got:
                    break                        # nothing new (or nonsense): no loop on it
                found += got
                after = got[-1]["seq"]
            return found
        if self.daemon_journal:
            try:
                for parts in read_journal(self.daemon_journal, start=self.event_offset):
                    if parts[0] == TOPIC_EVENT:
                        h = header_of(parts)
                        if after < h["seq"] <= upto:
                            found.append(h)
            except (OSError, ValueError, MocapError) as exc:
                log.error("cannot read the journal %s: %s", self.daemon_journal, exc)
        return found

    def _catch_up(self, upto: int) -> None:
        """Handle the events up to ``upto`` that the bus lost."""
        if self.event_seq is None or upto <= self.event_seq:
            return
        missed = self._fetch_events(self.event_seq, upto)
        for h in missed:
            self._event(h)
        if self.event_seq < upto:
            log.error("events %d to %d were lost on the bus and cannot be had from the daemon "
                      "or its journal", self.event_seq + 1, upto)
            self.event_seq = upto
        elif missed:
            log.warning("%d event(s) lost on the bus were taken from the daemon", len(missed))

    # --- receiving --------------------------------------------------------------------------

    def _open(self, h: dict) -> OpenTrial:
        subject = check_subject_id(h.get("subject"), where="trial_start event")
        return OpenTrial(subject, str(h.get("trial")), int(h["frame_seq"]), h.get("journal"),
                         int(h.get("t_wall_ns", time.time_ns())), self.rows.width,
                         int(h.get("journal_offset", 0)))

    def _add_frame(self, trial: OpenTrial, h: dict, parts: list[bytes]) -> None:
        try:
            row = self.rows.row(h, parts)
            trial.buffer.append(int(h["seq"]), int(h["frame"]), int(h["t_host_ns"]),
                                float(h["t_device_s"]), row)
        except (BusError, KeyError, TypeError, ValueError) as exc:
            self.bad_frames += 1
            log.error("%s; left out of %s", exc, trial.name)

    def handle(self, msg: Received) -> Path | None:
        """Take one bus message; returns the workbook written when a trial ends (when saving is
        not in the background, i.e. outside :meth:`run`)."""
        if msg.topic == TOPIC_FRAME:
            if self.trial is not None and msg.seq > self.trial.after_seq:
                self._add_frame(self.trial, msg.header, msg.parts)
            return None
        if msg.topic == TOPIC_STATUS:
            self._status(msg.header)
            return None
        before = len(self.saved)
        self._catch_up(msg.seq - 1)
        path = self._event(msg.header)
        return path if path is not None or len(self.saved) == before else self.saved[-1]

    def _status(self, h: dict) -> None:
        journal = h.get("journal")
        if isinstance(journal, str) and self.daemon_journal and journal != self.daemon_journal:
            if self.trial is not None:
                self._end(self.trial, self.trial.buffer.last_seq,
                          f"the acquisition daemon restarted (its journal is now {journal}); "
                          f"the trial ends with the frames it had")
            self.event_seq = None                    # a new daemon counts afresh
        if isinstance(journal, str):
            self.daemon_journal = journal
        seq = h.get("event_seq")
        if isinstance(seq, int) and not isinstance(seq, bool):
            if self.event_seq is None:
                self.event_seq = seq
            else:
                self._catch_up(seq)

    def _event(self, h: dict) -> Path | None:
        seq = h.get("seq")
        if isinstance(seq, int):
            if self.event_seq is not None and seq <= self.event_seq:
                return None                          # handled already (asked for, then came)
            self.event_seq = seq
        if isinstance(h.get("journal_offset"), int):
            self.event_offset = h["journal_offset"]
        event = h.get("event")
        if event == "trial_start":
            out = None
            if self.trial is not None:
                out = self._end(self.trial, int(h["frame_seq"]),
                                f"its trial_stop never reached the recorder; ended at the start "
                                f"of {h.get('trial')!r}")
            self.trial = self._open(h)
            log.info("recording %s of %s", self.trial.name, self.trial.subject)
            return out
        if event == "trial_stop":
            if self.trial is None or self.trial.name != h.get("trial") or \
                    self.trial.subject != h.get("subject"):
                log.warning("trial_stop of %s %s, which this recorder has not open", h.get("subject"),
                            h.get("trial"))
                return None
            trial, self.trial = self.trial, None
            return self._end(trial, int(h["frame_seq"]), h.get("reason"))
        if event == "landmark":
            return self._job(("landmark", dict(h)))
        return None

    def _end(self, trial: OpenTrial, last_seq: int, reason: str | None) -> Path | None:
        if self.trial is trial:
            self.trial = None
        if reason:
            log.warning("%s of %s ends: %s", trial.name, trial.subject, reason)
        return self._job(("trial", trial, last_seq, reason))

    def _job(self, job: tuple) -> Path | None:
        if self._jobs is not None:
            self._jobs.put(job)
            return None
        return self._do(job)

    def _do(self, job: tuple) -> Path | None:
        try:
            if job[0] == "landmark":
                return self.save_landmark(job[1])
            return self.finish(*job[1:])
        except (MocapError, OSError) as exc:              # never lose the recorder itself
            log.error("%s", exc)
            return None

    def _saving(self) -> None:
        assert self._jobs is not None
        while (job := self._jobs.get()) is not None:
            self._do(job)

    # --- saving -----------------------------------------------------------------------------

    def save_landmark(self, event: dict) -> Path:
        """A digitised landmark into the subject workbook's ``landmarks`` sheet (atomically)."""
        from mocaplab.processing.formats.books import set_landmark

        subject = check_subject_id(event.get("subject"), where="landmark event")
        path = self.out_dir / f"{subject}.xlsx"
        set_landmark(path, str(event["landmark"]), str(event["body"]),
                     np.asarray(event["xyz_mm"], dtype=float), subject={"id": subject},
                     meta=self._meta(), max_mb=self.config.limits.max_workbook_mb)
        log.info("landmark %s of %s saved in %s", event["landmark"], subject, path)
        if self.on_landmark is not None:
            self.on_landmark(subject, str(event["landmark"]), path)
        return path

    def _meta(self) -> dict:
        return {"lab": self.config.name, "software": f"mocaplab {self.version}".strip()}

    def _fill_from_journal(self, trial: OpenTrial, last_seq: int) -> None:
        have = set(trial.buffer.seqs().tolist())
        missing = set(range(trial.after_seq + 1, last_seq + 1)) - have
        if not missing or not trial.journal:
            return
        try:
            for parts in read_journal(trial.journal, start=trial.journal_offset):
                if parts[0] == TOPIC_FRAME:
                    h = header_of(parts)
                    if h["seq"] in missing:
                        self._add_frame(trial, h, parts)
                        missing.discard(h["seq"])
                        self.from_journal += 1
                        if not missing:
                            break
        except (OSError, ValueError, MocapError) as exc:
            log.error("cannot read the journal %s: %s", trial.journal, exc)
        if missing:
            log.error("%s of %s: %d frame(s) neither on the bus nor in the journal", trial.name,
                      trial.subject, len(missing))

    def finish(self, trial: OpenTrial, last_seq: int, reason: str | None = None) -> Path | None:
        """Save a trial that ended: its frames up to ``last_seq`` (those the bus lost from the
        journal) into the subject workbook, then its kinematics."""
        from mocaplab.processing.formats.books import segments

        self._fill_from_journal(trial, last_seq)
        ints, floats = trial.buffer.arrays()
        keep = ints[:, 0] <= last_seq
        ints, floats = ints[keep], floats[keep]
        if not len(ints):
            log.error("%s of %s has no frame; nothing written", trial.name, trial.subject)
            return None
        n = len(ints)
        whole = Trial(trial.name, ints[:, 1].copy(), trial_times(floats[:, 0], ints[:, 2]),
                      self.config.marker_names, floats[:, 1:].reshape(n, -1, 3))
        start = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(trial.t_wall_ns / 1e9))
        parts = segments(whole, self.config.limits.max_workbook_mb)
        if len(parts) > 1:
            log.warning("%s of %s: %d frames are more than one workbook takes under "
                        "limits.max_workbook_mb; saved as %d consecutive trials %s", trial.name,
                        trial.subject, n, len(parts), ", ".join(p.name for p in parts))
        written = None
        for part in parts:
            meta = {**self._meta(), f"start_{part.name}": start}
            if reason:
                meta[f"stop_reason_{part.name}"] = reason
            if len(parts) > 1:
                meta[f"segment_{part.name}"] = (f"frames {part.frame[0]} to {part.frame[-1]} of "
                                                f"trial {trial.name}")
            path = self._save_sheet(trial, part, meta)
            if path is None:
                continue
            written = written or path
            self.saved.append(path)
            log.info("saved %s of %s: %d frames (%d from the journal) in %s", part.name,
                     trial.subject, len(part.frame), self.from_journal, path)
            if self.kinematics and path.parent == self.out_dir:
                self._kinematics(path, trial.subject, part.name, len(part.frame))
        if self.c3d:        # the whole trial, however many workbooks it took
            self._save_c3d(trial, whole)
        if written is not None and self.on_saved is not None:   # once the whole trial is in
            self.on_saved(trial.subject, trial.name, n, written)
        return written

    def _save_c3d(self, trial: OpenTrial, whole: Trial) -> Path | None:
        """``whole`` as ``OUT/<subject>/<trial>.c3d`` (``recovered/`` if that file exists: a
        recorded trial is never overwritten); None, logged, when it cannot be written."""
        from mocaplab.processing.formats.c3d import write_c3d

        path = self.out_dir / trial.subject / f"{trial.name}.c3d"
        if path.exists():
            alone = self._recovered_path(trial, ".c3d")
            log.error("%s exists; trial %s of %s is written to %s", path, trial.name,
                      trial.subject, alone)
            path = alone
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            for note in write_c3d(path, whole, info={"id": trial.subject},
                                  software=f"mocaplab {self.version}".strip()):
                log.warning("%s: %s", path, note)
        except (OSError, ValueError, RuntimeError) as exc:
            log.error("cannot write %s: %s; the trial is in the workbook and the journal %s",
                      path, exc, trial.journal)
            return None
        log.info("saved %s of %s as %s", trial.name, trial.subject, path)
        return path

    def _save_sheet(self, trial: OpenTrial, sheet: Trial, meta: dict) -> Path | None:
        """``sheet`` into the subject's series of workbooks, or alone into ``recovered/`` when the
        series cannot take it; None (logged, the frames in the journal) if nothing could be
        written."""
        from mocaplab.processing.formats.books import add_trial, add_trial_to_series

        limit = self.config.limits.max_workbook_mb
        path = self.out_dir / f"{trial.subject}.xlsx"
        try:
            return add_trial_to_series(path, sheet, subject={"id": trial.subject}, meta=meta,
                                       max_mb=limit)
        except MocapError as exc:
            # Never touch a workbook that cannot take the trial whole; never lose the trial.
            alone = self._recovered_path(trial)
            log.error("%s: cannot add trial %r: %s; the trial is saved alone in %s", path,
                      sheet.name, exc, alone)
            try:
                add_trial(alone, sheet, subject={"id": trial.subject}, meta=meta, max_mb=limit)
                return alone
            except (OSError, MocapError) as err:
                return self._unsaved(trial, alone, err)
        except OSError as exc:
            return self._unsaved(trial, path, exc)

    def _unsaved(self, trial: OpenTrial, path: Path, exc: Exception) -> None:
        log.error("cannot write %s of %s to %s: %s; its frames are in the journal %s "
                  "(mocaplab record --from-journal rebuilds it)", trial.name, trial.subject,
                  path, getattr(exc, "strerror", None) or exc, trial.journal)
        return None

    def _recovered_path(self, trial: OpenTrial, suffix: str = ".xlsx") -> Path:
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime(trial.t_wall_ns / 1e9))
        path = self.out_dir / RECOVERED / f"{trial.subject}-{trial.name}-{stamp}{suffix}"
        n = 1
        while path.exists():                       # never over an earlier recovered trial
            n += 1
            path = path.with_name(f"{trial.subject}-{trial.name}-{stamp}-{n}{suffix}")
        path.parent.mkdir(exist_ok=True)
        return path

    def _kinematics(self, path: Path, subject: str, name: str, n_frames: int) -> None:
        """The new trial's kinematics into the kinematics workbook: from its sheet as saved,
        exactly what ``mocaplab batch`` reads, with the subject's landmarks."""
        from mocaplab.processing.analysis.pipeline import Layout, _known_local, process_trial
        from mocaplab.processing.formats.books import add_trial_kinematics, part_for
        from mocaplab.processing.formats.results import trial_columns
        from mocaplab.processing.formats.workbook import landmarks_of, read_sheet_rows, read_trial
        from mocaplab.processing.numerics.anthropometry import anthropometry
        from mocaplab.processing.records import SubjectRecord

        limit = self.config.limits.max_workbook_mb
        first = self.out_dir / f"{subject}_kinematics.xlsx"
        joints = tuple(j.name for j in self.config.joints)
        out = first
        try:
            out = part_for(first, n_frames + 1, len(trial_columns(joints)), limit)
            saved = read_trial(path, name, max_mb=limit)
            rows = read_sheet_rows(path, ["landmarks"], max_mb=limit)
            record = SubjectRecord(subject)
            if "landmarks" in rows:
                record.landmarks = landmarks_of(rows["landmarks"], path=path)
            layout = Layout.from_config(self.config)
            warnings = list(saved.notes)
            known = _known_local(record, self.config, layout, warnings)
            result, clean = process_trial(saved, self.config, layout, path=str(path),
                                          known_local=known)
            anthro, source = None, ""
            static = self.config.anthropometry.static_trial
            if name == static or not self._has_anthropometry(first):
                anthro, source = anthropometry(clean, layout.sides, layout.pelvis_width), \
                    name
                lacking = sorted({p for p, _, v, _ in anthro if not np.isfinite(v)})
                if lacking:
                    warnings.append(f"trial {name!r} lacks the landmarks for "
                                    f"{', '.join(lacking)}")
            add_trial_kinematics(out, result, joints=joints,
                                 config=self.config, version=self.version, warnings=warnings,
                                 anthropometry=anthro, anthropometry_trial=source, max_mb=limit)
        except MocapError as exc:
            log.error("kinematics of %s, trial %s: %s", subject, name, exc)
        except (ValueError, np.linalg.LinAlgError) as exc:
            log.error("kinematics of %s, trial %s: cannot compute kinematics (%s)",
                      subject, name, exc)
        except OSError as exc:
            log.error("kinematics of %s, trial %s: cannot write %s: %s", subject,
                      name, out, exc)

    def _has_anthropometry(self, out: Path) -> bool:
        """Whether the kinematics workbook has its anthropometry, from a trial that is the
        lab's static trial (then it is final) or any (until the static trial comes)."""
        from mocaplab.processing.formats.workbook import read_sheet_rows

        if not out.exists():
            return False
        try:
            rows = read_sheet_rows(out, ["anthropometry"],
                                   max_mb=self.config.limits.max_workbook_mb).get("anthropometry")
        except MocapError:
            return False
        return bool(rows and len(rows) > 1)

    # --- journal and loop -------------------------------------------------------------------

    def replay(self, journal: str | Path) -> list[Path]:
        """Rebuild every trial of a daemon's journal (after a lost recorder or a disk that was
        full): each is written as when it was recorded. A trial the journal ends inside (the
        daemon died) is saved with the frames it has."""
        before = len(self.saved)
        last_seq = 0
        tail = self.journal_damage = JournalTail()
        reported = 0                 # skipped ranges already reported
        for parts in read_journal(journal, tail):
            header = header_of(parts)
            seq = int(header["seq"])
            if parts[0] == TOPIC_FRAME:
                if reported < len(tail.skipped):     # damage since the last frame
                    log.error("%s: damaged, passed over %s: %d frame(s) lost (frames %d to %d "
                              "of the bus sequence)", journal, tail.describe(reported),
                              seq - last_seq - 1, last_seq + 1, seq - 1)
                    reported = len(tail.skipped)
                last_seq = seq
            if parts[0] == TOPIC_EVENT:
                self._event(header)
            elif parts[0] == TOPIC_FRAME and self.trial is not None and \
                    seq > self.trial.after_seq:
                self._add_frame(self.trial, header, parts)
        if reported < len(tail.skipped):
            log.error("%s: damaged, passed over %s after the last frame", journal,
                      tail.describe(reported))
        if tail.bytes_left:
            log.warning("%s: the last %d bytes were left (%s): the torn tail of a crash",
                        journal, tail.bytes_left, tail.reason)
        if self.trial is not None:
            trial = self.trial
            log.warning("the journal ends inside %s of %s; saving the %d frames it has",
                        trial.name, trial.subject, len(trial.buffer))
            self._end(trial, last_seq, "the journal ends inside the trial (the daemon stopped "
                                       "without closing it)")
        return [p for p in self.saved[before:] if p.suffix == ".xlsx"]

    def run(self, stop: threading.Event) -> None:
        """Receive until ``stop``; trials are saved by a thread of their own meanwhile. On the
        way out, a trial still open is saved with what it has, and every save is finished."""
        self._jobs = queue.Queue()
        self._saver = threading.Thread(target=self._saving, name="recorder-saver")
        self._saver.start()
        try:
            while not stop.is_set():
                msg = None
                try:
                    msg = self.subscriber.receive(timeout_s=0.1)
                except (MocapError, ValueError) as exc:
                    log.error("a bus message the recorder cannot read: %s", exc)
                if msg is not None:
                    self.heard_at = time.monotonic()
                    try:
                        self.handle(msg)
                    except (MocapError, OSError, KeyError, TypeError, ValueError) as exc:
                        log.error("%s", exc)       # never lose the recorder itself
                self._check_daemon()
                if self.reporter is not None:
                    self.reporter.tick(self.subscriber)
            if self.trial is not None:
                self._end(self.trial, self.trial.buffer.last_seq,
                          "the recorder stopped while the trial was recording")
        finally:
            self._jobs.put(None)
            self._saver.join()
            self._jobs = None

    def _check_daemon(self) -> None:
        """A trial whose daemon went silent (no message at all, not even the status it sends
        every second) is saved with what it has."""
        if self.trial is None or self.heard_at is None:
            return
        silent = time.monotonic() - self.heard_at
        if silent > DAEMON_SILENT_S:
            self._end(self.trial, self.trial.buffer.last_seq,
                      f"no word from the acquisition daemon for {silent:.0f} s (it stopped, or "
                      f"the link to it was lost); the trial ends with the frames it had")

    def close(self) -> None:
        if self.reporter is not None:
            self.reporter.close()
        self.subscriber.close()
