"""The ``mocaplab`` command: a dispatcher over subcommands that each layer declares.

Subcommands are entry points in the group ``mocaplab.commands`` (see ``pyproject.toml``). Each is a
callable ``main(argv: list[str]) -> int`` whose module docstring's first line is its summary. Only the
subcommand asked for is imported, so no layer is loaded by another one's command.
"""

from __future__ import annotations

import os
import sys
from importlib import metadata

from mocaplab import __version__
from mocaplab.shared.cli import run_command
from mocaplab.shared.processes import configure_compiler, sigterm_interrupts

COMMAND_GROUP = "mocaplab.commands"


def _commands() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=COMMAND_GROUP)}


def _usage(commands: dict[str, metadata.EntryPoint]) -> str:
    names = ", ".join(sorted(commands)) or "(none installed)"
    return (
        "usage: mocaplab COMMAND [ARGS...]\n"
        f"commands: {names}\n"
        "'mocaplab COMMAND --help' describes one command; 'mocaplab --version' prints the version."
    )


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand and return its exit status (2 for bad usage).

    No traceback or backtrace reaches a user: every command turns its errors into one line, and
    the Rust code inside the workbook reader (and any process a command starts) is told not to
    print backtraces, whatever the environment says."""
    os.environ["RUST_BACKTRACE"] = "0"
    args = list(sys.argv[1:] if argv is None else argv)
    commands = _commands()
    if not args or args[0] in ("-h", "--help"):
        print(_usage(commands))
        return 0 if args else 2
    if args[0] == "--version":
        print(f"mocaplab {__version__}")
        return 0
    name, rest = args[0], args[1:]
    entry = commands.get(name)
    if entry is None:
        print(f"mocaplab: unknown command {name!r}\n{_usage(commands)}", file=sys.stderr)
        return 2
    # SIGTERM unwinds as Ctrl-C does from here on, so a signal at any moment (even while the
    # command's modules load, before it has started anything) ends in one line, not a
    # traceback; a command that handles signals itself sets its own handlers for its loop

    def run() -> int:
        configure_compiler()       # before the command loads the kernels (shared/processes.py)
        return int(entry.load()(rest))

    with sigterm_interrupts():
        return run_command(f"mocaplab {name}", run)


if __name__ == "__main__":
    sys.exit(main())
