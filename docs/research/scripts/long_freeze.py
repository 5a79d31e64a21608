"""A 20-s frozen camera in a stretch of a shared tub: does it squeeze the spread the rest is judged by?

    python docs/research/scripts/long_freeze.py LABEL office yuki tlz [--out DIR]

Copies 2,000 live records of each tub (office from 4000, yuki from 1000, tlz from 2000) with subset
positions 800-1199 one repeated image, runs the default `latref clean` and prints the frames flagged
outside the freeze (5 frames either side aside) as runs. Run it from the repository root: `python -m
donkey_latref` takes the package there. Research only (2026-12-24 log).
"""
import argparse
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np

from donkey_latref.evaluation.tub_subset import copy_subset
from donkey_latref.runs import runs

from donkey_latref.evaluation.detect_datasets import default_tubs_root

ROOT = default_tubs_root()
tubs = {"office": (ROOT / "ccloud_office_wood", 4000), "yuki": (ROOT / "yuki_carpet_dark", 1000),
        "tlz": (ROOT / "tlz_vinyl_blacktape", 2000)}
ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("label", help="names this run's work folders (e.g. the code it runs)")
ap.add_argument("tubs", nargs="+", choices=sorted(tubs))
ap.add_argument("--out", default="runs/long_freeze")
args = ap.parse_args()
out, label = Path(args.out), args.label
for name in args.tubs:
    src, start = tubs[name]
    tub = out / name
    if not tub.exists():
        held = {}
        def hold(k, f):     # the camera keeps sending position 800's image
            if 800 <= k < 1200:
                held.setdefault("f", f)
                return held["f"]
            return f
        copy_subset(src, tub, start, 2000, transform=hold)
    work = out / ("w-%s-%s" % (label, name))
    subprocess.run([sys.executable, "-m", "donkey_latref", "clean", str(tub), "--workdir", str(work), "--threads", "1", "--quiet"], check=True)
    sc = next(work.glob("*/scores.csv"))
    rows = list(csv.DictReader(open(sc)))
    f = np.array([int(r["anomaly"]) for r in rows]); idx = np.array([int(r["_index"]) for r in rows])
    outside = f.astype(bool) & ((idx < 795) | (idx >= 1205))
    print(label, name, "flagged", f.sum(), "frozen flagged", f[(idx >= 800) & (idx < 1200)].sum(), "outside", outside.sum(), [(int(idx[a]), int(idx[b-1])) for a, b in runs(outside)])
