"""Batch kinematics benchmark.

Generates a cohort (default 55 subjects, a static trial and three 10-second 100 Hz trials each),
then prints:

- the numeric core's throughput in frames per second on one core: body frames, joint angles and
  derivatives of all six joints (and, separately, with the preprocessing too);
- the ratio of the vectorised angles against a plain per-frame Python loop computing the same
  angles;
- end-to-end seconds of the batch with ``--jobs 1`` and with all cores;
- the share of the time spent reading and writing workbooks, and the ratio of end-to-end time to
  the time it takes only to read the inputs and write the same outputs with the same libraries;
- the ratio of end-to-end time to plain openpyxl only reading the inputs and writing the same
  outputs (read-only and write-only modes, one process).

    python bench/batch.py [--subjects 55] [--duration 10] [--cohort DIR] [--plates]

With ``--plates`` every gait trial walks over two force plates (kept in its workbook), so the
end-to-end figures are those of the batch with kinetics on.

and the kinetics' numeric core in frames per second (force plates at 10 times the point rate
to joint moments and powers, docs/kinetics.md).

Targets: core >= 500,000 frames/s on one core and >= 50 times the loop; preprocessing >= 1,000,000
frames/s for the default lab's 7 bodies and 28 cluster markers (also printed: with its 12 virtual
markers, and on 200 different trials back to back rather than one trial repeated); end-to-end
<= 1.5 times read + write, and with ``--jobs 1`` <= 0.5 times plain openpyxl's reading and
writing.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core for the numeric-core figures

import argparse  # noqa: E402
import math  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from mocaplab.shared.processes import configure_compiler  # noqa: E402

configure_compiler()   # before the kernels are imported (as the mocaplab command does)

from mocaplab.processing.analysis.pipeline import Layout, process_subject  # noqa: E402
from mocaplab.processing.analysis.stats import population, subject_stats  # noqa: E402
from mocaplab.processing.batch.plots import plot_population  # noqa: E402
from mocaplab.processing.batch.runner import run_batch  # noqa: E402
from mocaplab.processing.batch.subject import discover, read_job  # noqa: E402
from mocaplab.processing.config import default_config  # noqa: E402
from mocaplab.processing.formats.books import write_kinematics_workbook, write_subject_workbook  # noqa: E402
from mocaplab.processing.formats.results import join_csv, write_csv_part, write_population  # noqa: E402
from mocaplab.processing.numerics.kinematics import joint_angles_cm, joint_kinematics  # noqa: E402
from mocaplab.processing.numerics.preprocess import preprocess  # noqa: E402
from mocaplab.processing.synthetic import make_subject  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from reference_angles import angles_from_frames, body_frames  # noqa: E402  (the numpy reference)


def _write(args: tuple) -> None:
    sid, seed, out, duration, plates = args
    s = make_subject(sid, seed=seed, duration_s=duration, plates=plates)
    write_subject_workbook(Path(out) / f"{sid}.xlsx", s.record)


def make_cohort(folder: Path, subjects: int, duration: float, plates: bool = False) -> None:
    """The cohort's workbooks; with ``plates``, each gait trial walks over two force plates at
    1,000 Hz, kept in its sheet (docs/workbooks.md, "Force plates"), so the batch computes its
    kinetics."""
    folder.mkdir(parents=True, exist_ok=True)
    have = {p.stem for p in folder.glob("B*.xlsx")}
    tasks = [(f"B{i:03d}", 1000 + i, str(folder), duration, plates) for i in range(subjects)
             if f"B{i:03d}" not in have]
    if tasks:
        with ProcessPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
            list(pool.map(_write, tasks))


def per_frame_loop(markers: np.ndarray, layout: Layout) -> np.ndarray:
    """The same paper angles, one frame at a time, as a direct port of a MATLAB loop would."""
    n = markers.shape[0]
    out = np.empty((n, len(layout.joints), 3))
    for f in range(n):
        frames = []
        for b in layout.bodies:
            a, bb, c = (markers[f, i] for i in b.frame)
            x = bb - a
            x = x / math.sqrt(x @ x)
            v = c - a
            y = v - (v @ x) * x
            y = y / math.sqrt(y @ y)
            z = np.cross(x, y)
            frames.append(np.column_stack([x, y, z]))
        for j, joint in enumerate(layout.joints):
            a = frames[joint.reference].T @ frames[joint.moving]
            den = math.sqrt(2.0 * (1.0 + a[2, 2]))
            flex = 2.0 * math.asin(max(-1.0, min(1.0, a[2, 1] / den)))
            rot = 2.0 * math.asin(max(-1.0, min(1.0, a[2, 0] / den)))
            abd = math.atan2(-a[0, 1], a[1, 1])
            if abd > math.pi / 2:
                abd -= math.pi
            elif abd <= -math.pi / 2:
                abd += math.pi
            out[f, j] = (math.degrees(flex) * joint.signs[0], math.degrees(abd) * joint.signs[1],
                         math.degrees(rot) * joint.signs[2])
    return out


def best_of(fn, repeat: int = 3) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def preprocessing(config, cohort: Path, layout: Layout) -> float:
    """Preprocessing alone, one core, 200,000 frames: the default lab's 7 bodies with their 28
    cluster markers only, and with the 12 virtual markers as well (40 columns); the frames one
    cohort trial repeated (as since the first figure) and 200 different trials back to back.
    Returns the seconds of the lab's whole layout on the repeated trial, the frames the numeric
    core is timed on."""
    from mocaplab.processing.numerics.preprocess import BodyIndex

    jobs = discover(cohort)
    first = read_job(jobs[0], config).trials[1].select(layout.names)
    repeated = np.concatenate([first] * max(1, 200_000 // len(first)))
    trials: list[np.ndarray] = []
    for job in jobs:
        trials += [tr.select(layout.names) for tr in read_job(job, config).trials[1:]]
        if len(trials) >= 200:
            break
    different = np.concatenate([trials[i % len(trials)] for i in range(200)])
    clusters = [BodyIndex(b.name, b.markers, b.frame, ()) for b in layout.bodies]
    n_cluster = max(max(b.markers) for b in layout.bodies) + 1
    print("preprocessing alone (error points, reference geometry, rigid and spline fills), one "
          "core:")
    seconds = {}
    for label, raw in (("one trial repeated", repeated), ("200 different trials", different)):
        t = np.arange(raw.shape[0]) / 100.0
        for cols, bodies, columns in (("7 bodies, 28 markers", clusters, slice(0, n_cluster)),
                                      ("with 12 virtual markers", layout.bodies, slice(None))):
            part = np.ascontiguousarray(raw[:, columns])
            preprocess(part[:2000], t[:2000], bodies)          # compiled and cached beforehand
            dt = seconds[label, cols] = best_of(lambda: preprocess(part, t, bodies),  # noqa: B023
                                                repeat=5)
            print(f"  {raw.shape[0]} frames, {label:21s} {cols:24s} {raw.shape[0] / dt:12,.0f} "
                  f"frames/s")
    print("  (target >= 1,000,000 frames/s for 7 bodies and 28 markers)")
    return seconds["one trial repeated", "with 12 virtual markers"]


def numeric_core(config, cohort: Path) -> None:
    layout = Layout.from_config(config)
    job = discover(cohort)[0]
    record = read_job(job, config)
    trial = record.trials[1]
    raw = trial.select(layout.names)
    clean = preprocess(raw, trial.time_s, layout.bodies).markers
    reps = max(1, 200_000 // len(trial.time_s))
    big = np.concatenate([clean] * reps)
    t = np.arange(big.shape[0]) / 100.0
    n = big.shape[0]
    kin = best_of(lambda: joint_kinematics(big, t, layout.bodies, layout.joints), repeat=5)
    ang = best_of(lambda: joint_angles_cm(big, layout.bodies, layout.joints, convention="paper"))
    print(f"numeric core, one core, {n} frames of 7 bodies and 6 joints:")
    print(f"  frames + angles + derivatives: {n / kin:12,.0f} frames/s  (target >= 500,000)")
    print(f"  frames + angles only:          {n / ang:12,.0f} frames/s")
    m = 3000
    loop = best_of(lambda: per_frame_loop(clean[:m], layout), repeat=1)
    ref = angles_from_frames(body_frames(clean[:m], layout.bodies)[0], layout.joints,
                             convention="paper")
    assert np.allclose(per_frame_loop(clean[:200], layout), ref[:200], atol=1e-9, equal_nan=True)
    loop_fps = m / loop
    print(f"  per-frame Python loop (same angles): {loop_fps:,.0f} frames/s; vectorised angles are "
          f"{(n / ang) / loop_fps:,.0f} times faster, with derivatives {(n / kin) / loop_fps:,.0f} "
          f"times (target >= 50)")
    pre = preprocessing(config, cohort, layout)
    print(f"numeric core with preprocessing as well: {n / (kin + pre):12,.0f} frames/s")


def io_baseline(config, cohort: Path, out: Path) -> tuple[float, float, float]:
    """Read every input and write the same outputs, computing nothing in the timed part."""
    jobs = discover(cohort)
    results = [process_subject(read_job(j, config), config, path=j.paths[0]) for j in jobs]
    stats = [subject_stats(r) for r in results]
    pop = population(stats)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for j in jobs:
        read_job(j, config)
    t_read = time.perf_counter() - t0
    t0 = time.perf_counter()
    parts = []
    for r in results:
        write_kinematics_workbook(out / f"{r.subject_id}_kinematics.xlsx", r, config, "bench")
        part = out / f"{r.subject_id}.csv"
        write_csv_part(part, r)
        parts.append(part)
    write_population(out / "population.xlsx", pop, [], [r.info for r in results], config, "bench")
    join_csv(out / "results.csv", parts)
    t_write = time.perf_counter() - t0
    t0 = time.perf_counter()
    plot_population(pop, out / "plots")
    t_plot = time.perf_counter() - t0
    return t_read, t_write, t_plot


def openpyxl_floor(config, cohort: Path, out: Path) -> float:
    """Plain openpyxl, in one process, only reading every input sheet (read-only mode) and
    writing the same output workbooks (write-only mode) and CSV: the figure the batch is held
    against."""
    from openpyxl import load_workbook

    from mocaplab.processing.formats.books import kinematics_tables
    from mocaplab.processing.formats.results import trial_columns, trial_matrix
    from mocaplab.processing.formats.xlsx import SheetWriter

    jobs = discover(cohort)
    results = [process_subject(read_job(j, config), config, path=j.paths[0]) for j in jobs]
    pop = population([subject_stats(r) for r in results])
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for j in jobs:
        for path in j.paths:
            wb = load_workbook(path, read_only=True)
            for ws in wb.worksheets:
                for _ in ws.iter_rows(values_only=True):
                    pass
            wb.close()
    parts = []
    for r in results:
        w = SheetWriter()
        for tr in r.trials:
            w.numeric_sheet(tr.name, trial_columns(r.joints, tr), trial_matrix(tr))
        for title, header, rows in kinematics_tables(r, config, "bench"):
            w.sheet(title, header, rows)
        w.save(out / f"{r.subject_id}_kinematics.xlsx")
        part = out / f"{r.subject_id}.csv"
        write_csv_part(part, r)
        parts.append(part)
    write_population(out / "population.xlsx", pop, [], [r.info for r in results], config, "bench")
    join_csv(out / "results.csv", parts)
    return time.perf_counter() - t0


def end_to_end(config, cohort: Path, out: Path, jobs: int, scheduler: str | None = None
               ) -> tuple[float, dict]:
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    report = run_batch(cohort, out, config, jobs=jobs, version="bench", scheduler=scheduler)
    dt = time.perf_counter() - t0
    if report.exit_status:
        sys.exit(f"batch failed: {report.failures[:3]}")
    sums: dict[str, float] = {}
    for o in report.outcomes:
        for k, v in o.seconds.items():
            sums[k] = sums.get(k, 0.0) + v
    return dt, sums


def kinetics_core(trials: int = 20, repeat: int = 10) -> None:
    """The kinetics' numeric core (docs/kinetics.md): ``trials`` different 10 s gait trials
    with two force plates at 10 times the point rate, each ``repeat`` times, from the clean
    markers and the plates' loads to every joint's moments and powers: contacts, the
    segments' kinematics and Newton-Euler; with the force and marker low-pass, and without."""
    from dataclasses import replace

    from mocaplab.processing.analysis.kinetics import kinetic_plates
    from mocaplab.processing.analysis.pipeline import process_trial
    from mocaplab.shared.processes import keep_freed_memory

    keep_freed_memory()                     # as every batch worker does (docs/kinetics.md)
    config = default_config()
    plain = replace(config, kinetics=replace(config.kinetics, cutoff_hz=1000.0))
    layout = Layout.from_config(config)
    work = []
    for i in range(trials):
        s = make_subject(f"K{i:03d}", seed=1000 + i, activities=("gait",), duration_s=10.0,
                         plates=True)
        trial = s.record.trials[-1]
        _, clean = process_trial(trial, config, layout, path="bench", known_local={})
        work.append((trial, clean, s.record.info))
    frames = repeat * sum(len(t.frame) for t, _, _ in work)

    def run(cfg) -> None:
        for _ in range(repeat):
            for trial, clean, info in work:
                kinetic_plates(trial, clean, layout.names, cfg, where="bench",
                             max_gap_s=0.2).dynamics(info)

    for cfg in (config, plain):       # the compiled passes loaded from their cache off the clock
        trial, clean, info = work[0]
        kinetic_plates(trial, clean, layout.names, cfg, where="bench", max_gap_s=0.2).dynamics(info)
    filtered, unfiltered = best_of(lambda: run(config), 3), best_of(lambda: run(plain), 3)
    print(f"kinetics numeric core, {frames:,} frames ({trials} gait trials of 10 s with 2 "
          f"plates at 1,000 Hz, each {repeat} times):")
    print(f"  with the 6 Hz low-pass of markers and forces: {frames / filtered:12,.0f} frames/s")
    print(f"  without it:                                   {frames / unfiltered:12,.0f} frames/s"
          f"  (target >= 1,000,000)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--subjects", type=int, default=55)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--cohort", type=Path, default=Path(__file__).parent / "out" / "cohort",
                   help="where the generated cohort is kept between runs")
    p.add_argument("--core-only", action="store_true", help="only the numeric-core figures")
    p.add_argument("--plates", action="store_true",
                   help="gait trials over two force plates: the end to end with kinetics on "
                        "(the cohort kept in DIR-plates)")
    p.add_argument("--scheduler", metavar="local|tcp://HOST:PORT",
                   help="only the end-to-end time on Dask distributed against the process pool "
                        "with as many workers (mocaplab[cluster])")
    args = p.parse_args()
    config = default_config()
    t0 = time.perf_counter()
    if args.plates:
        args.cohort = args.cohort.with_name(args.cohort.name + "-plates")
    make_cohort(args.cohort, args.subjects, args.duration, args.plates)
    print(f"cohort: {args.subjects} subjects x (static + 3 x {args.duration:g} s at 100 Hz) in "
          f"{args.cohort} ({time.perf_counter() - t0:.1f} s to generate or find)")
    if args.scheduler:
        cores = os.cpu_count() or 1
        with tempfile.TemporaryDirectory() as tmp:
            pool, _ = end_to_end(config, args.cohort, Path(tmp) / "pool", cores)
            dask, _ = end_to_end(config, args.cohort, Path(tmp) / "dask", cores, args.scheduler)
        print(f"end to end with {cores} workers: process pool {pool:.1f} s, Dask "
              f"--scheduler {args.scheduler} {dask:.1f} s ({dask / pool:.2f} times the pool's, "
              f"the cluster's start and the inputs and outputs sent as bytes included)")
        return
    numeric_core(config, args.cohort)
    kinetics_core()
    if args.core_only:
        return
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        t_read, t_write, t_plot = io_baseline(config, args.cohort, tmp_path / "io")
        t_openpyxl = openpyxl_floor(config, args.cohort, tmp_path / "openpyxl")
        e1, sums = end_to_end(config, args.cohort, tmp_path / "e1", 1)
        cores = os.cpu_count() or 1
        en, _ = end_to_end(config, args.cohort, tmp_path / "en", cores)
    io_total = t_read + t_write + t_plot
    print("end to end (mocaplab batch, plots included):")
    print(f"  --jobs 1: {e1:7.1f} s   --jobs {cores}: {en:7.1f} s   (speed-up {e1 / en:.2f})")
    rw = sums.get("read", 0) + sums.get("write", 0)
    print(f"  with --jobs 1, per-subject reading {sums.get('read', 0):.1f} s, computing "
          f"{sums.get('compute', 0):.1f} s, writing {sums.get('write', 0):.1f} s: reading and "
          f"writing workbooks take {rw / e1:.0%} of the end-to-end time")
    print(f"  reading and writing only (same libraries, no computing): read {t_read:.1f} s + "
          f"write {t_write:.1f} s + plots {t_plot:.1f} s = {io_total:.1f} s")
    print(f"  end to end / read+write = {e1 / io_total:.2f}  (target <= 1.5)")
    print(f"  plain openpyxl reading the inputs and writing the same outputs (no computing, no "
          f"plots): {t_openpyxl:.1f} s; the whole batch with --jobs 1 takes "
          f"{e1 / t_openpyxl:.2f} times that, with --jobs {cores} {en / t_openpyxl:.2f} "
          f"(target <= 0.5)")


if __name__ == "__main__":
    main()
