"""Port handles and tool definitions: PHRQ, PVWR, PINIT, PENA, PDIS, PHF, PHSR and PHINF.

:class:`Ports` is one part of the :class:`~mocaplab.simulators.device.Device`, and the only owner
of its handles: ``ports`` (handle -> :class:`Port`), the next handle, and which bodies a loaded
tool already stands for. A loaded tool file is matched to the scene body of its name, else to the
next body not yet assigned; the pointer's file to the pointer. A tool's definition is its body's
(the names and marker geometry the device was built with), whichever trial is replayed.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from mocaplab.acquisition.protocol.replies import (
    PORT_ENABLED,
    PORT_INITIALIZED,
    PORT_OCCUPIED,
    ToolInfo,
    encode_phinf,
    encode_phsr,
)
from mocaplab.shared.errors import Refused

from ..aurora import CHANNELS_PER_PORT
from ..tools import check_rom, make_rom, rom_geometry, rom_name
from .codes import Code, hex_field
from .mode import Mode
from .pointer import POINTER_PLATE

ROM_CAPACITY = 1024
HANDLES_OFFERED = 32          # port handles the device gives out (and reports in SFLIST 02)


@dataclass
class Port:
    handle: int
    rom: bytearray = field(default_factory=lambda: bytearray(ROM_CAPACITY))
    written: int = 0
    initialized: bool = False
    enabled: bool = False
    priority: str = "D"
    body: int | None = None

    @property
    def status(self) -> int:
        s = PORT_OCCUPIED if self.written else 0
        if self.initialized:
            s |= PORT_INITIALIZED
        if self.enabled:
            s |= PORT_ENABLED
        return s


class Ports:
    """The port-handle commands and the handles they manage."""

    def __init__(self, names: Sequence[str], geometry: Sequence[np.ndarray], pointer_name: str,
                 *, family: str, preloaded: bool, mode: Mode) -> None:
        self.names = tuple(names)
        self.geometry = tuple(geometry)
        self.pointer_name = pointer_name
        self.pointer = len(self.names)          # the pointer's body index, after the scene's
        self.family = family
        self.preloaded = preloaded
        self.mode = mode
        self.ports: dict[int, Port] = {}
        self.next_handle = 1
        self.assigned: set[int] = set()
        self.late: dict[int, int] = {}          # handle -> the body whose sensor its PINIT shows

    def commands(self) -> dict[str, Callable[[str], str]]:
        return {"PHSR": self.phsr, "PHRQ": self.phrq, "PHF": self.phf, "PVWR": self.pvwr,
                "PINIT": self.pinit, "PHINF": self.phinf, "PENA": self.pena, "PDIS": self.pdis}

    def clear(self) -> None:
        """Power-up: no handles, or (``preloaded``) one per body and the pointer, as wired tools.
        An Aurora's sensors are wired two to a port (dual 5-DOF tools): the second of a port
        gets its handle only once the first is initialised, as on the device."""
        self.ports = {}
        self.next_handle = 1
        self.assigned = set()
        self.late = {}
        if self.family == "aurora":
            for first in range(0, len(self.names), CHANNELS_PER_PORT):
                handle = self._wire(first)
                if first + 1 < len(self.names):
                    self.late[handle] = first + 1
        elif self.preloaded:
            for i in range(len(self.names) + 1):      # the bodies, then the pointer
                self._wire(i)

    def loaded(self) -> list[tuple[int, Port]]:
        """The handles, in order, with their ports."""
        return sorted(self.ports.items())

    def key(self) -> tuple:
        """What a tracking reply depends on of the ports (a cache key)."""
        return tuple((h, p.written, p.enabled, p.body, p.status) for h, p in self.loaded())

    def enable_all(self) -> None:
        """Every loaded tool initialised and enabled (a scratch device for timing)."""
        for port in self.ports.values():
            port.initialized = port.enabled = True

    def _wire(self, body: int) -> int:
        """A port handle for the tool of ``body`` (the pointer after the scene's bodies)."""
        name, geom = ((self.names[body], self.geometry[body]) if body < len(self.names) else
                      (self.pointer_name, POINTER_PLATE))
        port = Port(self.next_handle)
        rom = make_rom(name, geom)
        port.rom[:len(rom)] = rom
        port.written = len(rom)
        port.body = body
        self.assigned.add(body)
        self.ports[port.handle] = port
        self.next_handle += 1
        return port.handle

    def _port(self, text: str) -> Port:
        if not re.fullmatch(r"[0-9A-Fa-f]{2}", text[:2] or "x"):
            raise Refused(Code.BAD_PARAMETERS)
        port = self.ports.get(int(text[:2], 16))
        if port is None:
            raise Refused(Code.INVALID_HANDLE)
        return port

    def phsr(self, params: str) -> str:
        which = params or "00"
        if which not in ("00", "01", "02", "03", "04"):
            raise Refused(Code.OUT_OF_RANGE)
        sel = []
        for h, p in self.loaded():
            if (which == "00" or (which == "01" and not p.written)
                    or (which == "02" and p.written and not p.initialized)
                    or (which == "03" and p.initialized and not p.enabled)
                    or (which == "04" and p.enabled)):
                sel.append((h, p.status))
        return encode_phsr(sel)

    def phrq(self, params: str) -> str:
        self.mode.setup_only()
        if len(params) != 14:
            raise Refused(Code.BAD_PARAMETERS)
        if len(self.ports) >= HANDLES_OFFERED:
            raise Refused(Code.HANDLES_EXHAUSTED)
        h = self.next_handle
        self.next_handle += 1
        self.ports[h] = Port(h)
        return f"{h:02X}"

    def phf(self, params: str) -> str:
        self.mode.setup_only()
        port = self._port(params)
        if port.body is not None:
            self.assigned.discard(port.body)
        del self.ports[port.handle]
        return "OKAY"

    def pvwr(self, params: str) -> str:
        self.mode.setup_only()
        if len(params) != 2 + 4 + 128:
            raise Refused(Code.BAD_PARAMETERS)
        port = self._port(params)
        addr = hex_field(params[2:6], 4)
        hex_field(params[6:], 128)             # 64 bytes, every character a hex digit
        chunk = bytes.fromhex(params[6:])
        if addr % 64 or addr + 64 > ROM_CAPACITY:
            raise Refused(Code.OUT_OF_RANGE)
        port.rom[addr:addr + 64] = chunk
        port.written = max(port.written, addr + 64)
        port.initialized = port.enabled = False
        return "OKAY"

    def pinit(self, params: str) -> str:
        self.mode.setup_only()
        port = self._port(params)
        if not port.written:
            raise Refused(Code.NO_TOOL)
        if check_rom(bytes(port.rom)) is not None:
            raise Refused(Code.TOOL_FILE_ERROR)
        port.body = self._match_body(bytes(port.rom), port)
        port.initialized = True
        if port.handle in self.late:                 # the port's second sensor shows up
            self._wire(self.late.pop(port.handle))
        return "OKAY"

    def _match_body(self, rom: bytes, port: Port) -> int | None:
        """The scene body a loaded tool file describes: by name, else the next unassigned one."""
        if port.body is not None:
            return port.body
        name = rom_name(rom)
        geom = rom_geometry(rom)
        if name == self.pointer_name:
            return self.pointer
        for i, body in enumerate(self.names):
            if body == name and i not in self.assigned and (
                    geom is None or len(geom) == len(self.geometry[i])):
                self.assigned.add(i)
                return i
        for i in range(len(self.names)):
            if i not in self.assigned:
                self.assigned.add(i)
                return i
        return None

    def phinf(self, params: str) -> str:
        port = self._port(params)
        if len(params) != 6:
            raise Refused(Code.BAD_PARAMETERS)
        mode = hex_field(params[2:], 4)
        if not port.written:
            return "UNOCCUPIED"
        aurora = self.family == "aurora"
        sensor = port.body or 0
        location = (f"{0:08X}10{sensor // CHANNELS_PER_PORT + 1:02d}"
                    f"{sensor % CHANNELS_PER_PORT:02d}") if aurora else ""
        info = ToolInfo("0B" if aurora else "04", 0, 0, "00", "NDI", "001",
                        f"{0x4D4C0000 + port.handle:08X}", port.status,
                        rom_name(bytes(port.rom)), 0x28, location)
        return encode_phinf(info, mode)

    def pena(self, params: str) -> str:
        self.mode.setup_only()
        port = self._port(params)
        if len(params) != 3:
            raise Refused(Code.BAD_PARAMETERS)
        if params[2] not in "SDB":
            raise Refused(Code.INVALID_PRIORITY)
        if not port.initialized:
            raise Refused(Code.HANDLE_NOT_INITIALIZED)
        port.enabled, port.priority = True, params[2]
        return "OKAY"

    def pdis(self, params: str) -> str:
        self.mode.setup_only()
        port = self._port(params)
        if not port.enabled:
            raise Refused(Code.HANDLE_NOT_ENABLED)
        port.enabled = False
        return "OKAY"
