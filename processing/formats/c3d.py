"""C3D files, the format every motion-capture system and gait tool speaks (docs/formats.md).

Reading and writing go through ezc3d. What this module adds is the meaning: which points are
markers, their unit, which samples are missing, the capture's frame numbers and clock, the
subject's information and the file's events; and a clear one-line refusal, naming the file, for a
file that is not a C3D, is cut short, or says something impossible.

Two things ezc3d leaves to its caller are done here:

- a trial longer than 65,535 frames keeps its length in ``TRIAL:ACTUAL_START_FIELD`` and
  ``ACTUAL_END_FIELD`` (the header's words are 16-bit); ezc3d reads the first 65,535, so such a
  trial's points are read from the data section directly (:func:`_points_from_data`), in any of
  the three processor formats;
- a written file marks a missing sample as C3D readers expect, coordinates 0 and residual -1.
"""

from __future__ import annotations

import atexit
import json
import math
import os
import select
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mocaplab.shared.errors import C3DError, DataFileError, TrialError
from mocaplab.shared.names import TRIAL_NAME_RULE, is_subject_id, is_trial_name
from mocaplab.shared.rates import rate_problem

from ..records import ForcePlate, MarkedEvent, SubjectRecord, Trial
from .c3dparams import UNIT_MM
from .c3dparams import listed as _list_with_continuations
from .c3dparams import scalar as _scalar
from .c3dparams import strings as _strings
from .c3dparams import value as _value
from .c3dplates import PlateProblem, analog_shape, check_rates, read_plates
from .c3dsection import BLOCK, Screen, SectionProblem, floats, processor, read_parameters, screen, words
from .workbook import check_subject_id
from .xlsx import regular_file_size

C3D_MAGIC = 0x50
WORDS_16 = 65535
NOT_MARKERS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
READ_TIMEOUT_S = 10.0     # plus a second per MB of file (ezc3d reads about 30 MB/s)
READER_BASE_BYTES = 1 << 30       # the reader's address space: 1 GB, plus
READER_BYTES_PER_BYTE = 24        # this many bytes per byte of the file read


def _ezc3d():
    import ezc3d

    return ezc3d


def _load(path: str, patches: Sequence[tuple[int, bytes]] = ()) -> dict[str, Any]:
    """What this module needs of a C3D file as ezc3d reads it, as plain picklable data (runs in
    the reader process, :func:`_load_isolated`); ``patches`` (byte, bytes) are applied to a
    private copy that ezc3d reads instead (:class:`.c3dsection.Screen`)."""
    if patches:
        with tempfile.TemporaryDirectory(prefix="mocaplab-c3d-") as tmp:
            copy = os.path.join(tmp, "patched.c3d")
            shutil.copyfile(path, copy)
            with open(copy, "r+b") as fh:
                for at, raw in patches:
                    fh.seek(at)
                    fh.write(raw)
            return _load(copy)
    c = _ezc3d().c3d(path)
    params = {g: {k: {"type": v["type"], "value": v["value"]} for k, v in group.items()
                  if k != "__METADATA__"} for g, group in c["parameters"].items()}
    return {"params": params, "first_frame": int(c["header"]["points"]["first_frame"]),
            "frame_rate": float(c["header"]["points"]["frame_rate"]),
            "points": np.asarray(c["data"]["points"]),
            "residuals": np.asarray(c["data"]["meta_points"]["residuals"])}


def _jsonable(value: Any) -> dict[str, Any]:
    if isinstance(value, np.ndarray):
        return {"shape": list(value.shape), "numbers": value.ravel(order="C").tolist()}
    return {"text": [str(v) for v in value]}


def _serve() -> None:
    """The reader process: one JSON line (a path) in, one JSON line out, then the raw bytes of
    the arrays it names. Nothing but JSON and plain arrays crosses back (never a pickle: a
    reader that a hostile file took over could make a pickle run code in the parent)."""
    import resource

    out = sys.stdout.buffer
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    for line in sys.stdin.buffer:
        try:
            ask = json.loads(line)
            path = ask["path"]
            patches = [(int(at), bytes.fromhex(raw)) for at, raw in ask["patches"]]
            # what a file of this size needs at most (ezc3d holds about 12 times a file's size,
            # the arrays sent back 4 times): a few bytes that claim billions of points must
            # fail here, not take the machine's memory
            cap = READER_BASE_BYTES + READER_BYTES_PER_BYTE * os.path.getsize(path)
            resource.setrlimit(resource.RLIMIT_AS, (cap if hard == resource.RLIM_INFINITY
                                                    else min(cap, hard), hard))
            c = _load(path, patches)
        except Exception as exc:  # ezc3d's own refusals travel back as text
            c = {"error": str(exc) or type(exc).__name__}
            if isinstance(exc, MemoryError) or "bad_alloc" in c["error"]:
                c["error"] = "it claims more data than its size can hold"
        if "error" in c:
            out.write(json.dumps({"error": c["error"]}).encode() + b"\n")
            out.flush()
            continue
        arrays = [np.ascontiguousarray(c["points"], dtype="<f8"),
                  np.ascontiguousarray(c["residuals"], dtype="<f8")]
        head = {"params": {g: {k: {"type": v["type"], **_jsonable(v["value"])}
                               for k, v in group.items()} for g, group in c["params"].items()},
                "first_frame": c["first_frame"], "frame_rate": c["frame_rate"],
                "shapes": [list(a.shape) for a in arrays]}
        out.write(json.dumps(head).encode() + b"\n")
        for a in arrays:
            out.write(a.tobytes())
        out.flush()


