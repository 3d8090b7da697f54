"""Replies of the set-up commands (docs/combined-api.md section 4): PHSR, PHINF, PHRQ,
VER, APIREV, GET, GETINFO and SFLIST, parsed and (for the simulator) encoded.

Every parser raises :class:`~.errors.ProtocolError` naming the character offset.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from mocaplab.shared.errors import DeviceError, ProtocolError

from .errors import error_meaning

HEX = "0123456789ABCDEFabcdef"

# PHINF mode bits and the width of each field they add, in order.
PHINF_FIELDS = ((0x0001, 33), (0x0002, 8), (0x0004, 20), (0x0008, 2), (0x0010, 2), (0x0020, 14),
                (0x0040, 2))

# Port status bits (PHSR, PHINF, TX/BX).
PORT_OCCUPIED = 0x01
PORT_INITIALIZED = 0x10
PORT_ENABLED = 0x20
PORT_OUT_OF_VOLUME = 0x40
PORT_PARTLY_OUT_OF_VOLUME = 0x80


def _hex(text: str, pos: int, width: int, what: str) -> int:
    field = text[pos:pos + width]
    if len(field) != width or any(ch not in HEX for ch in field):
        raise ProtocolError(f"{what} {field!r} is not {width} hex digits", offset=pos)
    return int(field, 16)


def check_reply(text: str, command: str = "") -> str:
    """``text`` unless it is ``ERRORxx`` (raises :class:`DeviceError`)."""
    if text.startswith("ERROR"):
        code = _hex(text, 5, 2, "error code")
        raise DeviceError(code, command, error_meaning(code))
    return text


def parse_phsr(text: str) -> list[tuple[int, int]]:
    """``[(handle, port status)]`` from ``nn`` then ``hh sss`` per handle."""
    n = _hex(text, 0, 2, "handle count")
    if len(text) != 2 + 5 * n:
        raise ProtocolError(f"{n} handles need {2 + 5 * n} characters, got {len(text)}",
                            offset=min(len(text), 2 + 5 * n))
    return [(_hex(text, 2 + 5 * i, 2, "handle"), _hex(text, 4 + 5 * i, 3, "port status"))
            for i in range(n)]


def encode_phsr(handles: list[tuple[int, int]]) -> str:
    return f"{len(handles):02X}" + "".join(f"{h:02X}{s:03X}" for h, s in handles)


def parse_phrq(text: str) -> int:
    if len(text) != 2:
        raise ProtocolError(f"PHRQ reply {text!r} is not a 2-digit handle", offset=0)
    return _hex(text, 0, 2, "handle")


@dataclass(frozen=True)
class ToolInfo:
    """The basic PHINF fields (mode 0x0001) and, where asked for, the part number."""

    main_type: str
    switches: int
    visible_leds: int
    subtype: str
    manufacturer: str
    revision: str
    serial_number: str
    port_status: int
    part_number: str = ""
    marker_type: int | None = None
    location: str = ""       # mode 0x0020: device (8), 0 Polaris / 1 Aurora, 0 wired / 1 wireless,
    #                          port (2), channel (2)


def parse_phinf(text: str, mode: int) -> ToolInfo | None:
    """PHINF reply for ``mode``; None for ``UNOCCUPIED``."""
    if text == "UNOCCUPIED":
        return None
    fields: dict[int, str] = {}
    pos = 0
    for bit, width in PHINF_FIELDS:
        if mode & bit:
            if pos + width > len(text):
                raise ProtocolError(f"PHINF mode {mode:04X} needs {width} more characters",
                                    offset=len(text))
            fields[bit] = text[pos:pos + width]
            pos += width
    if pos != len(text):
        raise ProtocolError(f"{len(text) - pos} characters after the PHINF fields", offset=pos)
    basic = fields.get(0x0001)
    if basic is None:
        raise ProtocolError("PHINF without the basic fields (mode 0x0001) is not supported")
    return ToolInfo(main_type=basic[0:2], switches=_hex(basic, 2, 1, "switch count"),
                    visible_leds=_hex(basic, 3, 1, "LED count"), subtype=basic[6:8],
                    manufacturer=basic[8:20].strip(), revision=basic[20:23],
                    serial_number=basic[23:31], port_status=_hex(basic, 31, 2, "port status"),
                    part_number=fields.get(0x0004, "").strip(),
                    marker_type=int(fields[0x0010], 16) if 0x0010 in fields else None,
                    location=fields.get(0x0020, ""))


def encode_phinf(info: ToolInfo | None, mode: int) -> str:
    if info is None:
        return "UNOCCUPIED"
    parts = []
    for bit, width in PHINF_FIELDS:
        if not mode & bit:
            continue
        if bit == 0x0001:
            parts.append(f"{info.main_type:2.2}{info.switches:X}{info.visible_leds:X}00"
                         f"{info.subtype:2.2}{info.manufacturer:<12.12}{info.revision:3.3}"
                         f"{info.serial_number:8.8}{info.port_status & 0xFF:02X}")
        elif bit == 0x0004:
            parts.append(f"{info.part_number:<20.20}")
        elif bit == 0x0010:
            parts.append(f"{info.marker_type or 0x28:02X}")
        elif bit == 0x0020:
            parts.append(f"{info.location:0<14.14}")
        else:
            parts.append("0" * width)
    return "".join(parts)


@dataclass(frozen=True)
class ApiRevision:
    family: str
    major: int
    minor: int

    @property
    def supports_stream(self) -> bool:
        """STREAM needs API G.003 or later (Polaris Vega)."""
        return self.family == "G" and self.major >= 3

    def __str__(self) -> str:
        return f"{self.family}.{self.major:03d}.{self.minor:03d}"


def parse_apirev(text: str) -> ApiRevision:
    m = re.fullmatch(r"([A-Z])\.(\d{3})\.(\d{3})", text.strip())
    if not m:
        raise ProtocolError(f"API revision {text!r} is not like G.003.004", offset=0)
    return ApiRevision(m.group(1), int(m.group(2)), int(m.group(3)))


def parse_ver(text: str) -> dict[str, str]:
    """VER lines: the first is the firmware type, the rest ``Key: value``."""
    lines = text.split("\n")
    out = {"type": lines[0].strip()}
    for line in lines[1:]:
        if ":" in line:
            key, value = line.split(":", 1)
            out[key.strip()] = value.strip()
        elif line.strip():
            out.setdefault("other", line.strip())
    return out


def _assignments(text: str, what: str):
    """``(name, value, offset)`` of each non-empty ``name=value`` line."""
    pos = 0
    for line in text.split("\n"):
        if line:
            if "=" not in line:
                raise ProtocolError(f"{what} line {line[:40]!r} has no '='", offset=pos)
            name, value = line.split("=", 1)
            yield name, value, pos
        pos += len(line) + 1


def parse_get(text: str) -> dict[str, str]:
    """GET lines ``name=value``."""
    return {name: value for name, value, _ in _assignments(text, "GET")}


def encode_get(values: dict[str, str]) -> str:
    return "\n".join(f"{k}={v}" for k, v in values.items())
