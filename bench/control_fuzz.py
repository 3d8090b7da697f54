"""Control-socket fuzz, longer than the suite's: an acquisition daemon tracking the simulator in
this process gets N fuzzed requests (random bytes, random framing, random JSON, deep nesting,
requests around the size limit) and must answer every one, and answer ``status`` after each.

    python bench/control_fuzz.py [--count 5000] [--seed 1]
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from pathlib import Path

import zmq

from mocaplab.acquisition.control import request
from mocaplab.acquisition.daemon import Daemon, DaemonSettings
from mocaplab.acquisition.driver import Tracker, TrackerSettings
from mocaplab.acquisition.transport import LoopTransport
from mocaplab.simulators.device import Device, DeviceSettings
from mocaplab.simulators.library import build_scene
from mocaplab.simulators.session import Session

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from helpers import fuzz_request  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=5000)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    scene = build_scene(None, None, None, None)[0]
    device = Device(scene, settings=DeviceSettings(preloaded=True))
    tracker = Tracker(LoopTransport(Session(device)), TrackerSettings(stream=False))
    with tempfile.TemporaryDirectory() as tmp:
        daemon = Daemon(tracker, DaemonSettings(bus="tcp://127.0.0.1:*",
                                                control="tcp://127.0.0.1:*",
                                                journal_dir=Path(tmp))).start()
        try:
            assert daemon.wait_ready(10)
            rng = random.Random(args.seed)
            refused = 0
            t0 = time.monotonic()
            for i in range(args.count):
                sock = daemon.context.socket(zmq.REQ)
                sock.linger = 0
                sock.connect(daemon.control_endpoint)
                sock.send_multipart(fuzz_request(rng, i))
                if not sock.poll(10_000):
                    raise SystemExit(f"request {i}: no answer")
                answer = json.loads(sock.recv())
                sock.close()
                refused += not answer.get("ok")
                if daemon.trials.current is not None:
                    request(daemon.context, daemon.control_endpoint, {"cmd": "stop_trial"})
                if not request(daemon.context, daemon.control_endpoint, {"cmd": "status"})["ok"]:
                    raise SystemExit(f"request {i}: status failed after it")
            print(f"{args.count} fuzzed requests in {time.monotonic() - t0:.1f} s: every one "
                  f"answered ({refused} refused), status answered after each")
        finally:
            daemon.stop()


if __name__ == "__main__":
    main()
