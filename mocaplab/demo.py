"""``mocaplab demo``: a whole lab session on the simulator, from landmarks to population statistics.

It writes a cohort of synthetic subjects (``OUT/source``), serves them from the simulator
(``mocaplab simulate --cohort``), starts the daemon, the recorder and the monitor as separate
processes on ephemeral loopback ports, and then does what an operator does for each subject:
puts the subject in the volume (``SET Sim.Trial``), digitises every landmark of the lab file with
the pointer, records the static trial and the motion trials while watching the live angles, and
waits for the recorder to save them. Finally it stops every process (checking each exits cleanly)
and runs ``mocaplab batch`` over the recordings.
"""

from __future__ import annotations

import shutil
import sys
import threading
import time
from pathlib import Path

import numpy as np

from mocaplab.acquisition.bus.messages import TOPIC_EVENT, TOPIC_STATUS
from mocaplab.acquisition.bus.schema import TrialStop, event_of
from mocaplab.processing.numerics.signal import sample_rate_hz
from mocaplab.shared.cli import command_parser, fail, parse_or_status, positive_int
from mocaplab.shared.errors import MocapError
from mocaplab.shared.processes import stop_on_signals

MARKER = ".mocaplab-demo"
PARTS = ("source", "recordings", "results", "journal", "logs")


