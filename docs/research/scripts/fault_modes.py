"""Stretches caught per fault mode of the camera-fault families, with and without the `unwritten` rule.

    python docs/research/scripts/fault_modes.py GRID [GRID ...]

Per finished ``latref bench detect`` grid of families C to F (method ``latref``, seed 0): each
dataset re-decided from ``rules_redecide.py``'s cache (``rules_inputs.npz``, computed again when the
rules' constants changed) with every rule input, and again without ``unwritten`` (the default before
that rule, but with the later ``hunting`` rule on both ways); each stretch's mode read off its look (``mode=...``); a stretch is caught when half its
frames are flagged. Prints, per grid and mode, the stretches caught without -> with the rule, and per
dataset the frames the rule names and the typical values' sharpness spread both ways (a copy's spread
read without its broken frames).
"""
import argparse
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import rules_redecide as rr  # noqa: E402


def decided(z, cfg, rule_on):
    from donkey_latref.offline.features import RULE_INPUTS
    from donkey_latref.offline.thresholds import decide
    from donkey_latref.offline.tubs import segments
    raw = dict({"pcc": z["pcc"]}, **{n: z["raw_" + n] for n in cfg.image_signals})
    keys = [k for k in ("throttle",) + RULE_INPUTS if k in z and (rule_on or k != "unwritten")]
    r = decide(raw, segments(z["indexes"]), cfg, {k: z[k] for k in keys})
    ref = r["rules"]["reference"]
    s = r["smoothed"]["sharpness"][ref]
    med = np.nanmedian(s)
    return r["anomaly"] == 1, 1.4826 * np.nanmedian(np.abs(s - med)), r["rules"]["masks"]["unwritten"]


def main(argv=None):
    from donkey_latref.offline.thresholds import DecisionConfig
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("grids", nargs="+")
    args = ap.parse_args(argv)
    cfg = DecisionConfig()
    for grid in args.grids:
        per = {}
        for name, meta, _ in rr.injected_datasets(grid):
            if not meta.get("stretches") or "mode=" not in meta["stretches"][0]["look"]:
                continue                                   # not a camera-fault family's dataset
            z = rr.dataset_inputs(grid, name, cfg)
            rows = np.zeros(len(meta["truth"]), bool)
            deleted = set(meta.get("deleted", []))
            live = np.array([i for i in range(len(rows)) if i not in deleted])
            got = {}
            for rule_on in (False, True):
                flags, spread, named = decided(z, cfg, rule_on)
                frames = rows.copy()
                frames[z["indexes"].astype(int)] = flags
                got[rule_on] = (frames, spread, int(named.sum()))
            print("  %-28s unwritten frames %4d, sharpness spread %.3f -> %.3f" % (
                name, got[True][2], got[False][1], got[True][1]))
            for s in meta["stretches"]:
                m = re.search(r"mode='?([a-z_]+)", s["look"])
                mode = m.group(1) if m else "?"
                sel = live[s["start"]:s["end"]]            # stretches count live records
                k = per.setdefault(mode, [0, 0, 0])
                k[0] += 1
                k[1] += int(got[False][0][sel].mean() >= 0.5)
                k[2] += int(got[True][0][sel].mean() >= 0.5)
        print(Path(grid).name, ", ".join("%s %d -> %d of %d" % (m, v[1], v[2], v[0]) for m, v in sorted(per.items())))


if __name__ == "__main__":
    main()
