"""Natural events on the shared real tubs: the default decision against the committed labels.

Prints, per tub and decision variant, the event-level metrics of ``latref eval`` against
``tests/data/events/<tub>.csv`` (source ``label``): event recall, false events and false frames
per 10,000 clean frames, boundary error, frame recall and precision. The variants:

* ``default``          - the shipped decision (physical rules + lens signals + PCC at its z);
* ``default, no PCC``  - the same without the autoencoder's term (what the CAE adds);
* ``rarity baseline``  - no rules: seven signals judged by how rare they are in their tub;
* ``leave-one-out``    - the rules' constants chosen on the other three tubs from a small grid
                         (most events caught with <= 1 false event and <= 100 false frames per
                         10,000 clean frames on each), then applied to the held-out tub.

Every tub is fitted once with the default training (``--steps``) under ``--out``; the signals are
cached there (``signals_<tub>.npz``), so a second run only re-decides.

    python benchmarks/natural_events.py --out runs/natural             # 4 fits: 15-20 min on 2 cores
    python benchmarks/natural_events.py --out runs/natural --steps 800 # a weaker CAE, faster

In-sample note: the default's rule constants were set with these four tubs and their labels in
view; the leave-one-out rows are the out-of-sample estimate.
"""
import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TUBS = ("ccloud_office_wood", "tlz_vinyl_blacktape", "cl3m3nt_cups_home", "yuki_carpet_dark")
GRID = {"stuck_share": (0.15, 0.2, 0.3), "stuck_frames": (10, 20), "stop_frames": (10, 20), "moving_share": (0.25, 0.5)}
MAX_FALSE_EVENTS, MAX_FALSE_FRAMES = 1.0, 100.0     # per 10,000 clean frames: the targets


def signals_of(tub, out, steps, seed):
    """Raw per-record signals and rule inputs of one tub under the default detector (cached)."""
    from donkey_latref.offline.thresholds import DecisionConfig
    from donkey_latref.onboard.driving import rule_constants
    cache = out / ("signals_%s.npz" % tub.name)
    if cache.is_file():
        z = dict(np.load(cache, allow_pickle=False))
        meta = json.loads(str(z.pop("meta")))
        # a cache from before the shake test, of a PCC weighed otherwise than today's default, or of rule
        # inputs computed under other constants (the frozen test's ring), is refitted
        if ("jitter" in z and meta.get("pcc_pixels", "all") == DecisionConfig().pcc_pixels
                and meta.get("rule_constants") == rule_constants()):
            return z, meta
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.training import TrainConfig
    t0 = time.perf_counter()
    det = LatrefDetector(train=TrainConfig(steps=steps, seed=seed))
    _, _, results = pipeline.fit([tub], det, workdir=out / "work", progress=False)
    r = results[0]
    z = dict({"indexes": r.indexes, "pcc": r.pcc}, **r.actions)        # the throttle and RULE_INPUTS
    z.update({"raw_" + k: v for k, v in (r.raw or {}).items()})
    meta = {"seconds": round(time.perf_counter() - t0, 1), "steps": steps, "pcc_pixels": det.decision_config.pcc_pixels,
            "rule_constants": rule_constants(),
            "pcc_median_clean": float(np.nanmedian(r.pcc[r.anomaly == 0]))}
    np.savez(cache, meta=json.dumps(meta), **z)
    return z, meta


def all_signals(tub, out, steps, seed):
    """The image signals beside the default's (brightness and colour), for the rarity variant."""
    cache = out / ("all_signals_%s.npz" % tub.name)
    if cache.is_file():
        return dict(np.load(cache))
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.features import image_signals, static_baselines, usable_groups
    from donkey_latref.offline.frame_cache import build_or_load
    from donkey_latref.offline.thresholds import DecisionConfig
    from donkey_latref.offline.tubs import open_tub, segments
    from donkey_latref.sidecar import sidecar_dir
    cfg = DecisionConfig()
    index = open_tub(tub)
    frames = build_or_load(index, FrameContract(), sidecar_dir(index.path, out / "work"), progress=False)
    live = np.flatnonzero(index.live)
    usable = frames.valid[live]
    groups = usable_groups(segments(index.indexes[live]), usable)
    pos = live[usable]
    base, spots_base = static_baselines(frames.frames, pos, groups, cfg.static_window, cfg.spots_own_window)
    v = image_signals(frames.frames, pos, groups, base, cfg.static_window, spots_window=cfg.spots_own_window,
                      spots_baseline=spots_base)
    z = {}
    for name, values in v.items():
        z[name] = np.full(len(live), np.nan)
        z[name][usable] = values
    np.savez(cache, **z)
    return z


