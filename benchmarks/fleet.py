"""Cleaning a fleet on Ray: how `latref clean --per-tub` grows with workers, and what a frame costs.

Records N equal simulator tubs (default 4 x 800 frames, seeds 1..N), then cleans them side by side
in one run, each time from a fresh --workdir (every tub decoded, fitted and scored again):

    ray, 1 worker x 1 thread    a local Ray instance of 1 CPU, `--engine ray --threads 1`
    ray, 2 workers x 1 thread   a local Ray instance of 2 CPUs, the same command
    local, all cores            `latref clean --per-tub`, torch on every core (--threads 0)

The Ray runs repeat (--rounds, in the order 1 2 2 1: a load that drifts weighs on both alike) and
the table shows their mean. It prints a markdown table: wall seconds of the command (Ray's start-up
apart, in its own column),
frames per second, the speed-up over 1 worker, and the cost in core-hours per million frames
(seconds x cores / frames): what sizing a cluster needs. The load average of the machine at the
start of each run goes in the last column (other processes share the cores). It checks that every
Ray run wrote the same scores.csv for every tub. `--fit` adds a table that times one model (`latref
fit`) on one tub and on all of them with `--per-tub-sample`: the training is a step budget, so a
fleet model costs about one tub's fit plus decoding and scoring the others.

    nice python benchmarks/fleet.py                     # 4 x 800 frames, 500 steps per tub: ~15 min
    nice python benchmarks/fleet.py --fit --rounds 1    # one round, and the fleet model's table
"""
import argparse
import contextlib
import io
import logging
import os
import tempfile
import time
from pathlib import Path


def record(tmp, n_tubs, frames):
    from donkey_latref.evaluation.sim.recorder import record_session
    tubs = []
    for i in range(n_tubs):
        tub = tmp / ("car%d" % i)
        record_session(tub, frames, "mixed", seed=1 + i, layout="bean")   # one track: equal tubs
        tubs.append(tub)
    return tubs


def clean(tubs, workdir, steps, engine, threads):
    """`latref clean --per-tub` in this process (joining the Ray instance started here); seconds."""
    from donkey_latref.cli import main
    argv = ["clean"] + [str(t) for t in tubs] + ["--per-tub", "--steps", str(steps), "--threads", str(threads),
                                                 "--workdir", str(workdir), "--quiet", "--engine", engine]
    out = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(out):
        rc = main(argv)
    seconds = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit("latref clean failed (%d):\n%s" % (rc, out.getvalue()))
    return seconds


def fit(tubs, out, workdir, steps, sample=None):
    """`latref fit` on the local engine, all cores; seconds."""
    from donkey_latref.cli import main
    argv = ["fit"] + [str(t) for t in tubs] + ["--out", str(out), "--steps", str(steps), "--workdir", str(workdir),
                                               "--quiet"] + (["--per-tub-sample", str(sample)] if sample else [])
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        if main(argv) != 0:
            raise SystemExit("latref fit failed")
    return time.perf_counter() - t0


def scores(workdir):
    from donkey_latref.sidecar import SCORES_CSV
    return {p.parent.name: p.read_bytes() for p in sorted(Path(workdir).glob("*/" + SCORES_CSV))}


def one_run(ray, init_ray, tubs, work, steps, engine, cpus, threads):
    """(Ray start-up seconds, clean seconds, load average at the start, scores) of one configuration."""
    load, start = os.getloadavg()[0], 0.0
    if engine == "ray":
        t0 = time.perf_counter()
        init_ray(ray, num_cpus=cpus)          # as `latref --engine ray` starts a local instance
        start = time.perf_counter() - t0
    try:
        seconds = clean(tubs, work, steps, engine, threads)
    finally:
        if engine == "ray":
            ray.shutdown()
    return start, seconds, load, scores(work)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tubs", type=int, default=4)
    ap.add_argument("--frames", type=int, default=800, help="frames per tub")
    ap.add_argument("--steps", type=int, default=500, help="training updates per tub (latref's default: 2000)")
    ap.add_argument("--rounds", type=int, default=2,
                    help="Ray runs of each size, in the order 1 2 2 1 ... (a load that drifts weighs on both alike)")
    ap.add_argument("--fit", action="store_true", help="also time one model on 1 tub and on all the tubs")
    args = ap.parse_args()
    import ray
    from donkey_latref.offline.fleet import init_ray
    logging.basicConfig(level=logging.WARNING)
    cores = os.cpu_count()
    ray_runs = {1: ("ray, 1 worker x 1 thread", "ray", 1, 1), 2: ("ray, 2 workers x 1 thread", "ray", 2, 1)}
    order = [w for r in range(args.rounds) for w in ((1, 2) if r % 2 == 0 else (2, 1))]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tubs = record(tmp, args.tubs, args.frames)
        total = args.tubs * args.frames
        done = {}
        for i, (label, engine, cpus, threads) in enumerate([ray_runs[w] for w in order] +
                                                            [("local, all cores (%d)" % cores, "local", cores, 0)]):
            done.setdefault((label, cpus), []).append(one_run(ray, init_ray, tubs, tmp / ("work-%d" % i), args.steps,
                                                              engine, cpus, threads))
        fits = []
        if args.fit:
            sample = args.frames // 2
            fits = [("1 tub", args.frames, fit(tubs[:1], tmp / "m1", tmp / "fit-1", args.steps)),
                    ("%d tubs, --per-tub-sample %d" % (args.tubs, sample), total,
                     fit(tubs, tmp / "m2", tmp / "fit-2", args.steps, sample))]
    print("%d tubs x %d frames, --per-tub --steps %d, %s, %d cores; Ray runs in the order %s, their mean\n"
          % (args.tubs, args.frames, args.steps, time.strftime("%Y-%m-%d"), cores, " ".join(map(str, order))))
    print("| engine | Ray start s | clean s | frames/s | vs 1 worker | core-h per M frames | load at start |")
    print("|---|---|---|---|---|---|---|")
    base = None
    for (label, cpus), runs in done.items():
        start, seconds = (sum(r[i] for r in runs) / len(runs) for i in (0, 1))
        base = base or seconds
        print("| %s | %s | %.1f | %.1f | %.2fx | %.1f | %s |" % (
            label, "%.1f" % start if start else "-", seconds, total / seconds, base / seconds,
            seconds * cpus / total * 1e6 / 3600, ", ".join("%.1f" % r[2] for r in runs)))
    if fits:
        print("\n| one model, `latref fit` (local, all cores) | frames | seconds |\n|---|---|---|")
        for label, frames, seconds in fits:
            print("| %s | %d | %.1f |" % (label, frames, seconds))
    outputs = [r[3] for runs in done.values() for r in runs]
    same = all(o == outputs[0] for o in outputs[:-1]) and len(outputs[0]) == args.tubs
    print("\nscores.csv of every tub identical in every Ray run: %s; the local engine's (torch on %d threads, "
          "not 1): %s" % ("yes" if same else "NO", cores, "the same" if outputs[-1] == outputs[0] else "other"))


if __name__ == "__main__":
    main()
