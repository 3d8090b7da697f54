"""A Polaris-Vega-like device: the Combined API state machine behind the simulator's servers.

It takes decoded commands and returns encoded replies, with the error codes a device gives
(docs/protocol.md). It does no I/O and reads time only from the ``clock`` it is given, so tests
drive it at full speed. Its tracking data is a :class:`~mocaplab.simulators.scene.Scene` replayed
at the scene's rate (times ``speed``, looping if asked).

The device is put together from the parts it holds, one module each: :mod:`.ports` (port handles
and tool definitions), :mod:`.replay` (the frame counter, the trial shown and the tracking
commands), :mod:`.parameters` (identity and user parameters, the simulator's ``Sim.*``) and
:mod:`.pointer` (the digitising pointer); this module holds the power-up state, the mode commands
and the dispatch of a command to its handler.
"""

from __future__ import annotations

import logging
import re
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from mocaplab.acquisition.protocol.codec import Command, encode_ascii_reply
from mocaplab.processing.config import Pointer

from ..scene import Scene
from .codes import Code, Refused, refusal
from .parameters import HOLD, TRIAL, ParameterCommands
from .pointer import POINTER_PLATE, POINTER_TARGET
from .ports import MAX_HANDLES, ROM_CAPACITY, Port, PortCommands
from .replay import ReplayCommands

__all__ = ["HOLD", "MAX_HANDLES", "POINTER_PLATE", "POINTER_TARGET", "ROM_CAPACITY", "TRIAL",
           "Device", "DeviceSettings", "Port", "aurora_settings"]

log = logging.getLogger(__name__)

# Commands a device answers before INIT.
BEFORE_INIT = ("INIT", "COMM", "VER", "APIREV", "GET", "GETINFO", "RESET", "BEEP")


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
    pointer: Pointer = field(default_factory=Pointer)   # the lab file's [pointer]: name, tip
    family: str = "polaris"   # "aurora": wired sensors, no user parameters (:mod:`..aurora`)


def aurora_settings(**kw) -> DeviceSettings:
    """An Aurora's identity (docs/aurora.md): its freeze tag, API revision and serial number."""
    kw.setdefault("firmware", "Rev 015")
    return DeviceSettings(api_revision="D.001.007", serial_number="SCU-SIM1", model="AURORA",
                          family="aurora", **kw)


class Device(PortCommands, ReplayCommands, ParameterCommands):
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
        self._encoded: dict[tuple, tuple[bytes, tuple[int, ...]]] = {}   # BX bodies, replayed
        self.pointer = len(scene.names)       # the pointer's body index, after the scene's
        self.scene = scene
        self.held: int | None = None          # the scene frame shown while held
        self.fault_request: str | None = None  # SET Sim.Fault, fired by the server
        self._power_on()
        self.switch(trial)
        self.origin = 0                       # the first scene starts with the frame counter

    # --- state ------------------------------------------------------------------------------

    def _power_on(self) -> None:
        self.t0 = self.clock()
        self.origin = 0
        self._idle()

    def _idle(self) -> None:
        self.initialized = False
        self.tracking = False
        self.streams.clear()
        self._clear_ports()

    def reset(self) -> bytes:
        """A serial break, ``RESET`` or a reboot: back to power-up state, the frame counter from
        zero; the device says ``RESET``."""
        self._power_on()
        return encode_ascii_reply("RESET")

    def release(self) -> None:
        """The controlling client left (a dropped TCP link, say): tracking stops and the next
        client starts again with ``INIT`` and its tools, but the device was not powered down, so
        its frame counter runs on, as a tracker's counts from power-up."""
        self._idle()

    def _setup_only(self) -> None:
        if self.tracking:
            raise Refused(Code.INVALID_MODE)

    # --- commands ---------------------------------------------------------------------------

    def handle(self, cmd: Command) -> bytes:
        method = getattr(self, f"_cmd_{cmd.name.lower()}", None)
        try:
            if method is None:
                raise Refused(Code.INVALID_COMMAND)
            if not self.initialized and cmd.name not in BEFORE_INIT:
                raise Refused(Code.SYSTEM_NOT_INITIALIZED)
            reply = method(cmd.params)
        except Refused as err:
            return refusal(err.code)
        except Exception:                       # noqa: BLE001 - a device answers, whatever came
            log.exception("%s %s: unexpected error; answered ERROR01", cmd.name, cmd.params[:80])
            return refusal(Code.INVALID_COMMAND)
        if isinstance(reply, bytes):
            return reply
        return encode_ascii_reply(reply)

    def _cmd_init(self, params: str) -> str:
        if params:
            raise Refused(Code.BAD_PARAMETERS)
        self._setup_only()
        self.initialized = True
        return "OKAY"

    def _cmd_reset(self, params: str) -> bytes:
        return self.reset()

    def _cmd_comm(self, params: str) -> str:
        if not re.fullmatch(r"[0-7A][01][012][01][01]", params):
            raise Refused(Code.BAD_PARAMETERS)
        return "OKAY"

    def _cmd_beep(self, params: str) -> str:
        if not re.fullmatch(r"[1-9]", params):
            raise Refused(Code.BAD_PARAMETERS)
        return "1"

    def _cmd_tstart(self, params: str) -> str:
        if params not in ("", "80"):
            raise Refused(Code.BAD_PARAMETERS)
        self._setup_only()
        self.tracking = True
        return "OKAY"

    def _cmd_tstop(self, params: str) -> str:
        if not self.tracking:
            raise Refused(Code.INVALID_MODE)
        self.tracking = False
        self.streams.clear()
        return "OKAY"
