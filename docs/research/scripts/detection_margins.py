"""Why a missed stretch is missed: each signal's value on it beside what the same signal reaches on clean frames.

    python docs/research/scripts/detection_margins.py --out /tmp/latref-bench/quick     # after a grid run

The default flags a frame when one of its signals' smoothed terms passes that signal's threshold
(``thresholds.fused_terms``; here each term is divided by its threshold, so 1.00 flags). A stretch
is missed when every term stays below 1. Lowering one threshold far enough catches it - and flags
every clean frame whose term is as high. This script measures that price, per signal, for every
stretch the default misses (recall < 0.5 on the grid's seed-0 PCC): the stretch's median term, the
largest term of that signal on clean frames (further than 60 frames from any stretch, in every
dataset and on the full shared tubs), the clean frames at or above the stretch's median (the
false flags of a threshold that catches half the stretch), and the same for a threshold that
catches 98% of it (the issue's recall target: the stretch's 2nd-percentile term). These first tables judge each
smoothed term alone; the real decision also grows flagged runs to a stretch's edges and has a
1-second scale, so the script then re-decides the whole grid with one signal's threshold lowered
(its z and floor times each of ``--scales``, on both scales; nothing else changed) and prints what that
costs where it counts: the missed stretch's recall, flags on far-clean frames and on the full
tubs, and every real-tub type whose pooled recall or precision then falls below the issue's
0.98 / 0.95. The grid's datasets are slices of the same three tubs the full tubs are, so a source
frame is counted once per dataset it is in: the clean-frame counts are weights, not distinct frames.
Uses the caches of ``latref bench redecide`` (seed-0 PCC of the grid's default cells, image signals from the tubs).
"""
import argparse
import contextlib
import dataclasses
import io
import logging
import sys
from pathlib import Path

import numpy as np

GUARD = 60     # frames either side of a stretch that do not count as clean (the 100-frame median's reach)


def term_fractions(d, cfg):
    """{signal: per-frame long-scale term / its threshold (1.0 flags, larger is more anomalous)}."""
    from donkey_latref.offline import thresholds
    from donkey_latref.offline.tubs import segments
    segs = segments(d["indexes"])
    names = ("pcc",) + tuple(cfg.image_signals)
    smoothed = {m: thresholds.smooth_segments(d[m], segs, cfg.window, hold=m in cfg.hold_edges) for m in names}
    return {m: -t / cfg.z for m, t in thresholds.fused_terms(smoothed, cfg).items()}


def scaled(cfg, name, factor):
    """``cfg`` with signal ``name``'s threshold times ``factor``: its z on both scales (short_z_for
    reads z_for) and its floor, the smallest change that can flag (else the floor holds the line)."""
    cfg = dataclasses.replace(cfg)
    z_for, floor = type(cfg).z_for, type(cfg).floor
    cfg.z_for = lambda n, _cfg=cfg: z_for(_cfg, n) * (factor if n == name else 1.0)
    cfg.floor = lambda n, _cfg=cfg: floor(_cfg, n) * (factor if n == name else 1.0)
    return cfg


