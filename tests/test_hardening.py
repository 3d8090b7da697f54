"""Hardening, round two (issue 28): each test reproduces one of the defects the second round of
hostile probing found, and failed before its fix."""

from __future__ import annotations

import http.server
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from python_calamine import CalamineWorkbook

from mocaplab.acquisition.bus import journal as journal_module
from mocaplab.acquisition.bus.journal import JournalTail, JournalWriter, read_messages
from mocaplab.acquisition.bus.messages import TOPIC_EVENT, encode_frame
from mocaplab.acquisition.services.daemon.trials import TrialBook
from mocaplab.acquisition.services.recorder.saving import Saver, SaveTrial
from mocaplab.processing.cli.batch import batch_command
from mocaplab.processing.cli.export import export_command
from mocaplab.processing.cli.sample import sample_command
from mocaplab.processing.formats.books import add_trial, write_subject_workbook
from mocaplab.processing.formats.results import cycles_sheet
from mocaplab.processing.formats.xlsxpatch import numeric_sheet_xml, text_sheet, write_workbook
from mocaplab.processing.synthetic import make_subject
from mocaplab.shared.errors import RequestError, one_line
from mocaplab.shared.names import MAX_TRIAL_TYPE, case_clash, is_trial_name

from helpers import encode_json, sample_frame

BIN = Path(sys.executable).parent


# -- names that become paths and sheets ------------------------------------------------------------

def _journal(path: Path, trials: list[object], frames_each: int = 5) -> Path:
    """A daemon's journal of ``trials`` (names as a forger writes them): start, frames, stop."""
    rng = np.random.default_rng(1)
    w = JournalWriter(path)
    seq = frame_seq = 0
    for name in trials:
        seq += 1
        w.append(encode_json(TOPIC_EVENT, seq, {"event": "trial_start", "subject": "S01",
                                                "trial": name, "frame_seq": frame_seq,
                                                "t_wall_ns": 1_700_000_000_000_000_000}))
        for _ in range(frames_each):
            frame_seq += 1
            w.append(encode_frame(sample_frame(rng, frame_seq), frame_seq))
        seq += 1
        w.append(encode_json(TOPIC_EVENT, seq, {"event": "trial_stop", "subject": "S01",
                                                "trial": name, "frame_seq": frame_seq,
                                                "t_wall_ns": 1_700_000_000_000_000_001}))
    w.close()
    return path


def _record_from_journal(journal: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "mocaplab"), "record", "--out", str(out), "--from-journal",
                           str(journal), "--no-kinematics", *extra],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.processes
def test_a_journals_trial_names_never_become_paths_or_sheets(tmp_path):
    """``record --from-journal`` checked a journal's subject id but not its trial name: with
    --c3d, ``../../../escaped`` wrote escaped.c3d outside --out; ``a/b``, a 200-character name
    and None became sheet names."""
    out = tmp_path / "deep" / "er" / "out"
    hostile = ["../../../escaped", "a/b", "x" * 200, None, "Summary", "GAIT01"]
    journal = _journal(tmp_path / "daemon.journal", ["gait01", *hostile, "squat01"])
    done = _record_from_journal(journal, out, "--c3d")
    assert "Traceback" not in done.stderr
    assert not list(tmp_path.rglob("escaped*")), "a file was written outside --out"
    sheets = CalamineWorkbook.from_path(str(out / "S01.xlsx")).sheet_names
    assert [s for s in sheets if s not in ("subject", "meta")] == ["gait01", "squat01"]
    assert sorted(p.name for p in (out / "S01").iterdir()) == ["gait01.c3d", "squat01.c3d"]
    assert [p.name[:7] for p in (out / "recovered").glob("*.c3d")] == ["S01-GAI"]
    for name in hostile[:3] + hostile[4:5]:
        assert f"trial {name!r} is not a trial name" in done.stderr, name
    # a name that is not text is no trial_start event at all (the schema says which field)
    assert "a trial_start event that is not one" in done.stderr and "$.trial" in done.stderr
    # GAIT01 is a trial name, but not beside gait01 in one workbook
    assert "'GAIT01', which" in done.stderr or "equals but for case" in done.stderr


