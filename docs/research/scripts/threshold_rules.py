"""Fixed margin (paper) vs robust z thresholds on real office frames with a 10% occlusion.

    python docs/research/scripts/threshold_rules.py [--starts 4000 9000] [--epochs 15] [--seed 0]

For each subset start: 1,500 frames of ccloud_office_wood, frames 700-849 overwritten by
a close-up wall occlusion, one CAE fit, then every threshold rule on the same smoothed
curve. Prints recall / precision per rule as a markdown table.
"""
import argparse
import logging
import tempfile
from pathlib import Path

from donkey_latref.evaluation.detect_datasets import default_tubs_root
from donkey_latref.evaluation.tub_subset import copy_subset, occlusion
from donkey_latref.offline import pipeline
from donkey_latref.offline.estimator import LatrefDetector
from donkey_latref.offline.thresholds import DecisionConfig, threshold
from donkey_latref.offline.training import TrainConfig

OFFICE = default_tubs_root() / "ccloud_office_wood"
RULES = [("margin 0.05 (paper)", DecisionConfig(rule="margin")),
         ("robust z=3", DecisionConfig(rule="robust", z=3)),
         ("robust z=4 (default)", DecisionConfig(rule="robust", z=4)),
         ("robust z=6", DecisionConfig(rule="robust", z=6))]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, nargs="+", default=[4000, 9000])
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    n, a, b = 1500, 700, 850
    print("| subset start | " + " | ".join(name + " R / P" for name, _ in RULES) + " |")
    print("|---" * (len(RULES) + 1) + "|")
    for start in args.starts:
        with tempfile.TemporaryDirectory() as tmp:
            tub = Path(tmp) / "tub"
            copy_subset(OFFICE, tub, start, n, transform=lambda k, f: occlusion(f, k) if a <= k < b else f)
            det = LatrefDetector(train=TrainConfig(epochs=args.epochs, seed=args.seed))
            _, _, results = pipeline.fit([tub], det, progress=False)
        r = results[0]
        truth = (r.indexes >= a) & (r.indexes < b)
        cells = []
        for _, cfg in RULES:
            pred = r.smoothed < threshold(r.smoothed, cfg)
            tp = (pred & truth).sum()
            cells.append("%.2f / %.2f" % (tp / truth.sum(), tp / max(pred.sum(), 1)))
        print("| %d | %s |" % (start, " | ".join(cells)))


if __name__ == "__main__":
    main()
