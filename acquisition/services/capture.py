"""A trial as the recorder captures it: frame messages turned into rows of float64 arrays as
they arrive, with no Python object per frame, so a trial's memory is its size in numbers."""

from __future__ import annotations

from dataclasses import InitVar, dataclass, field

import numpy as np

from mocaplab.processing.config import LabConfig

from ..bus.messages import BusError


class FrameRows:
    """Frame messages to rows of the lab's markers (``config.marker_names``, x y z each), NaN
    where not seen: each body's markers by the lab's body of that name, virtual markers by name.
    The mapping is worked out once per layout of bodies in the messages."""

    def __init__(self, config: LabConfig) -> None:
        self.config = config
        self.col = {m: i for i, m in enumerate(config.marker_names)}
        self.width = 3 * len(self.col)
        self._plans: dict[tuple, tuple[np.ndarray, np.ndarray, int]] = {}

    def _plan(self, header: dict) -> tuple[np.ndarray, np.ndarray, int]:
        key = (tuple((str(s["name"]), int(s["n_markers"])) for s in header["bodies"]),
               tuple(str(v) for v in header["virtual"]))
        plan = self._plans.get(key)
        if plan is None:
            src: list[int] = []
            dst: list[int] = []
            at = 0
            for name, n in key[0]:
                try:
                    markers = self.config.body(name).markers[:n]
                except KeyError:
                    markers = ()
                for i, m in enumerate(markers):
                    src += [3 * (at + i) + a for a in range(3)]
                    dst += [3 * self.col[m] + a for a in range(3)]
                at += n
            for i, v in enumerate(key[1]):
                if v in self.col:
                    src += [3 * (at + i) + a for a in range(3)]
                    dst += [3 * self.col[v] + a for a in range(3)]
            if len(self._plans) > 64:
                self._plans.clear()
            plan = self._plans[key] = (np.array(src, dtype=np.intp), np.array(dst, dtype=np.intp),
                                       3 * (at + len(key[1])))
        return plan

    def row(self, header: dict, parts: list[bytes]) -> np.ndarray:
        """The row of one ``frame.`` message (raises :class:`BusError` if it is malformed)."""
        try:
            src, dst, size = self._plan(header)
            flat = np.frombuffer(parts[3] + parts[4], dtype="<f8")
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise BusError(f"frame message {header.get('seq')!r} is malformed "
                           f"({type(exc).__name__}: {exc})") from None
        if len(flat) != size:
            raise BusError(f"frame message {header.get('seq')!r}: {len(flat)} marker values, "
                           f"its header says {size}")
        out = np.full(self.width, np.nan)
        out[dst] = flat[src]
        return out


class TrialBuffer:
    """A trial's frames as arrays, grown in chunks: ``(seq, frame, t_host_ns)`` int64 and
    ``(t_device_s, markers...)`` float64 per row. Memory is the trial's size in numbers."""

    CHUNK = 4096

    def __init__(self, width: int) -> None:
        self.width = width
        self._ints: list[np.ndarray] = []
        self._floats: list[np.ndarray] = []
        self._fill = self.CHUNK
        self.last_seq = 0

    def __len__(self) -> int:
        return (len(self._ints) - 1) * self.CHUNK + self._fill if self._ints else 0

    def append(self, seq: int, frame: int, t_host_ns: int, t_device_s: float,
               row: np.ndarray) -> None:
        if self._fill == self.CHUNK:
            self._ints.append(np.empty((self.CHUNK, 3), dtype=np.int64))
            self._floats.append(np.empty((self.CHUNK, 1 + self.width)))
            self._fill = 0
        k = self._fill
        self._ints[-1][k] = (seq, frame, t_host_ns)
        self._floats[-1][k, 0] = t_device_s
        self._floats[-1][k, 1:] = row
        self._fill += 1
        self.last_seq = max(self.last_seq, seq)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Every row, in sequence order, each sequence number once."""
        if not self._ints:
            return np.empty((0, 3), dtype=np.int64), np.empty((0, 1 + self.width))
        ints = np.concatenate(self._ints)[:len(self)]
        floats = np.concatenate(self._floats)[:len(self)]
        _, first = np.unique(ints[:, 0], return_index=True)   # sorted by seq
        return ints[first], floats[first]

    def seqs(self) -> np.ndarray:
        """The sequence numbers held (in arrival order), without copying the rows."""
        if not self._ints:
            return np.empty(0, dtype=np.int64)
        return np.concatenate([c[:, 0] for c in self._ints])[:len(self)]


@dataclass
class OpenTrial:
    subject: str
    name: str
    after_seq: int                    # frames with a larger seq belong to the trial
    journal: str | None
    t_wall_ns: int
    width: InitVar[int]               # numbers per row: the buffer's
    journal_offset: int = 0           # where its start event stands in the journal
    buffer: TrialBuffer = field(init=False)

    def __post_init__(self, width: int) -> None:
        self.buffer = TrialBuffer(width)


def trial_times(t_device_s: np.ndarray, t_host_ns: np.ndarray) -> np.ndarray:
    """Seconds from the first frame on the device clock, bridged by the host clock where the
    device clock restarted (a reboot mid-trial: the device time does not increase)."""
    t = np.asarray(t_device_s, dtype=float) - (t_device_s[0] if len(t_device_s) else 0.0)
    breaks = np.flatnonzero(np.diff(t) <= 0) + 1
    for k in breaks:        # each restart: carry on from the frame before, by the host clock
        shift = t[k - 1] + (t_host_ns[k] - t_host_ns[k - 1]) / 1e9 - t[k]
        t[k:] += shift
    return t
