"""The batch on Dask distributed: the same subjects, the same outputs, on a local cluster or on
the machines of an existing one (docs/cluster.md).

Workers need not see the client's files. The client reads each subject's input files and sends
their bytes with the task; the worker writes them into a private temporary folder, runs the same
:func:`~mocaplab.processing.batch.subject.run_subject` as the process pool, and sends back its outcome
and the bytes of the files it wrote; the client writes those into the batch's staging folder,
and the batch settles them into ``OUT_DIR`` as it does for the pool. Paths in messages name the
client's files, not the worker's copies.

A subject whose worker dies is retried once on another worker, then reported as failed (the
local cluster's scheduler allows one death per task; an existing scheduler decides with its own
``distributed.scheduler.allowed-failures``). A lost scheduler stops the batch
(:class:`SchedulerLost`); the subjects already finished are kept.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

from mocaplab.shared.errors import ConfigError, SchedulerLost
from mocaplab.shared.processes import signals_deferred
from mocaplab.shared.version import __version__

from ..config import LabConfig
from .reaper import Reaper

log = logging.getLogger(__name__)

SCHEDULER_RE = re.compile(r"tcp://(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.-]+):[0-9]{1,5}")
IN_FLIGHT_PER_WORKER = 2      # subjects sent ahead per worker: inputs are read as they are needed
SCHEDULER_CONNECT_TIMEOUT_S = 10       # to reach the scheduler, and to reach it again after a drop
START_TIMEOUT_S = 120        # for a local cluster's scheduler and workers to be up



def check_scheduler(value: str) -> str:
    """``local`` or a scheduler address ``tcp://HOST:PORT``; anything else is refused (``tls://``
    too: it needs certificates that mocaplab does not configure, docs/cluster.md)."""
    if value == "local" or SCHEDULER_RE.fullmatch(value):
        return value
    if value.startswith("tls://"):
        raise ConfigError(f"--scheduler {value!r}: tls:// needs certificates mocaplab does not "
                          f"configure; use tcp:// on a trusted network, or an SSH tunnel")
    raise ConfigError(f"--scheduler {value!r}: 'local' or a scheduler address tcp://HOST:PORT")


def probe_scheduler(address: str, timeout_s: float | None = None) -> None:
    """Ask ``address`` who it is, within ``timeout_s`` in all (Dask's own connect waits for ever
    on a listener that never answers): raises :class:`ConfigError` in one line when nothing
    answers, when it is no Dask scheduler, or when it cannot be reached."""
    import asyncio

    distributed = _distributed()
    timeout_s = SCHEDULER_CONNECT_TIMEOUT_S if timeout_s is None else timeout_s

    async def identity() -> dict:
        comm = await distributed.comm.connect(address, timeout=timeout_s)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    try:
        info = asyncio.run(asyncio.wait_for(identity(), timeout_s))
    except (asyncio.TimeoutError, TimeoutError):
        raise ConfigError(f"--scheduler {address}: no Dask scheduler answered within "
                          f"{timeout_s:g} s (something that is none, or nothing, listens "
                          f"there)") from None
    except Exception as exc:        # noqa: BLE001 - whatever a wrong server makes Dask raise
        if not _unreachable(exc):   # what it sent is no Dask message: never Dask's (or
            # numpy's) words for it ("Unable to allocate 3.07 EiB" for a length it claimed)
            raise ConfigError(f"--scheduler {address}: something answers there, but not in "
                              f"Dask's protocol: no Dask scheduler listens at that "
                              f"address") from None
        raise ConfigError(f"--scheduler {address}: cannot be reached "
                          f"({type(exc).__name__}: {_one_line(exc)[:200]})") from None
    if not isinstance(info, dict) or info.get("type") != "Scheduler":
        kind = info.get("type") if isinstance(info, dict) else type(info).__name__
        raise ConfigError(f"--scheduler {address}: answers, but as {kind!r}, not as a Dask "
                          f"scheduler")


def _unreachable(exc: BaseException) -> bool:
    """Whether ``exc`` (or what caused it) says nothing could be reached, rather than that
    something answered in another protocol."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, (ConnectionRefusedError, socket.gaierror)) or (
                isinstance(seen, OSError) and seen.errno in (errno.ENETUNREACH,
                                                             errno.EHOSTUNREACH)):
            return True
        seen = seen.__cause__ or seen.__context__
    return False


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ConfigError("--scheduler needs Dask distributed, which is not installed: "
                          "pip install 'mocaplab[cluster]'") from None
    return distributed


