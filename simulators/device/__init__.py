"""A Polaris-Vega-like device: the Combined API state machine behind the simulator's servers.

It takes decoded commands and returns encoded replies, with the error codes a device gives
(docs/protocol.md). It does no I/O and reads time only from the ``clock`` it is given, so tests
drive it at full speed. Its tracking data is a :class:`~mocaplab.simulators.scene.Scene` replayed
at the scene's rate (times ``speed``, looping if asked).

The device *has* its parts, one module each, each the one owner of its state: :mod:`.mode`
(initialised, tracking), :mod:`.ports` (port handles and tool definitions), :mod:`.replay` (the
frame counter, the trial shown and the tracking commands), :mod:`.parameters` (identity and user
parameters, the simulator's ``Sim.*``) and :mod:`.pointer` (the digitising pointer). This module
holds the power-up, the mode commands and the table that sends each command to its part.
"""

from __future__ import annotations

import dataclasses
import logging
import re
import time
from collections.abc import Callable, Mapping

from mocaplab.acquisition.protocol.codec import Command, encode_ascii_reply, encode_stream
from mocaplab.shared.errors import Refused

from ..scene import Scene
from .codes import Code, refusal
from .mode import Mode
from .parameters import HOLD, TRIAL, Parameters
from .pointer import POINTER_PLATE, POINTER_TARGET
from .ports import HANDLES_OFFERED, ROM_CAPACITY, Port, Ports
from .replay import Replay
from .settings import DeviceSettings, aurora_settings

__all__ = ["HOLD", "HANDLES_OFFERED", "POINTER_PLATE", "POINTER_TARGET", "ROM_CAPACITY", "TRIAL",
           "Device", "DeviceSettings", "Port", "aurora_settings"]

log = logging.getLogger(__name__)

