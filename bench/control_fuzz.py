"""Control-socket fuzz, longer than the suite's: an acquisition daemon tracking the simulator in
this process gets N fuzzed requests (random bytes, random framing, random JSON, deep nesting,
requests around the size limit) and must answer every one, and answer ``status`` after each.

    python bench/control_fuzz.py [--count 5000] [--seed 1]
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
from pathlib import Path

import zmq

from mocaplab.acquisition.bus.client import DaemonClient
from mocaplab.acquisition.bus.schema import is_refusal

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from helpers import fuzz_request, loop_daemon  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=5000)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        daemon = loop_daemon(Path(tmp))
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
                answer = sock.recv()
                sock.close()
                refused += is_refusal(answer)
                client = DaemonClient(daemon.context, daemon.control_endpoint)
                if daemon.trials.current is not None:
                    client.stop_trial()
                client.status()          # raises if the daemon no longer answers it
            print(f"{args.count} fuzzed requests in {time.monotonic() - t0:.1f} s: every one "
                  f"answered ({refused} refused), status answered after each")
        finally:
            daemon.stop()


if __name__ == "__main__":
    main()
