"""The recorder: trials from the bus into subject workbooks, every frame the tracker delivered.

It collects the frames published between a trial's start and stop events (the events name the last
frame sequence number before each, and the daemon's journal). Frames the bus lost are taken from
the journal, so the sheet holds every frame the daemon received. The trial's sheet is then written
into ``<subject>.xlsx`` atomically (a crash mid-write never damages trials already saved), and the
subject's kinematics are computed with the batch stage's own code.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocaplab.common import MocapError
from mocaplab.processing.config import LabConfig
from mocaplab.processing.workbook import SubjectRecord, Trial, check_subject_id, read_subject_workbook

from .bus import TOPIC_EVENT, TOPIC_FRAME, Received, Subscriber, decode_frame, header_of
from .frame import Frame, lab_markers
from .journal import JournalTail, read_journal

log = logging.getLogger(__name__)
RECOVERED = "recovered"   # trials whose subject workbook could not be read go here, alone


@dataclass
class OpenTrial:
    subject: str
    name: str
    after_seq: int                    # frames with a larger seq belong to the trial
    journal: str | None
    t_wall_ns: int
    frames: dict[int, Frame] = field(default_factory=dict)


def trial_from_frames(name: str, frames: list[Frame], config: LabConfig) -> Trial:
    """A workbook trial: the lab's body and virtual markers, NaN where not seen.

    ``frame`` holds the device's frame numbers; ``time_s`` runs from the first frame on the device
    clock, bridged by the host clock where the device clock restarted (a reboot mid-trial).
    """
    markers = lab_markers(frames, config)
    times = []
    offset = -frames[0].t_device_s
    for k, f in enumerate(frames):
        t = f.t_device_s + offset
        if times and t <= times[-1]:
            offset = times[-1] + (f.t_host_ns - frames[k - 1].t_host_ns) / 1e9 - f.t_device_s
            t = f.t_device_s + offset
        times.append(t)
    return Trial(name, np.array([f.frame_number for f in frames], dtype=np.int64),
                 np.array(times), config.marker_names, markers)


class Recorder:
    """Pass ``control`` (the daemon's control endpoint) to rebuild, at start, a trial that was
    already recording: from the journal, up to the frames the bus then brings."""

    def __init__(self, bus: str, out_dir: str | Path, config: LabConfig, *,
                 kinematics: bool = True, version: str = "", context=None,
                 control: str | None = None, on_saved=None, on_landmark=None,
                 curve=None) -> None:
        self.out_dir = Path(out_dir)
        self.journal_damage = JournalTail()   # what replay() passed over in a damaged journal
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.config = config
        self.kinematics = kinematics
        self.version = version
        self.curve = curve              # this client's CURVE keys, for a keyed daemon
        self.subscriber = Subscriber(bus, (TOPIC_FRAME, TOPIC_EVENT), context=context, curve=curve)
        self.trial: OpenTrial | None = None
        self.saved: list[Path] = []
        self.on_saved = on_saved       # called (subject, trial, frames, path) once a trial is done
        self.on_landmark = on_landmark  # called (subject, landmark, path) once a landmark is saved
        self.from_journal = 0
        self.reporter = None
        if control:
            from .control import Reporter

            self.resume(control)
            self.reporter = Reporter(self.subscriber.context, control, "recorder", curve=curve)

    def resume(self, control: str, timeout_s: float = 5.0) -> bool:
        """Ask the daemon whether a trial is recording and, if so, rebuild it from the journal
        (its start event and every frame after it). Returns whether a trial was resumed."""
        from .control import request
        from .errors import TransportTimeout

        try:
            status = request(self.subscriber.context, control, {"cmd": "status"},
                             timeout_s=timeout_s, curve=self.curve)
        except TransportTimeout as exc:
            log.error("%s; nothing to resume", exc)
            return False
        current, journal = status.get("trial"), status.get("journal")
        if not current or not journal:
            return False
        opened: OpenTrial | None = None
        for parts in read_journal(journal):
            h = header_of(parts)
            if parts[0] == TOPIC_EVENT and h.get("event") == "trial_start" and \
                    h.get("subject") == current["subject"] and h.get("trial") == current["trial"]:
                opened = OpenTrial(h["subject"], h["trial"], int(h["frame_seq"]), journal,
                                   int(h.get("t_wall_ns", 0)))
            elif parts[0] == TOPIC_FRAME and opened is not None and h["seq"] > opened.after_seq:
                seq, frame = decode_frame(parts)
                opened.frames[seq] = frame
        if opened is None:
            return False
        self.trial = opened
        log.info("resumed %s of %s from the journal: %d frames so far", opened.name,
                 opened.subject, len(opened.frames))
        return True

    def handle(self, msg: Received) -> Path | None:
        """Take one bus message; returns the workbook written when a trial ends."""
        if msg.topic == TOPIC_FRAME:
            if self.trial is not None and msg.seq > self.trial.after_seq and msg.frame:
                self.trial.frames[msg.seq] = msg.frame
            return None
        event = msg.header.get("event")
        if event == "trial_start":
            subject = check_subject_id(msg.header.get("subject"), where="trial_start event")
            self.trial = OpenTrial(subject, str(msg.header.get("trial")),
                                   int(msg.header["frame_seq"]), msg.header.get("journal"),
                                   int(msg.header.get("t_wall_ns", time.time_ns())))
            log.info("recording %s of %s", self.trial.name, subject)
        elif event == "trial_stop" and self.trial is not None:
            trial, self.trial = self.trial, None
            return self.finish(trial, int(msg.header["frame_seq"]))
        elif event == "landmark":
            return self.save_landmark(msg.header)
        return None

    def save_landmark(self, event: dict) -> Path:
        """A digitised landmark into the subject workbook's ``landmarks`` sheet (atomically)."""
        from mocaplab.processing.xlsx import write_subject_workbook

        subject = check_subject_id(event.get("subject"), where="landmark event")
        path = self.out_dir / f"{subject}.xlsx"
        placeholder = OpenTrial(subject, str(event.get("landmark")), 0, None, time.time_ns())
        record = self._record(path, placeholder)
        record.landmarks[str(event["landmark"])] = (str(event["body"]),
                                                     np.asarray(event["xyz_mm"], dtype=float))
        write_subject_workbook(path, record)
        log.info("landmark %s of %s saved in %s", event["landmark"], subject, path)
        if self.on_landmark is not None:
            self.on_landmark(subject, str(event["landmark"]), path)
        return path

    def _fill_from_journal(self, trial: OpenTrial, last_seq: int) -> None:
        missing = set(range(trial.after_seq + 1, last_seq + 1)) - set(trial.frames)
        if not missing or not trial.journal:
            return
        try:
            for parts in read_journal(trial.journal):
                if parts[0] == TOPIC_FRAME and header_of(parts)["seq"] in missing:
                    seq, frame = decode_frame(parts)
                    trial.frames[seq] = frame
                    self.from_journal += 1
        except (OSError, ValueError, MocapError) as exc:
            log.error("cannot read the journal %s: %s", trial.journal, exc)
        still = missing - set(trial.frames)
        if still:
            log.error("%s of %s: %d frame(s) neither on the bus nor in the journal", trial.name,
                      trial.subject, len(still))

    def finish(self, trial: OpenTrial, last_seq: int) -> Path | None:
        for seq in [s for s in trial.frames if s > last_seq]:
            del trial.frames[seq]
        self._fill_from_journal(trial, last_seq)
        if not trial.frames:
            log.error("%s of %s has no frame; nothing written", trial.name, trial.subject)
            return None
        frames = [trial.frames[s] for s in sorted(trial.frames)]
        sheet = trial_from_frames(trial.name, frames, self.config)
        path = self.out_dir / f"{trial.subject}.xlsx"
        try:
            record = self._record(path, trial)
            if any(t.name == trial.name for t in record.trials) or \
                    any(name == trial.name for name, _ in record.trial_errors):
                raise MocapError(f"{path} already holds a trial {trial.name!r}; a recorded trial "
                                 f"is never overwritten")
            if record.trial_errors:
                raise MocapError(f"{path} has sheets that cannot be read "
                                 f"({', '.join(name for name, _ in record.trial_errors)}); "
                                 f"rewriting it would lose them")
        except MocapError as exc:
            # Never touch a workbook that cannot take the trial whole; never lose the trial.
            path = self._recovered_path(trial)
            log.error("%s; the trial is saved alone in %s", exc, path)
            record = self._record(path, trial)
        record.trials.append(sheet)     # never a name it holds: refused above, else apart
        record.meta[f"start_{trial.name}"] = time.strftime(
            "%Y-%m-%dT%H:%M:%SZ", time.gmtime(trial.t_wall_ns / 1e9))
        from mocaplab.processing.xlsx import write_subject_workbook

        try:
            write_subject_workbook(path, record)
        except OSError as exc:
            log.error("cannot write %s of %s to %s: %s; its frames are in the journal %s "
                      "(mocaplab record --from-journal rebuilds it)", trial.name, trial.subject,
                      path, exc.strerror or exc, trial.journal)
            return None
        self.saved.append(path)
        log.info("saved %s of %s: %d frames (%d from the journal) in %s", trial.name,
                 trial.subject, len(frames), self.from_journal, path)
        if self.kinematics:
            # From the workbook as saved, exactly what `mocaplab batch` reads (the in-memory
            # arrays' layout alone can change the last bits of the derivatives).
            try:
                saved = read_subject_workbook(path, max_mb=self.config.limits.max_workbook_mb)
            except MocapError as exc:
                log.error("kinematics of %s: cannot read back %s: %s", trial.subject, path, exc)
            else:
                self._kinematics(saved)
        if self.on_saved is not None:
            self.on_saved(trial.subject, trial.name, len(frames), path)
        return path

    def _recovered_path(self, trial: OpenTrial) -> Path:
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime(trial.t_wall_ns / 1e9))
        path = self.out_dir / RECOVERED / f"{trial.subject}-{trial.name}-{stamp}.xlsx"
        n = 1
        while path.exists():                       # never over an earlier recovered trial
            n += 1
            path = path.with_name(f"{trial.subject}-{trial.name}-{stamp}-{n}.xlsx")
        path.parent.mkdir(exist_ok=True)
        return path

    def _record(self, path: Path, trial: OpenTrial) -> SubjectRecord:
        if path.exists():
            try:
                return read_subject_workbook(path, max_mb=self.config.limits.max_workbook_mb,
                                             allow_no_trials=True)
            except MocapError as exc:
                raise MocapError(f"{path}: cannot add trial {trial.name!r}: {exc}") from None
        return SubjectRecord(trial.subject, info={"id": trial.subject},
                             meta={"schema_version": 1, "lab": self.config.name,
                                   "software": f"mocaplab {self.version}".strip()})

    def _kinematics(self, record: SubjectRecord) -> None:
        from mocaplab.processing.pipeline import process_subject
        from mocaplab.processing.results import write_kinematics_workbook

        try:
            result = process_subject(record, self.config, path=str(self.out_dir))
            if result.trials:
                write_kinematics_workbook(self.out_dir / f"{record.subject_id}_kinematics.xlsx",
                                          result, self.config, self.version)
            for trial, why in result.failures:
                log.error("kinematics of %s, trial %s: %s", record.subject_id, trial, why)
        except MocapError as exc:
            log.error("kinematics of %s: %s", record.subject_id, exc)

    def replay(self, journal: str | Path) -> list[Path]:
        """Rebuild every trial of a daemon's journal (after a lost recorder or a disk that was
        full): each is written as when it was recorded. A trial the journal ends inside (the
        daemon died) is saved with the frames it has."""
        from .bus import header_of

        written: list[Path] = []
        last_seq = 0
        tail = self.journal_damage = JournalTail()
        reported = 0                 # skipped ranges already reported
        for parts in read_journal(journal, tail):
            header = header_of(parts)
            seq = int(header["seq"])
            frame = None
            if parts[0] == TOPIC_FRAME:
                frame = decode_frame(parts)[1]
                if reported < len(tail.skipped):     # damage since the last frame
                    log.error("%s: damaged, passed over %s: %d frame(s) lost (frames %d to %d "
                              "of the bus sequence)", journal, tail.describe(reported),
                              seq - last_seq - 1, last_seq + 1, seq - 1)
                    reported = len(tail.skipped)
                last_seq = seq
            path = self.handle(Received(parts[0], seq, header, frame, 0, parts))
            if path is not None and path.suffix == ".xlsx" and header.get("event") == "trial_stop":
                written.append(path)
        if reported < len(tail.skipped):
            log.error("%s: damaged, passed over %s after the last frame", journal,
                      tail.describe(reported))
        if tail.bytes_left:
            log.warning("%s: the last %d bytes were left (%s): the torn tail of a crash",
                        journal, tail.bytes_left, tail.reason)
        if self.trial is not None:
            trial, self.trial = self.trial, None
            log.warning("the journal ends inside %s of %s; saving the %d frames it has",
                        trial.name, trial.subject, len(trial.frames))
            path = self.finish(trial, last_seq)
            if path is not None:
                written.append(path)
        return written

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            msg = self.subscriber.receive(timeout_s=0.1)
            if msg is not None:
                try:
                    self.handle(msg)
                except (MocapError, OSError) as exc:      # never lose the recorder itself
                    log.error("%s", exc)
            if self.reporter is not None:
                self.reporter.tick(self.subscriber)

    def close(self) -> None:
        if self.reporter is not None:
            self.reporter.close()
        self.subscriber.close()
