"""Replay and its timing: the frame counter, the trial shown, held or switched, and the tracking
commands BX, TX, STREAM and USTREAM.

:class:`ReplayCommands` is one part of the :class:`~mocaplab.simulators.device.Device`. The frame
counter counts frames at the scene's rate times ``speed`` since power-up, read from the injected
``clock``; a poll answers the frame current at that moment (repeats when polled fast, skips when
polled slowly); a stream pushes every frame, catching up at most :attr:`MAX_CATCH_UP_S` when the
server wakes late.
"""

from __future__ import annotations

import dataclasses
import math
import re
import struct
import time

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

from .codes import Code, Refused, refusal
from .pointer import pointer_tool

_U32 = struct.Struct("<I")


class ReplayCommands:
    """Replay timing and the tracking commands of the device (a mixin: the device owns the
    state: ``scene``, ``library``, ``trial``, ``origin``, ``held``, ``streams``, ``t0``)."""

    NATIVE_CACHE = 16
    MAX_CATCH_UP_S = 1.0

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
        self.pointer_target: str | None = None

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

    def next_frame_time(self) -> float:
        """Clock time at which the frame counter next advances."""
        period = 1.0 / (self.rate_hz * self.settings.speed)
        k = math.floor((self.clock() - self.t0) / period)
        return self.t0 + (k + 1) * period

    # --- tracking replies -------------------------------------------------------------------

    def _options(self, params: str) -> int:
        if not re.fullmatch(r"[0-9A-Fa-f]{4}", params or "0001"):
            raise Refused(Code.BAD_PARAMETERS)
        options = int(params or "0001", 16)
        if options & ~KNOWN_OPTIONS:
            raise Refused(Code.OUT_OF_RANGE)
        if not self.tracking:
            raise Refused(Code.INVALID_MODE)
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
                tools.append(ToolData(h, HANDLE_DISABLED))
                continue
            status = port.status
            if port.body == self.pointer:
                tools.append(pointer_tool(self.scene, self.pointer_target,
                                          self.settings.pointer.tip_mm, h, status, number, k))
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

    def _cmd_bx(self, params: str, number: int | None = None) -> bytes:
        """A BX reply. A scene frame's body differs from one pass of the replay to the next
        only in its frame numbers, so it is encoded once (per options, ports and pointer
        target) and the numbers written into a copy: at high rates encoding every reply anew
        cost the simulator most of its time."""
        options = self._options(params)
        number = self.frame_number() if number is None else number
        k = self.frame_index(number)
        key = (k, options, self.settings.bit_order, self.trial, self.pointer_target,
               tuple((h, p.written, p.enabled, p.body, p.status)
                     for h, p in sorted(self.ports.items())))
        cached = self._encoded.get(key)
        if cached is None:
            body = encode_bx(self.tracking_reply(options, number), options,
                             bit_order=self.settings.bit_order)
            at = tuple(t.port_frame + 4 for t in bx_layout(body, options,
                                                           bit_order=self.settings.bit_order).tools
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

    def _cmd_tx(self, params: str, number: int | None = None) -> bytes:
        options = self._options(params)
        return encode_ascii_reply(encode_tx(self.tracking_reply(options, number), options))

    def serving_cost_s(self, frames: int = 200, options: int = 0x080B) -> float:
        """Seconds this machine takes to make one streamed BX packet of this scene once it is
        encoded (a fast stream encodes the trial ahead), timed over ``frames`` frames on a
        scratch device with every tool loaded and enabled: what a rate costs before a client
        asks for it."""
        scratch = type(self)(self.scene, settings=dataclasses.replace(self.settings,
                                                                      preloaded=True))
        scratch.initialized = scratch.tracking = True
        for port in scratch.ports.values():
            port.initialized = port.enabled = True
        params = f"{options:04X}"
        n = min(frames, self.scene.n_frames)
        for k in range(n):                       # encoded ahead, as for a fast stream
            scratch._cmd_bx(params, scratch.origin + k)
        start = time.perf_counter()
        for k in range(n):
            encode_stream("x", scratch._cmd_bx(params, scratch.origin + k + self.scene.n_frames))
        return (time.perf_counter() - start) / n

    # --- streaming (API G.003+) -------------------------------------------------------------

    def _cmd_stream(self, params: str) -> str:
        """``STREAM [--interval=N] --id=<id> <command>``: push the command's reply every N
        frames until ``USTREAM --id=<id>``."""
        if not parse_apirev(self.settings.api_revision).supports_stream:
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
            self._encode_ahead(inner.params)
        return "OKAY"

    FAST_HZ = 1000.0    # from this rate on, a stream is fast: encoded ahead, written in batches

    @property
    def fast(self) -> bool:
        """The frame counter runs at :attr:`FAST_HZ` or more (the trial's rate times speed)."""
        return self.rate_hz * self.settings.speed >= self.FAST_HZ

    def _encode_ahead(self, params: str) -> None:
        """Encode every frame of the trial before a fast stream starts (a second or so for a
        long trial, inside the STREAM command's reply time), so the stream's first pass costs
        what the others do and the rate is kept from its first frame."""
        for k in range(self.scene.n_frames if self.held is None else 1):
            self._cmd_bx(params, (self.origin + k) & 0xFFFFFFFF)

    def _cmd_ustream(self, params: str) -> str:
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
        if not (self.tracking and self.streams):
            return out, now
        first = now if since_frame is None else since_frame + 1
        first = max(first, now - int(self.MAX_CATCH_UP_S * self.rate_hz * self.settings.speed))
        for number in range(first, now + 1):
            for ident, (cmd, interval) in list(self.streams.items()):
                if number % interval == 0:
                    try:
                        reply = getattr(self, f"_cmd_{cmd.name.lower()}")(cmd.params, number)
                    except Refused as err:
                        reply = refusal(err.code)
                    out.append(encode_stream(ident, reply))
        return out, now
