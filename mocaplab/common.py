"""What every layer of mocaplab shares, in one leaf module that imports nothing of the project.

- the version (:data:`__version__`);
- the root of the exception tree (:class:`MocapError`) and the configuration error every layer's
  commands report the same way (:class:`ConfigError`);
- the default addresses: everything listens on loopback unless told otherwise;
- the rules for the names that become file names, sheet names and cells (subject ids and trial
  names), so the batch, the recorder, the daemon and the simulator refuse exactly the same names;
- the command-line helpers: argument types, parsing to an exit status, the ``--json-events``
  ready line, signals that stop a loop, the garbage-collector settings of a long-running live
  process, and :func:`run_command`, which turns a :class:`MocapError` into a one-line message and
  an exit status.

``processing``, ``acquisition`` and ``simulators`` may all import this module; it imports none of
them, nor anything above them.
"""

from __future__ import annotations

import argparse
import gc
import json
import re
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("mocaplab")
except _metadata.PackageNotFoundError:  # pragma: no cover - a source tree that was never installed
    __version__ = "0.0.0+unknown"


# -- errors ----------------------------------------------------------------------------------------

class MocapError(Exception):
    """Base of every error mocaplab raises on purpose. Bad argument values raise ``ValueError``."""


class ConfigError(MocapError):
    """A lab configuration file (or a command-line setting) is wrong; the message names the key."""


# -- default addresses ---------------------------------------------------------------------------

LOOPBACK = "127.0.0.1"
TRACKER_PORT = 8765                           # the simulator's TCP port, and tcp:// trackers' default
BUS_ENDPOINT = f"tcp://{LOOPBACK}:5555"       # the daemon's frames, status and events (PUB)
CONTROL_ENDPOINT = f"tcp://{LOOPBACK}:5556"   # the daemon's control requests (REP)
ANGLES_ENDPOINT = f"tcp://{LOOPBACK}:5557"    # the monitor's joint angles (PUB)
LOOPBACK_ANY = f"tcp://{LOOPBACK}:*"          # an ephemeral loopback port (tests, the demo's chain)


# -- names that become paths, sheets and cells -----------------------------------------------------

SUBJECT_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
SUBJECT_ID_RULE = "1 to 64 letters, digits, _ or -, starting with a letter or digit"
TRIAL_NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,30}")
TRIAL_NAME_RULE = "a letter, then letters, digits, _ or -, at most 31 characters"
RESERVED_SHEETS = ("subject", "meta", "landmarks")   # sheets of a subject workbook that are no trial


TRIAL_TYPE_RE = re.compile(r"[A-Za-z][A-Za-z_-]{0,27}[A-Za-z]|[A-Za-z]")
TRIAL_TYPE_RULE = "a trial name without its number: letters, _ or -, at most 29, ending in a letter"


def is_trial_type(value: object) -> bool:
    """Whether ``value`` is a trial type that numbered trials (``gait01``) can be made of."""
    return isinstance(value, str) and TRIAL_TYPE_RE.fullmatch(value) is not None


def is_subject_id(value: object) -> bool:
    """Whether ``value`` is a subject id: a plain file name and nothing else (``fullmatch``, so a
    trailing newline does not pass)."""
    return isinstance(value, str) and SUBJECT_ID_RE.fullmatch(value) is not None


def is_trial_name(value: object) -> bool:
    """Whether ``value`` can name a trial sheet (Excel's 31 characters, no reserved sheet)."""
    return (isinstance(value, str) and TRIAL_NAME_RE.fullmatch(value) is not None
            and value not in RESERVED_SHEETS)


# -- command-line helpers --------------------------------------------------------------------------

class HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default, where it has one that says something (not
    None, False or empty) and the help does not already name it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (action.option_strings and default not in (None, False, "", [], ())
                and default is not argparse.SUPPRESS and "default" not in text):
            text += " (default: %(default)s)"
        return text


def command_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """The argument parser of a ``mocaplab`` subcommand: its help shows every default."""
    return argparse.ArgumentParser(prog=prog, description=description,
                                   formatter_class=HelpFormatter)


def host_port(value: str) -> tuple[str, int]:
    """An argument ``HOST:PORT`` (``[::1]:8050`` for IPv6) as ``(host, port)``."""
    host, sep, port = value.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"{value!r} is not HOST:PORT")
    try:
        number = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise argparse.ArgumentTypeError(f"port {number} is out of range")
    return host.strip("[]"), number


def parse_or_status(parser: argparse.ArgumentParser, argv: list[str] | None
                    ) -> argparse.Namespace | int:
    """Parsed arguments, or the exit status to return: 0 after --help, 2 for bad usage."""
    try:
        return parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0) if exc.code in (0, None) else 2


def positive_int(value: str) -> int:
    """argparse type: a whole number of at least 1."""
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a whole number") from None
    if n < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return n


def positive_float(value: str) -> float:
    """argparse type: a finite number above 0."""
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if not 0 < v < float("inf"):
        raise argparse.ArgumentTypeError("must be a positive finite number")
    return v


def fail(prog: str, exc: BaseException, status: int) -> int:
    """Print ``exc`` as one line on stderr under the command's name and return ``status``."""
    if isinstance(exc, ConfigError):
        print(f"{prog}: configuration error: {exc}", file=sys.stderr)
        return 2
    print(f"{prog}: {exc}", file=sys.stderr)
    return status


def run_command(prog: str, body: Callable[[], int], *, status: int = 2) -> int:
    """``body()``'s exit status; a :class:`MocapError` becomes a one-line message and ``status``
    (a :class:`ConfigError` always 2), Ctrl-C a word and 130. No traceback reaches the user."""
    try:
        return body()
    except MocapError as exc:
        return fail(prog, exc, status)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


def add_json_events(parser: argparse.ArgumentParser) -> None:
    """The ``--json-events`` option of a long-running command (see :func:`announce`)."""
    parser.add_argument("--json-events", action="store_true",
                        help="also print machine-readable lines on stdout: one JSON object per "
                             "line, 'ready' with the bound addresses, then one per event")


def announce(enabled: bool, event: str, **fields: object) -> None:
    """With ``--json-events``, one JSON object line on stdout, ``{"event": event, **fields}``:
    what a launcher (the demo's chain, a lab's own script) reads to learn, for example, which
    ephemeral port a process bound, instead of parsing sentences meant for people. Every other
    stdout line of a command is plain text and never starts with ``{``."""
    if enabled:
        print(json.dumps({"event": event, **fields}, separators=(",", ":")), flush=True)


@contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event that SIGINT and SIGTERM set while the block runs (handlers restored after)."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


SWITCH_INTERVAL_S = 0.0005   # a live process's threads hand the GIL on within this (5 ms default)


def settle_gc() -> None:
    """For a long-running live process, once it is set up: what start-up built is frozen out of
    the garbage collector, and full collections (a pass over every object, such as a daemon's
    thousands of recent frames) come a hundred times less often. Frames, bus messages and
    angles make no reference cycles, so nothing piles up; the stream loses its GC stalls."""
    gc.collect()
    gc.freeze()
    first, second, _ = gc.get_threshold()
    gc.set_threshold(first, second, 1000)
    sys.setswitchinterval(SWITCH_INTERVAL_S)
