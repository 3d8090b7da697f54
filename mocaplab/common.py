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
import logging
import re
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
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
SUBJECT_SHEETS = ("subject", "meta", "landmarks")      # a subject workbook's sheets that are no trial
KINEMATICS_SHEETS = ("summary", "anthropometry", "quality", "fills", "settings", "warnings",
                     "events", "gait_cycles", "cycle_curves", "scores")   # a kinematics workbook's
RESERVED_SHEETS = SUBJECT_SHEETS + KINEMATICS_SHEETS   # no trial is named like one, in any case
TYPE_SHEET_PREFIXES = ("curves_", "cycles_")           # population.xlsx: a sheet per trial type
MAX_SHEET = 31                                         # Excel's longest sheet name
MAX_TRIAL_TYPE = MAX_SHEET - max(len(p) for p in TYPE_SHEET_PREFIXES)   # 24
TRIAL_NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,30}")
TRIAL_NAME_RULE = (f"a letter, then letters, digits, _ or -, at most {MAX_SHEET} characters, "
                   f"at most {MAX_TRIAL_TYPE} without the trailing number; not one of mocaplab's "
                   f"own sheets ({', '.join(RESERVED_SHEETS)}) in any case")
TRIAL_TYPE_RE = re.compile(r"[A-Za-z][A-Za-z_-]{0,%d}[A-Za-z]|[A-Za-z]" % (MAX_TRIAL_TYPE - 2))
TRIAL_TYPE_RULE = (f"a trial name without its number: letters, _ or -, at most {MAX_TRIAL_TYPE}, "
                   f"ending in a letter")


def trial_type(name: str) -> str:
    """The trial name without its trailing digits (``squat01`` -> ``squat``)."""
    return name.rstrip("0123456789").rstrip("_-") or name


def is_trial_type(value: object) -> bool:
    """Whether ``value`` is a trial type that numbered trials (``gait01``) can be made of."""
    return isinstance(value, str) and TRIAL_TYPE_RE.fullmatch(value) is not None


def is_subject_id(value: object) -> bool:
    """Whether ``value`` is a subject id: a plain file name and nothing else (``fullmatch``, so a
    trailing newline does not pass)."""
    return isinstance(value, str) and SUBJECT_ID_RE.fullmatch(value) is not None


def is_trial_name(value: object) -> bool:
    """Whether ``value`` can name a trial: a sheet of the subject's workbooks and a file of its
    own (Excel's 31 characters; its trial type fits ``population.xlsx``'s ``cycles_<type>``;
    none of the sheets mocaplab itself writes, whatever the case)."""
    return (isinstance(value, str) and TRIAL_NAME_RE.fullmatch(value) is not None
            and value.lower() not in RESERVED_SHEETS
            and len(trial_type(value)) <= MAX_TRIAL_TYPE)


def case_clash(name: str, existing: Iterable[str]) -> str | None:
    """The name among ``existing`` that ``name`` equals but for case (``GAIT01`` and ``gait01``;
    spreadsheet programs and some file systems take them for one), or whose trial type it equals
    but for case (``GAIT02`` beside ``gait01``: one ``population.xlsx`` sheet each); None when
    there is none. ``name`` itself among ``existing`` is no clash."""
    folded, kind = name.casefold(), trial_type(name)
    for other in existing:
        if other == name:
            continue
        if other.casefold() == folded:
            return other
        other_kind = trial_type(other)
        if other_kind != kind and other_kind.casefold() == kind.casefold():
            return other
    return None


# -- frame rates -----------------------------------------------------------------------------------

MIN_RATE_HZ = 0.1          # a frame each 10 s: slower is no motion capture
MAX_RATE_HZ = 100_000.0    # above any tracker or high-speed camera a lab records with


