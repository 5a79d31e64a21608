"""A frozen camera's repeats looked for among the last ``RING`` frames, and in part of a frame.

    python docs/research/scripts/ring_repeats.py GRID [GRID ...] [--natural runs/natural] [--without ring|bands]

Per finished ``latref bench detect`` grid (method ``latref``, seed 0) and per full shared tub of
``benchmarks/natural_events.py``'s cache: the frozen test's input recomputed from the frames both
ways, the rest of the rules' inputs from ``rules_redecide.py``'s cache, and the whole decision
re-decided with each. ``--without ring`` (the default): ``gray_motion`` to the previous frame against
``driving.repeat_motion``; ``--without bands``: the whole frame's ``gray_motion`` to the last ``RING``
frames (the newest it repeats, else the smallest: the frozen test before a torn frame counted)
against ``driving.repeat_motion``. Prints the frames that change per dataset (and any dataset whose
cell neither way reproduces) and the pooled numbers per kind, as ``rules_redecide.py``.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import rules_redecide as rr  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]


def repeats(tub_dir, workdir=None, without="ring"):
    """(the repeat without ``without``, the product's repeat) per live record of a tub, NaN where
    unreadable; ``workdir`` holds the frame cache of a read-only tub."""
    import cv2
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.features import motion_signals
    from donkey_latref.onboard.driving import FROZEN_DIFF, RING, gray_motion
    tub = pipeline.load_tubs([Path(tub_dir)], FrameContract(), workdir, progress=False)[0]
    live = np.flatnonzero(tub.index.live)
    ok = tub.cache.valid[live]
    usable = live[ok]
    one, ring = np.full(len(live), np.nan), np.full(len(live), np.nan)
    # the ring's: the product's own (the repeat is read whatever the gap, so one group will do)
    ring[ok] = motion_signals(tub.cache.frames, usable, [slice(0, len(usable))])["repeat"]
    earlier = []
    for k in np.flatnonzero(ok):
        gray = cv2.cvtColor(np.asarray(tub.cache.frames[live[k]]), cv2.COLOR_RGB2GRAY)
        if earlier and without == "ring":
            one[k] = gray_motion(earlier[-1], gray)
        elif earlier:                           # the whole frame against the ring, newest first
            changes = [gray_motion(prev, gray) for prev in reversed(earlier)]
            hit = [d for d in changes if d < FROZEN_DIFF]
            one[k] = hit[0] if hit else min(changes)
        earlier = (earlier + [gray])[-RING:]
    return tub.index.indexes[live], one, ring


def main(argv=None):
    from donkey_latref.offline.thresholds import DecisionConfig
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("grids", nargs="*")
    ap.add_argument("--natural", help="benchmarks/natural_events.py's --out (its signals_<tub>.npz)")
    ap.add_argument("--without", choices=("ring", "bands"), default="ring",
                    help="the frozen test to compare the product's with: without the ring, or without the bands")
    args = ap.parse_args(argv)
    cfg = DecisionConfig()
    for out in args.grids:
        pooled = {}
        for name, meta, home in rr.injected_datasets(out):
            kind = meta["kind"]
            z = rr.dataset_inputs(out, name, cfg)
            indexes, one, ring = repeats(home / "tub", without=args.without)
            if not np.array_equal(indexes, z["indexes"]):
                raise SystemExit("%s: other records than the cache's" % name)
            before = rr.decide(dict(z, repeat=one), cfg)
            after = rr.decide(dict(z, repeat=ring), cfg)
            if not (np.array_equal(before, z["cell_flags"]) or np.array_equal(after, z["cell_flags"])):
                print("  %s: neither way gives the cell's flags (%d and %d frames other)" % (
                    name, int((before != z["cell_flags"]).sum()), int((after != z["cell_flags"]).sum())))
            if (before != after).any():
                changed = np.flatnonzero(before != after)
                truth = np.asarray(meta["truth"], bool)[z["indexes"]]
                print("  %s: %d frames change: %d flagged more (%d corrupted), %d less (%d corrupted), _index %d-%d"
                      % (name, len(changed), int((after & ~before).sum()), int((after & ~before & truth).sum()),
                         int((before & ~after).sum()), int((before & ~after & truth).sum()),
                         z["indexes"][changed[0]], z["indexes"][changed[-1]]))
            totals = pooled.setdefault(kind, [0, 0])
            totals[0] = totals[0] + rr.counts(name, meta, home / "tub", z, before)
            totals[1] = totals[1] + rr.counts(name, meta, home / "tub", z, after)
        for kind, (before, after) in pooled.items():
            print("  %-13s before %s" % (kind, rr.pooled_line(before)))
            print("  %-13s after  %s" % (kind, rr.pooled_line(after)))
    if args.natural:
        from donkey_latref.evaluation.detect_datasets import default_tubs_root
        from donkey_latref.events import evaluate, read_events
        for tub in rr.TUBS:
            path = Path(args.natural) / ("signals_%s.npz" % tub)
            if not path.is_file():
                continue
            z = dict(np.load(path))
            indexes, one, ring = repeats(default_tubs_root() / tub, Path(args.natural) / "work", args.without)
            keep = np.isin(indexes, z["indexes"])
            if not np.array_equal(indexes[keep], z["indexes"]):
                raise SystemExit("%s: other records than the cache's" % tub)
            events = [e for e in read_events(ROOT / "tests" / "data" / "events" / ("%s.csv" % tub))
                      if e.source == "label"]
            for label, rep in (("before", one[keep]), ("after", ring[keep])):
                flags = rr.decide(dict(z, repeat=rep), cfg)
                r = evaluate(z["indexes"], flags.astype(np.int8), events, margin=10)
                print("  %-20s %-6s events %d/%d false events %d false frames %d flagged %d" % (
                    tub, label, r["n_caught"], r["n_events"], r["false_events"], r["false_frames"], int(flags.sum())))


if __name__ == "__main__":
    sys.exit(main())