class _ReaderProcess:
    """One reader process per process that reads C3D files, started on first use and again
    after a crash; reads are one at a time."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None
        self.lock = threading.Lock()
        self.buffer = b""

    def _start(self) -> subprocess.Popen:
        self.buffer = b""
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        self.proc = subprocess.Popen([sys.executable, "-m", "mocaplab.processing.formats.c3d", "--serve"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, env=env)
        return self.proc

    def _take(self, n: int | None, deadline: float) -> bytes:
        """``n`` bytes (or a line when None) from the reader, by ``deadline``."""
        assert self.proc is not None and self.proc.stdout is not None   # started by read()
        fd = self.proc.stdout.fileno()
        while (n is None and b"\n" not in self.buffer) or (n is not None and len(self.buffer) < n):
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise TimeoutError
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                raise EOFError
            self.buffer += chunk
        cut = self.buffer.index(b"\n") + 1 if n is None else n
        got, self.buffer = self.buffer[:cut], self.buffer[cut:]
        return got

    def stop(self) -> None:
        proc, self.proc = self.proc, None
        if proc is not None:
            proc.kill()
            proc.wait()
            for pipe in (proc.stdin, proc.stdout):
                if pipe is not None:
                    pipe.close()

    def read(self, path: Path, timeout_s: float, patches: list[tuple[int, bytes]]
             ) -> dict[str, Any]:
        with self.lock:
            proc = self.proc if self.proc is not None and self.proc.poll() is None else self._start()
            deadline = time.monotonic() + timeout_s
            assert proc.stdin is not None                      # started with a pipe
            try:
                ask = {"path": str(path), "patches": [[at, raw.hex()] for at, raw in patches]}
                proc.stdin.write(json.dumps(ask).encode() + b"\n")
                proc.stdin.flush()
                head = json.loads(self._take(None, deadline))
                if "error" in head:
                    return head
                arrays = [np.frombuffer(self._take(8 * math.prod(shape), deadline), "<f8")
                          .reshape(shape) for shape in head["shapes"]]
            except (TimeoutError, EOFError, OSError, ValueError) as exc:
                self.stop()
                return {"crash": f"did not finish in {timeout_s:g} s"
                        if isinstance(exc, TimeoutError) else "crashed on it"}
        params = {g: {k: {"type": v["type"],
                          "value": np.asarray(v["numbers"], dtype=float).reshape(v["shape"])
                          if "numbers" in v else list(v["text"])}
                      for k, v in group.items()} for g, group in head["params"].items()}
        return {"params": params, "first_frame": int(head["first_frame"]),
                "frame_rate": float(head["frame_rate"]), "points": arrays[0],
                "residuals": arrays[1]}


_READER = _ReaderProcess()
atexit.register(_READER.stop)


def _load_isolated(path: Path, timeout_s: float, patches: Sequence[tuple[int, bytes]] = ()
                   ) -> dict[str, Any]:
    """:func:`_load` in a reader process of its own: ezc3d (C++) can crash outright on a
    malformed file (mutated files make ezc3d 1.7 segfault), which must cost the reader, never
    the batch, the recorder or the simulator. A crash, or a read that hangs past ``timeout_s``,
    is a refusal naming the file; the next read starts a new reader."""
    got = _READER.read(path, timeout_s, list(patches))
    if "error" in got:
        reason = got["error"].split(". If you want")[0].replace(": iostream error", "")
        raise _fail(path, f"not a readable C3D file ({reason})")
    if "crash" in got:
        raise _fail(path, f"not a readable C3D file (the C3D reader {got['crash']})")
    return got


def _fail(path: Path, message: str) -> C3DError:
    return C3DError(message, path=str(path))


def _trial_field(params: Any, name: str) -> int | None:
    """A ``TRIAL`` field: two 16-bit words, low then high (a frame number past 65,535)."""
    v = _value(params, "TRIAL", name)
    if v is None:
        return None
    pair = np.asarray(v, dtype=np.int64).ravel()
    if pair.size < 2:
        return None
    return int(pair[0] & 0xFFFF) + (int(pair[1] & 0xFFFF) << 16)


class _Layout:
    """What the header says of the data section, enough to check the file's length before any
    reader trusts it."""

    def __init__(self, path: Path, head: bytes, size: int) -> None:
        self.path = path
        self.param_start = (head[0] - 1) * BLOCK
        try:
            with path.open("rb") as fh:
                fh.seek(self.param_start)
                section = fh.read(4)
        except OSError as exc:
            raise _fail(path, f"cannot read: {exc}") from None
        self.processor = processor(section)
        w = words(head[:24], self.processor)
        self.points = int(w[1]) & 0xFFFF
        self.analog_per_frame = int(w[2]) & 0xFFFF
        self.first = int(w[3]) & 0xFFFF
        self.last = int(w[4]) & 0xFFFF
        self.scale = float(floats(head[12:16], self.processor)[0])
        self.data_start = int(w[8]) & 0xFFFF
        self.rate = float(floats(head[20:24], self.processor)[0])
        self.rate_bytes = head[20:24]
        self.size = size

    @property
    def word(self) -> int:
        return 4 if self.scale < 0 else 2

    @property
    def frame_bytes(self) -> int:
        return (4 * self.points + self.analog_per_frame) * self.word

    def check_length(self, n_frames: int) -> None:
        """Refuse a frame count (the header's, or ``TRIAL:ACTUAL_END_FIELD``'s) that the file
        cannot hold, before anything the size of that count is made."""
        need = (self.data_start - 1) * 512 + n_frames * self.frame_bytes
        if self.frame_bytes == 0:
            raise _fail(self.path, f"its {n_frames:,} frames hold no data (no points and no "
                                   f"analog samples per frame)")
        if self.data_start < 2:
            raise _fail(self.path, f"not a valid C3D file: its data start at block "
                                   f"{self.data_start} (header word 9)")
        if self.size < need:
            have = max(0, self.size - (self.data_start - 1) * 512) // max(1, self.frame_bytes)
            if have == 0 and self.size <= (self.data_start - 1) * 512:
                raise _fail(self.path, "holds no frames (the data section is empty)")
            raise _fail(self.path, f"truncated: {n_frames:,} frames need {need:,} bytes, the "
                                   f"file has {self.size:,} (only {have:,} whole frames)")


def _open(path: Path, max_mb: float):
    try:
        size = regular_file_size(path)
        with path.open("rb") as fh:
            head = fh.read(512)
    except OSError as exc:
        raise _fail(path, f"cannot read: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise _fail(path, str(exc)) from None
    if size > max_mb * 1e6:
        raise _fail(path, f"file is {size / 1e6:.0f} MB, above the limit of {max_mb:g} MB "
                          f"(limits.max_workbook_mb)")
    if len(head) > 1 and head[1] != C3D_MAGIC:
        raise _fail(path, f"not a C3D file (its second byte is 0x{head[1]:02x}; a C3D file's "
                          f"is 0x50)")
    if len(head) < 512:
        raise _fail(path, f"not a C3D file: {len(head)} bytes, shorter than a C3D header's 512")
    if head[0] < 2:
        raise _fail(path, f"not a valid C3D file: its parameters start at block {head[0]} "
                          f"(its first byte; the header is block 1)")
    layout = _Layout(path, head, size)
    if layout.last >= layout.first and layout.points:   # before any reader trusts the header
        layout.check_length(layout.last - layout.first + 1)
    found = _screen(layout)
    if found.trial:
        raise _fail(path, found.trial)
    patches = [(layout.param_start + at, raw) for at, raw in found.patches]
    c = _load_isolated(path, timeout_s=READ_TIMEOUT_S + size / 1e6, patches=patches)
    c["analog_problem"] = found.analog
    return c, layout


def _screen(layout: _Layout) -> Screen:
    """The parameter section's counts and rates checked before ezc3d trusts them
    (:func:`.c3dsection.screen`); a section mocaplab cannot follow is left to ezc3d."""
    end = (layout.data_start - 1) * BLOCK
    if end <= layout.param_start:
        end = layout.param_start + 255 * BLOCK          # the most a section's byte 2 can say
    try:
        with layout.path.open("rb") as fh:
            fh.seek(layout.param_start)
            section = fh.read(end - layout.param_start)
        params = read_parameters(section, 0, layout.processor)
    except (OSError, SectionProblem):
        return Screen()
    return screen(params, points=layout.points, analog_words=layout.analog_per_frame,
                  rate_bytes=layout.rate_bytes)


def _data_section(layout: _Layout, n_frames: int) -> np.ndarray:
    """The data section's ``n_frames`` frames as they are stored, ``(n_frames, 4 * points +
    analog samples per frame)``: floats for a float file, 16-bit words for an integer one."""
    start = (layout.data_start - 1) * 512
    per = 4 * layout.points + layout.analog_per_frame
    with layout.path.open("rb") as fh:
        fh.seek(start)
        raw = fh.read(n_frames * layout.frame_bytes)
    if layout.word == 4:
        return floats(raw, layout.processor).reshape(n_frames, per)
    return words(raw, layout.processor).reshape(n_frames, per)


def _points_from_data(layout: _Layout, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """``(n_frames, points, 3)`` coordinates and the invalid mask, read from the data section."""
    values = _data_section(layout, n_frames)
    pts = values[:, :4 * layout.points].reshape(n_frames, layout.points, 4)
    xyz = pts[..., :3].astype(float) * (1.0 if layout.word == 4 else layout.scale)
    return xyz, pts[..., 3] < 0


def _analogs_from_data(layout: _Layout, n_frames: int, channels: int, unsigned: bool
                       ) -> np.ndarray:
    """The analog samples as stored (before scale and offset), ``(n_frames * samples per
    frame, channels)``: a frame's samples follow its points, sample by sample, each sample
    every channel in turn."""
    values = _data_section(layout, n_frames)[:, 4 * layout.points:]
    if unsigned and layout.word == 2:        # 16-bit words, read as unsigned
        values = values.view(np.uint16)
    return values.astype(float).reshape(-1, channels)


def _marker_columns(params: Any, n_points: int, path: Path) -> tuple[list[int], list[str], list[str]]:
    """The indices and names of the points that are markers, and notes on the others."""
    used = _scalar(params, "POINT", "USED")
    if used is not None and not (math.isfinite(used) and used == int(used) and used >= 0):
        raise _fail(path, f"POINT:USED {used:g} is not a count of points")
    used = n_points if used is None else int(used)
    if used == 0 or n_points == 0:
        raise _fail(path, "holds no points (POINT:USED is 0)")
    labels = [s.strip() for s in _list_with_continuations(params, "POINT", "LABELS")]
    if len(labels) < used:
        raise _fail(path, f"POINT:USED says {used} points but POINT:LABELS names only "
                          f"{len(labels)}")
    labels = labels[:min(used, n_points)]
    modelled = {s.strip() for g in NOT_MARKERS for s in _list_with_continuations(params, "POINT", g)}
    prefixes: list[str] = []
    if (_scalar(params, "SUBJECTS", "USES_PREFIXES") or 0) >= 1:
        prefixes = sorted((p.strip() for p in _strings(params, "SUBJECTS", "LABEL_PREFIXES")
                           if p.strip()), key=len, reverse=True)
    columns: list[int] = []
    names: list[str] = []
    notes: list[str] = []
    seen: dict[str, int] = {}
    for i, raw in enumerate(labels):
        if raw in modelled:
            continue
        name = raw
        if prefixes or (_scalar(params, "SUBJECTS", "USES_PREFIXES") or 0) >= 1:
            hit = next((p for p in prefixes if name.startswith(p)), None)
            name = name[len(hit):] if hit else name.split(":", 1)[-1]
        name = name.strip()
        if name in modelled:
            continue
        if not name:
            notes.append(f"{path}: point {i + 1} has no label; left out")
            continue
        if name in seen:
            raise _fail(path, f"point label {name!r} is used twice (points {seen[name] + 1} and "
                              f"{i + 1})")
        seen[name] = i
        columns.append(i)
        names.append(name)
    if not names:
        raise _fail(path, "holds no marker points (every point is a modelled angle, force, "
                          "moment, power or scalar)")
    return columns, names, notes


def _unit_factor(params: Any, path: Path) -> float:
    units = [u.strip().lower() for u in _strings(params, "POINT", "UNITS")]
    unit = units[0] if units and units[0] else "mm"
    if unit not in UNIT_MM:
        raise _fail(path, f"unknown unit {unit!r} in POINT:UNITS (mm, cm or m)")
    return UNIT_MM[unit]


def _events(params: Any) -> tuple[MarkedEvent, ...]:
    times = _value(params, "EVENT", "TIMES")
    if times is None:
        return ()
    t = np.asarray(times, dtype=float)
    if t.ndim != 2 or t.shape[0] != 2:
        return ()
    used = _scalar(params, "EVENT", "USED")
    # a count is a count: a NaN, negative or too large one reads the events TIMES holds
    n = t.shape[1] if used is None or not 0 <= used <= t.shape[1] else int(used)
    labels = _strings(params, "EVENT", "LABELS")
    contexts = _strings(params, "EVENT", "CONTEXTS")
    out = []
    for k in range(n):
        seconds = 60.0 * t[0, k] + t[1, k]
        if math.isfinite(seconds):
            out.append(MarkedEvent(labels[k].strip() if k < len(labels) else "",
                             contexts[k].strip() if k < len(contexts) else "", float(seconds)))
    return tuple(sorted(out, key=lambda e: e.time_s))


def subject_info(params: Any) -> dict[str, Any]:
    """What the file says of its subject: every number of the ``PROCESSING`` group under its own
    name (``Bodymass``, ``Height``, ``LLegLength``...), and ``mass_kg`` from ``Bodymass``."""
    info: dict[str, Any] = {}
    group = params["PROCESSING"] if "PROCESSING" in params else {}
    for name, p in group.items():
        if name == "__METADATA__" or not isinstance(p, dict):
            continue
        v = p.get("value")
        if isinstance(v, np.ndarray) and v.size == 1 and np.isfinite(v).all():
            # a C3D float is 32-bit: the shortest decimal that is that float32 (64.5, not
            # 64.50000762939453), which is what the program that wrote it was given
            info[name] = float(str(np.float32(v.ravel()[0])))
    if "Bodymass" in info and info["Bodymass"] > 0:
        info.setdefault("mass_kg", info["Bodymass"])
    names = [n.strip() for n in _strings(params, "SUBJECTS", "NAMES") if n.strip()]
    if len(names) == 1 and is_subject_id(names[0]):
        info["id"] = names[0]              # the one subject the file names (SUBJECTS:NAMES)
    return info


def read_c3d(path: str | Path, *, max_mb: float = 500.0) -> tuple[dict[str, Any], Trial]:
    """The subject information and the trial of a C3D file, the trial named after the file's stem.

    Parameters
    ----------
    path : str or Path
        The C3D file (read by ezc3d in a child process: a malformed file cannot crash this one).
    max_mb : float
        A larger file is refused before it is read.

    Returns
    -------
    info : dict
        The subject information the file holds (``SUBJECTS`` and ``PROCESSING`` parameters).
    trial : Trial
        Markers in mm (``POINT:UNITS`` converted), NaN where the residual is negative or the
        point is exactly (0, 0, 0); ``frame`` the capture's frame numbers and ``time_s`` from the
        capture's frame 1 (``(frame - 1) / rate``), the clock of the file's own events; its
        force plates and events.

    Raises
    ------
    C3DError
        For a file that cannot be read as a trial, naming the file and what is wrong.
    TrialError
        For a file whose name is no trial name.
    """
    path = Path(path)
    name = path.stem
    if not is_trial_name(name):
        raise TrialError(f"file name is not a trial name ({TRIAL_NAME_RULE})", path=str(path))
    c, layout = _open(path, max_mb)
    params = c["params"]
    rate = _scalar(params, "POINT", "RATE")
    if rate is None:
        rate = c["frame_rate"]
    if rate_problem(rate):
        raise _fail(path, f"point rate (POINT:RATE): {rate_problem(rate)}")
    points = c["points"]
    columns, names, notes = _marker_columns(params, points.shape[1], path)
    factor = _unit_factor(params, path)
    first, n = _frame_range(params, layout, c["first_frame"] + 1)
    if n == 0 or points.shape[2] == 0:
        raise _fail(path, "holds no frames")
    layout.check_length(n)
    if n > points.shape[2] or c["analog_problem"] or _analog_rate_disagrees(params, layout,
                                                                            rate):
        xyz, invalid = _points_from_data(layout, n)
        xyz, invalid = xyz[:, columns], invalid[:, columns]
    else:
        xyz = np.moveaxis(points[:3, columns, :], (0, 1, 2), (2, 1, 0)).astype(float)
        residual = c["residuals"]
        invalid = ~np.isfinite(xyz).all(axis=2)
        if residual.size:
            invalid |= residual[0, columns, :].T < 0
    markers = xyz * factor
    invalid |= (xyz == 0).all(axis=2)
    markers[invalid] = np.nan
    frame = first + np.arange(n, dtype=np.int64)
    time_s = (frame - 1) / rate
    plates, plate_errors = _plates(params, layout, n, factor, path, rate,
                                   analog_problem=c["analog_problem"])
    return subject_info(params), Trial(name, frame, time_s, tuple(names), markers,
                                       notes=tuple(notes), events=_events(params),
                                       plates=plates, plate_errors=plate_errors)


def _frame_range(params: Any, layout: _Layout, first: int) -> tuple[int, int]:
    """The trial's first frame number and its frame count: the count as the file's header
    states it (ezc3d reads a short file without a word and then reports, even in POINT:FRAMES,
    only the frames it found), or ``TRIAL:ACTUAL_START_FIELD``..``ACTUAL_END_FIELD`` for a trial
    longer than the header's 16 bits can say."""
    n = layout.last - layout.first + 1 if layout.last >= layout.first else 0
    start, end = _trial_field(params, "ACTUAL_START_FIELD"), _trial_field(params, "ACTUAL_END_FIELD")
    if start is not None and end is not None and start >= 1 and end >= start:
        first = start
        n = max(n, end - start + 1)
    return first, n


