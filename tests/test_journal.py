"""The frame journal survives a crash: whole records are kept, a torn tail is reported."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mocaplab.acquisition.bus.journal import JournalTail, JournalWriter, read_journal
from mocaplab.acquisition.bus.messages import encode_frame

from helpers import decode_frame, same_frame, sample_frame


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    frames = [sample_frame(rng, n) for n in range(50)]
    w = JournalWriter(tmp_path / "j.journal", chunk_records=7)
    for i, f in enumerate(frames):
        w.append(encode_frame(f, i + 1))
    w.close()
    got = [decode_frame(parts) for parts in read_journal(tmp_path / "j.journal")]
    assert [s for s, _ in got] == list(range(1, 51))
    for f, (_, g) in zip(frames, got):
        same_frame(f, g)
    # appending to an existing journal keeps what it had
    w = JournalWriter(tmp_path / "j.journal")
    w.append(encode_frame(frames[0], 51))
    w.close()
    assert len(list(read_journal(tmp_path / "j.journal"))) == 51



class FlakyFile:
    """A journal file that fills up once: a write of more than ``fail_after`` bytes is cut
    short there (as write(2) does at a full disk), the next write fails with ENOSPC, and then
    the disk has room again."""

    def __init__(self, fh, fail_after: int) -> None:
        self.fh, self.fail_after, self.state = fh, fail_after, "room"

    def write(self, data) -> int:
        if self.state == "room" and len(data) > self.fail_after:
            self.state = "full"
            return self.fh.write(bytes(data[:self.fail_after]))
        if self.state == "full":
            self.state = "cleared"
            raise OSError(28, "No space left on device")
        return self.fh.write(data)

    def fileno(self) -> int:
        return self.fh.fileno()

    def close(self) -> None:
        self.fh.close()


@pytest.mark.parametrize("background", [False, True])
def test_a_failed_write_loses_nothing_and_damages_nothing(tmp_path, background):
    rng = np.random.default_rng(5)
    frames = [sample_frame(rng, n) for n in range(40)]
    w = JournalWriter(tmp_path / "j.journal", chunk_records=10, chunk_s=1e9,
                      background=background)
    w._fh = FlakyFile(w._fh, fail_after=700)       # part of the first chunk, then ENOSPC
    errors = 0
    for i, f in enumerate(frames):
        try:
            w.append(encode_frame(f, i + 1))
        except OSError:
            errors += 1
    for _ in range(2):        # in the background the failure may come after the last append
        try:
            w.flush()
            break
        except OSError:
            errors += 1
    assert errors == 1 and w.records == 40          # said once; then the disk had room again
    w.close()
    tail = JournalTail()
    got = [decode_frame(parts) for parts in read_journal(tmp_path / "j.journal", tail)]
    assert [s for s, _ in got] == list(range(1, 41)) and not tail.damaged and not tail.bytes_left
    for f, (_, g) in zip(frames, got):
        same_frame(f, g)


def test_background_flush_returns_once_everything_is_on_disk(tmp_path):
    rng = np.random.default_rng(6)
    path = tmp_path / "j.journal"
    w = JournalWriter(path, chunk_records=3, chunk_s=1e9, background=True)
    for i in range(11):
        w.append(encode_frame(sample_frame(rng, i), i + 1))
    w.flush()
    assert w.records == 11 and len(list(read_journal(path))) == 11   # read while still open
    w.close()
    assert not w._thread.is_alive()


@pytest.mark.parametrize("cut", [1, 5, 9, 30])
def test_torn_tail(tmp_path, cut):
    rng = np.random.default_rng(1)
    w = JournalWriter(tmp_path / "j.journal")
    for i in range(10):
        w.append(encode_frame(sample_frame(rng, i), i + 1))
    w.close()
    data = (tmp_path / "j.journal").read_bytes()
    (tmp_path / "j.journal").write_bytes(data[:-cut])
    tail = JournalTail()
    got = list(read_journal(tmp_path / "j.journal", tail))
    assert len(got) == 9 and tail.bytes_left > 0 and "incomplete" in tail.reason


def test_a_damaged_record_is_passed_over_and_reported(tmp_path):
    """One flipped byte inside the fourth of five records: the reader passes over exactly that
    record, says where (its byte range), and reads the fifth; there is no torn tail."""
    rng = np.random.default_rng(2)
    w = JournalWriter(tmp_path / "j.journal")
    sizes = [len(b"MOCAPLAB-JOURNAL 1\n")]
    for i in range(5):
        w.append(encode_frame(sample_frame(rng, i), i + 1))
        w.flush()
        sizes.append((tmp_path / "j.journal").stat().st_size)
    w.close()
    data = bytearray((tmp_path / "j.journal").read_bytes())
    data[sizes[3] + 20] ^= 0xFF                      # inside the fourth record
    (tmp_path / "j.journal").write_bytes(bytes(data))
    tail = JournalTail()
    seqs = [decode_frame(p)[0] for p in read_journal(tmp_path / "j.journal", tail)]
    assert seqs == [1, 2, 3, 5]
    assert tail.skipped == [(sizes[3], sizes[4], "record CRC mismatch")] and tail.damaged
    assert tail.bytes_left == 0


def test_damage_then_a_torn_tail(tmp_path):
    rng = np.random.default_rng(3)
    w = JournalWriter(tmp_path / "j.journal")
    for i in range(6):
        w.append(encode_frame(sample_frame(rng, i), i + 1))
    w.close()
    data = bytearray((tmp_path / "j.journal").read_bytes())
    data[60] ^= 0x55                                  # the first record
    data = data[:-30]                                 # and a crash mid-record at the end
    (tmp_path / "j.journal").write_bytes(bytes(data))
    tail = JournalTail()
    seqs = [decode_frame(p)[0] for p in read_journal(tmp_path / "j.journal", tail)]
    assert seqs == [2, 3, 4, 5] and len(tail.skipped) == 1 and tail.bytes_left > 0


def test_not_a_journal(tmp_path):
    (tmp_path / "x").write_bytes(b"hello")
    with pytest.raises(ValueError, match="not a mocaplab journal"):
        list(read_journal(tmp_path / "x"))


WRITER = r"""
import sys, numpy as np
from mocaplab.acquisition.bus.messages import encode_frame
from mocaplab.acquisition.bus.journal import JournalWriter
from helpers import sample_frame
w = JournalWriter(sys.argv[1], chunk_records=10, chunk_s=10.0)
rng = np.random.default_rng(3)
i = 0
while True:
    i += 1
    w.append(encode_frame(sample_frame(rng, i), i))
    if i % 10 == 0:
        print(i, flush=True)
"""


@pytest.mark.processes
def test_sigkill_mid_writing_keeps_every_flushed_chunk(tmp_path):
    path = tmp_path / "j.journal"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE,
                            text=True, cwd=Path(__file__).parent)
    flushed = 0
    for line in proc.stdout:
        flushed = int(line)
        if flushed >= 500:
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    seqs = [decode_frame(parts)[0] for parts in read_journal(path)]
    assert seqs == list(range(1, len(seqs) + 1))      # in order, nothing damaged
    assert len(seqs) >= flushed                       # every chunk reported flushed is there
