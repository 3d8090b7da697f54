"""How the simulated device refuses a command: :class:`Refused` carries the error code it answers
with (``ERRORxx``). The codes are the protocol's, named once in :mod:`mocaplab.acquisition.protocol.errors`.
"""

from __future__ import annotations

import re

from mocaplab.acquisition.protocol.codec import encode_ascii_reply
from mocaplab.acquisition.protocol.errors import Code, error_reply
from mocaplab.shared.errors import Refused

__all__ = ["Code", "Refused", "hex_field", "refusal"]



def refusal(code: int) -> bytes:
    """The encoded ``ERRORxx`` reply."""
    return encode_ascii_reply(error_reply(code))


def hex_field(text: str, width: int) -> int:
    """A fixed-width hexadecimal parameter, strictly: exactly ``width`` hex digits (no sign, no
    space, no ``0x``), else the device's "incorrect number of parameters" refusal."""
    if len(text) != width or re.fullmatch(r"[0-9A-Fa-f]+", text) is None:
        raise Refused(Code.BAD_PARAMETERS)
    return int(text, 16)
