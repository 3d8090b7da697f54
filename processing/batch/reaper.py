"""What a batch leaves behind if it is killed: nothing.

A batch starts processes (a local Dask cluster's scheduler and workers) and makes scratch
folders (its staging folder, the cluster's temporary folder). Its own ``finally`` blocks clean up
after an error, Ctrl-C or SIGTERM, but SIGKILL runs no code in the batch. So the batch starts
this small process first and tells it, one JSON line at a time on its stdin, what to clean up:
``["group", PGID]``, ``["path", PATH]``, and ``["done"]`` once it has cleaned up itself. When its
stdin ends (the batch exited, however it exited) without ``done``, the reaper kills each process
group and removes each folder. It runs in a session of its own, so Ctrl-C at the terminal does
not reach it, and it imports nothing but the standard library.

The batch's side is :class:`Reaper`; the reaper itself is this file run as a script
(``python -I reaper.py``).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path


class Reaper:
    """The batch's handle on its reaper process: :meth:`group` and :meth:`path` register what
    to clean up should the batch be killed, :meth:`done` says it cleaned up itself."""

    def __init__(self) -> None:
        self._proc = subprocess.Popen([sys.executable, "-I", str(Path(__file__))],
                                      stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, start_new_session=True,
                                      text=True)

    def _say(self, *line: object) -> None:
        if self._proc.stdin is not None and not self._proc.stdin.closed:
            try:
                self._proc.stdin.write(json.dumps(list(line)) + "\n")
                self._proc.stdin.flush()
            except OSError:          # a reaper that is gone cannot be told; the batch goes on
                pass

    def group(self, pgid: int) -> None:
        self._say("group", pgid)

    def path(self, path: str | Path) -> None:
        self._say("path", str(path))

    def done(self) -> None:
        """The batch cleaned up: the reaper leaves without touching anything."""
        self._say("done")
        if self._proc.stdin is not None:
            try:
                self._proc.stdin.close()
            except OSError:
                pass
        self._proc.wait()


def main() -> int:
    groups: list[int] = []
    paths: list[str] = []
    for line in sys.stdin:
        try:
            kind, *args = json.loads(line)
        except ValueError:
            continue
        if kind == "done":
            return 0
        if kind == "group" and args and isinstance(args[0], int) and args[0] > 1:
            groups.append(args[0])
        elif kind == "path" and args and isinstance(args[0], str):
            paths.append(args[0])
    for group in groups:
        try:
            os.killpg(group, signal.SIGKILL)
        except OSError:
            pass
    # the folders go once nothing can write into them any more (a dying worker's last files)
    deadline = time.monotonic() + 5.0
    while groups and time.monotonic() < deadline and any(_alive(g) for g in groups):
        time.sleep(0.05)
    for path in paths:
        shutil.rmtree(path, ignore_errors=True)
        shutil.rmtree(path, ignore_errors=True)      # what appeared during the first pass
    return 0


def _alive(group: int) -> bool:
    """Whether a process of ``group`` still runs (a zombie, which cannot write, does not)."""
    for proc in Path("/proc").iterdir() if Path("/proc").is_dir() else ():
        try:
            fields = (proc / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if fields[0] != "Z" and int(fields[2]) == group:
            return True
    return False


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.exit(main())