def _analog_rate_disagrees(params: Any, layout: _Layout, point_rate: float) -> bool:
    """Whether ``ANALOG:RATE`` says another number of samples per frame than the header: ezc3d
    then lays the frames out by the rates and misreads every point, so the points are read from
    the data section by the header's layout (the plates are refused, :func:`_plates`)."""
    used = _scalar(params, "ANALOG", "USED") or 0
    analog_rate = _scalar(params, "ANALOG", "RATE")
    if used < 1 or layout.analog_per_frame == 0 or analog_rate is None:
        return False
    return not math.isclose(analog_rate, point_rate * layout.analog_per_frame / used,
                            rel_tol=1e-6)


def _plates(params: Any, layout: _Layout, n_frames: int, length_mm: float, path: Path,
            point_rate: float | None, *, analog_problem: str | None
            ) -> tuple[tuple[ForcePlate, ...], tuple[str, ...]]:
    """The file's force plates (:mod:`.c3dplates`) and the refusal of each that cannot be read;
    ``point_rate`` None reads plates at the analog rate without checking it against points;
    ``analog_problem`` is why the analog channels cannot be read at all (the screen's)."""
    used = _scalar(params, "FORCE_PLATFORM", "USED")
    if not used or not math.isfinite(used) or used < 1:
        return (), ()
    try:
        if analog_problem:
            raise PlateProblem(analog_problem)
        channels, per_frame = analog_shape(params, layout.analog_per_frame, path)
        if channels == 0:
            raise PlateProblem("the file holds no analog channels (ANALOG:USED)")
        rate = (check_rates(params, point_rate, per_frame) if point_rate is not None
                else _scalar(params, "ANALOG", "RATE") or float(per_frame))
    except PlateProblem as exc:
        return (), (f"{path}: force plates: {exc}",)
    unsigned = any(f.strip().upper() == "UNSIGNED" for f in _strings(params, "ANALOG", "FORMAT"))
    raw = _analogs_from_data(layout, n_frames, channels, unsigned)
    return read_plates(params, raw, unsigned=unsigned, integer=layout.word == 2,
                       samples_per_frame=per_frame, rate_hz=rate, length_mm=length_mm,
                       path=path)