# Commands a device answers before INIT.
BEFORE_INIT = ("INIT", "COMM", "VER", "APIREV", "GET", "GETINFO", "RESET", "BEEP")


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
        self.settings = s = settings or DeviceSettings()
        self.clock = clock
        library = dict(library or {})
        library.setdefault(trial, scene)
        _check_library(library, scene, trial)
        self.mode = Mode()
        self.ports = Ports(scene.names, scene.geometry, s.pointer.name, family=s.family,
                           preloaded=s.preloaded, mode=self.mode)
        self.replay = Replay(library, trial, speed=s.speed, loop=s.loop, bit_order=s.bit_order,
                             api_revision=s.api_revision, tip_mm=s.pointer.tip_mm, clock=clock,
                             mode=self.mode, ports=self.ports)
        self.parameters = Parameters(s, self.mode, self.replay)
        own: dict[str, Callable[[str], str | bytes]] = {
            "INIT": self._init, "RESET": self._reset, "COMM": self._comm, "BEEP": self._beep,
            "TSTART": self._tstart, "TSTOP": self._tstop}
        self._table: dict[str, Callable[[str], str | bytes]] = {
            **own, **self.ports.commands(), **self.replay.commands(), **self.parameters.commands()}
        self._power_on()
        self.replay.switch(trial)
        self.replay.origin = 0                # the first scene starts with the frame counter

    # --- what the servers ask -----------------------------------------------------------------

    @property
    def t0(self) -> float:
        """The clock time the frame counter counts from (power-up)."""
        return self.replay.t0

    @property
    def fast(self) -> bool:
        return self.replay.fast

    @property
    def streaming(self) -> bool:
        """A client has a stream running (the device pushes frames)."""
        return bool(self.replay.streams)

    def next_frame_time(self) -> float:
        return self.replay.next_frame_time()

    def pushes(self, since_frame: int | None) -> tuple[list[bytes], int]:
        return self.replay.pushes(since_frame)

    def take_fault(self) -> str | None:
        return self.parameters.take_fault()

    # --- state ------------------------------------------------------------------------------

    def _power_on(self) -> None:
        self.replay.power_on()
        self._idle()

    def _idle(self) -> None:
        self.mode.initialized = False
        self.mode.tracking = False
        self.replay.streams.clear()
        self.ports.clear()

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

    def serving_cost_s(self, frames: int = 200, options: int = 0x080B) -> float:
        """Seconds this machine takes to make one streamed BX packet of this scene once it is
        encoded (a fast stream encodes the trial ahead), timed over ``frames`` frames on a
        scratch device with every tool loaded and enabled: what a rate costs before a client
        asks for it."""
        scratch = Device(self.replay.scene,
                         settings=dataclasses.replace(self.settings, preloaded=True))
        scratch.mode.initialized = scratch.mode.tracking = True
        scratch.ports.enable_all()
        params = f"{options:04X}"
        replay = scratch.replay
        n = min(frames, replay.scene.n_frames)
        for k in range(n):                       # encoded ahead, as for a fast stream
            replay.bx(params, replay.origin + k)
        start = time.perf_counter()
        for k in range(n):
            encode_stream("x", replay.bx(params, replay.origin + k + replay.scene.n_frames))
        return (time.perf_counter() - start) / n

    # --- commands ---------------------------------------------------------------------------

    def handle(self, cmd: Command) -> bytes:
        handler = self._table.get(cmd.name)
        try:
            if handler is None:
                raise Refused(Code.INVALID_COMMAND)
            if not self.mode.initialized and cmd.name not in BEFORE_INIT:
                raise Refused(Code.SYSTEM_NOT_INITIALIZED)
            reply = handler(cmd.params)
        except Refused as err:
            return refusal(err.code)
        except Exception:                       # noqa: BLE001 - a device answers, whatever came
            log.exception("%s %s: unexpected error; answered ERROR01", cmd.name, cmd.params[:80])
            return refusal(Code.INVALID_COMMAND)
        if isinstance(reply, bytes):
            return reply
        return encode_ascii_reply(reply)

    def _init(self, params: str) -> str:
        if params:
            raise Refused(Code.BAD_PARAMETERS)
        self.mode.setup_only()
        self.mode.initialized = True
        return "OKAY"

    def _reset(self, params: str) -> bytes:
        return self.reset()

    def _comm(self, params: str) -> str:
        if not re.fullmatch(r"[0-7A][01][012][01][01]", params):
            raise Refused(Code.BAD_PARAMETERS)
        return "OKAY"

    def _beep(self, params: str) -> str:
        if not re.fullmatch(r"[1-9]", params):
            raise Refused(Code.BAD_PARAMETERS)
        return "1"

    def _tstart(self, params: str) -> str:
        if params not in ("", "80"):
            raise Refused(Code.BAD_PARAMETERS)
        self.mode.setup_only()
        self.mode.tracking = True
        return "OKAY"

    def _tstop(self, params: str) -> str:
        self.mode.tracking_only()
        self.mode.tracking = False
        self.replay.streams.clear()
        return "OKAY"


def _check_library(library: Mapping[str, Scene], scene: Scene, trial: str) -> None:
    """Every trial of a device shows the same bodies at the same rate."""
    for name, other in library.items():
        if other.names != scene.names or [len(g) for g in other.geometry] != \
                [len(g) for g in scene.geometry]:
            raise ValueError(f"trial {name!r} has other bodies ({', '.join(other.names)}) "
                             f"than {trial!r} ({', '.join(scene.names)})")
        # the same rate, to the rounding of the trials' own clocks (a rate read from a trial's
        # times is 100.00000000000001 Hz in one and 99.99999999999999 in the next)
        if abs(other.rate_hz - scene.rate_hz) > 1e-6 * scene.rate_hz:
            raise ValueError(f"trial {name!r} runs at {other.rate_hz:g} Hz, {trial!r} at "
                             f"{scene.rate_hz:g} Hz: give one --rate")
