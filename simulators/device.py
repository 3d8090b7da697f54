"""A Polaris-Vega-like device: the Combined API state machine behind the simulator's servers.

It takes decoded commands and returns encoded replies, with the same error codes a device gives
(../shared/docs/ndi-protocol.md sections 4 and 6). It does no I/O and reads time only from the
``clock`` it is given, so tests drive it at full speed. Its tracking data is a :class:`Scene`
replayed at the scene's rate (times ``speed``, looping if asked), so a BX poll returns the frame
current at that moment: repeats when polled fast, skips when polled slowly.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from mocaplab.acquisition.codec import Command, encode_ascii_reply, encode_binary_reply, encode_stream
from mocaplab.acquisition.frame import quaternion_to_matrix
from mocaplab.acquisition.replies import (PORT_ENABLED, PORT_INITIALIZED, PORT_OCCUPIED, ToolInfo,
                                 encode_get, encode_phinf, encode_phsr, parse_apirev)
from mocaplab.acquisition.tracking import (DISABLED, KNOWN_OPTIONS, MISSING, VALID,
                                  ToolData, TrackingReply, encode_bx, encode_tx)
from .scene import Scene
from .tools import check_rom, rom_geometry, rom_name

ROM_CAPACITY = 1024
MAX_HANDLES = 32

# The error codes used here (section 6).
E_INVALID = 0x01
E_TOO_LONG = 0x02
E_CRC = 0x04
E_PARAMS = 0x07
E_HANDLE = 0x08
E_PRIORITY = 0x09
E_MODE = 0x0C
E_NO_TOOL = 0x0D
E_NOT_INITIALIZED = 0x0E
E_NOT_ENABLED = 0x0F
E_SYSTEM_NOT_INITIALIZED = 0x10
E_RANGE = 0x23
E_NO_PARAMETER = 0x34
E_READ_ONLY = 0x39
E_ROM = 0x40


class _Error(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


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


@dataclass
class DeviceSettings:
    api_revision: str = "G.003.004"
    serial_number: str = "P9-SIM01"
    model: str = "Polaris Vega"
    firmware: str = "009.000.003"  # not a freeze tag that makes public clients poll TX
    speed: float = 1.0
    loop: bool = True
    bit_order: str = "first"
    preloaded: bool = False   # every body's tool already in a port at power-up (wired tools)
    pointer_name: str = "Pointer"                  # the digitising pointer's tool name
    pointer_tip_mm: tuple[float, float, float] = (0.0, -150.0, 0.0)


POINTER_PLATE = np.array([[0, 0, 0], [60, 0, 0], [0, 40, 0], [60, 40, 0]], dtype=float)
POINTER_TARGET = "Sim.Pointer.Target"
TRIAL = "Sim.Trial"
HOLD = "Sim.Hold"


class Device:
    """The device state machine. ``handle(command)`` returns the encoded reply bytes.

    ``library`` names further scenes of the same bodies (``"subject/trial"``, say: a whole
    cohort); ``SET Sim.Trial=<name>`` switches the replay to one of them, from its first frame,
    without touching the frame counter or the loaded tools, as a subject stepping into the volume.
    ``SET Sim.Hold=1`` freezes the replay on the frame shown (the subject stands still: frames
    go on, with the same poses), a switch while held shows the new trial's first frame, and
    ``SET Sim.Hold=0`` plays on from the frame held: "start recording, then go".
    """

    def __init__(self, scene: Scene, *, settings: DeviceSettings | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 library: Mapping[str, Scene] | None = None, trial: str = "default") -> None:
        self.settings = settings or DeviceSettings()
        self.clock = clock
        self.rate_hz = scene.rate_hz
        self.library = dict(library or {})
        self.library.setdefault(trial, scene)
        for name, other in self.library.items():
            if other.names != scene.names or [len(g) for g in other.geometry] != \
                    [len(g) for g in scene.geometry]:
                raise ValueError(f"trial {name!r} has other bodies ({', '.join(other.names)}) "
                                 f"than {trial!r} ({', '.join(scene.names)})")
            if other.rate_hz != scene.rate_hz:
                raise ValueError(f"trial {name!r} runs at {other.rate_hz:g} Hz, {trial!r} at "
                                 f"{scene.rate_hz:g} Hz: give one --rate")
        self.streams: dict[str, tuple[Command, int]] = {}
        self._native: dict[str, list[list[tuple]]] = {}
        self.pointer = len(scene.names)       # the pointer's body index, after the scene's
        self.scene = scene
        self.held: int | None = None          # the scene frame shown while held
        self._power_on()
        self.switch(trial)
        self.origin = 0                       # the first scene starts with the frame counter

    def switch(self, trial: str) -> None:
        """Replay ``trial`` of the library from its first frame at the next frame counter."""
        self.scene = self.library[trial]
        self.trial = trial
        if trial not in self._native:
            if len(self._native) >= self.NATIVE_CACHE:
                self._native.pop(next(iter(self._native)))
            self._native[trial] = self._native_frames()
        self._frames = self._native[trial]
        self.origin = self._count()
        self.held = 0 if self.held is not None else None
        self.pointer_target: str | None = None

    NATIVE_CACHE = 16

    def _native_frames(self) -> list[list[tuple]]:
        """Per scene frame and body, the reply's content as Python values, computed once:
        converting numpy values on every poll cost more than the rest of a BX reply."""
        sc = self.scene
        quat, trans, rms = sc.quaternion.tolist(), sc.translation_mm.tolist(), sc.rms_mm.tolist()
        out = []
        for k in range(sc.n_frames):
            row = []
            for b in range(len(sc.names)):
                m = sc.markers_mm[b][k]
                seen = np.isfinite(m).all(axis=1)
                markers = tuple(tuple(v) for v in m[seen].tolist())
                info = tuple(3 if x else 0 for x in seen.tolist())
                visible = bool(np.isfinite(sc.quaternion[k, b, 0]))
                row.append((visible, tuple(quat[k][b]), tuple(trans[k][b]), rms[k][b], markers,
                            info))
            st = sc.strays_mm[k] if sc.strays_mm.size else np.empty((0, 3))
            row.append(tuple(tuple(v) for v in st[np.isfinite(st).all(axis=1)].tolist()))
            out.append(row)
        return out

    # --- state ------------------------------------------------------------------------------

    def _power_on(self) -> None:
        self.initialized = False
        self.tracking = False
        self.ports: dict[int, Port] = {}
        self.next_handle = 1
        self.t0 = self.clock()
        self.origin = 0
        self.streams.clear()
        self.assigned: set[int] = set()
        if self.settings.preloaded:
            from .tools import make_rom

            tools = list(zip(self.scene.names, self.scene.geometry))
            tools.append((self.settings.pointer_name, POINTER_PLATE))
            for i, (name, geom) in enumerate(tools):
                port = Port(self.next_handle)
                rom = make_rom(name, geom)
                port.rom[:len(rom)] = rom
                port.written = len(rom)
                port.body = i
                self.assigned.add(i)
                self.ports[port.handle] = port
                self.next_handle += 1

    def reset(self) -> bytes:
        """A serial break or ``RESET``: back to power-up state; the device says ``RESET``."""
        self._power_on()
        return encode_ascii_reply("RESET")

    def frame_index(self, number: int | None = None) -> int | None:
        """The scene frame shown at frame counter ``number`` (default: now), or None past the end
        of a trial that does not loop."""
        if self.held is not None:
            return self.held
        k = ((self.frame_number() if number is None else number) - self.origin) & 0xFFFFFFFF
        if self.settings.loop:
            return k % self.scene.n_frames
        return k if k < self.scene.n_frames else None

    def _count(self) -> int:
        return int(math.floor((self.clock() - self.t0) * self.rate_hz * self.settings.speed))

    def frame_number(self) -> int:
        """The device's frame counter: it counts frames at the tracking rate since power-up."""
        return self._count() & 0xFFFFFFFF

    # --- commands ---------------------------------------------------------------------------

    def handle(self, cmd: Command) -> bytes:
        method = getattr(self, f"_cmd_{cmd.name.lower()}", None)
        try:
            if method is None:
                raise _Error(E_INVALID)
            if not self.initialized and cmd.name not in ("INIT", "COMM", "VER", "APIREV",
                                                         "GET", "GETINFO", "RESET", "BEEP"):
                raise _Error(E_SYSTEM_NOT_INITIALIZED)
            reply = method(cmd.params)
        except _Error as err:
            return encode_ascii_reply(f"ERROR{err.code:02X}")
        if isinstance(reply, bytes):
            return reply
        return encode_ascii_reply(reply)

    def _setup_only(self) -> None:
        if self.tracking:
            raise _Error(E_MODE)

    def _port(self, text: str) -> Port:
        if not re.fullmatch(r"[0-9A-Fa-f]{2}", text[:2] or "x"):
            raise _Error(E_PARAMS)
        port = self.ports.get(int(text[:2], 16))
        if port is None:
            raise _Error(E_HANDLE)
        return port

    def _cmd_init(self, params: str) -> str:
        if params:
            raise _Error(E_PARAMS)
        self._setup_only()
        self.initialized = True
        return "OKAY"

    def _cmd_reset(self, params: str) -> bytes:
        return self.reset()

    def _cmd_comm(self, params: str) -> str:
        if not re.fullmatch(r"[0-7A][01][012][01][01]", params):
            raise _Error(E_PARAMS)
        return "OKAY"

    def _cmd_beep(self, params: str) -> str:
        if not re.fullmatch(r"[1-9]", params):
            raise _Error(E_PARAMS)
        return "1"

    def _cmd_ver(self, params: str) -> str:
        s = self.settings
        if params == "5":
            return "024"
        if params not in ("0", "4"):
            raise _Error(E_RANGE)
        return (f"{s.model} Control Firmware\nNDI S/N: {s.serial_number}\n"
                f"Characterization Date: 2026-01-01\nFreeze Tag: {s.model} {s.firmware}\n"
                f"Freeze Date: 2026-01-01\n(C) mocaplab simulator")

    def _cmd_apirev(self, params: str) -> str:
        return self.settings.api_revision

    def parameters(self) -> dict[str, str]:
        s = self.settings
        return {
            "Param.Tracking.Frame Frequency": f"{self.rate_hz:g}",
            "Param.Tracking.Track Frequency": "2",
            "Param.Tracking.Selected Volume": "1",
            "Param.System Beeper": "1",
            "Features.Firmware.Version": s.firmware,
            "Features.Hardware.Serial Number": s.serial_number,
            "Features.Hardware.Model": s.model,
            "Features.Tools.Enabled Tools": str(MAX_HANDLES),
            "Info.Status.System Mode": "Tracking" if self.tracking else
            ("Initialized" if self.initialized else "Reset"),
            POINTER_TARGET: self.pointer_target or "none",
            TRIAL: self.trial,
            HOLD: "0" if self.held is None else "1",
        }

    WRITABLE = {"Param.Tracking.Frame Frequency": (1.0, 1000.0),
                "Param.Tracking.Track Frequency": (0.0, 2.0),
                "Param.Tracking.Selected Volume": (1.0, 1.0),
                "Param.System Beeper": (0.0, 1.0)}

    def _select(self, pattern: str) -> dict[str, str]:
        params = self.parameters()
        if pattern.endswith("*"):
            prefix = pattern[:-1]
            found = {k: v for k, v in params.items() if k.startswith(prefix)}
        else:
            found = {pattern: params[pattern]} if pattern in params else {}
        if not found:
            raise _Error(E_NO_PARAMETER)
        return found

    def _cmd_get(self, params: str) -> str:
        return encode_get(self._select(params))

    def _cmd_getinfo(self, params: str) -> str:
        lines = []
        for k, v in self._select(params).items():
            lo, hi = self.WRITABLE.get(k, ("", ""))
            kind = "Int" if k in self.WRITABLE else "String"
            access = "RW" if k in self.WRITABLE else "RO"
            lines.append(f"{k}={v};{kind};{access};{lo};{hi};;{k.rsplit('.', 1)[-1]}")
        return "\n".join(lines)

    def _cmd_set(self, params: str) -> str:
        if "=" not in params:
            raise _Error(E_PARAMS)
        name, value = params.split("=", 1)
        if name not in self.parameters():
            raise _Error(E_NO_PARAMETER)
        if name == POINTER_TARGET:
            # The simulator's own parameter: the pointer goes to a landmark and holds still there.
            if value != "none" and value not in self.scene.landmarks:
                raise _Error(0x36)
            self.pointer_target = None if value == "none" else value
            return "OKAY"
        if name == TRIAL:
            if value not in self.library:
                raise _Error(0x36)
            self.switch(value)
            return "OKAY"
        if name == HOLD:
            if value not in ("0", "1"):
                raise _Error(0x36)
            if value == "1" and self.held is None:
                self.held = self.frame_index()
                if self.held is None:              # past the end of a trial that does not loop
                    self.held = self.scene.n_frames - 1
            elif value == "0" and self.held is not None:
                self.origin = self._count() - self.held
                self.held = None
            return "OKAY"
        if name not in self.WRITABLE:
            raise _Error(E_READ_ONLY)
        try:
            v = float(value)
        except ValueError:
            raise _Error(0x35) from None
        lo, hi = self.WRITABLE[name]
        if not lo <= v <= hi:
            raise _Error(0x36)
        if name == "Param.Tracking.Frame Frequency":
            self._setup_only()
            self.rate_hz = v
        return "OKAY"

    def _cmd_sflist(self, params: str) -> str:
        if params == "00":
            return "00000002"
        if params in ("01", "04"):
            return "0"
        if params == "02":
            return f"{MAX_HANDLES:X}"
        if params == "03":
            return "1" + "5" + "+000000" * 10 + "1" + "0" + " "
        raise _Error(E_RANGE)

    def _cmd_phsr(self, params: str) -> str:
        which = params or "00"
        if which not in ("00", "01", "02", "03", "04"):
            raise _Error(E_RANGE)
        sel = []
        for h, p in sorted(self.ports.items()):
            if (which == "00" or (which == "01" and not p.written)
                    or (which == "02" and p.written and not p.initialized)
                    or (which == "03" and p.initialized and not p.enabled)
                    or (which == "04" and p.enabled)):
                sel.append((h, p.status))
        return encode_phsr(sel)

    def _cmd_phrq(self, params: str) -> str:
        self._setup_only()
        if len(params) != 14:
            raise _Error(E_PARAMS)
        if len(self.ports) >= MAX_HANDLES:
            raise _Error(0x2D)
        h = self.next_handle
        self.next_handle += 1
        self.ports[h] = Port(h)
        return f"{h:02X}"

    def _cmd_phf(self, params: str) -> str:
        self._setup_only()
        port = self._port(params)
        if port.body is not None:
            self.assigned.discard(port.body)
        del self.ports[port.handle]
        return "OKAY"

    def _cmd_pvwr(self, params: str) -> str:
        self._setup_only()
        if len(params) != 2 + 4 + 128:
            raise _Error(E_PARAMS)
        port = self._port(params)
        try:
            addr = int(params[2:6], 16)
            chunk = bytes.fromhex(params[6:])
        except ValueError:
            raise _Error(E_PARAMS) from None
        if addr % 64 or addr + 64 > ROM_CAPACITY:
            raise _Error(E_RANGE)
        port.rom[addr:addr + 64] = chunk
        port.written = max(port.written, addr + 64)
        port.initialized = port.enabled = False
        return "OKAY"

    def _cmd_pinit(self, params: str) -> str:
        self._setup_only()
        port = self._port(params)
        if not port.written:
            raise _Error(E_NO_TOOL)
        if check_rom(bytes(port.rom)) is not None:
            raise _Error(E_ROM)
        port.body = self._match_body(bytes(port.rom), port)
        port.initialized = True
        return "OKAY"

    def _match_body(self, rom: bytes, port: Port) -> int | None:
        """The scene body a loaded tool file describes: by name, else the next unassigned one."""
        if port.body is not None:
            return port.body
        name = rom_name(rom)
        geom = rom_geometry(rom)
        if name == self.settings.pointer_name:
            return self.pointer
        for i, body in enumerate(self.scene.names):
            if body == name and i not in self.assigned and (
                    geom is None or len(geom) == len(self.scene.geometry[i])):
                self.assigned.add(i)
                return i
        for i in range(len(self.scene.names)):
            if i not in self.assigned:
                self.assigned.add(i)
                return i
        return None

    def _cmd_phinf(self, params: str) -> str:
        port = self._port(params)
        if len(params) != 6:
            raise _Error(E_PARAMS)
        mode = int(params[2:], 16)
        if not port.written:
            return "UNOCCUPIED"
        info = ToolInfo("04", 0, 0, "00", "NDI", "001", f"{0x4D4C0000 + port.handle:08X}",
                        port.status, rom_name(bytes(port.rom)), 0x28)
        return encode_phinf(info, mode)

    def _cmd_pena(self, params: str) -> str:
        self._setup_only()
        port = self._port(params)
        if len(params) != 3:
            raise _Error(E_PARAMS)
        if params[2] not in "SDB":
            raise _Error(E_PRIORITY)
        if not port.initialized:
            raise _Error(E_NOT_INITIALIZED)
        port.enabled, port.priority = True, params[2]
        return "OKAY"

    def _cmd_pdis(self, params: str) -> str:
        self._setup_only()
        port = self._port(params)
        if not port.enabled:
            raise _Error(E_NOT_ENABLED)
        port.enabled = False
        return "OKAY"

    def _cmd_tstart(self, params: str) -> str:
        if params not in ("", "80"):
            raise _Error(E_PARAMS)
        self._setup_only()
        self.tracking = True
        return "OKAY"

    def _cmd_tstop(self, params: str) -> str:
        if not self.tracking:
            raise _Error(E_MODE)
        self.tracking = False
        self.streams.clear()
        return "OKAY"

    # --- tracking ---------------------------------------------------------------------------

    def _options(self, params: str) -> int:
        if not re.fullmatch(r"[0-9A-Fa-f]{4}", params or "0001"):
            raise _Error(E_PARAMS)
        options = int(params or "0001", 16)
        if options & ~KNOWN_OPTIONS:
            raise _Error(E_RANGE)
        if not self.tracking:
            raise _Error(E_MODE)
        return options

    def tracking_reply(self, options: int, number: int | None = None) -> TrackingReply:
        """Frame ``number`` (default: the current one) as a tracking reply over every loaded
        handle."""
        number = self.frame_number() if number is None else number
        k = self.frame_index(number)
        row = self._frames[k] if k is not None else None
        tools = []
        for h, port in sorted(self.ports.items()):
            if not port.written:
                continue
            if not port.enabled or port.body is None:
                tools.append(ToolData(h, DISABLED))
                continue
            status = port.status
            if port.body == self.pointer:
                tools.append(self._pointer_tool(h, status, number, k))
                continue
            if row is None:
                n = len(self.scene.geometry[port.body])
                tools.append(ToolData(h, MISSING, port_status=status, frame_number=number,
                                      tool_info=0x02, marker_info=(0,) * n, markers_mm=(),
                                      markers_out_of_volume=()))
                continue
            visible, q, t, rms, markers, info = row[port.body]
            oov = (False,) * len(markers)
            if visible:
                tools.append(ToolData(h, VALID, q, t, rms, status, number, 0x00, info, None,
                                      None, markers, oov))
            else:
                tools.append(ToolData(h, MISSING, None, None, None, status, number, 0x02, info,
                                      None, None, markers, oov))
        strays = row[-1] if row is not None else ()
        return TrackingReply(tuple(tools), 0, strays, (False,) * len(strays), (0,) * len(strays))

    def _pointer_tool(self, handle: int, status: int, number: int, k: int | None) -> ToolData:
        """The pointer, held with its tip on the requested landmark (aligned with the landmark's
        body), or out of view when there is no request or that body is not visible."""
        target = self.scene.landmarks.get(self.pointer_target or "")
        n = len(POINTER_PLATE)
        if target is None or k is None or not self.scene.visible(k, target[0]):
            return ToolData(handle, MISSING, port_status=status, frame_number=number,
                            tool_info=0x02, marker_info=(0,) * n, markers_mm=(),
                            markers_out_of_volume=())
        body, local = target
        q = self.scene.quaternion[k, body]
        rot = quaternion_to_matrix(q)
        tip = rot @ local + self.scene.translation_mm[k, body]
        origin = tip - rot @ np.asarray(self.settings.pointer_tip_mm, dtype=float)
        markers = tuple(tuple(v) for v in (POINTER_PLATE @ rot.T + origin).tolist())
        return ToolData(handle, VALID, tuple(q.tolist()), tuple(origin.tolist()), 0.0, status,
                        number, 0x00, (3,) * n, None, None, markers, (False,) * n)

    def _cmd_bx(self, params: str, number: int | None = None) -> bytes:
        options = self._options(params)
        body = encode_bx(self.tracking_reply(options, number), options,
                         bit_order=self.settings.bit_order)
        return encode_binary_reply(body)

    def _cmd_tx(self, params: str, number: int | None = None) -> bytes:
        options = self._options(params)
        return encode_ascii_reply(encode_tx(self.tracking_reply(options, number), options))

    # --- streaming (API G.003+) -------------------------------------------------------------

    def _cmd_stream(self, params: str) -> str:
        """``STREAM [--interval=N] --id=<id> <command>``: push the command's reply every N
        frames until ``USTREAM --id=<id>``."""
        if not parse_apirev(self.settings.api_revision).supports_stream:
            raise _Error(E_INVALID)
        m = re.fullmatch(r"((?:--(?:interval|id)=\S+\s+)+)([A-Z][A-Z0-9]*)(?:[ :](.*))?",
                         params.strip())
        if not m:
            raise _Error(E_PARAMS)
        opts = dict(re.findall(r"--(interval|id)=(\S+)", m.group(1)))
        if "id" not in opts or m.group(2) not in ("BX", "TX"):
            raise _Error(E_PARAMS)
        try:
            interval = int(opts.get("interval", "1"))
        except ValueError:
            raise _Error(E_PARAMS) from None
        if interval < 1:
            raise _Error(E_RANGE)
        inner = Command(m.group(2), (m.group(3) or "").strip())
        self._options(inner.params)  # the same checks as a poll: mode, option bits
        self.streams[opts["id"]] = (inner, interval)
        return "OKAY"

    def _cmd_ustream(self, params: str) -> str:
        m = re.fullmatch(r"--id=(\S+)", params.strip())
        if not m or m.group(1) not in self.streams:
            raise _Error(E_PARAMS)
        del self.streams[m.group(1)]
        return "OKAY"

    MAX_CATCH_UP_S = 1.0

    def pushes(self, since_frame: int | None) -> tuple[list[bytes], int]:
        """Streamed packets for every frame after ``since_frame`` up to now, so a server that
        wakes late still sends every frame (at most a second's worth), and the current frame
        number."""
        now = self.frame_number()
        out: list[bytes] = []
        if not (self.tracking and self.streams):
            return out, now
        first = now if since_frame is None else since_frame + 1
        first = max(first, now - int(self.MAX_CATCH_UP_S * self.rate_hz * self.settings.speed))
        for number in range(first, now + 1):
            for ident, (cmd, interval) in list(self.streams.items()):
                if number % interval == 0:
                    try:
                        reply = getattr(self, f"_cmd_{cmd.name.lower()}")(cmd.params, number)
                    except _Error as err:
                        reply = encode_ascii_reply(f"ERROR{err.code:02X}")
                    out.append(encode_stream(ident, reply))
        return out, now

    def next_frame_time(self) -> float:
        """Clock time at which the frame counter next advances."""
        period = 1.0 / (self.rate_hz * self.settings.speed)
        k = math.floor((self.clock() - self.t0) / period)
        return self.t0 + (k + 1) * period
