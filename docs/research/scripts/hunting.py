"""The `hunting` rule (a frame's light turning back three times within a second), measured three ways.

    python docs/research/scripts/hunting.py clean ../shared/tubs/* --workdir runs/cache
    python docs/research/scripts/hunting.py redecide runs/heldout_e runs/heldout_g
    python docs/research/scripts/hunting.py light-only runs/lo injected:2 heldout:2 heldout_c:4 ...

``clean``: per tub, the largest step (``HUNT_STEP``) at which the rule would name any of its records
(bisection), and the records it names at the shipped step: how close clean driving comes to it.
``redecide``: each dataset of a finished ``latref bench detect`` grid (method ``latref``, seed 0)
re-decided from ``rules_redecide.py``'s cache with and without the rule: pooled recall, precision,
stretches and false events per kind, stretches caught per fault mode where they differ, and the
frames the rule adds per dataset. ``light-only``: the rule from the light alone (no training, no
other signal) on every dataset of a profile's grid, built under OUT as the bench builds them: the
frames it names in the corrupted stretches, within 30 frames of one, and farther.
"""
import argparse
import dataclasses
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _lights(tub_path, workdir=None):
    """(_index of the live records, light_level per record: NaN where unusable) of one tub."""
    import cv2
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline import pipeline
    from donkey_latref.onboard.driving import light_level
    tub = pipeline.load_tubs([Path(tub_path)], FrameContract(), workdir, progress=False)[0]
    live = np.flatnonzero(tub.index.live)
    light = np.full(len(live), np.nan)
    for k, i in enumerate(live):
        if tub.cache.valid[i]:
            light[k] = light_level(cv2.cvtColor(tub.cache.frames[i], cv2.COLOR_RGB2GRAY))
    return tub.index.indexes[live], light


def clean(args):
    from donkey_latref.offline.tubs import segments
    from donkey_latref.onboard import driving
    shipped = driving.HUNT_STEP
    for path in args.tubs:
        idx, light = _lights(path, args.workdir)
        segs = segments(idx)
        named = driving.hunting_mask(light, segs)
        lo, hi = 0.0, 1.0
        for _ in range(14):
            driving.HUNT_STEP = (lo + hi) / 2
            lo, hi = (driving.HUNT_STEP, hi) if driving.hunting_mask(light, segs, hold=0).any() else (lo, driving.HUNT_STEP)
        driving.HUNT_STEP = shipped
        print("%-22s %6d records: three turns within a second by %.3f at most; at the step %.2f the rule names %d"
              % (Path(path).name, len(idx), lo, shipped, int(named.sum())), flush=True)


def redecide(args):
    import rules_redecide as rr
    from donkey_latref.offline.thresholds import DecisionConfig
    from donkey_latref.onboard import driving
    with_rule = DecisionConfig()
    without = dataclasses.replace(with_rule, rules=tuple(r for r in driving.RULES if r != "hunting"))
    for out in args.grids:
        print(out)
        pooled, modes = {}, {}
        for name, meta, home in rr.injected_datasets(out):
            z = rr.dataset_inputs(out, name, with_rule)
            flags = {}
            for label, cfg in (("without", without), ("with", with_rule)):
                flags[label] = rr.decide(z, cfg)
                key = (meta["kind"], label)
                pooled[key] = pooled.get(key, 0) + rr.counts(name, meta, home / "tub", z, flags[label])
                for look in meta.get("stretches", []):         # live positions, as the cell's records
                    mode = re.search(r"mode='(\w+)'", look["look"])
                    caught = modes.setdefault((mode.group(1) if mode else meta["kind"], label), [0, 0])
                    caught[0] += int(flags[label][look["start"]:look["end"]].mean() >= 0.5)
                    caught[1] += 1
            extra = flags["with"] & ~flags["without"]
            if extra.any():
                truth = np.asarray(meta["truth"], bool)[z["indexes"]]
                print("   %s: %d frames more, %d of them in a stretch" % (name, extra.sum(), (extra & truth).sum()))
        for (kind, label), c in sorted(pooled.items()):
            print("  %-16s %-8s %s" % (kind, label, rr.pooled_line(c)))
        for mode in sorted(set(m for m, _ in modes)):
            a, b = modes[(mode, "without")], modes[(mode, "with")]
            if a != b:
                print("  mode %-20s %d/%d -> %d/%d" % (mode, a[0], a[1], b[0], b[1]))


def light_only(args):
    from donkey_latref.evaluation import detect_datasets as dd
    from donkey_latref.offline.tubs import segments
    from donkey_latref.onboard import driving
    root = dd.default_tubs_root()
    for spec in args.profiles:
        pname, draws = spec.split(":")
        profile = dd.PROFILES[pname]
        totals = {}
        for name in dd.dataset_names(root, int(draws), profile.kinds):
            ds = dd.build_dataset(name, profile, Path(args.out) / pname, root)
            if isinstance(ds, dict):
                continue
            idx, light = _lights(ds.tub)
            named = driving.hunting_mask(light, segments(idx))
            truth = np.asarray(ds.truth, bool)
            live = np.setdiff1d(np.arange(len(truth)), np.asarray(ds.info.get("deleted", []), int))
            inside = truth[live]
            near = inside.copy()
            for edge in np.flatnonzero(np.diff(np.concatenate(([0], inside.astype(int), [0])))):
                near[max(0, edge - 30):edge + 30] = True
            c = totals.setdefault(ds.kind, np.zeros(4, int))
            c += [int((named & inside).sum()), int(inside.sum()), int((named & near & ~inside).sum()),
                  int((named & ~near).sum())]
            if (named & ~inside).any():
                print("   %s: %d in, %d near, %d far" % (name, (named & inside).sum(), (named & near & ~inside).sum(),
                                                       (named & ~near).sum()), flush=True)
        for kind, c in totals.items():
            print("%s %-14s names %d of %d stretch frames, %d within 30 of one, %d farther"
                  % (pname, kind, c[0], c[1], c[2], c[3]), flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    p = sub.add_parser("clean")
    p.add_argument("tubs", nargs="+")
    p.add_argument("--workdir", help="where read-only tubs' frame caches go")
    p.set_defaults(run=clean)
    p = sub.add_parser("redecide")
    p.add_argument("grids", nargs="+")
    p.set_defaults(run=redecide)
    p = sub.add_parser("light-only")
    p.add_argument("out")
    p.add_argument("profiles", nargs="+", metavar="PROFILE:DRAWS")
    p.set_defaults(run=light_only)
    args = ap.parse_args(argv)
    args.run(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
