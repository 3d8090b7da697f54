"""The live side's commands, one module each; ``pyproject.toml`` declares them as ``mocaplab``
subcommands (the ``mocaplab.commands`` entry points), and the dispatcher imports one only when
it is asked for."""
