"""How close clean driving comes to each lens term's threshold, the summed lens evidence included.

    python docs/research/scripts/lens_margins.py --natural runs/natural [--datasets OUT]

Per shared tub (``benchmarks/natural_events.py``'s cached signals under ``--natural``): over the
frames where the static signals are judged and more than 20 frames from a labelled event, the most
anomalous value of each lens term (sharpness, static, spots at the long scale, and their summed
evidence, ``thresholds.lens_term``) as a share of its threshold (1.0 = it would flag). With
``--datasets OUT`` (a finished ``latref bench detect`` run, ``rules_redecide.py``'s caches beside its
datasets) it adds, per film and drop dataset, the summed evidence's median over the injected stretch
and its most anomalous clean value, in the same units.
"""
import argparse
import glob
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
TUBS = ("ccloud_office_wood", "tlz_vinyl_blacktape", "cl3m3nt_cups_home", "yuki_carpet_dark")


def lens_terms(z, cfg):
    """({signal: its term / threshold}, judged) of one tub's cached signals, as ``thresholds.decide``."""
    from donkey_latref.offline.thresholds import fused_terms, lens_judged, lens_term, smooth_segments
    from donkey_latref.offline.tubs import segments
    from donkey_latref.onboard import driving
    segs = segments(z["indexes"])
    _, moving, _, _ = driving.rule_masks(z["progress"], z["repeat"], z["throttle"], segs, cfg.rule_params(),
                                         active=cfg.active_rules, jitter=z["jitter"], unwritten=z.get("unwritten"))
    judged = lens_judged(moving, segs, cfg)
    names = cfg.lens_signals
    terms = fused_terms({n: smooth_segments(z["raw_" + n], segs, cfg.window, hold=n in cfg.hold_edges)
                         for n in names}, cfg)
    out = {n: terms[n] / cfg.z for n in names}
    out["lens"] = lens_term(terms, cfg, judged) / cfg.z
    return out, judged


def main(argv=None):
    from donkey_latref.events import read_events
    from donkey_latref.offline.thresholds import DecisionConfig
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--natural", required=True, help="benchmarks/natural_events.py's --out")
    ap.add_argument("--datasets", help="a finished `latref bench detect` run (rules_redecide.py's caches)")
    args = ap.parse_args(argv)
    cfg = DecisionConfig()
    print("lowest clean value of each lens term, as a share of its threshold (1.0 flags)")
    for tub in TUBS:
        path = Path(args.natural) / ("signals_%s.npz" % tub)
        if not path.is_file():
            continue
        z = dict(np.load(path))
        terms, judged = lens_terms(z, cfg)
        near = np.zeros(len(judged), bool)
        for e in read_events(ROOT / "tests" / "data" / "events" / ("%s.csv" % tub)):
            if e.source == "label":
                near |= (z["indexes"] >= e.first - 20) & (z["indexes"] <= e.last + 20)
        ok = judged & ~near
        print("  %-20s %5d frames  %s" % (tub, ok.sum(), "  ".join(
            "%s %.2f" % (n, -np.nanmin(v[ok])) for n, v in terms.items())))
    if args.datasets:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from rules_redecide import dataset_inputs
        print("summed lens evidence on the injected datasets: the stretch's median / the lowest clean value")
        for f in sorted(glob.glob(str(Path(args.datasets) / "data" / "*" / "dataset.json"))):
            meta = json.loads(Path(f).read_text())
            if meta.get("kind") not in ("plastic", "raindrop", "softdrop") or meta["name"].startswith("sim"):
                continue
            z = dataset_inputs(args.datasets, meta["name"], cfg)
            lens = lens_terms(z, cfg)[0]["lens"]
            truth = np.asarray(meta["truth"], bool)[z["indexes"]]
            clean = ~np.convolve(truth, np.ones(81), "same").astype(bool)
            inside = lens[truth][np.isfinite(lens[truth])]
            print("  %-22s %5s / %.2f" % (meta["name"], "%.2f" % -np.median(inside) if inside.size else "-",
                                          -np.nanmin(lens[clean])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
