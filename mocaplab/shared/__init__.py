"""What every layer of mocaplab shares, one module a meaning, importing nothing of the project:

- :mod:`.version`, the installed version;
- :mod:`.errors`, the root of the exception tree and the configuration error, and one-line text;
- :mod:`.addresses`, the default addresses (everything listens on loopback unless told otherwise)
  and the one answer to "is this loopback";
- :mod:`.names`, the rules for the names that become file names, sheet names and cells (subject
  ids and trial names), so the batch, the recorder, the daemon and the simulator refuse exactly
  the same names;
- :mod:`.rates`, the frame rates mocaplab takes;
- :mod:`.processes`, signals that stop a loop, dying with a parent, the memory and garbage
  collector settings of long-running processes;
- :mod:`.cli`, the command-line support: argument types, parsing to an exit status, the
  ``--json-events`` ready line, and :func:`~.cli.run_command`, which turns a
  :class:`~.errors.MocapError` into a one-line message and an exit status.

``processing``, ``acquisition`` and ``simulators`` may all import these modules; they import none
of them, nor anything above them.
"""