class LocalCluster:
    """``--scheduler local``: ``dask scheduler`` and ``workers`` ``dask worker`` processes on
    loopback, one thread each, in a session of their own (Ctrl-C at the terminal reaches the
    batch, which cancels its tasks, not the workers), their log lines in ``log``; killed when
    the batch is done. Their log lines go to ``log`` (``OUT_DIR/dask.log``)."""

    def __init__(self, workers: int, log: Path, reaper: Reaper | None = None) -> None:
        self.tmp = Path(tempfile.mkdtemp(prefix="mocaplab-dask-"))
        self.procs: list[subprocess.Popen] = []
        self.reaper = reaper
        if reaper is not None:
            reaper.path(self.tmp)
        # one death per task, and one subject per worker at a time (a worker that dies takes
        # down only the subject it was processing, never one waiting behind it)
        env = {**os.environ, "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1",
               "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0",
               "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        self.scheduler_file = self.tmp / "scheduler.json"
        dask = [sys.executable, "-m", "distributed.cli.dask_{}"]
        try:
            with log.open("a", encoding="utf-8") as out:
                self._start(dask[:2] + [dask[2].format("scheduler"), "--host", "127.0.0.1",
                                        "--port", "0", "--no-dashboard", "--scheduler-file",
                                        str(self.scheduler_file)], out, env)
                for i in range(workers):
                    self._start(dask[:2] + [dask[2].format("worker"), "--scheduler-file",
                                            str(self.scheduler_file), "--nthreads", "1",
                                            "--nworkers", "1", "--host", "127.0.0.1",
                                            "--no-dashboard", "--preload",
                                            "mocaplab.shared.processes", "--local-directory",
                                            str(self.tmp / f"worker{i + 1}")], out, env)
        except OSError as exc:
            self.close()
            raise ConfigError(f"--scheduler local: cannot start Dask ({exc})") from None
        except BaseException:        # Ctrl-C or SIGTERM between two starts: none is left
            self.close()
            raise

    def _start(self, cmd: list[str], out, env) -> None:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=out, env=env,
                                start_new_session=True)
        self.procs.append(proc)
        if self.reaper is not None:       # its session's group: the command and its worker
            self.reaper.group(proc.pid)

    def address(self, timeout_s: float) -> str:
        """The scheduler's address, once it has written it."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                return json.loads(self.scheduler_file.read_text())["address"]
            except (OSError, ValueError, KeyError):
                if self.procs[0].poll() is not None:
                    break
                time.sleep(0.05)
        raise ConfigError("--scheduler local: the Dask scheduler did not start (its lines are "
                          "in OUT_DIR/dask.log)")

    def close(self) -> None:
        for proc in self.procs:
            try:
                os.killpg(proc.pid, signal.SIGKILL)     # the command and its worker process
            except (ProcessLookupError, PermissionError):
                pass
        for proc in self.procs:
            proc.wait()
        shutil.rmtree(self.tmp, ignore_errors=True)


def open_client(scheduler: str, workers: int, log: Path, reaper: Reaper | None = None):
    """A client of ``scheduler`` (``local``: a :class:`LocalCluster` of ``workers`` processes,
    registered with ``reaper``) and the local cluster to close after it, or None. A scheduler
    address is asked who it is first (:func:`probe_scheduler`)."""
    distributed = _distributed()
    # Dask's own log lines go where the batch's go (batch.log), not onto the terminal
    ours = logging.getLogger("mocaplab.processing")
    for name in ["distributed"] + [n for n in logging.root.manager.loggerDict
                                   if n.startswith("distributed.")]:
        theirs = logging.getLogger(name)       # Dask gives some of its loggers handlers of
        if name == "distributed" or theirs.handlers:       # their own (distributed.client)
            theirs.handlers = list(ours.handlers)
            theirs.propagate = name != "distributed"
    cluster = client = None
    try:
        # a signal at any moment of the start (the cluster's processes half started, the
        # scheduler not yet up, the workers not yet joined) closes what was started
        if scheduler == "local":
            # its processes started and held before a signal is taken: one between a fork and
            # its record, or between the cluster's making and its name here, left a process
            # nobody killed (seen once in the suite, Ctrl-C as the cluster started); starting
            # them takes milliseconds, the waiting for them comes after
            with signals_deferred():
                cluster = LocalCluster(workers, log, reaper)
            scheduler = cluster.address(START_TIMEOUT_S)
        else:
            probe_scheduler(scheduler)
        with signals_deferred():       # at most the connect timeout
            client = distributed.Client(scheduler, timeout=SCHEDULER_CONNECT_TIMEOUT_S)
        if cluster is not None:
            client.wait_for_workers(workers, timeout=START_TIMEOUT_S)
        return client, cluster
    except ConfigError:
        if cluster is not None:
            cluster.close()
        raise
    except Exception as exc:     # noqa: BLE001 - OSError, TimeoutError, whatever Dask raises
        if cluster is not None:
            cluster.close()
        raise ConfigError(f"--scheduler {scheduler}: cannot use the scheduler "
                          f"({type(exc).__name__}: {_one_line(exc)[:200]})") from None
    except BaseException:
        if client is not None:      # before its scheduler goes: it would try to reconnect
            close_client(client, None)
        if cluster is not None:
            cluster.close()
        raise


def _relative_inputs(job) -> list[str]:
    """Where each input goes in the worker's folder: a C3D subject keeps its folder (the
    subject's id), everything else its file name."""
    if job.kind == "c3d":
        return [f"{Path(p).parent.name}/{Path(p).name}" for p in job.paths]
    return [Path(p).name for p in job.paths]