def test_a_kinematics_sheet_named_like_a_path_is_refused_by_export(tmp_path):
    """``export`` did not check the sheet names of the workbook it read: a kinematics sheet
    named ``x/../../escaped`` wrote escaped.mot above --out."""
    book = tmp_path / "in" / "S01_kinematics.xlsx"
    book.parent.mkdir()
    data = np.column_stack([np.arange(5) / 100.0, np.zeros(5)])
    write_workbook(book, [text_sheet("settings", ["key", "value"], [["lab", "x"]]),
                          ("x/../../escaped", numeric_sheet_xml(
                              "x/../../escaped", ["time_s", "RKnee_flexion"], data))])
    out = tmp_path / "a" / "b"
    assert export_command([str(book), "--to", "mot", "--out", str(out)]) == 2
    assert not list(tmp_path.rglob("escaped*"))


@pytest.mark.parametrize("cell", ["12.5", "inf", True])
def test_export_refuses_a_text_cell_in_a_kinematics_column_naming_it(tmp_path, capsys, cell):
    """A residue of the last hardening round: a text "12.5" in a number column was exported as the
    number, without a word."""
    book = tmp_path / "S01_kinematics.xlsx"
    rows = [[k / 100.0, float(k)] for k in range(5)]
    rows[3][1] = cell
    write_workbook(book, [text_sheet("settings", ["key", "value"], [["lab", "x"]]),
                          text_sheet("walk01", ["time_s", "RKnee_flexion"], rows)])
    assert export_command([str(book), "--to", "mot", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"mocaplab export: {book}, sheet 'walk01', cell B5: {cell!r} is not a number "
                   f"(a text cell in a column of numbers)")
    assert not (tmp_path / "out" / "S01_walk01.mot").exists()


def test_trial_names_that_clash_in_a_spreadsheet_are_refused():
    """The daemon refused gait01 twice but accepted GAIT01, Meta and SUBJECT; summary,
    settings and quality failed their whole subject; two long trial types made a 32-character
    population sheet name."""
    for name in ("Meta", "SUBJECT", "summary", "Settings", "QUALITY", "warnings", "events",
                 "Cycle_Curves", "landmarks", "a" * (MAX_TRIAL_TYPE + 1) + "01"):
        assert not is_trial_name(name), name
    longest = "a" * MAX_TRIAL_TYPE
    assert is_trial_name(longest + "01") and len(cycles_sheet(longest)) <= 31
    book = TrialBook()
    book.start("S01", "gait01", wall_ns=0)
    book.stop()
    for clash in ("GAIT01", "Gait02"):
        with pytest.raises(RequestError, match="differs only in case"):
            book.start("S01", clash, wall_ns=0)
    book.start("S02", "GAIT01", wall_ns=0)   # another subject
    assert case_clash("squat01", ["gait01"]) is None


def test_a_workbook_refuses_a_trial_that_differs_from_one_of_its_own_only_in_case(tmp_path):
    s = make_subject("S01", seed=2, duration_s=1.0, activities=("gait",))
    path = tmp_path / "S01.xlsx"
    write_subject_workbook(path, s.record)
    trial = s.record.trials[0]
    import dataclasses

    from mocaplab.shared.errors import WorkbookError

    with pytest.raises(WorkbookError, match="equals but for case"):
        add_trial(path, dataclasses.replace(trial, name=trial.name.upper()), subject={"id": "S01"},
                  meta={}, max_mb=100)


def test_trial_types_that_differ_in_case_share_one_population_sheet(tmp_path):
    """``curves_GAIT`` beside ``curves_gait`` became ``curves_gait1`` (a squat named as a type
    the default lab does not analyse as gait)."""
    import dataclasses

    src = tmp_path / "in"
    src.mkdir()
    for sid, name in (("S01", "hop01"), ("S02", "HOP01")):
        s = make_subject(sid, seed=len(name) + int(sid[-1]), duration_s=1.5,
                         activities=("squat",))
        s.record.trials[:] = [dataclasses.replace(t, name=name) if t.name != "static" else t
                              for t in s.record.trials]
        write_subject_workbook(src / f"{sid}.xlsx", s.record)
    assert batch_command([str(src), "--out", str(tmp_path / "out"), "--quiet", "--no-plots",
                          "--jobs", "1"]) == 0
    sheets = CalamineWorkbook.from_path(str(tmp_path / "out" / "population.xlsx")).sheet_names
    assert [s for s in sheets if s.startswith("curves_")] == ["curves_hop"], sheets


# -- one bad character ---------------------------------------------------------------------------

def test_a_control_character_in_one_subjects_text_costs_nobody_the_statistics(tmp_path):
    """A control character in a subject sheet's value (stored as _x0001_) let the batch compute
    every subject and then die writing population.xlsx: no statistics for anyone."""
    src = tmp_path / "in"
    src.mkdir()
    for i, note in enumerate(("plain", "bad\x01text\x1b[31m")):
        s = make_subject(f"S0{i}", seed=i, duration_s=1.0, activities=("squat",))
        s.record.info["note"] = note
        write_subject_workbook(src / f"S0{i}.xlsx", s.record)
    out = tmp_path / "out"
    assert batch_command([str(src), "--out", str(out), "--quiet", "--no-plots", "--jobs",
                          "1"]) == 0
    rows = CalamineWorkbook.from_path(str(out / "population.xlsx")).get_sheet_by_name(
        "subjects").to_python()
    notes = [r[rows[0].index("note")] for r in rows[1:]]
    assert sorted(notes) == ["bad\x01text\x1b[31m", "plain"]      # kept, and read back
    assert (out / "results.csv").stat().st_size > 0


@pytest.mark.processes
def test_a_control_character_in_a_c3d_processing_name_costs_nobody_the_statistics(tmp_path):
    """The same through a C3D's PROCESSING parameter name (it becomes a subject info key)."""
    import ezc3d

    from mocaplab.processing.formats.c3d import write_c3d

    src = tmp_path / "in"
    for sid in ("S01", "S02"):
        s = make_subject(sid, seed=int(sid[-1]), duration_s=1.0, activities=("squat",))
        for trial in s.record.trials:
            path = src / sid / f"{trial.name}.c3d"
            path.parent.mkdir(parents=True, exist_ok=True)
            write_c3d(path, trial, rate_hz=100.0, info={"id": sid})
            if sid == "S02":
                c = ezc3d.c3d(str(path))
                c.add_parameter("PROCESSING", "Bo\x01dy", [70.0])
                c.write(str(path))
    out = tmp_path / "out"
    assert batch_command([str(src), "--out", str(out), "--quiet", "--no-plots", "--jobs",
                          "1"]) == 0
    rows = CalamineWorkbook.from_path(str(out / "population.xlsx")).get_sheet_by_name(
        "subjects").to_python()
    assert "Bo\x01dy" in rows[0] and len(rows) == 3
    assert (out / "results.csv").stat().st_size > 0


def test_a_name_with_a_line_break_stays_on_one_line(tmp_path, capsys):
    """A folder ``S01\\nX`` made a two-line message."""
    assert one_line("S01\nX\tY\x1b") == "S01\\nX\\tY\\x1b"
    assert batch_command([str(tmp_path / "S01\nX"), "--out", str(tmp_path / "o"),
                          "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "S01\\nX" in err


# -- overwrites ------------------------------------------------------------------------------------

def test_sample_refuses_a_folder_that_holds_subjects(tmp_path, capsys):
    """``mocaplab sample DIR`` replaced an existing DIR/S001.xlsx, a real recording if DIR is a
    recordings folder."""
    rec = tmp_path / "recordings"
    rec.mkdir()
    (rec / "S001.xlsx").write_bytes(b"a real recording")
    assert sample_command([str(rec), "--subjects", "1", "--duration", "1"]) != 0
    assert (rec / "S001.xlsx").read_bytes() == b"a real recording"
    assert "already holds subject files (S001.xlsx)" in capsys.readouterr().err


def test_export_neither_replaces_nor_reads_what_it_should_not(tmp_path, capsys):
    """``export`` with an unusable --out printed a traceback; a /dev/zero link named .xlsx was
    read until the kernel killed it, a FIFO hung; an earlier file was silently replaced."""
    s = make_subject("S01", seed=3, duration_s=1.0, activities=("squat",))
    book = tmp_path / "S01.xlsx"
    write_subject_workbook(book, s.record)
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    assert export_command([str(book), "--to", "trc", "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert "cannot write the export into" in err and err.count("\n") == 1
    zero = tmp_path / "zero.xlsx"
    zero.symlink_to("/dev/zero")
    fifo = tmp_path / "fifo.xlsx"
    os.mkfifo(fifo)
    for bad in (zero, fifo):
        assert export_command([str(bad), "--to", "trc", "--out", str(tmp_path / "o")]) == 2
        assert "not a regular file" in capsys.readouterr().err
    out = tmp_path / "out"
    assert export_command([str(book), "--to", "trc", "--out", str(out)]) == 0
    first = sorted(out.iterdir())
    kept = first[0].read_bytes()
    first[0].write_bytes(b"edited by hand")
    assert export_command([str(book), "--to", "trc", "--out", str(out)]) == 1
    assert first[0].read_bytes() == b"edited by hand"
    assert "exists; not replaced" in capsys.readouterr().err
    assert export_command([str(book), "--to", "trc", "--out", str(out), "--replace"]) == 0
    assert first[0].read_bytes() == kept


# -- journals --------------------------------------------------------------------------------------

def test_a_malformed_journal_record_is_a_reported_range(tmp_path):
    """A record without ``seq`` or with ``t_wall_ns = 1e30`` was a traceback (and would have
    killed the live save thread)."""
    rng = np.random.default_rng(0)
    path = tmp_path / "j.journal"
    w = JournalWriter(path)
    w.append(encode_frame(sample_frame(rng, 1), 1))
    parts = encode_frame(sample_frame(rng, 2), 2)
    w.append([parts[0], parts[1].replace(b'"seq":2,', b"")] + parts[2:])
    w.append([parts[0], parts[1].replace(b'"t_wall_ns":1700000000000000000',
                                         b'"t_wall_ns":1e30')] + parts[2:])
    w.append(encode_frame(sample_frame(rng, 3), 3))
    w.close()
    tail = JournalTail()
    got = [h["seq"] for _, h in read_messages(path, tail)]
    assert got == [1, 3]
    reasons = [why for _, _, why in tail.skipped]
    assert len(reasons) == 2 and "seq None" in reasons[0] and "t_wall_ns 1e+30" in reasons[1]


def test_resynchronising_over_forged_headers_is_linear(tmp_path, monkeypatch):
    """3 MB of fake record headers took 74 s to scan, growing quadratically: each fake header
    claiming the rest of the file cost a CRC of all of it. Counted in bytes hashed, not timed."""
    rng = np.random.default_rng(0)
    real = encode_frame(sample_frame(rng, 1), 1)
    path = tmp_path / "j.journal"
    w = JournalWriter(path)
    w.append(real)
    w.close()
    # a forged header every 40 bytes, each claiming a payload to the end of the file, then one
    # real record: the reader must find that one
    body = bytearray()
    n = 20_000
    for k in range(n):
        size = (n - k) * 40 + 100
        rec = zlib.crc32(b"").to_bytes(4, "little")
        head = size.to_bytes(4, "little") + rec + bytes([2]) + (6).to_bytes(4, "little") + \
            b"frame."
        body += head + b"\0" * (40 - len(head))
    whole = journal_module.pack_message(encode_frame(sample_frame(rng, 2), 2))
    tail_rec = len(whole).to_bytes(4, "little") + zlib.crc32(whole).to_bytes(4, "little") + whole
    with path.open("ab") as fh:
        fh.write(bytes(body) + tail_rec)
    hashed = [0]
    real_crc = zlib.crc32

    def counting_crc(data, *args):
        hashed[0] += len(data)
        return real_crc(data, *args)

    monkeypatch.setattr(journal_module.zlib, "crc32", counting_crc)
    tail = JournalTail()
    got = [h["seq"] for _, h in read_messages(path, tail)]
    assert got == [1, 2] and len(tail.skipped) == 1
    assert hashed[0] <= 2 * path.stat().st_size, hashed[0]


def test_the_save_thread_survives_any_error_in_one_trial(caplog):
    done = []

    def do(job):
        if job.last_seq == 1:
            raise OverflowError("timestamp out of range for platform time_t")
        done.append(job.last_seq)

    saver = Saver(do)
    saver.start()
    trial = type("T", (), {"name": "gait01", "subject": "S01"})()
    for seq in (1, 2):
        saver.submit(SaveTrial(trial, seq))
    saver.stop()
    assert done == [2]
    assert "saving gait01 of S01 failed (OverflowError" in caplog.text


# -- Dask and signals --------------------------------------------------------------------------------

@pytest.mark.processes
def test_a_scheduler_that_never_answers_or_is_no_scheduler_is_one_line(tmp_path, monkeypatch,
                                                                       capsys):
    """``--scheduler tcp://`` at a listener that never answers waited for ever; at the wrong kind
    of server it printed a 60-line traceback and exited 1; ``tls://`` passed the check and then
    failed with a traceback."""
    pytest.importorskip("distributed")
    from mocaplab.processing.batch import cluster

    monkeypatch.setattr(cluster, "SCHEDULER_CONNECT_TIMEOUT_S", 2)
    src = tmp_path / "in"
    src.mkdir()
    write_subject_workbook(src / "S01.xlsx", make_subject("S01", seed=1, duration_s=1.0,
                                                          activities=("squat",)).record)
    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen(4)
    class Quiet(http.server.BaseHTTPRequestHandler):
        def log_message(self, *args) -> None:
            pass

    web = http.server.HTTPServer(("127.0.0.1", 0), Quiet)
    threading.Thread(target=web.serve_forever, daemon=True).start()
    # a server that answers at once with a frame count of 2**61, as Dask's framing reads it:
    # the refusal quoted numpy's "Unable to allocate 3.07 EiB"
    claims = socket.socket()
    claims.bind(("127.0.0.1", 0))
    claims.listen(4)

    def answer() -> None:
        while True:
            try:
                conn, _ = claims.accept()
            except OSError:
                return
            conn.sendall(struct.pack("<Q", 2 ** 61) + bytes(64))

    answering = threading.Thread(target=answer, daemon=True)
    answering.start()
    claimed = f"tcp://127.0.0.1:{claims.getsockname()[1]}"
    said = {}
    try:
        for address in (f"tcp://127.0.0.1:{silent.getsockname()[1]}",
                        f"tcp://127.0.0.1:{web.server_address[1]}", "tls://127.0.0.1:8786",
                        claimed):
            t0 = time.monotonic()
            assert batch_command([str(src), "--out", str(tmp_path / "o"), "--quiet",
                                  "--scheduler", address]) == 2
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and "Traceback" not in err, err
            assert time.monotonic() - t0 < 30
            said[address] = err.strip()
    finally:
        web.shutdown()
        silent.close()
        claims.shutdown(socket.SHUT_RDWR)              # wakes its accept()
        claims.close()
        answering.join(10)
    assert said[claimed] == (
        f"mocaplab batch: configuration error: --scheduler {claimed}: something answers there, "
        f"but not in Dask's protocol: no Dask scheduler listens at that address")


def _cluster_processes() -> list[str]:
    found = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and b"mocaplab-dask-" in (proc / "cmdline").read_bytes():
                found.append(proc.name)
        except OSError:
            continue
    return found


def _children_of(pid: int) -> list[int]:
    out = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit():
                fields = (proc / "stat").read_text().rsplit(")", 1)[1].split()
                if int(fields[1]) == pid:
                    out.append(int(proc.name))
        except (OSError, ValueError, IndexError):
            continue
    return out


@pytest.fixture(scope="module")
def busy_cohort(tmp_path_factory) -> Path:
    """A short subject that finishes first, then three long ones that keep a batch busy."""
    src = tmp_path_factory.mktemp("busy")
    for i in range(4):
        s = make_subject(f"S{i:02d}", seed=i, duration_s=3.0 if i == 0 else 40.0,
                         activities=("gait",))
        write_subject_workbook(src / f"S{i:02d}.xlsx", s.record)
    return src


def _busy_batch(tmp_path: Path, cohort: Path, *options: str) -> tuple[subprocess.Popen, Path]:
    import shutil

    src = tmp_path / "in"
    shutil.copytree(cohort, src)
    out = tmp_path / "out"
    batch = subprocess.Popen([str(BIN / "mocaplab"), "batch", str(src), "--out", str(out),
                              "--quiet", "--no-plots", "--jobs", "2", *options],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=_as_from_a_terminal)
    return batch, out


def _as_from_a_terminal() -> None:
    """The signal dispositions a batch started at a terminal has, whatever this test process
    inherited or set (a child inherits an ignored or blocked SIGINT, and Python then never
    installs its Ctrl-C handler: the batch would run to its end)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT, signal.SIGTERM])


def _wait(condition, what: str, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"waited {timeout_s:g} s for {what}"
        time.sleep(0.05)


@pytest.mark.processes
@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL, signal.SIGINT],
                         ids=["SIGTERM", "SIGKILL", "Ctrl-C"])
def test_a_killed_pool_batch_leaves_no_process_or_scratch_folder(tmp_path, busy_cohort, how):
    """SIGTERM to a pool batch left its workers; Ctrl-C took 24 s."""
    batch, out = _busy_batch(tmp_path, busy_cohort)
    try:
        _wait(lambda: list(out.glob(".staging/*/*_kinematics.xlsx")), "a subject finished")
        workers = _children_of(batch.pid)
        assert workers
        t0 = time.monotonic()
        batch.send_signal(how)
        _, err = batch.communicate(timeout=60)
        took = time.monotonic() - t0
    finally:
        if batch.poll() is None:
            batch.kill()
            batch.communicate()
    assert batch.returncode == {signal.SIGTERM: 143, signal.SIGKILL: -9, signal.SIGINT: 130}[how]
    if how != signal.SIGKILL:
        assert err.strip() == {signal.SIGTERM: "mocaplab batch: terminated",
                               signal.SIGINT: "mocaplab batch: interrupted"}[how]
        assert took < 5.0, took
    _wait(lambda: not any(Path(f"/proc/{w}").exists() for w in workers), "the workers to go", 10)
    _wait(lambda: not (out / ".staging").exists(), "the staging folder to go", 10)


def _scheduler_child(pid: int) -> str | None:
    """The scratch folder of the local cluster whose scheduler ``pid`` started, once it runs."""
    for child in _children_of(pid):
        try:
            cmd = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"distributed.cli.dask_scheduler" in cmd:
            return str(Path(cmd[cmd.index(b"--scheduler-file") + 1].decode()).parent)
    return None


def _of(scratch: str) -> list[str]:
    return [p for p in _cluster_processes() if scratch.encode() in
            Path(f"/proc/{p}/cmdline").read_bytes()] if Path("/proc").is_dir() else []


@pytest.mark.processes
@pytest.mark.parametrize("moment, how", [
    ("scheduler started", signal.SIGINT),
    ("scheduler up", signal.SIGTERM),
    ("subject running", signal.SIGTERM),      # (Ctrl-C takes SIGTERM's path: Terminated)
    ("subject running", signal.SIGKILL),
], ids=["Ctrl-C-as-the-scheduler-starts", "SIGTERM-as-workers-join", "SIGTERM-running",
        "SIGKILL-running"])
def test_a_signal_at_any_moment_of_a_local_cluster_ends_it_in_one_line(tmp_path, busy_cohort,
                                                                       moment, how):
    """SIGTERM to ``batch --scheduler local`` left the scheduler and both workers running, with
    their scratch folders (SIGKILL: the reaper's clean-up). Issue 39, item 15: a signal while
    the cluster started left them too, and after start-up SIGINT and SIGTERM printed Dask's
    32-line CancelledError traceback. Each moment is waited for, never slept to."""
    pytest.importorskip("distributed")
    batch, out = _busy_batch(tmp_path, busy_cohort, "--scheduler", "local")
    scratch = None
    try:
        _wait(lambda: _scheduler_child(batch.pid), "the cluster's scheduler to start")
        scratch = _scheduler_child(batch.pid)
        if moment == "scheduler up":
            _wait(lambda: (Path(scratch) / "scheduler.json").exists(), "the scheduler's address")
        elif moment == "subject running":           # a worker has a subject's files
            _wait(lambda: list(Path(scratch).glob("worker*/**/mocaplab-*/in")), "a subject "
                  "on a worker")
        batch.send_signal(how)
        _, err = batch.communicate(timeout=60)
    finally:
        if batch.poll() is None:
            batch.kill()
            batch.communicate()
    assert batch.returncode == {signal.SIGTERM: 143, signal.SIGKILL: -9, signal.SIGINT: 130}[how]
    if how != signal.SIGKILL:
        assert err.strip() == {signal.SIGTERM: "mocaplab batch: terminated",
                               signal.SIGINT: "mocaplab batch: interrupted"}[how]
    _wait(lambda: not _of(scratch), "the cluster's processes to go", 20)
    # the reaper (SIGKILL) removes its folders one after the other: the cluster's may go last
    _wait(lambda: not Path(scratch).exists(), "the cluster's scratch folder to go", 10)
    _wait(lambda: not (out / ".staging").exists(), "the staging folder to go", 10)


# -- small -------------------------------------------------------------------------------------------

@pytest.mark.processes
@pytest.mark.parametrize("command", ["acquire", "monitor"])
@pytest.mark.parametrize("name", ["", " ", "a\nb"])
def test_an_empty_or_blank_lsl_name_is_refused(command, name):
    """``--lsl ''`` reported ready with the LSL sink dropped; ``--lsl ' '`` advertised an unnamed
    stream."""
    done = subprocess.run([str(BIN / "mocaplab"), command, "--lsl", name], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2 and "is not a stream name" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.processes
def test_simulate_refuses_a_rate_no_tracker_has(tmp_path):
    done = subprocess.run([sys.executable, "-m", "mocaplab", "simulate", "--rate", "1e30"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "outside the frame rates" in done.stderr
