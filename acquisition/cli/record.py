"""``mocaplab record``: the recorder, live from the bus or rebuilding a journal."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from mocaplab.shared.cli import announce, command_parser, fail, lab_option
from mocaplab.shared.errors import MocapError
from mocaplab.shared.processes import settle_gc, stop_on_signals

from .options import (
    bus_option,
    client_curve,
    client_keys_options,
    control_of,
    control_option,
    live_args,
)


def record_command(argv: list[str] | None = None) -> int:
    """Record trials from the bus into subject workbooks."""
    args = live_args(_parser(), argv)
    if isinstance(args, int):
        return args
    from mocaplab.processing.config import load_config
    from mocaplab.shared.version import __version__

    from ..services.recorder.service import Recorder

    if args.from_journal is not None and not args.from_journal.is_file():
        print(f"mocaplab record: {args.from_journal}: no such journal file", file=sys.stderr)
        return 2
    live = args.from_journal is None
    try:
        config = load_config(args.config)
        curve = client_curve(args)
        recorder = Recorder(args.bus, args.out, config, kinematics=not args.no_kinematics,
                            curve=curve, c3d=args.c3d,
                            version=__version__,
                            control=control_of(args) if live else None,
                            on_saved=lambda subject, trial, frames, path, error: _saved(
                                args.json_events, subject, trial, frames, path, error),
                            on_landmark=lambda subject, landmark, path: _landmark(
                                args.json_events, subject, landmark, path))
    except (MocapError, OSError) as exc:
        return fail("mocaplab record", exc, 2)
    if not live:
        return _rebuild(recorder, args.from_journal)
    print(f"recording from {args.bus} into {args.out.resolve()}", flush=True)
    announce(args.json_events, "ready", command="record", bus=args.bus, out=str(args.out.resolve()))
    settle_gc()
    try:
        with stop_on_signals() as stop:
            recorder.run(stop)
    finally:
        recorder.close()
    print(f"recorder stopped; {len(recorder.saved)} trial(s) saved", flush=True)
    return 0


def _parser():
    p = command_parser("mocaplab record", (
        "Subscribe to the acquisition daemon's bus and write each trial, when it stops, into "
        "OUT/<subject>.xlsx (frames the bus lost come from the daemon's journal), then compute "
        "that subject's kinematics (OUT/<subject>_kinematics.xlsx). Ctrl-C stops."))
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="the recordings folder: <subject>.xlsx, <subject>_kinematics.xlsx")
    bus_option(p)
    lab_option(p)
    control_option(p, "the daemon's control socket, asked at start whether a trial is already "
                        "recording (then rebuilt from the journal); 'none' to skip", optional=True)
    p.add_argument("--no-kinematics", action="store_true",
                   help="save the trials only, not their kinematics")
    p.add_argument("--c3d", action="store_true",
                   help="also write each trial, as it ends, to OUT/<subject>/<trial>.c3d")
    p.add_argument("--from-journal", type=Path, metavar="FILE",
                   help="do not subscribe: rebuild every trial of a daemon's journal into OUT "
                        "(after a recorder was lost or its disk was full), then exit")
    client_keys_options(p)
    return p


def _rebuild(recorder, journal: Path) -> int:
    """``--from-journal``: every trial of ``journal`` rebuilt; 1 when none was, or when the
    journal is damaged (what was lost is said)."""
    try:
        written, damage = recorder.replay(journal)
    except (MocapError, OSError, ValueError) as exc:
        print(f"mocaplab record: {journal}: {exc}", file=sys.stderr)
        return 1
    finally:
        recorder.close()
    print(f"{len(written)} trial(s) rebuilt from {journal}", flush=True)
    if damage.damaged:
        print(f"mocaplab record: {journal} is damaged: {len(damage.skipped)} range(s) passed "
              f"over ({damage.describe()}); frames were lost, see the log", file=sys.stderr)
        return 1
    return 0 if written else 1


def _saved(json_events: bool, subject: str, trial: str, frames: int, path,
           error: str | None) -> None:
    """A saved trial said on stdout (and as a JSON event): ``saved``, or ``failed`` with why
    its kinematics could not be had (its frames are saved all the same)."""
    if error is None:
        print(f"saved {trial} of {subject}: {frames} frames in {path}", flush=True)
        announce(json_events, "saved", subject=subject, trial=trial, frames=frames,
                 path=str(path), t_wall_ns=time.time_ns())
        return
    print(f"failed {trial} of {subject}: {frames} frames in {path}, no kinematics: {error}",
          flush=True)
    announce(json_events, "failed", subject=subject, trial=trial, frames=frames, path=str(path),
             reason=error, t_wall_ns=time.time_ns())


def _landmark(json_events: bool, subject: str, landmark: str, path) -> None:
    print(f"saved landmark {landmark} of {subject} in {path}", flush=True)
    announce(json_events, "landmark_saved", subject=subject, landmark=landmark, path=str(path))