def _safe(relative: str) -> bool:
    parts = relative.split("/")
    return 1 <= len(parts) <= 2 and all(p and p not in (".", "..") and "\\" not in p
                                        for p in parts)


def run_remote(job, files: list[tuple[str, bytes]], config: LabConfig, version: str,
               client_version: str, reference=None):
    """On a worker: one subject from its files' bytes. Returns the outcome and the bytes of
    the files written (``{"workbook": ..., "csv_part": ...}``), paths named as on the client."""
    from .subject import SubjectJob, SubjectOutcome, run_subject

    if client_version != __version__:
        return SubjectOutcome(job.label, None, source=job.paths[0],
                              fatal=f"{job.paths[0]}: the worker runs mocaplab {__version__}, the "
                                    f"client {client_version}; install the same version on "
                                    f"every machine"), {}
    try:                            # the worker's scratch space, which Dask cleans after it
        from distributed import get_worker

        scratch = get_worker().local_directory
    except (ImportError, ValueError):
        scratch = None
    with tempfile.TemporaryDirectory(prefix="mocaplab-", dir=scratch) as tmp:
        root = Path(tmp)
        local = []
        for relative, data in files:
            if not _safe(relative):          # names come from the client: checked all the same
                return SubjectOutcome(job.label, None, source=job.paths[0],
                                      fatal=f"{job.paths[0]}: refused input name "
                                            f"{relative!r}"), {}
            target = root / "in" / relative
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
            local.append(str(target))
        mine = SubjectJob(job.label, job.kind, tuple(local), job.reason)
        outcome = run_subject(mine, config, str(root / "stage"), version, reference)
        outputs = {}
        for attr in ("workbook", "csv_part", "kinetics_part", "report_html", "report_pdf"):
            path = getattr(outcome, attr)
            if path:
                outputs[attr] = (Path(path).name, Path(path).read_bytes())
                setattr(outcome, attr, None)
    _rename_paths(outcome, dict(zip(local, job.paths)))
    return outcome, outputs


