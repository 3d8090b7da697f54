"""``mocaplab trial start|stop|next`` and ``mocaplab status``: the operator's commands to the
acquisition daemon's control socket, each a one-line answer (or JSON with ``--json``); a refusal
or a daemon that does not answer exits 1."""

from __future__ import annotations

import argparse
import json
import sys

from mocaplab.common import CONTROL_ENDPOINT, HelpFormatter, MocapError, command_parser, fail, parse_or_status

from .options import client_curve, client_keys_options, endpoint

TIMEOUT_S = 10.0     # a start or stop is answered in milliseconds; a stop waits for its event


def _client_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--control", default=CONTROL_ENDPOINT, type=endpoint, metavar="ENDPOINT",
                   help=f"the daemon's control socket (default: {CONTROL_ENDPOINT})")
    client_keys_options(p)
    p.add_argument("--json", action="store_true", help="print the daemon's reply as JSON")


def _ask(prog: str, args, payload: dict) -> tuple[int, dict | None]:
    """The daemon's reply, or the exit status of a failure already reported on stderr."""
    import zmq

    from ..bus.control import ControlTimeout, request

    context = zmq.Context()
    try:
        answer = request(context, args.control, payload, timeout_s=TIMEOUT_S,
                         curve=client_curve(args))
    except ControlTimeout as exc:
        print(f"{prog}: {exc} (is mocaplab acquire running, on that --control?)", file=sys.stderr)
        return 1, None
    except MocapError as exc:
        return fail(prog, exc, 2), None
    finally:
        context.destroy(linger=0)
    if args.json:
        print(json.dumps(answer))
    if not answer.get("ok"):
        if not args.json:
            print(f"{prog}: refused: {answer.get('error')}", file=sys.stderr)
        return 1, answer
    return 0, answer


def _frames(answer: dict) -> str:
    first, last = answer.get("first_frame"), answer.get("last_frame")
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
    args = parse_or_status(p, argv)
    if isinstance(args, int):
        return args
    prog = f"mocaplab trial {args.action}"
    if args.action == "start":
        payload = {"cmd": "start_trial", "subject": args.subject, "trial": args.trial}
    elif args.action == "stop":
        payload = {"cmd": "stop_trial"}
        if args.at_frame is not None:
            payload["at_frame"] = args.at_frame
    else:
        payload = {"cmd": "next_trial", "subject": args.subject}
        if args.type is not None:
            payload["type"] = args.type
    status, answer = _ask(prog, args, payload)
    if status == 0 and not args.json:
        assert answer is not None
        who = f"{answer.get('subject')} {answer.get('trial')}"
        if args.action == "stop":
            print(f"{who}: ends after frame {answer.get('at_frame')}" if answer.get("scheduled")
                  else f"stopped {who}: {_frames(answer)}")
        else:
            print(f"recording {who}")
    return status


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
    status, st = _ask("mocaplab status", args, {"cmd": "status"})
    if status != 0 or st is None:
        return status
    session = None
    if args.subject is not None:
        status, session = _ask("mocaplab status", args, {"cmd": "session", "subject": args.subject})
        if status != 0 or session is None:
            return status
    if args.json:
        return 0
    trial = st.get("trial")
    losses = ", ".join(f"{k} lost {v['lost']} of {v['received'] + v['lost']}"
                       for k, v in sorted((st.get("dropped") or {}).get("subscribers", {}).items()))
    line = (f"link {st.get('link')} at {st.get('rate_hz'):g} Hz; {st.get('frames')} frames, "
            f"{st.get('skipped')} skipped; "
            + (f"recording {trial['subject']} {trial['trial']}" if trial else "no trial recording")
            + (f"; refusing new trials: {st['refusing']}" if st.get("refusing") else "")
            + (f"; {losses}" if losses else ""))
    print(line)
    if session is not None:
        done = [t["name"] for t in session["trials"] if t["done"]]
        print(f"{session['subject']}: {len(done)} of {len(session['trials'])} trials of the "
              f"protocol done" + (f" ({', '.join(done)})" if done else "")
              + (f"; next {session['next']}" if session.get("next") else "; protocol complete"))
    return 0
