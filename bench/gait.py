"""Gait event detection (Zeni et al. 2008) against known events: the synthetic subjects that walk,
with marker noise and occlusions, through the batch's own pipeline.

Prints the timing error of every detected foot strike and foot off against the generator's true
event (in ms, and in frames at the trial's rate), the events missed away from the trials' edges,
any event with no true event within 0.1 s (invented), and the stride time and speed errors.
The walkers' feet touch down and leave when the published curves say; the coordinate method
finds strikes early and offs late by a few frames, as on people (docs/gait.md).

    python bench/gait.py [--subjects 20] [--seconds 10] [--noise 0.3] [--rate 100]
"""

from __future__ import annotations

import argparse

import numpy as np

from mocaplab.shared.processes import configure_compiler  # noqa: E402

configure_compiler()   # before the kernels are imported (as the mocaplab command does)

from mocaplab.processing.analysis.pipeline import process_subject
from mocaplab.processing.config import default_config, parse_config
from mocaplab.processing.synthetic import make_subject

NEAR_S = 0.1            # a detected event this near a true one of its side and kind is that one


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--noise", type=float, default=0.3)
    ap.add_argument("--rate", type=float, default=100.0)
    args = ap.parse_args()
    lab = parse_config('[gait]\npelvis = "Pelvis"\n', source="bench", base=default_config())
    errors: dict[str, list[float]] = {"foot_strike": [], "foot_off": []}
    missed = invented = 0
    stride_err, speed_err = [], []
    for i in range(args.subjects):
        s = make_subject(f"G{i:02d}", seed=100 + i, duration_s=args.seconds, rate_hz=args.rate,
                         noise_mm=args.noise, activities=("gait",))
        walk = s.walks["gait01"]
        (tr,) = [t for t in process_subject(s.record, lab).trials if t.name == "gait01"]
        g = tr.gait
        t_end = tr.time_s[-1]
        for e in g.events:
            near = [w for side, kind, w in walk.events if side == e.side and kind == e.event]
            best = min(near, key=lambda w: abs(w - e.time_s))
            if abs(best - e.time_s) > NEAR_S:
                invented += 1
            errors[e.event].append(e.time_s - best)
        for side, kind, w in walk.events:
            if walk.stride_s / 4 < w < t_end - walk.stride_s / 4 and not any(
                    e.side == side and e.event == kind and abs(e.time_s - w) <= NEAR_S
                    for e in g.events):
                missed += 1
        for side in ("L", "R"):
            mine = [c for c in g.cycles if c.side == side]
            if mine:
                stride = (mine[-1].end_s - mine[0].start_s) / len(mine)
                stride_err.append(stride / walk.stride_s - 1)
                speed_err.append(np.mean([c.speed_m_s for c in mine]) /
                                 (walk.speed_mm_s / 1000) - 1)
    frame_ms = 1000.0 / args.rate
    print(f"{args.subjects} subjects, {args.seconds:g} s of walking each at {args.rate:g} Hz, "
          f"marker noise {args.noise:g} mm and occlusions")
    for kind, e in errors.items():
        ms = np.abs(np.array(e)) * 1000
        print(f"  {kind:11}: {len(e)} events, |error| mean {ms.mean():.2f} ms, p95 "
              f"{np.percentile(ms, 95):.2f} ms, max {ms.max():.2f} ms ({ms.max() / frame_ms:.2f} "
              f"frame), signed mean {np.mean(e) * 1000:+.2f} ms")
    print(f"  missed away from the edges: {missed}; invented (no true event within 0.1 s): "
          f"{invented}")
    print(f"  mean stride time error {np.mean(np.abs(stride_err)) * 100:.3f} % (max "
          f"{np.max(np.abs(stride_err)) * 100:.3f} %), speed {np.mean(np.abs(speed_err)) * 100:.3f} "
          f"% (max {np.max(np.abs(speed_err)) * 100:.3f} %)")


if __name__ == "__main__":
    main()
