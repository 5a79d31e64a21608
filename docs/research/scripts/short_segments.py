"""Segments shorter than the 100-frame window, three ways, on finished grids and the natural tubs.

    python docs/research/scripts/short_segments.py MODE runs/injected runs/heldout runs/heldout_b runs/natural

MODE ``shipped``: the default (such a segment gets no 100-frame value: the 1-s scale and the rules
judge it); ``cut``: its cut median judged as a full window, and counted in the spread (the default
before); ``spread``: judged as a full window, but the spread read off full segments only. Per grid
dataset whose flags differ from its cell's (the decision that ran the grid), the injected frames
caught and the other frames flagged before -> after; then the pooled numbers
(``rules_redecide.injected``) or each natural tub's events (``rules_redecide.natural``).
"""
import glob
import json
import sys
from pathlib import Path

import numpy as np

import rules_redecide as rr
from donkey_latref.offline import thresholds as T

MODE = sys.argv[1]
if MODE not in ("shipped", "cut", "spread"):
    raise SystemExit(__doc__)
shipped_smooth, shipped_reference, shipped_decide = T.smooth_segments, T.driving_reference, T.decide
state = {}


def cut_smooth(values, segments, window, hold=False, full=False):
    return shipped_smooth(values, segments, window, hold)


def full_reference(ruled, window):
    keep = shipped_reference(ruled, window).copy()
    full = np.zeros(len(keep), bool)
    for s in state["segments"]:
        if s.stop - s.start >= window:
            full[s] = True
    return keep & full if (keep & full).sum() >= window else keep


def decide(raw, segments, cfg, actions=None):
    state["segments"] = segments
    return shipped_decide(raw, segments, cfg, actions)


if MODE != "shipped":
    T.smooth_segments, T.decide = cut_smooth, decide
if MODE == "spread":
    T.driving_reference = full_reference
cfg = T.DecisionConfig()
for out in sys.argv[2:]:
    print(out, MODE)
    if glob.glob(str(Path(out) / "signals_*.npz")):
        rr.natural(out, cfg)
        continue
    for f in sorted(glob.glob(str(Path(out) / "data" / "*" / "dataset.json"))):
        meta = json.loads(Path(f).read_text())
        name = meta["name"]
        if meta["kind"] == "natural" or name.startswith("sim"):
            continue
        z = rr.dataset_inputs(out, name, cfg)
        after, before = rr.decide(z, cfg), z["cell_flags"]
        t = np.asarray(meta["truth"], bool)[z["indexes"]]
        if (after != before).any():
            print("  %-22s injected frames caught %d -> %d, other frames flagged %d -> %d (of %d injected)"
                  % (name, (before & t).sum(), (after & t).sum(), (before & ~t).sum(), (after & ~t).sum(), t.sum()))
    rr.injected(out, cfg)