def price(data, cfg, stretch, far, base_name):
    """(stretch recall, far-clean flags, full-tub flags, {type: (R, P)} pooled over draws) of one setting."""
    from donkey_latref.offline.thresholds import decide
    from donkey_latref.offline.tubs import segments
    name, a, b = stretch
    recall, far_flags, full_flags, pooled = float("nan"), 0, 0, {}
    for n, d in data.items():
        flags = decide({k: d[k] for k in ("pcc",) + cfg.image_signals}, segments(d["indexes"]), cfg)["anomaly"] == 1
        far_flags += int((flags & far[n]).sum())
        if n.startswith("full:"):
            full_flags += int(flags.sum())
            continue
        if n == name:
            recall = float(flags[a:b].mean())
        truth = d.get("truth")
        if truth is not None and truth.any():
            tp = int((flags & truth.astype(bool)).sum())
            pooled.setdefault(base_name(n), []).append((tp / float(truth.sum()), tp / float(max(flags.sum(), 1))))
    return recall, far_flags, full_flags, {k: tuple(np.mean(v, axis=0)) for k, v in pooled.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="the --out folder of a finished `latref bench detect` run")
    ap.add_argument("--recall-below", type=float, default=0.5, help="a stretch counts as missed below this recall")
    ap.add_argument("--scales", type=float, nargs="+", default=[0.9, 0.8, 0.7, 0.55, 0.4, 0.25],
                    help="factors on one signal's z for the re-decided grid (1 = the default)")
    ap.add_argument("--no-full-tubs", action="store_true",
                    help="leave the full shared tubs out of the clean frames (saves fitting them, a few minutes)")
    ap.add_argument("--signals-per-stretch", type=int, default=2,
                    help="re-decide with each of a missed stretch's this many closest signals lowered")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401  (banner)
    from donkey_latref.evaluation import redecide
    from donkey_latref.evaluation import bench_detect as bd
    from donkey_latref.runs import runs as mask_runs
    from donkey_latref.offline.thresholds import decide
    from donkey_latref.offline.tubs import segments
    cfg = bd.default_decision_config()
    data, _ = redecide.load_grid(Path(args.out).expanduser().resolve(), clean_tubs=not args.no_full_tubs)
    clean = {}          # signal -> [(values of clean frames, dataset)]
    missed = []         # (dataset, start, stop, recall, {signal: median fraction})
    caught = 0
    fars = {}           # dataset -> its far-clean frames
    for name, d in sorted(data.items()):
        frac = term_fractions(d, cfg)
        truth = d.get("truth")
        far = np.ones(len(d["indexes"]), bool)
        if truth is not None and truth.any():
            flags = decide({k: d[k] for k in frac}, segments(d["indexes"]), cfg)["anomaly"] == 1
            for a, b in mask_runs(truth.astype(bool)):
                far[max(0, a - GUARD):b + GUARD] = False
                recall = float(flags[a:b].mean())
                if recall < args.recall_below:
                    missed.append((name, a, b, recall, {m: (float(np.nanmedian(v[a:b])), float(np.nanpercentile(
                        v[a:b], 2))) for m, v in frac.items() if np.isfinite(v[a:b]).any()}))
                else:
                    caught += 1
        fars[name] = far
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
    from donkey_latref.evaluation import detect_datasets as dd
    real = lambda t: t.split("-")[0] in ("office", "tlz")          # the targets are on real tubs
    baseline = price(data, cfg, (None, 0, 0), fars, dd.base_name)[3]
    for name, a, b, recall, med in missed:
        print()
        print("missed: %s frames %d-%d (%d frames), recall %.3f" % (name, a, b, b - a, recall))
        print()
        print("| signal | stretch median term | largest clean term | clean frames >= the median "
              "| 98% of the stretch at (term alone) | clean frames >= that | of them on the full shared tubs |")
        print("|---|---|---|---|---|---|---|")
        for m, (value, low) in sorted(med.items(), key=lambda kv: -kv[1][0]):
            cells = []
            for v in (value, low):
                over = int(np.sum(pooled[m] >= v))
                cells.append("%d (%.2f%%)" % (over, 100.0 * over / max(pooled[m].size, 1)))
            print("| %s | %.2f | %.2f | %s | %.2f | %s | %d of %d |" % (
                m, value, float(pooled[m].max()), cells[0], low, cells[1], int(np.sum(full[m] >= low)), full[m].size))
        if not real(name):
            continue
        print()
        print("re-decided with one threshold lowered (the real decision: runs grown, 1-s scale):")
        print()
        print("| signal x its z | stretch recall | far-clean flags | full-tub flags | real-tub types below 0.98 / 0.95 |")
        print("|---|---|---|---|---|")
        closest = [m for m, _ in sorted(med.items(), key=lambda kv: -kv[1][0])][:args.signals_per_stretch]
        for m in closest:
            for factor in args.scales:
                r, ff, fu, pooled_types = price(data, scaled(cfg, m, factor), (name, a, b), fars, dd.base_name)
                broken = ["%s %.3f / %.3f (was %.3f / %.3f)" % ((t,) + rp + baseline[t]) for t, rp in sorted(
                    pooled_types.items()) if real(t) and ((rp[0] < 0.98 <= baseline[t][0]) or
                                                          (rp[1] < 0.95 <= baseline[t][1]))]
                print("| %s x %.2f | %.3f | %d | %d | %s |" % (m, factor, r, ff, fu, "; ".join(broken) or "none"))
                if r >= 0.98:
                    break          # caught: lower thresholds only cost more
    return 0


if __name__ == "__main__":
    sys.exit(main())
