"""PCC alone vs PCC fused with the image signals, on real office frames with each lens/crash corruption.

    python docs/research/scripts/signal_fusion.py [--start 4000] [--frames 3000] [--epochs 10] [--seeds 0]

3,000 frames of ccloud_office_wood; plastic film and raindrops (donkey_latref.evaluation.corruptions,
one random look per stretch) as two 150-frame stretches; crashes as five 45-90-frame close-up wall
occlusions. One CAE fit per (corruption, seed); every decision rule is applied to the same scores.
Prints AUROC of the raw signals and recall / precision of each rule.
"""
import argparse
import logging

import cv2
import numpy as np
from sklearn.metrics import roc_auc_score

from donkey_latref.evaluation.corruptions import random_lens
from donkey_latref.evaluation.detect_datasets import default_tubs_root
from donkey_latref.evaluation.tub_subset import occlusion
from donkey_latref.offline.estimator import LatrefDetector
from donkey_latref.offline.features import image_signals, static_baselines
from donkey_latref.offline.thresholds import DecisionConfig, decide
from donkey_latref.onboard.image_signals import DIRECTIONS, IMAGE_SIGNALS, signed_z
from donkey_latref.offline.training import TrainConfig
from donkey_latref.offline.tubs import open_tub

OFFICE = default_tubs_root() / "ccloud_office_wood"
STRETCHES = {"plastic": [(600, 750), (2000, 2150)], "raindrop": [(600, 750), (2000, 2150)],
             "crash": [(300, 360), (900, 980), (1500, 1545), (2100, 2190), (2600, 2660)]}


def corrupted(raw, kind, seed):
    frames, truth = list(raw), np.zeros(len(raw), bool)
    for j, (a, b) in enumerate(STRETCHES[kind]):
        truth[a:b] = True
        lens = None if kind == "crash" else random_lens(kind, seed * 10 + j)
        for t in range(a, b):
            frames[t] = occlusion(frames[t], t) if lens is None else lens.apply(frames[t], t - a)
    return np.stack([cv2.resize(f, (64, 64), interpolation=cv2.INTER_AREA) for f in frames]), truth


def rp(pred, truth):
    tp = (pred & truth).sum()
    return tp / truth.sum(), tp / max(pred.sum(), 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--start", type=int, default=4000)
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--window", type=int, default=100)
    ap.add_argument("--references", choices=["random", "central"], default="random",
                    help="reference-set policy of the CAE training (random = paper)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    tub = open_tub(OFFICE)
    raw = [cv2.cvtColor(cv2.imread(tub.images[p]), cv2.COLOR_BGR2RGB) for p in range(args.start, args.start + args.frames)]
    w = args.window
    rules = [("pcc, margin 0.05 (paper)", DecisionConfig(rule="margin", signal="pcc", window=w)),
             ("pcc, robust z=4", DecisionConfig(signal="pcc", window=w)),
             ("pcc+sharpness", DecisionConfig(signals=("pcc", "sharpness"), window=w)),
             ("pcc+sharpness+brightness", DecisionConfig(signals=("pcc", "sharpness", "brightness"), window=w)),
             ("pcc+sharpness+static", DecisionConfig(signals=("pcc", "sharpness", "static"), window=w)),
             ("all four (default)", DecisionConfig(window=w)),
             ("all four, static structure at z=4", DecisionConfig(static_z=4.0, window=w))]
    names = ("pcc",) + IMAGE_SIGNALS
    print("| corruption | seed | " + " | ".join("AUROC %s" % n for n in names) + " | "
          + " | ".join(n + " R / P" for n, _ in rules) + " |")
    print("|---" * (2 + len(names) + len(rules)) + "|")
    for kind in STRETCHES:
        for seed in args.seeds:
            frames, truth = corrupted(raw, kind, seed)
            det = LatrefDetector(train=TrainConfig(epochs=args.epochs, seed=seed, references=args.references)).fit(frames, progress=False)
            everything, one_segment = np.arange(len(frames)), [slice(0, len(frames))]
            base = DecisionConfig()
            baseline, spots_baseline = static_baselines(frames, everything, one_segment, base.static_window,
                                                       base.spots_window)
            signals = image_signals(frames, everything, one_segment, baseline, base.static_window,
                                    spots_window=base.spots_window, spots_baseline=spots_baseline)
            signals["pcc"] = det.score_samples(frames).astype(np.float64)
            cells = ["%.2f / %.2f" % rp(decide(signals, one_segment, cfg)["anomaly"] == 1, truth) for _, cfg in rules]
            aucs = ["%.3f" % roc_auc_score(truth, -signed_z(signals[n], np.median(signals[n]), 1.0, DIRECTIONS[n]))
                    for n in names]
            print("| %s | %d | %s | %s |" % (kind, seed, " | ".join(aucs), " | ".join(cells)))


if __name__ == "__main__":
    main()
