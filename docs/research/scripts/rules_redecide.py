"""Re-decide a finished injected grid and the natural tubs, physical rules included, under settings.

    python docs/research/scripts/rules_redecide.py OUT --natural runs/natural \
        --set judged_share=1.0 judged_share=0.75 judged_share=0.5

``latref bench redecide`` re-decides from the image signals alone (no actions, so no rules); this
re-decides the way ``latref clean`` does. Per injected dataset of ``OUT`` (a finished ``latref
bench detect`` run, method ``latref``, seed 0) it reads the cell's PCC, computes the image signals
with baselines fitted on the dataset's own tub and the rules' inputs, caches them beside the
dataset (``rules_inputs.npz``), and checks that the default decision gives the cell's own flags.
Per natural tub it re-decides ``benchmarks/natural_events.py``'s cached signals under ``--natural``.
Each ``--set name=value`` is one ``DecisionConfig`` field changed from the default; prints per
setting the pooled recall, precision and stretches per injected kind (as
``benchmarks/injected_targets.py``) and the event numbers of each natural tub.
"""
import argparse
import dataclasses
import glob
import json
import sys
from pathlib import Path

import numpy as np

from donkey_latref.offline.features import RULE_INPUTS

ROOT = Path(__file__).resolve().parents[3]
TUBS = ("ccloud_office_wood", "tlz_vinyl_blacktape", "cl3m3nt_cups_home", "yuki_carpet_dark")


def dataset_inputs(out, name, cfg):
    """{indexes, pcc, raw_<signal>, the rules' inputs (``RULE_INPUTS``), throttle, cell_flags} of one dataset."""
    from donkey_latref.onboard.driving import rule_constants
    home = Path(out) / "data" / name
    cache = home / "rules_inputs.npz"
    constants = json.dumps(rule_constants(), sort_keys=True)
    if cache.is_file():
        z = dict(np.load(cache))
        if str(z.pop("rule_constants", "")) == constants:   # inputs of other constants (the ring) are recomputed
            return z
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.features import image_signals, motion_signals, usable_groups
    from donkey_latref.offline.tub_decision import fit_static_baselines
    from donkey_latref.offline.tub_frames import driven_throttles
    from donkey_latref.offline.tubs import segments
    tub = pipeline.load_tubs([home / "tub"], FrameContract(), None, progress=False)[0]
    live = np.flatnonzero(tub.index.live)
    indexes, ok = tub.index.indexes[live], tub.cache.valid[live]
    usable = live[ok]
    groups = usable_groups(segments(indexes), ok)
    base, spots_base = fit_static_baselines([tub], cfg.static_window, cfg.spots_window)
    values = image_signals(tub.cache.frames, usable, groups, base, cfg.static_window, centred=cfg.static_centred,
                           spots_window=cfg.spots_own_window, spots_baseline=spots_base)
    z = {"indexes": indexes, "throttle": driven_throttles(tub.index)[live]}
    for key, v in list(("raw_" + n, values[n]) for n in cfg.image_signals) + list(
            motion_signals(tub.cache.frames, usable, groups).items()):
        z[key] = np.full(len(live), np.nan)
        z[key][ok] = v
    cells = glob.glob(str(Path(out) / "cells" / name / "latref-*-s0.json"))
    cell = max(cells, key=lambda p: Path(p).stat().st_mtime)         # the newest default cell
    curve = json.loads(Path(cell).read_text())["curves"]["latref"]
    if curve.get("indexes", indexes.tolist()) != indexes.tolist():
        raise SystemExit("%s: the cell judged other records than the tub's live ones" % name)
    z["pcc"] = np.array([np.nan if x is None else x for x in curve["score"]], float)
    z["cell_flags"] = np.zeros(len(indexes), bool)
    z["cell_flags"][curve["flagged"]] = True
    np.savez(cache, rule_constants=constants, **z)
    return z


def decide(z, cfg):
    from donkey_latref.offline.thresholds import decide as decide_tub
    from donkey_latref.offline.tubs import segments
    raw = dict({"pcc": z["pcc"]}, **{n: z["raw_" + n] for n in cfg.image_signals})
    actions = {k: z[k] for k in ("throttle",) + RULE_INPUTS if k in z}
    return decide_tub(raw, segments(z["indexes"]), cfg, actions)["anomaly"] == 1


