"""Does the fused decision's 1-second scale catch 2-5 s crashes that the 100-frame median erases?

    python docs/research/scripts/short_crashes.py [--frames 4000] [--epochs 10] [--seed 0]

Records a simulated mixed session (crashes into the wall, a plastic-film and a raindrop stretch;
ground truth in TUB/latref/truth.csv), fits the CAE once, and applies each decision to the same
per-frame signals. Prints recall per corruption kind, overall recall / precision.
"""
import argparse
import logging
import tempfile
from pathlib import Path

import pandas as pd

from donkey_latref.evaluation.sim.recorder import record_session
from donkey_latref.offline import pipeline
from donkey_latref.offline.estimator import LatrefDetector
from donkey_latref.offline.thresholds import DecisionConfig, decide
from donkey_latref.offline.training import TrainConfig
from donkey_latref.offline.tubs import segments

TWO = ("pcc", "sharpness")
DECISIONS = [("PCC, margin 0.05 (paper)", DecisionConfig(rule="margin", signal="pcc")),
             ("PCC, robust z=4", DecisionConfig(signal="pcc")),
             ("fused PCC + sharpness, window 100 only", DecisionConfig(signals=TWO, short_window=0)),
             ("fused PCC + sharpness, 100 + 20-frame scale", DecisionConfig(signals=TWO)),
             ("fused, all signals, window 100 only", DecisionConfig(short_window=0)),
             ("fused, all signals, 100 + 20-frame scale (default)", DecisionConfig()),
             ("... the PCC at z 5 / 5.625 (an earlier choice)", DecisionConfig(pcc_z=5.0)),
             ("fused, all signals, 100 + 10-frame scale z=5", DecisionConfig(short_window=10))]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4000)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        tub = Path(tmp) / "session"
        record_session(tub, args.frames, corruption="mixed", seed=args.seed)
        det = LatrefDetector(train=TrainConfig(epochs=args.epochs, seed=args.seed))
        _, tubs, results = pipeline.fit([tub], det, progress=False)
        truth = pd.read_csv(tub / "latref" / "truth.csv").set_index("_index")
        r = results[0]
        raw = dict(r.raw, pcc=r.pcc)     # the default computed every image signal; each rule picks its own
    lab = truth.loc[r.indexes]
    bad, kind = lab["label"].values == 1, lab["kind"].values
    kinds = [k for k in ("collision", "plastic", "raindrop") if (kind == k).any()]
    print("| decision | " + " | ".join("%s recall (%d fr)" % (k, (kind == k).sum()) for k in kinds)
          + " | recall | precision |")
    print("|---" * (len(kinds) + 3) + "|")
    for name, cfg in DECISIONS:
        pred = decide(raw, segments(r.indexes), cfg)["anomaly"] == 1
        tp = (pred & bad).sum()
        cells = ["%.2f" % ((pred & (kind == k)).sum() / (kind == k).sum()) for k in kinds]
        print("| %s | %s | %.2f | %.2f |" % (name, " | ".join(cells), tp / bad.sum(), tp / max(pred.sum(), 1)))


if __name__ == "__main__":
    main()
