"""Injected corruptions on the shared real tubs, per kind: the table of docs/results.md.

Reads a finished ``latref bench detect`` run under OUT (method ``latref``, seed 0) and prints two
markdown tables over its datasets injected into real tubs (not the simulator's nor natural ones):
per dataset, the stretches caught, frame recall, precision, false events, the false runs and the
natural-event frames flagged; then per injected kind, pooled over the datasets: frame recall,
precision (flags within 10 frames of a labelled natural event left out), stretches caught, false
events and false frames per 10,000 clean frames.

    latref bench detect --profile quick --methods latref --seeds 1 --threads 1 --no-figures --out runs/bench
    python benchmarks/injected_targets.py runs/bench
    latref bench detect --profile injected --methods latref --seeds 1 --threads 1 --no-figures --out runs/injected
    python benchmarks/injected_targets.py runs/injected
    latref bench detect --profile heldout --draws 2 --methods latref --seeds 1 --threads 1 --no-figures \
        --out runs/heldout
    python benchmarks/injected_targets.py runs/heldout      # the lens kinds written apart: out of sample
    latref bench detect --profile heldout_b --draws 2 --methods latref --seeds 1 --threads 1 --no-figures \
        --out runs/heldout_b
    python benchmarks/injected_targets.py runs/heldout_b    # the second family written apart (film, drops)
    latref bench detect --profile heldout_c --draws 4 --methods latref --seeds 1 --threads 1 --no-figures \
        --out runs/heldout_c
    python benchmarks/injected_targets.py runs/heldout_c    # the third (crashes, frozen and blank cameras)
    latref bench detect --profile heldout_d --draws 4 --methods latref --seeds 1 --threads 1 --no-figures \
        --out runs/heldout_d
    python benchmarks/injected_targets.py runs/heldout_d    # the fourth (camera glitches)
    latref bench detect --profile heldout_e --draws 4 --methods latref --seeds 1 --threads 1 --no-figures \
        --out runs/heldout_e
    python benchmarks/injected_targets.py runs/heldout_e    # the fifth (capture-path faults)
    latref bench detect --profile heldout_f --draws 4 --methods latref --seeds 1 --threads 1 --no-figures \
        --out runs/heldout_f
    python benchmarks/injected_targets.py runs/heldout_f    # the sixth (stream, shutter, pipeline, sensor)
    latref bench detect --profile heldout_g --draws 4 --methods latref --seeds 1 --threads 1 --no-figures \
        --out runs/heldout_g
    python benchmarks/injected_targets.py runs/heldout_g    # the seventh (power, mount, heat and light, capture)
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

from donkey_latref.evaluation.detect_datasets import (ALL_INJECTED, BENCH_VERSION, EVENT_MARGIN, NATURAL, Dataset,
                                                      dataset_events, split_name)
from donkey_latref.events import evaluate


def summary(out):
    out = Path(out)
    rows, pooled = [], {}
    for cdir in sorted(p for p in (out / "cells").iterdir() if p.is_dir()):
        # the dataset's newest seed-0 cell of this bench (a reused --out keeps older cells beside it)
        cells = [json.load(open(f)) for f in sorted(cdir.glob("latref-*-s0.json"), key=lambda f: f.stat().st_mtime)]
        cells = [c for c in cells if c.get("bench_version") == BENCH_VERSION and "latref" in c.get("curves", {})]
        if not cells:
            continue
        c = cells[-1]
        name, kind = c["dataset"], c["kind"]
        meta = json.load(open(out / "data" / name / "dataset.json"))
        if kind not in ALL_INJECTED or split_name(name)[0] == "sim":
            continue              # the natural-events and simulator datasets a profile may hold beside them
        truth = np.asarray(meta["truth"], bool)
        ds = Dataset(name, kind, out / "data" / name / "tub", truth, meta)
        cu = c["curves"]["latref"]
        indexes = np.asarray(cu["indexes"], int)                      # the judged records' _index
        flags = np.zeros(len(indexes), np.int8)
        flags[np.asarray(cu["flagged"], int)] = 1
        ev = dataset_events(ds)
        r = evaluate(indexes, flags, ev, margin=EVENT_MARGIN)
        nat = np.zeros(len(truth), bool)
        for e in ev:
            if e.kind == NATURAL:
                nat[max(0, e.first - EVENT_MARGIN):e.last + EVENT_MARGIN + 1] = True
        truth, nat = truth[indexes], nat[indexes]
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
    for k in ALL_INJECTED:
        if k in pooled:
            p = pooled[k]
            print("| %s | %d | %.3f (%d/%d) | %.3f | %d/%d | %.1f (%d in %d) | %.0f |" % (
                k, p["tubs"], p["tp"] / p["pos"], p["tp"], p["pos"], p["tp"] / p["fl"] if p["fl"] else float("nan"),
                p["caught"], p["ev"], 1e4 * p["fe"] / p["clean"], p["fe"], p["clean"], 1e4 * p["ff"] / p["clean"]))
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", help="the --out folder of a finished `latref bench detect` run")
    return summary(ap.parse_args(argv).out)


if __name__ == "__main__":
    sys.exit(main())
