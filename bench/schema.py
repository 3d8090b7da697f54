"""The message schema's cost: a control request decoded and checked, a reply and an event
encoded, against what the hand-written path before it did (``json.loads`` and a dict lookup per
field, no check of unknown fields or types).

    python bench/schema.py [--count 200000]
"""

from __future__ import annotations

import argparse
import json
import time

from mocaplab.acquisition.bus.schema import (
    TrialStart,
    TrialStopped,
    decode_request,
    encode_event,
    encode_reply,
    event_payload,
    published,
)


def _per_call_us(fn, count: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(count):
        fn()
    return (time.perf_counter() - t0) / count * 1e6


def _by_hand(raw: bytes) -> dict:
    req = json.loads(raw)
    if not isinstance(req, dict):
        raise ValueError("request")
    return {"subject": req.get("subject"), "trial": req.get("trial")}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=200_000)
    args = p.parse_args()
    n = args.count
    raw = b'{"cmd":"start_trial","subject":"S01","trial":"gait01"}'
    typed = _per_call_us(lambda: decode_request(raw), n)
    hand = _per_call_us(lambda: _by_hand(raw), n)
    reply = TrialStopped("S01", "gait01", first_frame=1200, last_frame=4800)
    enc_reply = _per_call_us(lambda: encode_reply(reply), n)
    event = published(TrialStart(subject="S01", trial="gait01", t_wall_ns=1_700_000_000_000_000_000),
                      seq=12, frame_seq=4800, journal="/tmp/j", journal_offset=123456)
    enc_event = _per_call_us(lambda: encode_event(event), n)
    as_dict = event_payload(event)              # the same event as the dict it was before
    dumps = _per_call_us(lambda: json.dumps(as_dict).encode(), n)
    print(f"start_trial decoded and checked: {typed:.2f} us (json.loads and lookups: {hand:.2f} us, "
          f"ratio {typed / hand:.2f})")
    print(f"stop_trial reply encoded:        {enc_reply:.2f} us")
    print(f"trial_start event encoded:       {enc_event:.2f} us (json.dumps of the dict: "
          f"{dumps:.2f} us, ratio {enc_event / dumps:.2f})")


if __name__ == "__main__":
    main()
