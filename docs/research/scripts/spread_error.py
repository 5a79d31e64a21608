"""Each signal's spread widened by its sampling error on few windows: grids and short tubs, before and after.

    python docs/research/scripts/spread_error.py --k 0 1.16 --natural runs/natural GRID [GRID ...]
    python docs/research/scripts/spread_error.py --k 0 0.5 --constant-pcc runs/lo/injected

A tub's robust spread (1.4826 x MAD) of a 100-frame median curve is read off about n / 100
independent values, and the MAD's relative standard error is about 1.16 / sqrt(n) for a normal
variable. The variant judges every signal's fused term against sigma x (1 + K / sqrt(n / window))
(n: the curve's finite reference values; window: the scale's, 100 or 20; the 40-frame medians that
grow a run count as the long scale's, for ``fused_terms`` is not told which curve it judges); the
summed lens evidence is re-scaled by its own spread and is not widened; K = 0 is the default. Per K
it prints the pooled injected numbers of each grid (``rules_redecide.injected``) and, with
``--natural``, ``benchmarks/tub_length.py``'s short-tub table of the four shared tubs, read from its
``signals_<tub>.npz`` as they are (run ``benchmarks/natural_events.py`` first to refresh them).
``--constant-pcc``: a grid folder with datasets but no cells gets rules_redecide's caches with the
PCC held at 0.9 (its term then never flags; at the default's z it all but never decides): it writes
a stand-in cell (``cells/<dataset>/latref-constantpcc-s0.json``) that rules_redecide then reads as
the dataset's cell, so use it only on folders without cells of their own (it skips a dataset that
has one).
"""
import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parents[2] / "benchmarks"))
import rules_redecide as rr  # noqa: E402


def widened_terms(k):
    """``thresholds.fused_terms`` with each sigma widened by its sampling error (K = ``k``)."""
    from donkey_latref.offline import thresholds as T
    from donkey_latref.onboard.image_signals import DIRECTIONS

    def fused_terms(curves, cfg, z_for=None, reference=None):
        short = getattr(z_for, "__func__", None) is T.DecisionConfig.short_z_for
        window = cfg.short_window if short else cfg.window
        out = {}
        for name, curve in curves.items():
            zn = (z_for or cfg.z_for)(name)
            s = np.asarray(curve, dtype=np.float64)
            med, sigma = T.robust_stats(s, reference)
            if not np.isfinite(med):
                med, sigma = 0.0, 0.0
            n = int(np.isfinite(s if reference is None else s[np.asarray(reference, bool)]).sum())
            if n:
                sigma *= 1.0 + k / math.sqrt(max(n / float(window), 1.0))
            z = (s - med) / max(sigma, cfg.floor(name) / zn)
            out[name] = {"low": z, "high": -z, "both": -np.abs(z)}[DIRECTIONS[name]] * (cfg.z / zn)
        return out
    return fused_terms


def constant_pcc_caches(out, cfg):
    """rules_redecide's caches for a grid folder without cells: a stand-in cell whose PCC is 0.9."""
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline import pipeline
    for name, meta, home in rr.injected_datasets(out):
        cells = Path(out) / "cells" / name
        if (home / "rules_inputs.npz").is_file() or list(cells.glob("latref-*-s0.json")):
            continue
        tub = pipeline.load_tubs([home / "tub"], FrameContract(), None, progress=False)[0]
        indexes = tub.index.indexes[np.flatnonzero(tub.index.live)].tolist()
        cells.mkdir(parents=True, exist_ok=True)
        (cells / "latref-constantpcc-s0.json").write_text(json.dumps(
            {"curves": {"latref": {"indexes": indexes, "score": [0.9] * len(indexes), "flagged": []}}}))
        rr.dataset_inputs(out, name, cfg)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("grids", nargs="*")
    ap.add_argument("--k", type=float, nargs="+", default=[0.0, 1.16])
    ap.add_argument("--natural", help="benchmarks/natural_events.py's --out: the short-tub table too")
    ap.add_argument("--constant-pcc", action="store_true", help="grids without cells: the PCC held at 0.9")
    args = ap.parse_args(argv)
    from donkey_latref.events import read_events
    from donkey_latref.offline import thresholds as T
    import tub_length
    cfg = T.DecisionConfig()
    if args.constant_pcc:
        for out in args.grids:
            constant_pcc_caches(out, cfg)
    default_terms = T.fused_terms
    for k in args.k:
        T.fused_terms = widened_terms(k) if k else default_terms
        print("K = %g" % k)
        for out in args.grids:
            print(" ", Path(out).name)
            rr.injected(out, cfg)
        if args.natural:
            for name in rr.TUBS:
                path = Path(args.natural) / ("signals_%s.npz" % name)
                if not path.is_file():
                    continue
                z = {key: v for key, v in np.load(path).items() if key != "meta"}
                events = read_events(rr.ROOT / "tests" / "data" / "events" / ("%s.csv" % name))
                for length in (500, 1000, 1500, 2000):
                    fe, ff, clean, caught, nev = tub_length.piece_metrics(z, events, length, cfg)
                    print("  %-22s pieces of %4d: %d false events (%.1f / 10k clean), events %d/%d"
                          % (name, length, fe, 1e4 * fe / max(clean, 1), caught, nev))
    T.fused_terms = default_terms


if __name__ == "__main__":
    main()