def read_c3d_plates(path: str | Path, *, max_mb: float = 500.0
                    ) -> tuple[tuple[ForcePlate, ...], tuple[str, ...]]:
    """A C3D file's force plates alone, at the analog rate (what :func:`read_c3d` gives its
    trial, without the markers or the check of the analog rate against the point rate)."""
    path = Path(path)
    c, layout = _open(path, max_mb)
    params = c["params"]
    _, n = _frame_range(params, layout, 1)
    layout.check_length(n)
    return _plates(params, layout, n, _unit_factor(params, path), path, None,
                   analog_problem=c["analog_problem"])


def read_c3d_subject(folder: str | Path, paths: list[str], *, max_mb: float = 500.0
                     ) -> SubjectRecord:
    """The subject record of a folder of C3D trials (``<subject>/<trial>.c3d``).

    Parameters
    ----------
    folder : str or Path
        The subject's folder; its name is the subject id.
    paths : list of str
        The C3D files of the folder to read, one trial each.
    max_mb : float
        A larger file is refused before it is read.

    Returns
    -------
    SubjectRecord
        The trials read; a file that cannot be read is that trial's entry in ``trial_errors``.

    Raises
    ------
    DataFileError
        For a folder whose name is no subject id.
    """
    folder = Path(folder)
    sid = check_subject_id(folder.name, where=str(folder))
    record = SubjectRecord(subject_id=sid, info={"id": sid},
                           meta={"schema_version": 1, "source": "C3D files"},
                           sources=list(paths))
    for p in paths:
        try:
            info, trial = read_c3d(p, max_mb=max_mb)
        except DataFileError as exc:
            record.trial_errors.append((Path(p).stem, str(exc)))
            continue
        for key, value in info.items():
            record.info.setdefault(key, value)
        if "rate_hz" not in record.meta and len(trial.time_s) > 1:
            record.meta["rate_hz"] = float(1.0 / np.median(np.diff(trial.time_s)))
        record.trials.append(trial)
    return record


