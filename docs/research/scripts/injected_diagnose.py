"""Why an injected stretch is missed: the default's decision on one built dataset, the PCC held constant.

Per injected stretch of a dataset that ``latref bench detect`` built (OUT/data/NAME): each signal's
most extreme robust z and the share of frames past its threshold, the share where the static signals
are judged (the car moving), each physical rule's coverage, and what decided the flagged frames;
then the flagged runs away from the stretches. The rules and image signals need no autoencoder, so
the PCC is held at 0.9. ``--closed-gate`` first closes gaps of < 10 frames in the moving mask
(docs/research/injected.md, proposal 2); ``--lag1`` prints the blurred normalised view's change from
the previous frame inside the stretches and on forward driving (proposal 1).

    latref bench detect --profile quick --methods latref --seeds 1 --threads 1 --no-figures --out OUT
    python docs/research/scripts/injected_diagnose.py OUT/data/tlz-raindrop --closed-gate
    python docs/research/scripts/injected_diagnose.py OUT/data/tlz-wallhit --lag1

Scores with a stand-in whose PCC is constant (``ImageSignalsOnly``); replaces ``driving.steady`` for its own run.
"""
import argparse
import json
import logging
from pathlib import Path

import numpy as np

from donkey_latref.offline import pipeline
from donkey_latref.offline.estimator import LatrefDetector
from donkey_latref.offline.tub_decision import decide_tub, fit_static_baselines
from donkey_latref.offline.thresholds import fused_terms, smooth_segments
from donkey_latref.offline.tubs import segments
from donkey_latref.onboard import driving
from donkey_latref.runs import runs


class ImageSignalsOnly(object):
    """A scorer for ``decide_tub`` whose PCC is a constant (the PCC left out): the default's decision
    on the image signals alone, judged against the tub's own static-structure maps."""

    def __init__(self, thresholds, tub):
        self.decision_config = thresholds
        self.static_baseline_, self.spots_baseline_ = fit_static_baselines(
            [tub], thresholds.static_window, thresholds.spots_own_window)

    def score_samples(self, frames):
        return np.full(len(frames), 0.9)


def diag(home):
    home = Path(home)
    meta = json.loads((home / "dataset.json").read_text())
    cfg = LatrefDetector().decision_config
    tub = pipeline.load_tubs([home / "tub"], LatrefDetector().contract, None, progress=False)[0]
    res = decide_tub(tub, ImageSignalsOnly(cfg, tub))
    truth = np.asarray(meta["truth"], bool)[res.indexes]     # over the judged (live) records, as the flags
    segs = segments(res.indexes)
    raw = dict(res.raw)
    sm = {n: smooth_segments(raw[n], segs, cfg.window, hold=n in cfg.hold_edges) for n in raw}
    long_t = fused_terms(sm, cfg)
    short = {n: smooth_segments(raw[n], segs, cfg.short_window) for n in cfg.short_signals if n in raw}
    short_t = fused_terms(short, cfg, cfg.short_z_for)
    judged = res.rules["judged"]                               # where thresholds.decide judges the lens signals
    masks = res.rules["masks"]
    flags = res.anomaly == 1
    out = []
    for a, b in runs(truth):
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
    fr = [(int(a), int(b), sorted(set(str(x) for x in res.decided_by[a:b]))) for a, b in runs(flags & clean)]
    return out, fr, res.rules["progress"]


def lag1(home):
    """The blurred normalised view's change from the previous frame: inside each stretch (max) and over
    forward driving away from the stretches (median, 1st percentile)."""
    import cv2
    from donkey_latref.evaluation.detect_datasets import natural_mask
    home = Path(home)
    meta = json.loads((home / "dataset.json").read_text())
    tub = pipeline.load_tubs([home / "tub"], LatrefDetector().contract, None, progress=False)[0]
    rows = tub.usable                                     # the usable live records: truth and actions over them
    truth = np.asarray(meta["truth"], bool)[rows]
    views = [driving.normalised_view(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)) for f in tub.cache.frames[rows]]
    step = np.array([np.nan] + [driving.view_progress(a, b) for a, b in zip(views[:-1], views[1:])])
    thr = tub.index.throttles[rows]
    prof = driving.ThrottleProfile.learn(thr)
    fwd = thr * prof.sign > 0.1 * prof.typical
    near = (np.convolve(truth, np.ones(21), "same").astype(bool)
            | natural_mask(meta["source"], meta["source_indexes"])[rows])
    c = step[fwd & ~near]
    c = c[np.isfinite(c)]
    low = np.zeros(len(step), bool)
    low[1:] = step[1:] < 0.005
    print("inside max %s | forward driving median %.3f, 1st percentile %.4f | forward runs >= 5 below 0.005: %s | "
          "stretch frames below 0.005 while forward: %s" % (
              [round(float(np.nanmax(step[a + 1:b])), 4) for a, b in runs(truth)], np.median(c), np.percentile(c, 1),
              [(a, b) for a, b in runs(low & fwd & ~near) if b - a >= 5],
              [int((low[a:b] & fwd[a:b]).sum()) for a, b in runs(truth)]))


def main():
    logging.disable(logging.INFO)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("datasets", nargs="+", metavar="DATASET_DIR")
    ap.add_argument("--closed-gate", action="store_true")
    ap.add_argument("--lag1", action="store_true")
    a = ap.parse_args()
    if a.closed_gate:
        steady = driving.steady
        driving.steady = lambda m, w, segs, share=1.0: steady(driving.close_gaps(m, 10, segs), w, segs, share)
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