def _rename_paths(outcome, names: dict[str, str]) -> None:
    """The worker's copies named as the client's files in every message of the outcome."""
    def fix(text):
        if not isinstance(text, str):
            return text
        for mine, theirs in sorted(names.items(), key=lambda kv: -len(kv[0])):
            text = text.replace(mine, theirs)
        return text

    outcome.source = fix(outcome.source)
    outcome.fatal = fix(outcome.fatal)
    outcome.failures = [(t, fix(m)) for t, m in outcome.failures]
    outcome.warnings = [fix(w) for w in outcome.warnings]


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _read_inputs(job) -> list[tuple[str, bytes]]:
    return [(rel, Path(p).read_bytes()) for rel, p in zip(_relative_inputs(job), job.paths)]


def _lost(exc: BaseException) -> bool:
    name = type(exc).__name__
    return name in ("CancelledError", "CommClosedError", "FutureCancelledError") or \
        isinstance(exc, (OSError, TimeoutError))


def cluster_run(tasks, config: LabConfig, version: str, client, scheduler: str,
                reference=None) -> Iterator:
    """Outcomes as subjects finish on the cluster, their files written into each task's
    staging folder. Raises :class:`SchedulerLost` when the scheduler goes away."""
    distributed = _distributed()
    from .subject import SubjectOutcome

    workers = max(1, len(client.scheduler_info().get("workers", {})))
    pending = list(tasks)
    running: dict = {}
    ahead = IN_FLIGHT_PER_WORKER * workers
    done = distributed.as_completed()

    def submit_more() -> list:
        early = []
        while pending and len(running) < ahead:
            job, stage = pending.pop(0)
            try:
                files = _read_inputs(job) if job.kind != "invalid" else []
            except OSError as exc:
                early.append(SubjectOutcome(job.label, None, source=job.paths[0],
                                            fatal=f"{job.paths[0]}: cannot read: "
                                                  f"{exc.strerror or exc}"))
                continue
            with warnings.catch_warnings():
                # a subject's input files travel with its task on purpose (workers need not
                # see the client's disks); Dask's advice to load data on the workers is moot
                warnings.filterwarnings("ignore", "Sending large graph", UserWarning)
                fut = client.submit(run_remote, job, files, config, version, __version__,
                                    reference, pure=False,
                                    key=f"mocaplab-subject-{len(tasks) - len(pending)}")
            running[fut] = (job, stage)
            done.add(fut)
        return early

    try:
        yield from submit_more()
        for fut in done:
            job, stage = running.pop(fut)
            try:
                outcome, outputs = fut.result()
            except distributed.client.FutureCancelledError as exc:
                raise SchedulerLost(f"lost the scheduler {scheduler} ({_one_line(exc)})") from None
            except Exception as exc:
                if type(exc).__name__ == "KilledWorker":
                    outcome, outputs = SubjectOutcome(
                        job.label, None, source=job.paths[0],
                        fatal=f"{job.paths[0]}: the worker process died while processing this "
                              f"subject, and again on another worker (out of memory or a "
                              f"crash)"), {}
                elif _lost(exc):
                    raise SchedulerLost(f"lost the scheduler {scheduler} ({type(exc).__name__}: "
                                        f"{_one_line(exc)})") from None
                else:
                    raise
            out = Path(stage)
            out.mkdir(parents=True, exist_ok=True)
            for attr, (name, data) in outputs.items():
                target = out / Path(name).name
                target.write_bytes(data)
                setattr(outcome, attr, str(target))
            yield outcome
            yield from submit_more()
    finally:
        if running:
            client.cancel(list(running))


def close_client(client, cluster) -> None:
    try:
        client.close(timeout=10)
    except Exception as exc:  # a scheduler that is gone cannot be said goodbye to
        log.info("closing the Dask client: %s", exc)
    if cluster is not None:
        cluster.close()