# -- writing ---------------------------------------------------------------------------------------

def trial_rate(trial: Trial, rate_hz: float | None = None) -> float:
    """The trial's frame rate: ``rate_hz`` when known, else from its frame numbers and times."""
    if rate_hz and not rate_problem(rate_hz):
        return float(rate_hz)
    df = np.diff(trial.frame)
    dt = np.diff(trial.time_s)
    ok = (df > 0) & (dt > 0)
    if not ok.any():
        raise ValueError(f"trial {trial.name!r}: its rate cannot be told from one frame")
    rate = float(np.median(df[ok] / dt[ok]))
    if rate_problem(rate):
        raise ValueError(f"trial {trial.name!r}: its frames and times give a rate of "
                         f"{rate_problem(rate)}")
    return rate


def _grid(trial: Trial) -> tuple[int, np.ndarray, list[str]]:
    """The first frame number and each row's place on the file's frame grid; frames the trial
    lacks (dropped by the link) are missing samples on the grid."""
    frame = trial.frame
    if len(frame) and np.all(np.diff(frame) > 0):
        if frame[0] >= 1:
            return int(frame[0]), (frame - frame[0]).astype(np.int64), []
        return 1, (frame - frame[0]).astype(np.int64), [
            f"trial {trial.name!r}: frame numbers start at {int(frame[0])}; the C3D counts its "
            f"frames from 1, so each is {1 - int(frame[0])} more"]
    note = (f"trial {trial.name!r}: frame numbers do not increase (the tracker restarted); the "
            f"C3D numbers its frames 1 to {len(frame)} in row order")
    return 1, np.arange(len(frame), dtype=np.int64), [note]


