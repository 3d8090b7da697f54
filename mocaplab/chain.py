"""The live chain as separate processes: simulator, daemon, recorder and monitor on ephemeral
loopback ports, started in order, each waited for until it says where it listens, and stopped
with SIGTERM (a kill only if one ignores it for ``stop_timeout_s``).

The demo, the end-to-end tests and ``bench/live.py`` all start the chain through :class:`Chain`.
Every child runs with ``--json-events``: besides its sentences for people it prints one JSON
object per line for each announcement (``ready`` with the addresses it bound, the recorder's
``saved``), which a thread reads into :attr:`Child.announcements`, waited on with
:meth:`Child.wait_announcement`. A
child's stderr (the log) goes to ``<folder>/logs/<name>.log``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from mocaplab.shared.addresses import LOOPBACK_ANY
from mocaplab.shared.errors import MocapError
from mocaplab.shared.processes import die_with_parent


def _die_with_parent() -> None:            # pragma: no cover - runs in the child
    """Linux: the child gets SIGTERM when the process that started it dies, even by SIGKILL,
    so a killed demo leaves no tracker simulator or daemon behind."""
    die_with_parent(signal.SIGTERM)


class Child:
    """One ``mocaplab`` subcommand in its own process."""

    def __init__(self, name: str, args: list[str], log_dir: Path) -> None:
        self.name = name
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "ab")
        self.lines: list[str] = []
        self.announcements: list[dict] = []   # its --json-events lines, in order
        self._changed = threading.Condition()
        self.proc = subprocess.Popen(
            # -P: the child imports the same installed mocaplab as this process, never a
            # checkout that happens to be the working directory
            [sys.executable, "-P", "-m", "mocaplab", *args, "--json-events"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=self._log, text=True, env=os.environ.copy(),
            start_new_session=True,         # a Ctrl-C reaches the parent, which stops them in order
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
        self._reader = threading.Thread(target=self._read, name=f"{name}-stdout", daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            text = line.rstrip("\n")
            event = None
            if text.startswith("{"):
                try:
                    event = json.loads(text)
                except ValueError:
                    event = None
            with self._changed:
                self.lines.append(text)
                if isinstance(event, dict) and "event" in event:
                    self.announcements.append(event)
                self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()

    def wait_announcement(self, event: str | tuple[str, ...], timeout_s: float, **match: object) -> dict:
        """The first JSON event named ``event`` (or any of a tuple of names) whose fields equal
        ``match``; raises :class:`MocapError` (with the end of the log) if the process exits or
        time runs out."""
        deadline = time.monotonic() + timeout_s
        names = (event,) if isinstance(event, str) else event
        want = " or ".join(map(repr, names)) + (f" with {match}" if match else "")
        with self._changed:
            while True:
                for e in self.announcements:
                    if e.get("event") in names and all(e.get(k) == v for k, v in match.items()):
                        return e
                left = deadline - time.monotonic()
                if self.proc.poll() is not None and not self._reader.is_alive():
                    raise MocapError(f"{self.name} exited (status {self.proc.returncode}) before "
                                     f"the event {want}{self._log_tail()}")
                if left <= 0:
                    raise MocapError(f"{self.name} did not announce {want} within "
                                     f"{timeout_s:g} s{self._log_tail()}")
                self._changed.wait(min(left, 0.2))

    def _log_tail(self) -> str:
        try:
            tail = self.log_path.read_text(errors="replace").strip().splitlines()[-5:]
        except OSError:
            return ""
        return ("; its log " + str(self.log_path) + " ends:\n  " + "\n  ".join(tail)) if tail \
            else ""

    def stop(self, timeout_s: float) -> int:
        """SIGTERM, then SIGKILL after ``timeout_s``; the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=5)
        self._log.close()
        return self.proc.returncode


class Chain:
    """Start with :meth:`start`; use as a context manager to be sure everything stops.

    ``parts`` chooses which of ``simulate``, ``acquire``, ``record``, ``monitor`` and
    ``dashboard`` run; the extra arguments of each come from ``args`` (a dict from part to a list
    of strings).
    """

    PARTS = ("simulate", "acquire", "record", "monitor")

    def __init__(self, folder: str | Path, *, parts: tuple[str, ...] = PARTS,
                 args: dict[str, list[str]] | None = None, start_timeout_s: float = 90.0,
                 stop_timeout_s: float = 30.0, bus: str = "", control: str = "") -> None:
        self.folder = Path(folder)
        self.parts = parts
        self.args = args or {}
        self.start_timeout_s = start_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.children: dict[str, Child] = {}
        self.tracker_url = self.angles = self.page = self.feed = ""
        self.bus, self.control = bus, control         # a daemon already running, if given
        self.device_t0_ns: int | None = None
        self.recordings = self.folder / "recordings"
        self.journal_dir = self.folder / "journal"
        self.log_dir = self.folder / "logs"

    def _spawn(self, part: str, args: list[str]) -> Child:
        if part in self.children:                 # a restart: the old one is done with
            self.children[part].stop(self.stop_timeout_s)
        child = Child(part, [part, *args, *self.args.get(part, [])], self.log_dir)
        self.children[part] = child
        return child

    def start(self) -> "Chain":
        t = self.start_timeout_s
        try:
            if "simulate" in self.parts:
                sim = self._spawn("simulate", ["--preload", "--listen", "127.0.0.1:0"])
                ready = sim.wait_announcement("ready", t)
                self.tracker_url, self.device_t0_ns = ready["tracker"], int(ready["device_t0_ns"])
            if "acquire" in self.parts:
                acq = self._spawn("acquire", [
                    "--tracker", self.tracker_url, "--bus", LOOPBACK_ANY, "--control",
                    LOOPBACK_ANY, "--journal", str(self.journal_dir), "--subjects",
                    str(self.recordings)])
                ready = acq.wait_announcement("ready", t)
                self.bus, self.control = ready["bus"], ready["control"]
            if "record" in self.parts:
                self.start_recorder()
            if "monitor" in self.parts:
                mon = self._spawn("monitor", ["--bus", self.bus, "--publish", LOOPBACK_ANY,
                                              "--control", self.control, "--no-view"])
                self.angles = mon.wait_announcement("ready", t)["angles"]
            if "dashboard" in self.parts:
                dash = self._spawn("dashboard", ["--bus", self.bus, "--angles", self.angles,
                                                 "--control", self.control,
                                                 "--recordings", str(self.recordings),
                                                 "--listen", "127.0.0.1:0"])
                ready = dash.wait_announcement("ready", t)
                self.page, self.feed = ready["page"], ready["feed"]
        except BaseException:
            self.stop()
            raise
        return self

    def start_recorder(self, *extra: str) -> Child:
        """Start the recorder (again, as after a crash), once it listens."""
        rec = self._spawn("record", ["--out", str(self.recordings), "--bus", self.bus,
                                     "--control", self.control, *extra])
        rec.wait_announcement("ready", self.start_timeout_s)
        return rec

    def stop(self, *, keep: tuple[str, ...] = ()) -> dict[str, int]:
        """Stop the children, consumers first (so none misses the end of the stream), all but
        the parts in ``keep``; their exit statuses by part."""
        statuses = {}
        for part in reversed(list(self.children)):
            if part not in keep:
                statuses[part] = self.children[part].stop(self.stop_timeout_s)
        return statuses

    def __enter__(self) -> "Chain":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
