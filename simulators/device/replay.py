"""Replay and its timing: the frame counter, the trial shown, held or switched, and the tracking
commands BX, TX, STREAM and USTREAM.

:class:`Replay` is one part of the :class:`~mocaplab.simulators.device.Device`, and the only owner
of what is shown: the library of trials, the trial replayed, the frame counter's origin, the
frame held, where the pointer rests, the streams. The frame counter counts frames at the scene's
rate times ``speed`` since power-up, read from the injected ``clock``; a poll answers the frame
current at that moment (repeats when polled fast, skips when polled slowly); a stream pushes
every frame, catching up at most :attr:`MAX_CATCH_UP_S` when the server wakes late.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Callable, Mapping

import numpy as np

from mocaplab.acquisition.protocol.codec import (
    Command,
    encode_ascii_reply,
    encode_binary_reply,
    encode_stream,
)
from mocaplab.acquisition.protocol.replies import parse_apirev
from mocaplab.acquisition.protocol.tracking import (
    HANDLE_DISABLED,
    HANDLE_MISSING,
    HANDLE_VALID,
    KNOWN_OPTIONS,
    ToolData,
    TrackingReply,
    bx_layout,
    encode_bx,
    encode_tx,
)
from mocaplab.shared.errors import Refused
from mocaplab.shared.names import trial_type

from ..scene import Scene
from .codes import Code, refusal
from .mode import Mode
from .pointer import pointer_tool
from .ports import Ports

_U32 = struct.Struct("<I")


class Replay:
    """The trial replayed, its timing, and the tracking commands that read it."""

    NATIVE_CACHE = 16
    MAX_CATCH_UP_S = 1.0

    def __init__(self, library: Mapping[str, Scene], trial: str, *, speed: float, loop: bool,
                 bit_order: str, api_revision: str, tip_mm, clock: Callable[[], float],
                 mode: Mode, ports: Ports) -> None:
        self.library = dict(library)
        self.speed, self.loop, self.bit_order = speed, loop, bit_order
        self.api_revision = api_revision
        self.tip_mm = tip_mm
        self.clock = clock
        self.mode = mode
        self.ports = ports
        self.scene = self.library[trial]
        self.trial = trial
        self.rate_hz = self.scene.rate_hz
        self.streams: dict[str, tuple[Command, int]] = {}
        self._native: dict[str, list[list[tuple]]] = {}
        self._encoded: dict[tuple, tuple[bytes, tuple[int, ...]]] = {}   # BX bodies, replayed
        self._frames: list[list[tuple]] = []
        self.held: int | None = None          # the scene frame shown while held
        self.pointer_target: str | None = None   # the landmark the pointer's tip rests on
        self.t0 = self.clock()
        self.origin = 0

    def commands(self) -> dict[str, Callable[[str], str | bytes]]:
        return {"BX": self.bx, "TX": self.tx, "STREAM": self.stream, "USTREAM": self.ustream}

    def power_on(self) -> None:
        """The frame counter from zero, now."""
        self.t0 = self.clock()
        self.origin = 0

    # --- which frame is shown ---------------------------------------------------------------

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
        self.pointer_target = None

    def of_type(self, kind: str) -> str | None:
        """The library's trial of type ``kind`` (``squat``: a ``squat01``) to replay for it:
        the shown subject's first such trial, else the first subject's; None if none is."""
        subject = self.trial.split("/", 1)[0] if "/" in self.trial else None
        found = sorted(n for n in self.library
                       if trial_type(n.rsplit("/", 1)[-1]).lower() == kind.lower())
        mine = [n for n in found if subject is not None and n.startswith(f"{subject}/")]
        return (mine or found)[0] if found else None

    def aim(self, landmark: str | None) -> None:
        """The pointer's tip onto ``landmark`` of the scene (held still there), or away."""
        if landmark is not None and landmark not in self.scene.landmarks:
            raise Refused(Code.VALUE_OUT_OF_RANGE)
        self.pointer_target = landmark

    def hold(self, on: bool) -> None:
        """Freeze the replay on the frame shown (``on``), or play on from the frame held."""
        if on and self.held is None:
            self.held = self.frame_index()
            if self.held is None:              # past the end of a trial that does not loop
                self.held = self.scene.n_frames - 1
        elif not on and self.held is not None:
            self.origin = self._count() - self.held
            self.held = None

    def _native_frames(self) -> list[list[tuple]]:
        """Per scene frame and body, the reply's content as Python values, computed once:
        converting numpy values on every poll cost more than the rest of a BX reply."""
        sc = self.scene
        quat, trans, rms = sc.quaternion.tolist(), sc.translation_mm.tolist(), sc.rms_mm.tolist()
        out = []
        for k in range(sc.n_frames):
            row: list[tuple] = []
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

    def frame_index(self, number: int | None = None) -> int | None:
        """The scene frame shown at frame counter ``number`` (default: now), or None past the end
        of a trial that does not loop."""
        if self.held is not None:
            return self.held
        k = ((self.frame_number() if number is None else number) - self.origin) & 0xFFFFFFFF
        if self.loop:
            return k % self.scene.n_frames
        return k if k < self.scene.n_frames else None

    def _count(self) -> int:
        return int(math.floor((self.clock() - self.t0) * self.rate_hz * self.speed))

    def frame_number(self) -> int:
        """The device's frame counter: it counts frames at the tracking rate since power-up."""
        return self._count() & 0xFFFFFFFF

    def next_frame_time(self) -> float:
        """Clock time at which the frame counter next advances."""
        period = 1.0 / (self.rate_hz * self.speed)
        k = math.floor((self.clock() - self.t0) / period)
        return self.t0 + (k + 1) * period

    # --- tracking replies -------------------------------------------------------------------

    def _options(self, params: str) -> int:
        if not re.fullmatch(r"[0-9A-Fa-f]{4}", params or "0001"):
            raise Refused(Code.BAD_PARAMETERS)
        options = int(params or "0001", 16)
        if options & ~KNOWN_OPTIONS:
            raise Refused(Code.OUT_OF_RANGE)
        self.mode.tracking_only()
        return options

    def tracking_reply(self, options: int, number: int | None = None) -> TrackingReply:
        """Frame ``number`` (default: the current one) as a tracking reply over every loaded
        handle."""
        number = self.frame_number() if number is None else number
        k = self.frame_index(number)
        row = self._frames[k] if k is not None else None
        tools = []
        for h, port in self.ports.loaded():
            if not port.written:
                continue
            if not port.enabled or port.body is None:
                tools.append(ToolData(h, HANDLE_DISABLED))
                continue
            status = port.status
            if port.body == self.ports.pointer:
                tools.append(pointer_tool(self.scene, self.pointer_target, self.tip_mm, h,
                                          status, number, k))
                continue
            if row is None:
                n = len(self.scene.geometry[port.body])
                tools.append(ToolData(h, HANDLE_MISSING, port_status=status, frame_number=number,
                                      tool_info=0x02, marker_info=(0,) * n, markers_mm=(),
                                      markers_out_of_volume=()))
                continue
            visible, q, t, rms, markers, info = row[port.body]
            oov = (False,) * len(markers)
            if visible:
                tools.append(ToolData(h, HANDLE_VALID, q, t, rms, status, number, 0x00, info, None,
                                      None, markers, oov))
            else:
                tools.append(ToolData(h, HANDLE_MISSING, None, None, None, status, number, 0x02, info,
                                      None, None, markers, oov))
        strays = row[-1] if row is not None else ()
        return TrackingReply(tuple(tools), 0, strays, (False,) * len(strays), (0,) * len(strays))

    MAX_ENCODED = 200_000      # BX bodies kept for replay (a few hundred bytes each)

    def bx(self, params: str, number: int | None = None) -> bytes:
        """A BX reply. A scene frame's body differs from one pass of the replay to the next
        only in its frame numbers, so it is encoded once (per options, ports and pointer
        target) and the numbers written into a copy: at high rates encoding every reply anew
        cost the simulator most of its time."""
        options = self._options(params)
        number = self.frame_number() if number is None else number
        k = self.frame_index(number)
        key = (k, options, self.bit_order, self.trial, self.pointer_target, self.ports.key())
        cached = self._encoded.get(key)
        if cached is None:
            body = encode_bx(self.tracking_reply(options, number), options,
                             bit_order=self.bit_order)
            at = tuple(t.port_frame + 4 for t in bx_layout(body, options,
                                                           bit_order=self.bit_order).tools
                       if t.port_frame >= 0)
            if len(self._encoded) >= self.MAX_ENCODED:
                self._encoded.clear()
            cached = self._encoded[key] = (body, at)
        body, at = cached
        if at:
            filled = bytearray(body)
            for offset in at:
                _U32.pack_into(filled, offset, number & 0xFFFFFFFF)
            body = bytes(filled)
        return encode_binary_reply(body)

    def tx(self, params: str, number: int | None = None) -> bytes:
        options = self._options(params)
        return encode_ascii_reply(encode_tx(self.tracking_reply(options, number), options))

    # --- streaming (API G.003+) -------------------------------------------------------------

    def stream(self, params: str) -> str:
        """``STREAM [--interval=N] --id=<id> <command>``: push the command's reply every N
        frames until ``USTREAM --id=<id>``."""
        if not parse_apirev(self.api_revision).supports_stream:
            raise Refused(Code.INVALID_COMMAND)
        m = re.fullmatch(r"((?:--(?:interval|id)=\S+\s+)+)([A-Z][A-Z0-9]*)(?:[ :](.*))?",
                         params.strip())
        if not m:
            raise Refused(Code.BAD_PARAMETERS)
        opts = dict(re.findall(r"--(interval|id)=(\S+)", m.group(1)))
        if "id" not in opts or m.group(2) not in ("BX", "TX"):
            raise Refused(Code.BAD_PARAMETERS)
        try:
            interval = int(opts.get("interval", "1"))
        except ValueError:
            raise Refused(Code.BAD_PARAMETERS) from None
        if interval < 1:
            raise Refused(Code.OUT_OF_RANGE)
        inner = Command(m.group(2), (m.group(3) or "").strip())
        self._options(inner.params)  # the same checks as a poll: mode, option bits
        self.streams[opts["id"]] = (inner, interval)
        if inner.name == "BX" and self.fast:
            self.encode_ahead(inner.params)
        return "OKAY"

    FAST_HZ = 1000.0    # from this rate on, a stream is fast: encoded ahead, written in batches

    @property
    def fast(self) -> bool:
        """The frame counter runs at :attr:`FAST_HZ` or more (the trial's rate times speed)."""
        return self.rate_hz * self.speed >= self.FAST_HZ

    def encode_ahead(self, params: str) -> None:
        """Encode every frame of the trial before a fast stream starts (a second or so for a
        long trial, inside the STREAM command's reply time), so the stream's first pass costs
        what the others do and the rate is kept from its first frame."""
        for k in range(self.scene.n_frames if self.held is None else 1):
            self.bx(params, (self.origin + k) & 0xFFFFFFFF)

    def ustream(self, params: str) -> str:
        m = re.fullmatch(r"--id=(\S+)", params.strip())
        if not m or m.group(1) not in self.streams:
            raise Refused(Code.BAD_PARAMETERS)
        del self.streams[m.group(1)]
        return "OKAY"

    def pushes(self, since_frame: int | None) -> tuple[list[bytes], int]:
        """Streamed packets for every frame after ``since_frame`` up to now, so a server that
        wakes late still sends every frame (at most a second's worth), and the current frame
        number."""
        now = self.frame_number()
        out: list[bytes] = []
        if not (self.mode.tracking and self.streams):
            return out, now
        first = now if since_frame is None else since_frame + 1
        first = max(first, now - int(self.MAX_CATCH_UP_S * self.rate_hz * self.speed))
        for number in range(first, now + 1):
            for ident, (cmd, interval) in list(self.streams.items()):
                if number % interval == 0:
                    try:
                        reply = (self.bx if cmd.name == "BX" else self.tx)(cmd.params, number)
                    except Refused as err:
                        reply = refusal(err.code)
                    out.append(encode_stream(ident, reply))
        return out, now