def _int_parameter(c: Any, group: str, name: str, values: list[int],
                   shape: list[int] | None = None) -> None:
    ez = _ezc3d().ezc3d
    p = ez.Parameter(name)
    p.set(ez.VecInt([int(v) for v in values]), shape or [len(values)])
    c["parameters"].add_parameter(group, p)


def _add_plates(c: Any, plates: tuple[ForcePlate, ...], place: np.ndarray, n: int) -> None:
    """The plates' analog channels as they were read (scale 1, their units) and their
    ``FORCE_PLATFORM`` parameters (corners and origin in mm, the file's point unit)."""
    per = {p.samples_per_frame for p in plates}
    rates = {p.rate_hz for p in plates}
    if len(per) != 1 or len(rates) != 1 or any(p.samples is None for p in plates):
        raise ValueError("force plates of different analog rates, or without their channels, "
                         "cannot share one C3D file")
    spf = per.pop()
    samples = [p.samples for p in plates if p.samples is not None]       # all of them (above)
    width = sum(s.shape[1] for s in samples)
    analog = np.zeros((n * spf, width))
    rows = (place[:, None] * spf + np.arange(spf)).ravel()
    col = 0
    table = np.zeros((max(s.shape[1] for s in samples), len(plates)), dtype=np.int64)
    for k, s in enumerate(samples):
        w = s.shape[1]
        analog[rows, col:col + w] = s[:len(rows)]
        table[:w, k] = np.arange(col + 1, col + w + 1)
        col += w
    c["parameters"]["ANALOG"]["RATE"]["value"] = [rates.pop()]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = tuple(
        label or f"FP{p.number}_{j + 1}" for p, s in zip(plates, samples) for j, label in enumerate(
            p.channels or ("",) * s.shape[1]))
    c["parameters"]["ANALOG"]["SCALE"]["value"] = [1.0] * width
    c["data"]["analogs"] = analog.T[None]
    c.add_parameter("ANALOG", "UNITS", [u or "" for p, s in zip(plates, samples) for u in
                                        (p.units or ("",) * s.shape[1])])
    _int_parameter(c, "FORCE_PLATFORM", "USED", [len(plates)])
    _int_parameter(c, "FORCE_PLATFORM", "TYPE", [p.geometry.kind for p in plates])
    _int_parameter(c, "FORCE_PLATFORM", "ZERO", [0, 0])
    _int_parameter(c, "FORCE_PLATFORM", "CHANNEL", table.ravel(order="F").tolist(),
                   list(table.shape))
    c.add_parameter("FORCE_PLATFORM", "CORNERS",
                    np.stack([p.geometry.corners.T for p in plates], axis=2))
    c.add_parameter("FORCE_PLATFORM", "ORIGIN", np.stack([p.geometry.origin for p in plates], 1))
    c.add_parameter("FORCE_PLATFORM", "CAL_MATRIX", np.stack(
        [p.geometry.calibration if p.geometry.calibration is not None else np.eye(6)
         for p in plates], axis=2))
    polys = [p.geometry.cop_poly for p in plates]
    if any(q is not None for q in polys):
        c.add_parameter("FORCE_PLATFORM", "FPCOPPOLY", np.stack(
            [q if q is not None else np.zeros(12) for q in polys], axis=1))


