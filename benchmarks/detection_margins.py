"""Why a missed stretch is missed: each signal's value on it beside what the same signal reaches on clean frames.

    python benchmarks/detection_margins.py --out /tmp/latref-bench/quick     # after a grid run

The default flags a frame when one of its signals' smoothed terms passes that signal's threshold
(``thresholds.fused_terms``; here each term is divided by its threshold, so 1.00 flags). A stretch
is missed when every term stays below 1. Lowering one threshold far enough catches it - and flags
every clean frame whose term is as high. This script measures that price, per signal, for every
stretch the default misses (recall < 0.5 on the grid's seed-0 PCC): the stretch's median term, the
largest term of that signal on clean frames (further than 60 frames from any stretch, in every
dataset and on the full shared tubs), the clean frames at or above the stretch's median (the
false flags of a threshold that catches half the stretch), and the same for a threshold that
catches 98% of it (the issue's recall target: the stretch's 2nd-percentile term). A stretch whose median is below the
clean maximum on every signal cannot be caught by any one signal without flagging clean driving.
Uses ``redecide.py``'s caches (seed-0 PCC of the grid's default cells, image signals from the tubs).
"""
import argparse
import contextlib
import io
import logging
import sys
from pathlib import Path

import numpy as np

GUARD = 60     # frames either side of a stretch that do not count as clean (the 100-frame median's reach)


def stretches(truth):
    """[(start, stop)] of the contiguous True runs of ``truth``."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], np.asarray(truth, int), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def term_fractions(d, cfg):
    """{signal: per-frame long-scale term / its threshold (1.0 flags, larger is more anomalous)}."""
    from donkey_latref.offline import thresholds
    from donkey_latref.offline.tubs import segments
    segs = segments(d["indexes"])
    names = ("pcc",) + tuple(cfg.image_signals)
    smoothed = {m: thresholds.smooth_segments(d[m], segs, cfg.window, hold=m in cfg.hold_edges) for m in names}
    return {m: -t / cfg.z for m, t in thresholds.fused_terms(smoothed, cfg).items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="the --out folder of a finished `latref bench detect` run")
    ap.add_argument("--recall-below", type=float, default=0.5, help="a stretch counts as missed below this recall")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401  (banner)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import redecide
    from donkey_latref.evaluation import bench_detect as bd
    from donkey_latref.offline.thresholds import decide
    from donkey_latref.offline.tubs import segments
    cfg = bd.default_thresholds()
    data, _ = redecide.load_grid(Path(args.out).expanduser().resolve())
    clean = {}          # signal -> [(values of clean frames, dataset)]
    missed = []         # (dataset, start, stop, recall, {signal: median fraction})
    caught = 0
    for name, d in sorted(data.items()):
        frac = term_fractions(d, cfg)
        truth = d.get("truth")
        far = np.ones(len(d["indexes"]), bool)
        if truth is not None and truth.any():
            flags = decide({k: d[k] for k in frac}, segments(d["indexes"]), cfg)["anomaly"] == 1
            for a, b in stretches(truth.astype(bool)):
                far[max(0, a - GUARD):b + GUARD] = False
                recall = float(flags[a:b].mean())
                if recall < args.recall_below:
                    missed.append((name, a, b, recall, {m: (float(np.nanmedian(v[a:b])), float(np.nanpercentile(
                        v[a:b], 2))) for m, v in frac.items() if np.isfinite(v[a:b]).any()}))
                else:
                    caught += 1
        for m, v in frac.items():
            clean.setdefault(m, []).append((v[far & np.isfinite(v)], name))
    print("%d stretches caught, %d missed (recall < %.2f); datasets with clean frames: %d"
          % (caught, len(missed), args.recall_below, len(data)))
    pooled = {m: np.concatenate([v for v, _ in runs]) for m, runs in clean.items()}
    full = {m: np.concatenate([v for v, n in runs if n.startswith("full:")] or [np.zeros(0)])
            for m, runs in clean.items()}     # the whole shared tubs: clean driving a user records
    print()
    print("| signal | largest clean term (where) | clean frames pooled |")
    print("|---|---|---|")
    for m, runs in clean.items():
        top = max(((float(v.max()), n) for v, n in runs if v.size), default=(float("nan"), "-"))
        print("| %s | %.2f (%s) | %d |" % (m, top[0], top[1], pooled[m].size))
    for name, a, b, recall, med in missed:
        print()
        print("missed: %s frames %d-%d (%d frames), recall %.3f" % (name, a, b, b - a, recall))
        print()
        print("| signal | stretch median term | largest clean term | clean frames >= the median "
              "| 98% of the stretch at | clean frames >= that | of them on the full shared tubs |")
        print("|---|---|---|---|---|---|---|")
        for m, (value, low) in sorted(med.items(), key=lambda kv: -kv[1][0]):
            cells = []
            for v in (value, low):
                over = int(np.sum(pooled[m] >= v))
                cells.append("%d (%.2f%%)" % (over, 100.0 * over / max(pooled[m].size, 1)))
            print("| %s | %.2f | %.2f | %s | %.2f | %s | %d of %d |" % (
                m, value, float(pooled[m].max()), cells[0], low, cells[1], int(np.sum(full[m] >= low)), full[m].size))
    return 0


if __name__ == "__main__":
    sys.exit(main())
