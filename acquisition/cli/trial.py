"""``mocaplab trial start|stop|next`` and ``mocaplab status``: the operator's commands to the
acquisition daemon's control socket, each a one-line answer (or JSON with ``--json``); a refusal
or a daemon that does not answer exits 1."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import msgspec

from mocaplab.shared.cli import HelpFormatter, command_parser, fail, parse_or_status
from mocaplab.shared.errors import MocapError

from .options import client_curve, client_keys_options, control_option

if TYPE_CHECKING:
    from ..bus.client import DaemonClient

TIMEOUT_S = 10.0     # a start or stop is answered in milliseconds; a stop waits for its event
CONNECT_S = 1.0      # for a daemon to accept the connection (loopback: a millisecond)


def _client_options(p: argparse.ArgumentParser) -> None:
    control_option(p)
    client_keys_options(p)
    p.add_argument("--json", action="store_true", help="print the daemon's reply as JSON")


def _ask(prog: str, args, call: Callable[[DaemonClient], Any], *, echo: bool = True
         ) -> tuple[int, Any]:
    """``call(client)``'s typed reply, printed as JSON with ``--json`` (and ``echo``), or the exit
    status of a failure already reported (a refusal or no answer 1, bad keys 2)."""
    import zmq

    from mocaplab.shared.errors import ControlTimeout, RequestError, RequestRefused

    from ..bus.client import DaemonClient

    context = zmq.Context()
    try:
        answer = call(DaemonClient(context, args.control, curve=client_curve(args),
                                   timeout_s=TIMEOUT_S, connect_s=CONNECT_S))
    except ControlTimeout as exc:
        print(f"{prog}: {exc} (is mocaplab acquire running, on that --control?)", file=sys.stderr)
        return 1, None
    except (RequestRefused, RequestError) as exc:
        if args.json:
            print(json.dumps({"ok": False, "error": str(exc)}))
        else:
            print(f"{prog}: refused: {exc}", file=sys.stderr)
        return 1, None
    except MocapError as exc:
        return fail(prog, exc, 2), None
    finally:
        context.destroy(linger=0)
    if args.json and echo:
        print(json.dumps({"ok": True, **msgspec.to_builtins(answer)}))
    return 0, answer


def _frames(answer) -> str:
    first, last = answer.first_frame, answer.last_frame
    return "no frame" if first is None else f"frames {first} to {last}"


def trial_command(argv: list[str] | None = None) -> int:
    """Start, stop, or start the next trial of the session protocol."""
    p = command_parser("mocaplab trial", (
        "Start and stop trials on a running acquisition daemon (mocaplab acquire). 'next' starts "
        "the next trial of the lab file's [session] protocol for a subject, named and numbered "
        "by the daemon (gait03 after gait02, continuing an interrupted session)."))
    sub = p.add_subparsers(dest="action", required=True, metavar="start|stop|next")
    start = sub.add_parser("start", formatter_class=HelpFormatter,
                           help="start a trial: mocaplab trial start SUBJECT TRIAL",
                           description="Start recording a trial of a subject.")
    start.add_argument("subject", help="the subject id (letters, digits, _ or -)")
    start.add_argument("trial", help="the trial name, such as gait01")
    stop = sub.add_parser("stop", formatter_class=HelpFormatter,
                          help="stop the trial being recorded",
                          description="Stop the trial being recorded.")
    stop.add_argument("--at-frame", type=int, metavar="N",
                      help="end the trial with the last frame numbered at most N (default: now)")
    nxt = sub.add_parser("next", formatter_class=HelpFormatter,
                         help="start the subject's next trial of the session protocol",
                         description="Start the subject's next trial of the lab file's [session] "
                                     "protocol, named and numbered by the daemon.")
    nxt.add_argument("subject", help="the subject id")
    nxt.add_argument("--type", metavar="TYPE",
                     help="instead, the next number of this trial type (gait: gait04 after gait03)")
    for parser in (start, stop, nxt):
        _client_options(parser)
    for parser in (start, nxt):
        parser.add_argument("--simulator", metavar="tcp://HOST:PORT",
                            help="first switch the simulator (simulate --cohort) to a trial of "
                                 "this trial's type, so that a squat replays a squat (no "
                                 "hardware; default: the simulator is left as it is)")
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    prog = f"mocaplab trial {args.action}"
    if getattr(args, "simulator", None):
        _replay_type(prog, args)
    if args.action == "start":
        status, answer = _ask(prog, args, lambda c: c.start_trial(args.subject, args.trial))
    elif args.action == "stop":
        status, answer = _ask(prog, args, lambda c: c.stop_trial(args.at_frame))
    else:
        status, answer = _ask(prog, args, lambda c: c.next_trial(args.subject, args.type))
    if status == 0 and not args.json:
        who = f"{answer.subject} {answer.trial}"
        if args.action == "stop":
            print(f"{who}: ends after frame {answer.at_frame}" if answer.scheduled
                  else f"stopped {who}: {_frames(answer)}")
        else:
            print(f"recording {who}")
            if answer.missing:
                named = ", ".join(answer.missing[:4]) + (", ..." if len(answer.missing) > 4 else "")
                print(f"{prog}: warning: {answer.subject} lacks {len(answer.missing)} landmark(s) "
                      f"the lab needs ({named}): this trial's kinematics wait for them; digitise "
                      f"them (mocaplab digitize)", file=sys.stderr)
    return status


def _replay_type(prog: str, args) -> None:
    """Switch the simulator to a trial of the type about to be recorded (``SET Sim.Trial=
    <type>``); a simulator without one replays on, said in a line."""
    from mocaplab.shared.names import trial_type

    from ..tracker.driver import Tracker

    if args.action == "start":
        kind: str | None = trial_type(args.trial)
    elif args.type:
        kind = args.type
    else:                                    # the protocol's next trial, as the daemon names it
        status, state = _ask(prog, args, lambda c: c.session(args.subject), echo=False)
        kind = trial_type(state.next) if status == 0 and state.next else None
    if kind is None:
        return
    try:
        Tracker.one_command(args.simulator, "SET", f"Sim.Trial={kind}")
    except MocapError as exc:
        print(f"{prog}: warning: the simulator replays on as it was (no {kind!r} trial in its "
              f"cohort, or it did not answer: {exc})", file=sys.stderr)


def status_command(argv: list[str] | None = None) -> int:
    """One line of the daemon's state: the link, the frames, the trial, the subscribers' losses."""
    p = command_parser("mocaplab status", (
        "The acquisition daemon's state in one line: the tracker link, frames received and "
        "skipped, the trial recording, and what each subscriber class reported lost. With "
        "--subject, also that subject's session protocol: what is done and what is next."))
    p.add_argument("--subject", help="also show this subject's session protocol")
    _client_options(p)
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    status, st = _ask("mocaplab status", args, lambda c: c.status(), echo=False)
    if status != 0:
        return status
    session = None
    if args.subject is not None:
        status, session = _ask("mocaplab status", args, lambda c: c.session(args.subject),
                               echo=False)
        if status != 0:
            return status
    if args.json:           # one document: the status, with the subject's session in it
        doc = {"ok": True, **msgspec.to_builtins(st)}
        if session is not None:
            doc["session"] = msgspec.to_builtins(session)
        print(json.dumps(doc))
        return 0
    losses = ", ".join(f"{k} lost {v.lost} of {v.received + v.lost}"
                       for k, v in sorted(st.dropped.subscribers.items()))
    rate = "?" if st.rate_hz is None else f"{st.rate_hz:g}"
    line = (f"link {st.link} at {rate} Hz; {st.frames} frames, {st.skipped} skipped; "
            + (f"recording {st.trial.subject} {st.trial.trial}" if st.trial
               else "no trial recording")
            + (f"; refusing new trials: {st.refusing}" if st.refusing else "")
            + (f"; {losses}" if losses else ""))
    if session is not None:
        done = [t.name for t in session.trials if t.done]
        line += (f"; {session.subject}: {len(done)} of {len(session.trials)} trials of the "
                 f"protocol done" + (f" ({', '.join(done)})" if done else "")
                 + (f", next {session.next}" if session.next else ", protocol complete"))
    print(line)
    return 0
