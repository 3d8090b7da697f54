"""The batch on Dask distributed: a local cluster, and a real scheduler with two worker processes
on loopback, give the process pool's outputs; a worker killed under a subject gives the retry and
then the failure row; a lost scheduler stops the batch with what was finished kept."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from python_calamine import CalamineWorkbook

from mocaplab.processing.cli.batch import batch_command
from mocaplab.processing.formats.books import write_subject_workbook
from mocaplab.processing.synthetic import make_subject

from helpers import wait_for as wait_briefly

distributed = pytest.importorskip("distributed")

pytestmark = pytest.mark.processes
BIN = Path(sys.executable).parent
WAIT_S = 90.0


def wait_for(condition, what: str):
    """:func:`helpers.wait_for` with the cluster's longer wait (a worker starts slowly)."""
    return wait_briefly(condition, what, WAIT_S)


def book(path: Path) -> dict:
    wb = CalamineWorkbook.from_path(str(path))
    return {name: wb.get_sheet_by_name(name).to_python() for name in wb.sheet_names}


def assert_same_outputs(a: Path, b: Path) -> None:
    assert (a / "results.csv").read_bytes() == (b / "results.csv").read_bytes()
    names = sorted(p.name for p in a.glob("*.xlsx"))
    assert names == sorted(p.name for p in b.glob("*.xlsx"))
    for name in names:
        assert book(a / name) == book(b / name), name


def cohort(folder: Path, *, bad: bool = True) -> Path:
    folder.mkdir()
    for i, sid in enumerate(("S01", "S02", "S03")):
        s = make_subject(sid, seed=70 + i, duration_s=2.0, activities=("squat", "gait"))
        write_subject_workbook(folder / f"{sid}.xlsx", s.record)
    if bad:
        (folder / "corrupt.xlsx").write_bytes(b"not a workbook")
        (folder / "BadC3D").mkdir()
        (folder / "BadC3D" / "walk01.c3d").write_bytes(b"nonsense")
    return folder


@pytest.fixture(scope="module")
def pooled(tmp_path_factory):
    src = cohort(tmp_path_factory.mktemp("c") / "in")
    out = src.parent / "pool"
    assert batch_command([str(src), "--out", str(out), "--jobs", "2", "--quiet",
                          "--no-plots"]) == 1
    return src, out




class DaskCluster:
    """``dask scheduler`` and two ``dask worker`` processes on loopback, one thread each, each
    worker with its own scratch folder."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.procs: list[subprocess.Popen] = []
        env = {**os.environ, "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1",
               "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0"}
        log = root / "scheduler.log"
        self.scheduler = self._start([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1",
                                      "--port", "0", "--no-dashboard"], log, env)
        self.address = wait_for(lambda: (m := re.search(r"Scheduler at:\s+(tcp://\S+)",
                                                       log.read_text())) and m.group(1),
                                "the scheduler's address")
        self.workers = []
        for i in (1, 2):
            scratch = root / f"w{i}"
            proc = self._start([str(BIN / "dask"), "worker", self.address, "--nthreads", "1",
                                "--nworkers", "1", "--host", "127.0.0.1", "--no-dashboard",
                                "--local-directory", str(scratch)], root / f"w{i}.log", env)
            self.workers.append((proc, scratch))
        wait_for(lambda: log.read_text().count("Register worker") >= 2, "two workers registered")

    def _start(self, cmd, log: Path, env) -> subprocess.Popen:
        with log.open("w") as err:
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=env,
                                    cwd=self.root, start_new_session=True)
        self.procs.append(proc)
        return proc

    def worker_pid(self, i: int) -> int:
        """The pid of worker ``i``'s working process (the ``dask worker`` command is its nanny)."""
        nanny = self.workers[i][0].pid
        children = [p for task in Path(f"/proc/{nanny}/task").iterdir()
                    for p in (task / "children").read_text().split()]   # any thread's
        for pid in children:
            if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                return int(pid)
        raise AssertionError(f"worker {i} has no working process")

    def stop(self) -> None:
        for proc in self.procs:    # each command with its children (a nanny's worker), at once
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for proc in self.procs:
            proc.wait()


@pytest.fixture
def dask_cluster(tmp_path):
    cluster = DaskCluster(tmp_path)
    try:
        yield cluster
    finally:
        cluster.stop()


def test_a_local_cluster_gives_the_pools_outputs(pooled, tmp_path):
    src, pool = pooled
    out = tmp_path / "local"
    assert batch_command([str(src), "--out", str(out), "--jobs", "2", "--quiet", "--no-plots",
                          "--scheduler", "local"]) == 1
    assert_same_outputs(pool, out)
    failures = book(out / "population.xlsx")["failures"]
    text = "\n".join(" | ".join(map(str, r)) for r in failures)
    assert str(src / "corrupt.xlsx") in text and str(src / "BadC3D" / "walk01.c3d") in text
    assert "mocaplab-" not in text, "a message names the worker's copy, not the client's file"


def test_an_in_process_local_cluster_gives_the_pools_outputs(pooled, tmp_path):
    src, pool = pooled
    out = tmp_path / "inproc"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  protocol="tcp://", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert batch_command([str(src), "--out", str(out), "--quiet", "--no-plots",
                              "--scheduler", cluster.scheduler_address]) == 1
    assert_same_outputs(pool, out)


