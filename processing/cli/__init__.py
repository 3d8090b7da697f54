"""The processing layer's commands, one module each: ``batch``, ``sample``, ``lab``,
``reference``, ``report`` and ``export``. Each is ``<name>_command(argv) -> int``: 0 success,
1 when some subjects or files failed (the others are written in full), 2 for bad usage or
configuration."""