def write_c3d(path: str | Path, trial: Trial, *, rate_hz: float | None = None,
              info: dict[str, Any] | None = None, angles: tuple[tuple[str, ...], np.ndarray] |
              None = None, software: str = "mocaplab") -> list[str]:
    """Write ``trial`` as a C3D file (float, mm), under a temporary name moved into place.

    Parameters
    ----------
    path : str or Path
        The file to write.
    trial : Trial
        Every marker is written, missing samples as residual -1, with the trial's frame numbers,
        force plates (their analog channels) and events (``EVENT``).
    rate_hz : float, optional
        The frame rate; by default the trial's own, from its times.
    info : dict, optional
        The subject's information: its numeric entries go to ``PROCESSING``, its id to
        ``SUBJECTS``.
    angles : (names, ndarray), optional
        Joint angles ``(n, k, 3)`` in degrees, written as angle points listed in
        ``POINT:ANGLES``.
    software : str
        ``MANUFACTURER:SOFTWARE``.

    Returns
    -------
    list of str
        Notes on what could not be kept as it was (an uneven frame grid, say).

    Raises
    ------
    ValueError
        For plates that cannot share one file, or a trial without frames.
    """
    ez = _ezc3d()
    path = Path(path)
    rate = trial_rate(trial, rate_hz)
    first, place, notes = _grid(trial)
    n = int(place[-1]) + 1 if len(place) else 0
    names = list(trial.marker_names)
    data = [trial.markers]
    angle_names: list[str] = []
    if angles is not None:
        angle_names, values = list(angles[0]), np.asarray(angles[1], dtype=float)
        data.append(values)
    labels = names + angle_names
    if len(set(labels)) != len(labels):
        raise ValueError("a marker and an angle share a name; C3D labels must be unique")
    values = np.concatenate(data, axis=1) if len(data) > 1 else data[0]
    points = np.zeros((4, len(labels), n))
    residual = -np.ones((1, len(labels), n))
    ok = np.isfinite(values).all(axis=2)                              # (rows, points)
    grid_xyz = np.zeros((n, len(labels), 3))
    grid_ok = np.zeros((n, len(labels)), dtype=bool)
    grid_xyz[place] = np.where(ok[..., None], values, 0.0)
    grid_ok[place] = ok
    points[:3] = np.moveaxis(grid_xyz, (0, 1, 2), (2, 1, 0))
    points[3] = 1.0
    residual[0] = np.where(grid_ok.T, 0.0, -1.0)
    c = ez.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c["data"]["points"] = points
    c["data"]["meta_points"]["residuals"] = residual
    c["header"]["points"]["first_frame"] = min(first, WORDS_16) - 1
    c.add_parameter("POINT", "UNITS", ["mm"])
    if angle_names:
        c.add_parameter("POINT", "ANGLES", angle_names)
        c.add_parameter("POINT", "ANGLE_UNITS", ["deg"])
    last = first + n - 1
    if last > WORDS_16 or first > WORDS_16:
        # the header's 16-bit words cannot hold the range: the TRIAL fields (Vicon's, read by
        # btk, Nexus and this module) and POINT:LONG_FRAMES say it
        _int_parameter(c, "TRIAL", "ACTUAL_START_FIELD", [first & 0xFFFF, first >> 16])
        _int_parameter(c, "TRIAL", "ACTUAL_END_FIELD", [last & 0xFFFF, last >> 16])
        c.add_parameter("POINT", "LONG_FRAMES", float(n))
    if trial.plates:
        _add_plates(c, trial.plates, place, n)
    c.add_parameter("MANUFACTURER", "SOFTWARE", [software])
    numeric = {k: float(v) for k, v in (info or {}).items()
               if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
               and k not in ("id",) and k.replace("_", "").isalnum() and len(k) <= 31}
    for key, value in numeric.items():
        c.add_parameter("PROCESSING", key, value)
    subject = (info or {}).get("id")
    if is_subject_id(subject):
        c.add_parameter("SUBJECTS", "NAMES", [str(subject)])      # who the trial is of
    shift = (first - 1) / rate - (float(trial.time_s[0]) if len(trial.time_s) else 0.0)
    for e in trial.events:          # onto the C3D's clock, on which frame f is at (f - 1) / rate
        t = e.time_s + shift
        minutes = math.floor(t / 60.0)
        c.add_event([float(minutes), t - 60.0 * minutes], e.context, e.label)
    tmp = path.with_name(f".{path.stem}.tmp.c3d")     # ezc3d insists on the .c3d suffix
    try:
        c.write(str(tmp))
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return notes


if __name__ == "__main__" and sys.argv[1:] == ["--serve"]:
    _serve()
