"""Issue #20's injected targets on the shared real tubs: the pooled table and the CAE-free diagnosis.

``summary OUT``: per injected kind, pooled over the datasets of a finished ``latref bench detect`` run
under OUT (method ``latref``, seed 0): frame recall, precision (flags within 10 frames of a labelled
natural event left out), stretches caught, false events per 10,000 clean frames; and per dataset.

``diagnose DATASET_DIR...``: the default's decision on a built dataset with the PCC held constant (the
rules and image signals need no autoencoder): per injected stretch each signal's most extreme robust z
and the share past its threshold, the share where the static signals are judged, each rule's coverage;
``--closed-gate`` first closes gaps of < 10 frames in the moving mask (docs/research/injected.md,
proposal 2); ``--lag1`` prints the blurred normalised view's change from the previous frame inside the
stretches and on forward driving (proposal 1).

    latref bench detect --profile quick --methods latref --seeds 1 --threads 1 --no-figures --out OUT \
        --datasets office-wallhit ... yuki-frozen_noisy
    python benchmarks/injected_targets.py summary OUT
    python benchmarks/injected_targets.py diagnose OUT/data/tlz-raindrop --closed-gate
"""
import argparse
import glob
import json
import logging
from pathlib import Path

import numpy as np

from donkey_latref.evaluation.detect_datasets import EVENT_MARGIN, INJECTED, NATURAL, Dataset, dataset_events, runs_of
from donkey_latref.events import evaluate
from donkey_latref.offline import pipeline
from donkey_latref.offline.estimator import LatrefDetector
from donkey_latref.offline.thresholds import fused_terms, smooth_segments
from donkey_latref.offline.tubs import segments
from donkey_latref.onboard import driving


def summary(out):
    out = Path(out)
    rows, pooled = [], {}
    for f in sorted(glob.glob(str(out / "cells" / "*" / "latref-*.json"))):
        c = json.load(open(f))
        name, kind = c["dataset"], c["kind"]
        meta = json.load(open(out / "data" / name / "dataset.json"))
        truth = np.asarray(meta["truth"], bool)
        ds = Dataset(name, kind, out / "data" / name / "tub", truth, meta)
        n = len(truth)
        flags = np.zeros(n, np.int8)
        flags[np.asarray(c["curves"]["latref"]["flagged"], int)] = 1
        ev = dataset_events(ds)
        r = evaluate(np.arange(n), flags, ev, margin=EVENT_MARGIN)
        nat = np.zeros(n, bool)
        for e in ev:
            if e.kind == NATURAL:
                nat[max(0, e.first - EVENT_MARGIN):e.last + EVENT_MARGIN + 1] = True
        f = flags.astype(bool)
        tp, fl = int((f & truth).sum()), int((f & ~nat).sum())
        pk = r["per_kind"].get(kind, {})
        d = {"dataset": name, "kind": kind, "tp": tp, "pos": int(truth.sum()), "fl": fl,
             "ev": pk.get("n_events", 0), "caught": pk.get("n_caught", 0), "fe": r["false_events"],
             "clean": r["n_clean"], "false_runs": r["false_runs"], "ff": r["false_frames"],
             "natural_flagged": int((f & nat).sum())}
        rows.append(d)
        p = pooled.setdefault(kind, dict(tp=0, pos=0, fl=0, ev=0, caught=0, fe=0, clean=0, ff=0, tubs=0))
        for k in ("tp", "pos", "fl", "ev", "caught", "fe", "clean", "ff"):
            p[k] += d[k]
        p["tubs"] += 1
    print("| dataset | stretches caught | frame recall | precision | false events | false runs | natural frames flagged |")
    print("|---|---|---|---|---|---|---|")
    for d in rows:
        print("| %s | %d/%d | %.3f | %.3f | %d | %s | %d |" % (
            d["dataset"], d["caught"], d["ev"], d["tp"] / d["pos"], d["tp"] / d["fl"] if d["fl"] else float("nan"),
            d["fe"], ", ".join("%d-%d" % tuple(x) for x in d["false_runs"]) or "-", d["natural_flagged"]))
    print()
    print("| kind | datasets | frame recall | precision | stretches caught | false events / 10k clean | "
          "false frames / 10k clean |")
    print("|---|---|---|---|---|---|---|")
    for k in INJECTED:
        if k in pooled:
            p = pooled[k]
            print("| %s | %d | %.3f (%d/%d) | %.3f | %d/%d | %.1f (%d in %d) | %.0f |" % (
                k, p["tubs"], p["tp"] / p["pos"], p["tp"], p["pos"], p["tp"] / p["fl"] if p["fl"] else float("nan"),
                p["caught"], p["ev"], 1e4 * p["fe"] / p["clean"], p["fe"], p["clean"], 1e4 * p["ff"] / p["clean"]))