def decide(z, extra, cfg, rules=True):
    from donkey_latref.offline.features import RULE_INPUTS
    from donkey_latref.offline.thresholds import decide as decide_tub
    from donkey_latref.offline.tubs import segments
    raw = {"pcc": z["pcc"]}
    for name in cfg.image_signals:
        raw[name] = extra[name] if name in extra else z["raw_" + name]
    actions = {k: z[k] for k in ("throttle",) + RULE_INPUTS if k in z} if rules else None
    return decide_tub(raw, segments(z["indexes"]), cfg, actions)["anomaly"]


def metrics(z, flags, tub):
    from donkey_latref.events import evaluate, read_events
    events = read_events(ROOT / "tests" / "data" / "events" / ("%s.csv" % tub))
    return evaluate(z["indexes"], flags, events, sources=["label"])


def ok(m):
    return m["false_events_per_10k"] <= MAX_FALSE_EVENTS and m["false_frames_per_10k"] <= MAX_FALSE_FRAMES


def leave_one_out(data, names):
    """For each held-out tub: the grid point chosen on the others, and its metrics on the held-out tub."""
    from donkey_latref.offline.thresholds import DecisionConfig
    keys = sorted(GRID)
    points = [dict(zip(keys, values)) for values in itertools.product(*(GRID[k] for k in keys))]
    scored = {}
    for point in points:
        cfg = DecisionConfig(**point)
        scored[json.dumps(point, sort_keys=True)] = {n: metrics(data[n], decide(data[n], {}, cfg), n) for n in names}
    default = DecisionConfig()
    out = {}
    for held in names:
        def merit(key):
            others = [scored[key][n] for n in names if n != held]
            recalls = [m["event_recall"] for m in others if np.isfinite(m["event_recall"])]
            feasible = all(ok(m) for m in others)
            closeness = -sum(abs(json.loads(key)[k] - getattr(default, k)) for k in keys)
            return (feasible, float(np.mean(recalls)) if recalls else 0.0, closeness)
        best = max(scored, key=merit)
        out[held] = (json.loads(best), scored[best][held])
    return out


def row(name, variant, m, extra=""):
    f = lambda v, fmt: (fmt % v) if v is not None and np.isfinite(v) else "-"      # noqa: E731
    return "| %s | %s | %d/%d | %s | %s | %s | %s | %s |%s" % (
        name, variant, m["n_caught"], m["n_events"], f(m["false_events_per_10k"], "%.1f"),
        f(m["false_frames_per_10k"], "%.0f"), f(m["boundary_error"], "%.1f"), f(m["frame_recall"], "%.2f"),
        f(m["frame_precision"], "%.2f"), extra)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="folder for the fits and cached signals")
    ap.add_argument("--tubs-root", default=str(ROOT.parent / "shared" / "tubs"))
    ap.add_argument("--steps", type=int, default=None, help="CAE training updates (default: the default's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from donkey_latref.offline.thresholds import ALL_SIGNALS, DecisionConfig
    if args.steps is None:
        from donkey_latref.offline.training import DEFAULT_STEPS
        args.steps = DEFAULT_STEPS
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    root = Path(args.tubs_root)
    names = [n for n in TUBS if (root / n).is_dir()]
    if not names:
        print("no shared tubs under %s" % root, file=sys.stderr)
        return 2
    data, extras, metas = {}, {}, {}
    for n in names:
        data[n], metas[n] = signals_of(root / n, out, args.steps, args.seed)
        extras[n] = all_signals(root / n, out, args.steps, args.seed)
    variants = [("default", DecisionConfig(), True),
                ("default, no PCC", DecisionConfig(pcc_z=1e6, short_pcc_z=1e6), True),
                ("rarity baseline", DecisionConfig(signals=ALL_SIGNALS, rules=()), False)]
    results = {n: {v: metrics(data[n], decide(data[n], {} if rules else extras[n], cfg, rules), n)
                   for v, cfg, rules in variants} for n in names}
    loo = leave_one_out(data, names)
    print("Natural events on the shared tubs (labels: tests/data/events, source=label; CAE: %d steps, seed %d)\n"
          % (args.steps, args.seed))
    print("| tub | decision | events caught | false events /10k | false frames /10k | boundary (frames) "
          "| frame recall | frame precision |")
    print("|---|---|---|---|---|---|---|---|")
    for n in names:
        for v, _, _ in variants:
            print(row(n, v + (" (in-sample)" if v == "default" else ""), results[n][v]))
        point, m = loo[n]
        print(row(n, "leave-one-out", m, " chosen on the others: %s" % json.dumps(point, sort_keys=True)))
    print("\nmedian PCC of the kept frames: %s" % ", ".join(
        "%s %.3f (fit %.0f s)" % (n, metas[n]["pcc_median_clean"], metas[n]["seconds"]) for n in names))
    if args.json:
        print(json.dumps({n: {"variants": {v: {k: results[n][v][k] for k in ("n_caught", "n_events",
                                                                          "false_events_per_10k",
                                                                          "false_frames_per_10k")}
                                           for v, _, _ in variants},
                              "leave_one_out": {"chosen": loo[n][0]}} for n in names}, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