def _prepare(out: Path) -> None:
    """A fresh demo folder; a folder that holds anything but an earlier demo is never touched."""
    if out.exists() and any(out.iterdir()) and not (out / MARKER).exists():
        raise MocapError(f"{out} exists and is not a demo folder; choose another --out")
    for part in PARTS:
        shutil.rmtree(out / part, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by mocaplab demo; its subfolders are replaced by the next\n")


class AngleWatch:
    """The monitor's ``angles.`` messages, kept by frame number, read in a thread."""

    def __init__(self, endpoint: str) -> None:
        from mocaplab.acquisition.bus.messages import TOPIC_ANGLES
        from mocaplab.acquisition.bus.sockets import Subscriber

        self.subscriber = Subscriber(endpoint, (TOPIC_ANGLES,), hwm=100_000)
        self.by_frame: dict[int, np.ndarray] = {}
        self.joints: list[str] = []
        self.newest = -1
        self.changed = threading.Condition()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="demo-angles", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        from mocaplab.acquisition.bus.angles import decode_angles

        while not self.stop.is_set():
            msg = self.subscriber.receive(timeout_s=0.1)
            if msg is None:
                continue
            try:
                angles = decode_angles(msg.parts)     # one frame or several
            except MocapError:
                continue
            self.joints = list(angles.joints)
            for number, values in zip(angles.frame.tolist(), angles.values):
                self.by_frame[number] = values
            with self.changed:
                self.newest = max(self.newest, int(angles.frame[-1]))
                self.changed.notify_all()

    def wait_for(self, number: int, timeout_s: float = 10.0) -> bool:
        """Wait until the angles of frame ``number`` (or a later one) have arrived."""
        with self.changed:
            return self.changed.wait_for(lambda: self.newest >= number, timeout_s)

    def peaks(self, first: int, last: int) -> tuple[int, dict[str, float]]:
        """How many frames of ``first..last`` had angles, and each joint's peak flexion there."""
        rows = [a for k, a in list(self.by_frame.items()) if first <= k <= last]
        if not rows:
            return 0, {}
        flexion = np.array(rows)[:, :, 0]
        with np.errstate(all="ignore"):
            peak = np.nanmax(np.where(np.isfinite(flexion), flexion, -np.inf), axis=0)
        return len(rows), {j: float(p) for j, p in zip(self.joints, peak) if np.isfinite(p)}

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.subscriber.close()


class Operator:
    """The operator's side: the simulator (one monitor connection), the daemon's control socket."""

    def __init__(self, chain, config, *, speed: float, say) -> None:
        import zmq

        from mocaplab.acquisition.bus.client import DaemonClient
        from mocaplab.acquisition.bus.messages import TOPIC_FRAME
        from mocaplab.acquisition.bus.sockets import Subscriber
        from mocaplab.acquisition.tracker.backend import TrackerSettings
        from mocaplab.acquisition.tracker.driver import Tracker
        from mocaplab.acquisition.tracker.transport import open_transport

        self.chain, self.config, self.speed, self.say = chain, config, speed, say
        self.context = zmq.Context()
        self.daemon = DaemonClient(self.context, chain.control, timeout_s=15.0)
        self.simulator = Tracker(open_transport(chain.tracker_url),
                                 TrackerSettings(timeout_s=5.0))
        self.bus = Subscriber(chain.bus, (TOPIC_FRAME, TOPIC_STATUS, TOPIC_EVENT),
                              context=self.context, hwm=100_000)
        self.recorded: list[tuple[str, str]] = []

    def wait(self, condition, what: str, timeout_s: float = 30.0):
        """The first bus message (a frame or a status tick) for which ``condition`` holds:
        everything the session waits for, it waits for on the stream itself."""
        msg = self.bus.receive_until(condition, timeout_s)
        if msg is None:
            raise MocapError(f"no {what} on the bus within {timeout_s:g} s")
        return msg

    def frames_after(self, t_host_ns: int, count: int = 1):
        """Wait for ``count`` frames the daemon received after ``t_host_ns``; the last of them."""
        seen: list[object] = []

        def counted(m) -> bool:
            if m.frame is None or m.frame.t_host_ns <= t_host_ns:
                return False
            seen.append(m)
            return len(seen) >= count

        return self.wait(counted, f"{count} new frames").frame

    def settled(self):
        """Wait for a fresh status tick in which the recorder and the monitor both report (each
        subscriber reports its losses once a second): the chain is receiving end to end. The
        daemon's status then."""
        from mocaplab.acquisition.bus.schema import status_of

        self.frames_after(time.monotonic_ns())        # what the bus still held is behind us
        return status_of(self.wait(lambda m: m.topic == TOPIC_STATUS and {"recorder", "monitor"}
                                   <= set(status_of(m.header).dropped.subscribers),
                                   "report of both subscribers").header)

    def sim(self, name: str, value: str) -> None:
        self.simulator.text("SET", f"{name}={value}")

    SETTLE_FRAMES = 3     # frames already on their way may still show the pointer moving
    ATTEMPTS = 3

    def digitise(self, subject: str) -> int:
        """Every landmark of the lab file, as an operator does it: point, hold still, capture,
        and capture again if the daemon saw the pointer move."""
        done = 0
        for landmark in self.config.virtual_markers:
            self.sim("Sim.Pointer.Target", landmark)
            moved = time.monotonic_ns()
            for attempt in range(1, self.ATTEMPTS + 1):
                self.frames_after(moved, self.SETTLE_FRAMES)   # the pointer is on it
                try:
                    self.daemon.digitize(subject, landmark)
                    done += 1
                    break
                except MocapError as exc:
                    if attempt == self.ATTEMPTS:
                        self.say(f"    {landmark} not digitised: {exc}")
        self.sim("Sim.Pointer.Target", "none")
        return done

    LEAD_IN_S = 0.1       # standing still in the first pose, recorded, before the motion
    MOTION_WAIT_S = 5.0   # how long the release may take to show on the bus
    END_MARGIN_S = 0.1    # recording stops this much (of the trial's time) before its end

    def shows(self, frame, pose: dict) -> bool:
        """Whether ``frame`` shows ``pose`` (marker -> its position, mm) to 1e-3 mm wherever
        both have the marker: the float32 of BX is exact to far less."""
        import numpy as np

        compared = 0
        for body in frame.bodies:
            try:
                names = self.config.body(body.name).markers
            except KeyError:
                continue
            for name, xyz in zip(names, body.markers_mm):
                if name in pose and np.isfinite(xyz).all():
                    if np.max(np.abs(xyz - pose[name])) > 1e-3:
                        return False
                    compared += 1
        return compared > 0

    def record(self, subject: str, trial: str, n_frames: int, rate_hz: float,
               angles: AngleWatch, pose: dict) -> None:
        """Record one pass of the trial as a lab does: the subject stands still in the first
        pose (``Sim.Hold``), recording starts, then the subject goes; recording stops a little
        before the trial's end, so the replay never wraps inside the recording. However late
        the daemon takes the request, no frame of the motion precedes the recording."""
        self.sim("Sim.Hold", "1")
        self.sim("Sim.Trial", f"{subject}/{trial}")
        # Frames the simulator made before the switch may still be on their way: recording
        # starts once the bus shows the trial's first pose, held.
        self.wait(lambda m: m.frame is not None and self.shows(m.frame, pose),
                  f"the first pose of {trial}")
        self.daemon.start_trial(subject, trial)
        self.frames_after(time.monotonic_ns(), max(1, round(self.LEAD_IN_S * rate_hz)))
        self.sim("Sim.Hold", "0")
        # The motion's first frame is the first on the bus that no longer shows the held pose
        # (the trial's second frame); the last one recorded is END_MARGIN_S of the trial before
        # its end. Counted in device frames from what the frames show, so a daemon whose reader
        # is behind the simulator changes nothing (taking the first frame received after the
        # release once cut a trial short by the 80 frames still on their way). A trial that
        # never moves (no noise, no motion) is timed from the first frame after the release.
        moving = self.bus.receive_until(
            lambda m: m.frame is not None and not self.shows(m.frame, pose), self.MOTION_WAIT_S)
        go = moving.frame.frame_number - 1 if moving is not None and moving.frame is not None \
            else self.frames_after(time.monotonic_ns()).frame_number
        end = go + n_frames - 1 - round(self.END_MARGIN_S * rate_hz)
        self.daemon.stop_trial(end)
        stop = event_of(self.wait(
            lambda m: m.topic == TOPIC_EVENT and isinstance(ev := event_of(m.header), TrialStop)
            and ev.trial == trial and ev.subject == subject, f"the end of {trial}",
            timeout_s=30 + n_frames / (rate_hz * self.speed)).header)
        assert isinstance(stop, TrialStop)
        first, last = stop.first_frame, stop.last_frame
        if last is not None:
            angles.wait_for(last)                           # the last angles arrive
        count, peaks = angles.peaks(first, last) if first is not None and last is not None \
            else (0, {})
        shown = ", ".join(f"{j} {v:.0f}" for j, v in peaks.items())
        self.say(f"    {trial}: frames {first}-{last}, live angles on {count} of them; peak "
                 f"flexion (deg) {shown or 'none'}")
        self.recorded.append((subject, trial))

    def close(self) -> None:
        self.simulator.transport.close()
        self.bus.close()
        self.context.term()


def _write_cohort(folder: Path, count: int, activities: tuple[str, ...], seconds: float,
                  seed: int, config) -> list:
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.synthetic import make_subject

    folder.mkdir(parents=True, exist_ok=True)
    records = []
    for i in range(count):
        subject = make_subject(f"S{i + 1:02d}", seed=seed + i, activities=activities,
                               duration_s=seconds, static_s=2.0, config=config)
        write_subject_workbook(folder / f"{subject.record.subject_id}.xlsx", subject.record)
        records.append(subject.record)
    return records


def _register(folder: Path, record) -> None:
    """The subject's details entered before its session, as a lab enters them before it
    records: a subject workbook of its ``subject`` sheet alone, which the recorder adds the
    trials to and whose info (the body mass kinetics divide by) it and the batch read."""
    import dataclasses

    from mocaplab.processing.formats.books import write_subject_workbook

    folder.mkdir(parents=True, exist_ok=True)
    write_subject_workbook(folder / f"{record.subject_id}.xlsx",
                           dataclasses.replace(record, trials=[], landmarks={},
                                               meta={"schema_version": 1}))


def demo_command(argv: list[str] | None = None) -> int:
    """A whole session on the simulator: landmarks, trials, live angles, batch statistics."""
    from mocaplab.processing.synthetic import ACTIVITIES

    p = command_parser("mocaplab demo", (
        "A whole lab session on the simulator, from landmarks to population statistics: a cohort "
        "of synthetic subjects (OUT/source) served by the simulator, the daemon, the recorder and "
        "the monitor as separate processes on loopback; for each subject its landmarks digitised "
        "with the pointer and its static and motion trials recorded while the live angles are "
        "shown; then every process stopped and mocaplab batch run over the recordings."))
    p.add_argument("--out", type=Path, default=Path("demo"), metavar="DIR",
                   help="where everything goes (default ./demo; replaced on the next run)")
    p.add_argument("--subjects", type=positive_int, default=3, metavar="N",
                   help="synthetic subjects to record")
    p.add_argument("--activities", default="squat,gait",
                   help=f"motion trials per subject, from {','.join(ACTIVITIES)}")
    p.add_argument("--seconds", type=float, default=4.0, help="length of each motion trial")
    p.add_argument("--speed", type=float, default=2.0,
                   help="replay speed (2: twice real time; the recorded times are the trial's)")
    p.add_argument("--seed", type=int, default=1, help="random seed of the synthetic subjects")
    p.add_argument("--web", action="store_true",
                   help="also run the dashboard and print its address, to watch the session in "
                        "a browser (docs/dashboard.md)")
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    activities = tuple(a for a in args.activities.split(",") if a)
    bad = [a for a in activities if a not in ACTIVITIES]
    if bad or not activities or args.subjects > 50 or not 1 <= args.seconds <= 60 \
            or not 0.25 <= args.speed <= 10:
        print("mocaplab demo: --activities from " + ",".join(ACTIVITIES) + ", --subjects up to "
              "50, --seconds 1-60, --speed 0.25-10", file=sys.stderr)
        return 2
    try:
        _prepare(args.out)
    except (MocapError, OSError) as exc:
        return fail("mocaplab demo", exc, 2)
    with stop_on_signals() as interrupted:
        return _run(args, activities, interrupted)


def _run(args, activities: tuple[str, ...], interrupted: threading.Event) -> int:
    from mocaplab.chain import Chain
    from mocaplab.processing.config import default_config

    t0 = time.monotonic()
    out = args.out.resolve()

    def say(line: str) -> None:
        print(f"[{time.monotonic() - t0:5.1f} s] {line}", flush=True)

    config = default_config()
    records = _write_cohort(out / "source", args.subjects, activities, args.seconds, args.seed,
                            config)
    say(f"{len(records)} synthetic subjects written to {out / 'source'}")
    chain = Chain(out, args={"simulate": ["--cohort", str(out / "source"),
                                          "--speed", f"{args.speed:g}"]},
                  parts=Chain.PARTS + (("dashboard",) if args.web else ()))
    status = 1
    keep: tuple[str, ...] = ()
    try:
        status = _session(chain, records, config, args, say, interrupted)
    finally:
        keep = ("dashboard",) if args.web and not interrupted.is_set() else ()
        exits = chain.stop(keep=keep)           # with --web the page stays up (below)
    left = [f"{part} (pid {c.pid})" for part, c in chain.children.items()
            if part not in keep and c.proc.poll() is None]
    unclean = {part: code for part, code in exits.items() if code != 0}
    say("every process stopped" + (f"; not cleanly: {unclean}" if unclean else " cleanly")
        + (f"; STILL RUNNING: {', '.join(left)}" if left else ""))
    if status != 0 or left:
        say(f"logs in {out / 'logs'}")
        _end_dashboard(chain, keep, say)
        return status or 1
    batch = _batch(out, say)
    say(f"done in {time.monotonic() - t0:.0f} s")
    if keep:
        say(f"the dashboard stays up on {chain.page} (the session's last state and saved trials); "
            f"press Ctrl-C to end it")
        interrupted.wait()
        _end_dashboard(chain, keep, say)
    return 1 if batch or unclean else 0


def _session(chain, records, config, args, say, interrupted: threading.Event) -> int:
    """Start the chain and record every subject as a lab would (register, digitise, each
    trial), then wait for the recorder's saves: 0, 1 when a trial has no kinematics or the
    session failed, 130 when interrupted."""
    session, angles = None, None
    try:
        chain.start()
        say(f"{', '.join(chain.children)} running: "
            + ", ".join(f"{part} pid {c.pid}" for part, c in chain.children.items()))
        say(f"tracker {chain.tracker_url}, bus {chain.bus}, control {chain.control}, angles "
            f"{chain.angles}")
        if chain.page:
            say(f"dashboard on {chain.page}: open it in a browser to watch the session")
        angles = AngleWatch(chain.angles)
        session = Operator(chain, config, speed=args.speed, say=say)
        session.settled()
        for record in records:
            if interrupted.is_set():
                break
            _subject(session, record, config, angles, chain.recordings, say, interrupted)
        failed = _saves(chain.children["record"], session.recorded)
        say(f"the recorder saved {len(session.recorded)} trials and each subject's kinematics"
            if not failed else f"the recorder saved {len(session.recorded)} trials; no "
            f"kinematics for {'; '.join(failed)}")
        st = session.settled()                            # their last loss reports
        lost = ", ".join(f"{k} {v.lost} of {v.received + v.lost}"
                         for k, v in sorted(st.dropped.subscribers.items()))
        say(f"daemon: {st.frames} frames, {st.skipped} skipped, {st.reconnects} "
            f"reconnects; bus messages lost by {lost or 'no subscriber reporting'}")
        return 130 if interrupted.is_set() else 1 if failed else 0
    except MocapError as exc:
        say(f"demo failed: {exc}")
        return 1
    finally:
        if angles is not None:
            angles.close()
        if session is not None:
            session.close()


def _subject(session: Operator, record, config, angles: AngleWatch, recordings: Path, say,
             interrupted: threading.Event) -> None:
    """One subject's session: registered, its landmarks digitised, each trial recorded."""
    sid = record.subject_id
    _register(recordings, record)
    say(f"{sid}: registered ({', '.join(f'{k} {v}' for k, v in record.info.items() if k != 'id')})")
    session.sim("Sim.Trial", f"{sid}/static")
    got = session.digitise(sid)
    say(f"{sid}: {got} of {len(config.virtual_markers)} landmarks digitised")
    for trial in record.trials:
        if interrupted.is_set():
            break
        rate = sample_rate_hz(trial.time_s)
        pose = {m: trial.markers[0, i] for i, m in enumerate(trial.marker_names)}
        session.record(sid, trial.name, len(trial.frame), rate, angles, pose)


def _saves(recorder, recorded: list[tuple[str, str]]) -> list[str]:
    """Wait for the recorder to announce each recorded trial; those it saved without
    kinematics, with why."""
    failed = []
    for sid, trial in recorded:
        done = recorder.wait_announcement(("saved", "failed"), 120, subject=sid, trial=trial)
        if done["event"] == "failed":
            failed.append(f"{trial} of {sid} ({done.get('reason')})")
    return failed


def _batch(out: Path, say) -> int:
    """The batch over the recordings, and where everything is; the batch's exit status."""
    from mocaplab.processing.cli.batch import batch_command

    say("batch kinematics over the recordings:")
    status = batch_command([str(out / "recordings"), "--out", str(out / "results"),
                            "--jobs", "2"])
    print(f"\nrecorded workbooks:   {out / 'recordings'}/<subject>.xlsx\n"
          f"live kinematics:      {out / 'recordings'}/<subject>_kinematics.xlsx\n"
          f"population results:   {out / 'results' / 'population.xlsx'}, "
          f"{out / 'results' / 'results.csv'}\n"
          f"plots:                {out / 'results' / 'plots'}\n"
          f"journal and logs:     {out / 'journal'}, {out / 'logs'}\n"
          f"synthetic source:     {out / 'source'}")
    return status


def _end_dashboard(chain, keep: tuple[str, ...], say) -> None:
    for part in keep:
        code = chain.children[part].stop(chain.stop_timeout_s)
        say(f"{part} stopped" + ("" if code == 0 else f" (exit status {code})"))
