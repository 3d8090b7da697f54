"""Command-line support shared by every layer's commands: argument types, parsers whose help shows
the defaults, parsing to an exit status, one-line logs and errors, the ``--json-events`` lines."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path

from .errors import ConfigError, MocapError, one_line
from .processes import Terminated
from .rates import rate_problem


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


def _number(value: str) -> float:
    try:
        return float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None


def frame_rate(value: str) -> float:
    """argparse type: a frame rate (:func:`rate_problem`)."""
    v = _number(value)
    problem = rate_problem(v)
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return v


def positive_float(value: str) -> float:
    """argparse type: a finite number above 0."""
    v = _number(value)
    if not 0 < v < float("inf"):
        raise argparse.ArgumentTypeError("must be a positive finite number")
    return v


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


def run_parsed(parser: argparse.ArgumentParser, argv: list[str] | None,
               body: Callable[[argparse.Namespace], int], *, status: int = 2) -> int:
    """Parse ``argv`` (bad usage: its exit status) and run ``body(args)`` as
    :func:`run_command` does."""
    args = parse_or_status(parser, argv)
    if isinstance(args, int):
        return args
    return run_command(parser.prog, lambda: body(args), status=status)


LAB_HELP = "lab configuration (default: the paper's lab; see 'mocaplab lab')"


def lab_option(parser: argparse.ArgumentParser, help: str = LAB_HELP) -> None:
    """The ``--config LAB.toml`` option every command that reads a lab file takes: the same
    name, metavar and default (the paper's lab) in every layer."""
    parser.add_argument("--config", type=Path, metavar="LAB.toml", help=help)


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
