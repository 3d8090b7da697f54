"""One client's conversation with the device: bytes in, reply bytes out.

Framing errors get the answers a device gives: a bad CRC ``ERROR04``, an over-long command
``ERROR02``, anything else unparseable ``ERROR01``. The same session serves the TCP server, the
pseudo-terminal and in-memory tests (it is a ``loop://`` peer).
"""

from __future__ import annotations

from mocaplab.acquisition.protocol.codec import MAX_COMMAND, CommandDecoder
from mocaplab.shared.errors import ProtocolError

from .device import Device
from .device.codes import Code, refusal


def _framing_error(err: ProtocolError) -> bytes:
    reason = err.reason
    code = (Code.BAD_CRC if "CRC" in reason else Code.COMMAND_TOO_LONG if "longer than" in reason
            else Code.INVALID_COMMAND)
    return refusal(code)


class Session:
    def __init__(self, device: Device, *, max_command: int = MAX_COMMAND) -> None:
        self.device = device
        self.decoder = CommandDecoder(max_length=max_command)
        self.commands = 0

    def replies(self, data: bytes) -> list[tuple[str, bytes]]:
        """``(command name, reply bytes)`` for every command completed by ``data``
        (name "" for a framing error)."""
        out: list[tuple[str, bytes]] = []
        for item in self.decoder.feed(data):
            if isinstance(item, ProtocolError):
                out.append(("", _framing_error(item)))
            else:
                self.commands += 1
                out.append((item.name, self.device.handle(item)))
        return out

    def receive(self, data: bytes) -> bytes:
        """All replies to ``data``, as one block (what a ``loop://`` peer answers)."""
        return b"".join(reply for _, reply in self.replies(data))

    def serial_break(self) -> bytes:
        self.decoder.reset()
        return self.device.reset()