def rate_problem(rate_hz: object) -> str | None:
    """Why ``rate_hz`` is no frame rate mocaplab takes (``None`` when it is one): a finite number
    from :data:`MIN_RATE_HZ` to :data:`MAX_RATE_HZ` (a file's ``1e30`` or ``1e-30`` is refused
    where it is read, not met as a division by zero or a simulator that spins)."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)):
        return f"{rate_hz!r} is not a number"
    if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:        # NaN fails this too
        return (f"{rate_hz:g} Hz is outside the frame rates mocaplab takes "
                f"({MIN_RATE_HZ:g} to {MAX_RATE_HZ:,.0f} Hz)")
    return None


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


def frame_rate(value: str) -> float:
    """argparse type: a frame rate (:func:`rate_problem`)."""
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    problem = rate_problem(v)
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return v


def positive_float(value: str) -> float:
    """argparse type: a finite number above 0."""
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if not 0 < v < float("inf"):
        raise argparse.ArgumentTypeError("must be a positive finite number")
    return v


_UNPRINTABLE = re.compile(r"[^\S ]|[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def one_line(text: object) -> str:
    """``text`` on one line: line breaks, tabs and other control characters as their Python
    escapes (a folder named ``S01\\nX`` is shown as ``S01\\nX``, not as two lines of a log)."""
    return _UNPRINTABLE.sub(lambda m: repr(m.group())[1:-1], str(text))


class OneLineFormatter(logging.Formatter):
    """A log formatter whose every record is one line (:func:`one_line`)."""

    def format(self, record: logging.LogRecord) -> str:
        return one_line(super().format(record))


def log_to_stderr(level: int, fmt: str = "%(asctime)s %(levelname)s %(message)s") -> None:
    """A command's log on stderr, one line a record."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(OneLineFormatter(fmt))
    logging.basicConfig(level=level, handlers=[handler])


def fail(prog: str, exc: BaseException, status: int) -> int:
    """Print ``exc`` as one line on stderr under the command's name and return ``status``."""
    if isinstance(exc, ConfigError):
        print(f"{prog}: configuration error: {one_line(exc)}", file=sys.stderr)
        return 2
    print(f"{prog}: {one_line(exc)}", file=sys.stderr)
    return status


class Terminated(KeyboardInterrupt):
    """SIGTERM inside :func:`sigterm_interrupts`: unwinds like Ctrl-C, so the same clean-up runs
    (child processes killed, scratch folders removed)."""


@contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """While the block runs (in the main thread), SIGTERM raises :class:`Terminated`."""
    def handler(signum, frame):
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_command(prog: str, body: Callable[[], int], *, status: int = 2) -> int:
    """``body()``'s exit status; a :class:`MocapError` becomes a one-line message and ``status``
    (a :class:`ConfigError` always 2), Ctrl-C a word and 130, SIGTERM (see
    :func:`sigterm_interrupts`) a word and 143. No traceback reaches the user."""
    try:
        return body()
    except MocapError as exc:
        return fail(prog, exc, status)
    except Terminated:
        print(f"{prog}: terminated", file=sys.stderr)
        return 143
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


def die_with_parent(sig: int) -> bool:
    """On Linux, have this process get ``sig`` when the one that started it dies, even by SIGKILL
    (``PR_SET_PDEATHSIG``); whether that could be set. For a child, before or after exec."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, sig)      # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return False
    return True


MMAP_THRESHOLD = 32 << 20    # glibc's largest: blocks up to this come from the heap, not mmap
TRIM_THRESHOLD = 256 << 20   # freed heap is kept up to this, not handed back at once


def keep_freed_memory() -> bool:
    """For a batch process, once: have glibc keep the memory it frees for the next allocation
    instead of returning each block of over 128 kB to the system (``mallopt``); whether that
    could be set. A trial's arrays are allocated and freed again for every trial, and on a
    virtual machine each page of a block fresh from the system costs a fault of microseconds
    when first written (docs/kinetics.md, "Speed": half of a 1,000-frame trial's kinetics).
    The process keeps its peak size instead of shrinking between trials."""
    global _freed_kept
    if _freed_kept is None:
        _freed_kept = False
        if sys.platform.startswith("linux"):
            import ctypes

            try:
                libc = ctypes.CDLL(None)
                _freed_kept = bool(libc.mallopt(-3, MMAP_THRESHOLD)      # M_MMAP_THRESHOLD
                                   and libc.mallopt(-1, TRIM_THRESHOLD))  # M_TRIM_THRESHOLD
            except (OSError, AttributeError):     # not glibc
                pass
    return _freed_kept


_freed_kept: bool | None = None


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