def test_a_scheduler_and_two_workers_give_the_pools_outputs(pooled, dask_cluster, tmp_path):
    src, pool = pooled
    out = tmp_path / "ext"
    assert batch_command([str(src), "--out", str(out), "--quiet", "--no-plots", "--scheduler",
                          dask_cluster.address]) == 1
    assert_same_outputs(pool, out)


def test_a_worker_killed_under_a_subject_is_retried_then_the_subject_fails(dask_cluster,
                                                                          tmp_path):
    src = cohort(tmp_path / "in", bad=False)
    # a subject long enough to be killed under: two minutes of squats
    heavy = make_subject("Z99", seed=9, duration_s=120.0, activities=("squat",))
    write_subject_workbook(src / "Z99.xlsx", heavy.record)
    out = tmp_path / "out"
    batch = subprocess.Popen([str(BIN / "mocaplab"), "batch", str(src), "--out", str(out),
                              "--quiet", "--no-plots", "--scheduler", dask_cluster.address],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        killed: list[Path] = []
        for attempt in (1, 2):
            def started():
                for i, (_, scratch) in enumerate(dask_cluster.workers):
                    try:        # other subjects' folders come and go under the glob
                        copies = list(scratch.glob("*/*/mocaplab-*/in/Z99.xlsx"))
                    except FileNotFoundError:
                        continue
                    for copy in copies:
                        if copy not in killed:
                            return i, copy
                return None
            i, copy = wait_for(started, f"attempt {attempt} at Z99 on a worker")
            os.kill(dask_cluster.worker_pid(i), signal.SIGKILL)
            killed.append(copy)
        stdout, stderr = batch.communicate(timeout=WAIT_S)
    finally:
        if batch.poll() is None:
            batch.kill()
            batch.communicate()
    assert batch.returncode == 1, stderr
    failures = book(out / "population.xlsx")["failures"]
    rows = [r for r in failures[1:] if r[0] == "Z99"]
    assert len(rows) == 1 and "died while processing this subject, and again on another" \
        in rows[0][2] and str(src / "Z99.xlsx") in rows[0][2], failures
    for sid in ("S01", "S02", "S03"):
        assert (out / f"{sid}_kinematics.xlsx").is_file(), failures
    assert not (out / "Z99_kinematics.xlsx").exists()


def eight_subjects_batch(tmp_path: Path, prefix: str, seed: int, out: Path, *scheduler: str,
                         long_s: float = 0.0) -> subprocess.Popen:
    """``mocaplab batch`` of eight subjects (6 s of squats and gait each) started as a process,
    long enough to be interrupted while it runs; with ``long_s``, a ninth subject of that many
    seconds, which keeps the batch running well after the others have finished."""
    src = tmp_path / "in"
    src.mkdir()
    for i in range(8):
        s = make_subject(f"{prefix}{i:02d}", seed=seed + i, duration_s=6.0,
                         activities=("squat", "gait"))
        write_subject_workbook(src / f"{prefix}{i:02d}.xlsx", s.record)
    if long_s:
        s = make_subject(f"{prefix}99", seed=seed + 99, duration_s=long_s, activities=("gait",))
        write_subject_workbook(src / f"{prefix}99.xlsx", s.record)
    return subprocess.Popen([str(BIN / "mocaplab"), "batch", str(src), "--out", str(out),
                             "--quiet", "--no-plots", *scheduler],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_lost_scheduler_stops_the_batch_and_keeps_what_is_finished(dask_cluster, tmp_path):
    out = tmp_path / "out"
    batch = eight_subjects_batch(tmp_path, "L", 90, out, "--scheduler", dask_cluster.address)
    try:
        wait_for(lambda: list(out.glob(".staging/*/*_kinematics.xlsx")), "a subject finished")
        dask_cluster.scheduler.kill()
        _, stderr = batch.communicate(timeout=WAIT_S)
    finally:
        if batch.poll() is None:
            batch.kill()
            batch.communicate()
    assert batch.returncode == 2
    lines = [line for line in stderr.splitlines() if line.startswith("mocaplab batch:")]
    assert len(lines) == 1 and "lost the scheduler" in lines[0], stderr
    kept = sorted(out.glob("*_kinematics.xlsx"))
    assert kept and f"kinematics of {len(kept)} kept" in lines[0]
    assert not (out / "population.xlsx").exists()
    for path in kept:              # whole workbooks, each readable
        assert "summary" in CalamineWorkbook.from_path(str(path)).sheet_names


def test_scheduler_refusals(tmp_path, capsys, monkeypatch):
    src = tmp_path / "in"
    src.mkdir()
    assert batch_command([str(src), "--out", str(tmp_path / "o"), "--scheduler", "x://y"]) == 2
    assert "--scheduler 'x://y'" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "distributed", None)      # as if it were not installed
    s = make_subject("S01", seed=1, duration_s=1.0, activities=("squat",))
    write_subject_workbook(src / "S01.xlsx", s.record)
    assert batch_command([str(src), "--out", str(tmp_path / "o"), "--scheduler", "local",
                          "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "pip install 'mocaplab[cluster]'" in err and err.count("\n") == 1


