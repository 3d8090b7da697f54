"""The root of mocaplab's exception tree, the configuration error every layer's commands report
the same way, and text made one line (an error or a log record is never two lines)."""

from __future__ import annotations

import re


class MocapError(Exception):
    """Base of every error mocaplab raises on purpose. Bad argument values raise ``ValueError``."""


class ConfigError(MocapError):
    """A lab configuration file (or a command-line setting) is wrong; the message names the key."""


_UNPRINTABLE = re.compile(r"[^\S ]|[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def one_line(text: object) -> str:
    """``text`` on one line: line breaks, tabs and other control characters as their Python
    escapes (a folder named ``S01\\nX`` is shown as ``S01\\nX``, not as two lines of a log)."""
    return _UNPRINTABLE.sub(lambda m: repr(m.group())[1:-1], str(text))