def diag(home):
    home = Path(home)
    meta = json.loads((home / "dataset.json").read_text())
    truth = np.asarray(meta["truth"], bool)
    det = LatrefDetector()
    cfg = det.thresholds
    tub = pipeline.load_tubs([home / "tub"], det.contract, None, progress=False)[0]
    det.static_baseline_, det.spots_baseline_ = pipeline.fit_static_baselines([tub], cfg.static_window, cfg.spots_own_window)
    orig = pipeline._pcc
    pipeline._pcc = lambda frames, pos, d, chunk=8192: np.full(len(pos), 0.9)   # the PCC left out
    try:
        res = pipeline.score_tub(tub, det)
    finally:
        pipeline._pcc = orig
    segs = segments(res.indexes)
    raw = dict(res.raw)
    sm = {n: smooth_segments(raw[n], segs, cfg.window, hold=n in cfg.hold_edges) for n in raw}
    long_t = fused_terms(sm, cfg)
    short = {n: smooth_segments(raw[n], segs, cfg.short_window) for n in cfg.short_signals if n in raw}
    short_t = fused_terms(short, cfg, cfg.short_z_for)
    judged = driving.steady(res.rules["moving"], cfg.window, segs)
    masks = res.rules["masks"]
    flags = res.anomaly == 1
    out = []
    for a, b in runs_of(truth):
        row = {"stretch": (int(a), int(b)), "n": int(b - a), "flagged": round(float(flags[a:b].mean()), 3),
               "judged(moving)": round(float(judged[a:b].mean()), 2)}
        for n, t in list(long_t.items()) + [(k + "@20", v) for k, v in short_t.items()]:
            base = n.split("@")[0]
            zn = cfg.z_for(base) if "@" not in n else cfg.short_z_for(base)
            v = t[a:b] * zn / cfg.z
            if base in ("static", "spots"):
                v = np.where(judged[a:b], v, np.nan)
            fin = v[np.isfinite(v)]
            row[n] = "min z %s (thr %.1f), past %.2f" % ("%.1f" % fin.min() if fin.size else "nan", zn,
                                                        float((fin < -zn).sum()) / (b - a))
        for r, m in masks.items():
            row["rule:" + r] = round(float(m[a:b].mean()), 2)
        dec = res.decided_by[a:b]
        u, c = np.unique([str(x) for x in dec[flags[a:b]]], return_counts=True)
        row["decided_by"] = dict(zip(u.tolist(), c.tolist()))
        out.append(row)
    clean = ~np.convolve(truth, np.ones(21), "same").astype(bool)
    fr = [(int(a), int(b), sorted(set(str(x) for x in res.decided_by[a:b]))) for a, b in runs_of(flags & clean)]
    return out, fr, res.rules["progress"]


def lag1(home):
    """The blurred normalised view's change from the previous frame: inside each stretch (max) and over
    forward driving away from the stretches (median, 1st percentile)."""
    import cv2
    from donkey_latref.evaluation.detect_datasets import natural_mask
    home = Path(home)
    meta = json.loads((home / "dataset.json").read_text())
    truth = np.asarray(meta["truth"], bool)
    tub = pipeline.load_tubs([home / "tub"], LatrefDetector().contract, None, progress=False)[0]
    views = [driving.normalised_view(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)) for f in tub.cache.frames[tub.usable]]
    step = np.array([np.nan] + [driving.view_progress(a, b) for a, b in zip(views[:-1], views[1:])])
    thr = tub.index.throttles
    prof = driving.ThrottleProfile.learn(thr)
    fwd = thr * prof.sign > 0.1 * prof.typical
    near = np.convolve(truth, np.ones(21), "same").astype(bool) | natural_mask(meta["source"], meta["source_indexes"])
    c = step[fwd & ~near]
    c = c[np.isfinite(c)]
    low = np.zeros(len(step), bool)
    low[1:] = step[1:] < 0.005
    print("inside max %s | forward driving median %.3f, 1st percentile %.4f | forward runs >= 5 below 0.005: %s | "
          "stretch frames below 0.005 while forward: %s" % (
              [round(float(np.nanmax(step[a + 1:b])), 4) for a, b in runs_of(truth)], np.median(c), np.percentile(c, 1),
              [(a, b) for a, b in runs_of(low & fwd & ~near) if b - a >= 5],
              [int((low[a:b] & fwd[a:b]).sum()) for a, b in runs_of(truth)]))


def main():
    logging.disable(logging.INFO)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    s = sub.add_parser("summary")
    s.add_argument("out")
    d = sub.add_parser("diagnose")
    d.add_argument("datasets", nargs="+")
    d.add_argument("--closed-gate", action="store_true")
    d.add_argument("--lag1", action="store_true")
    a = ap.parse_args()
    if a.what == "summary":
        return summary(a.out)
    if a.closed_gate:
        steady = driving.steady
        driving.steady = lambda m, w, segs: steady(driving._close(m, 10, segs), w, segs)
    for home in a.datasets:
        print("==", Path(home).name)
        if a.lag1:
            lag1(home)
            continue
        rows, false_runs, typical = diag(home)
        print("typical driving progress %.3f" % typical)
        for r in rows:
            print(json.dumps(r))
        print("flagged runs away from the stretches (natural events included):", false_runs)


if __name__ == "__main__":
    main()
