"""How like people the synthetic walkers walk: against the published normative gait (Schwartz et
al. 2008, free speed; processing/normative.py), through the batch's own pipeline.

Prints, over the seeds, each sagittal angle's worst |z| against the published mean and SD at
every 2 % of every true cycle, the walkers' speed, and, walking over two force plates, the peak
power of each joint on the cycles a plate measured, beside the published peak (mean +- SD).

    python bench/walker.py [--seeds 20] [--seconds 6]
"""

from __future__ import annotations

import argparse

import numpy as np

from mocaplab.shared.processes import configure_compiler  # noqa: E402

configure_compiler()   # before the kernels are imported (as the mocaplab command does)

from mocaplab.processing.analysis.pipeline import process_subject
from mocaplab.processing.config import default_config
from mocaplab.processing.normative import curve
from mocaplab.processing.numerics.signal import resample_between
from mocaplab.processing.synthetic import make_subject

SAGITTAL = (("Hip", "hip_flexion"), ("Knee", "knee_flexion"), ("Ankle", "ankle_dorsiflexion"))
POWERS = (("Hip", "hip_power"), ("Knee", "knee_power"), ("Ankle", "ankle_power"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=6.0)
    args = ap.parse_args()
    lab = default_config()
    worst = {name: [] for _, name in SAGITTAL}
    speeds, peaks = [], {name: [] for _, name in POWERS}
    for seed in range(args.seeds):
        s = make_subject(f"W{seed:03d}", seed=seed, activities=("gait",),
                         duration_s=args.seconds, plates=True)
        result = process_subject(s.record, lab)
        (tr,) = [t for t in result.trials if t.name == "gait01"]
        walk = s.walks["gait01"]
        speeds.append(walk.speed_mm_s / 1000)
        for joint, name in SAGITTAL:
            n = curve(name)
            zs = []
            for side in ("L", "R"):
                strikes = [w for sd, k, w in walk.events if sd == side and k == "foot_strike"]
                j = result.joints.index(side + joint)
                for a, b in zip(strikes, strikes[1:]):
                    y = resample_between(tr.time_s, tr.angles[:, j, 0], a, b, 51)
                    zs.append(np.nanmax(np.abs((y - n.mean) / n.sd)))
            worst[name].append(max(zs))
        cc = tr.kinetics.cycle_curves if tr.kinetics is not None else None
        if cc is not None:
            order = list(tr.kinetics.moments)          # the curves' joints, in the kinetics' order
            for c in range(cc.shape[0]):
                for joint, name in POWERS:
                    for side in ("L", "R"):
                        p = cc[c, :, order.index(side + joint), 3]
                        if np.isfinite(p).any():
                            peaks[name].append(float(np.nanmax(p)))
    print(f"{args.seeds} walkers, {args.seconds:g} s each, 0.3 mm noise and occlusions; "
          f"speed {min(speeds):.2f} to {max(speeds):.2f} m/s")
    for name, zs in worst.items():
        print(f"  {name:20s} worst |z| over the cycle: median {np.median(zs):.2f}, "
              f"max {max(zs):.2f} (inside +-2 SD: {sum(z < 2 for z in zs)} of {len(zs)})")
    for name, ps in peaks.items():
        n = curve(name)
        k = int(np.argmax(n.mean))
        print(f"  {name:20s} peak generation on plated cycles: {min(ps):.2f} to {max(ps):.2f} "
              f"W/kg (median {np.median(ps):.2f}; published {n.mean[k]:.2f} +- {n.sd[k]:.2f} "
              f"at {int(n.percent[k])} %)")


if __name__ == "__main__":
    main()