def counts(name, meta, tub, z, flags):
    """[frames flagged in a stretch, stretch frames, flagged frames off the natural events, stretches
    caught, stretches, false events] of one dataset's flags (as ``benchmarks/injected_targets.py``);
    ``tub``: its copy (where its events are cached)."""
    from donkey_latref.evaluation.detect_datasets import EVENT_MARGIN, NATURAL, Dataset, dataset_events
    from donkey_latref.events import evaluate
    truth = np.asarray(meta["truth"], bool)
    events = dataset_events(Dataset(name, meta["kind"], tub, truth, meta))
    r = evaluate(z["indexes"], flags.astype(np.int8), events, margin=EVENT_MARGIN)
    near = np.zeros(len(truth), bool)
    for e in events:
        if e.kind == NATURAL:
            near[max(0, e.first - EVENT_MARGIN):e.last + EVENT_MARGIN + 1] = True
    t, near = truth[z["indexes"]], near[z["indexes"]]
    per = r["per_kind"].get(meta["kind"], {})
    return np.array([int((flags & t).sum()), int(t.sum()), int((flags & ~near).sum()), per.get("n_caught", 0),
                     per.get("n_events", 0), r["false_events"]], int)


def pooled_line(total):
    tp, pos, fl, caught, n, fe = total
    return "recall %.3f (%d/%d) precision %.3f stretches %d/%d false events %d" % (
        tp / pos, tp, pos, tp / fl if fl else float("nan"), caught, n, fe)


def injected_datasets(out):
    """(name, dataset.json's content, its folder) of every injected real-tub dataset of a grid, in name order."""
    from donkey_latref.evaluation.detect_datasets import ALL_INJECTED, split_name
    for f in sorted(glob.glob(str(Path(out) / "data" / "*" / "dataset.json"))):
        meta = json.loads(Path(f).read_text())
        name = Path(f).parent.name
        if meta.get("kind") in ALL_INJECTED and split_name(name)[0] != "sim":
            yield name, meta, Path(f).parent


def injected(out, cfg, check=False):
    from donkey_latref.evaluation.detect_datasets import ALL_INJECTED
    pooled = {}
    for name, meta, home in injected_datasets(out):
        kind = meta["kind"]
        z = dataset_inputs(out, name, cfg)
        flags = decide(z, cfg)
        if check and not np.array_equal(flags, z["cell_flags"]):
            other = int((flags != z["cell_flags"]).sum())
            print("  %s: the default gives %d frames other than its cell" % (name, other))
        pooled[kind] = pooled.get(kind, 0) + counts(name, meta, home / "tub", z, flags)
    for kind in ALL_INJECTED:
        if kind in pooled:
            print("  %-13s %s" % (kind, pooled_line(pooled[kind])))


def natural(root, cfg):
    from donkey_latref.events import evaluate, read_events
    from donkey_latref.offline.tubs import segments
    from donkey_latref.offline.thresholds import decide as decide_tub
    for tub in TUBS:
        path = Path(root) / ("signals_%s.npz" % tub)
        if not path.is_file():
            continue
        z = dict(np.load(path))
        from donkey_latref.onboard.driving import rule_constants
        if json.loads(str(z.get("meta", "{}"))).get("rule_constants") != rule_constants():
            print("  %-20s its cached rule inputs are of other rules: rerun benchmarks/natural_events.py" % tub)
            continue
        raw = dict({"pcc": z["pcc"]}, **{n: z["raw_" + n] for n in cfg.image_signals})
        actions = {k: z[k] for k in ("throttle",) + RULE_INPUTS if k in z}
        flags = decide_tub(raw, segments(z["indexes"]), cfg, actions)["anomaly"]
        events = [e for e in read_events(ROOT / "tests" / "data" / "events" / ("%s.csv" % tub)) if e.source == "label"]
        r = evaluate(z["indexes"], flags.astype(np.int8), events, margin=10)
        print("  %-20s events %d/%d false events %d false frames %d" % (tub, r["n_caught"], r["n_events"],
                                                                      r["false_events"], r["false_frames"]))


def main(argv=None):
    from donkey_latref.offline.thresholds import DecisionConfig
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out")
    ap.add_argument("--natural", help="benchmarks/natural_events.py's --out (its signals_<tub>.npz)")
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE")
    args = ap.parse_args(argv)
    base = DecisionConfig()
    settings = [("default", base)]
    for item in args.set:
        name, value = item.split("=", 1)
        kind = type(getattr(base, name))
        settings.append((item, dataclasses.replace(base, **{name: kind(value)})))
    for label, cfg in settings:
        print(label, flush=True)
        injected(args.out, cfg, check=label == "default")
        if args.natural:
            natural(args.natural, cfg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
