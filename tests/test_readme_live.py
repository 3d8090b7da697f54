"""The README's live-chain lines, run as a newcomer types them: each in a shell of its own from a
folder with the virtual environment at ``.venv``, on the default loopback ports; the simulator
replays a cohort, each trial its own type; a trial recorded with ``mocaplab trial`` ends in the
recorder's workbook."""

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.processes


def readme_blocks() -> list[list[str]]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    start = text.index("Try the live side without hardware.")
    blocks = re.findall(r"```sh\n(.*?)```", text[start:], re.S)[:4]
    return [[line.split("  #")[0].strip() for line in b.splitlines() if line.strip()]
            for b in blocks]


def wait_for(proc_log: Path, what: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if what in proc_log.read_text(errors="replace"):
            return
        time.sleep(0.1)
    raise AssertionError(f"{what!r} not in {proc_log} within {timeout_s:g} s:\n"
                         f"{proc_log.read_text(errors='replace')[-2000:]}")


def test_the_readmes_live_chain_records_a_trial(tmp_path):
    cohort, chain, landmarks, trials = readme_blocks()
    assert [c.split()[1] for c in chain] == ["simulate", "acquire", "record", "monitor"]
    assert all(c.startswith(".venv/bin/mocaplab ") for c in cohort + chain + trials)
    (tmp_path / ".venv").symlink_to(Path(sys.prefix))      # the venv these tests run in
    (make,) = cohort
    made = subprocess.run(["bash", "-c", make], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120)
    assert made.returncode == 0, made.stderr
    procs = []
    try:
        for command, ready in zip(chain, ("simulating", "bus tcp://", "recording from", None)):
            name = command.split()[1]
            log = tmp_path / f"{name}.log"
            procs.append(subprocess.Popen(
                ["bash", "-c", f"exec {command}"],
                cwd=tmp_path, stdout=log.open("w"), stderr=subprocess.STDOUT,
                start_new_session=True))
            if ready:
                wait_for(log, ready, 60)
        # the daemon is tracking once it has said so; then the operator's lines, as written
        wait_for(tmp_path / "acquire.log", "tools:", 60)
        (marks,) = landmarks                     # the landmarks first, as the README says
        digitised = subprocess.run(["bash", "-c", marks], cwd=tmp_path, capture_output=True,
                                   text=True, timeout=300)
        assert digitised.returncode == 0, digitised.stderr
        wait_for(tmp_path / "record.log", "VLMAnkle", 60)
        first, stop, second = (subprocess.run(["bash", "-c", line], cwd=tmp_path,
                                              capture_output=True, text=True, timeout=60)
                               for line in trials[:3])
        assert first.returncode == 0 and first.stdout.strip() == "recording S01 static", first
        assert stop.returncode == 0 and stop.stdout.startswith("stopped S01 static: frames ")
        assert second.returncode == 0 and second.stdout.strip() == "recording S01 squat01"
        assert first.stderr == "" and second.stderr == ""     # the cohort has both types
        # each trial replays its own type: the simulator is on the cohort's squat
        from mocaplab.acquisition.tracker.driver import Tracker

        assert Tracker.one_command("tcp://127.0.0.1:8765", "GET", "Sim.Trial") == \
            "Sim.Trial=S001/squat01"
        assert subprocess.run(["bash", "-c", trials[1]], cwd=tmp_path, timeout=60).returncode == 0
        status = subprocess.run(["bash", "-c", trials[4]], cwd=tmp_path, capture_output=True,
                                text=True, timeout=60)
        assert status.returncode == 0 and "S01: 2 of 10 trials of the protocol done" in status.stdout
        wait_for(tmp_path / "record.log", "saved squat01 of S01", 60)
        from mocaplab.processing.formats.workbook import read_subject_workbook

        book = read_subject_workbook(tmp_path / "recordings" / "S01.xlsx")
        assert [t.name for t in book.trials] == ["static", "squat01"]
        assert all(len(t.frame) > 0 for t in book.trials)
        assert len(book.landmarks) == 12 and first.stderr == ""     # nothing missing
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
