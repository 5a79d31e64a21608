"""The default decision on tubs recorded at other rates than 20 Hz: natural events and false events.

Each shared tub is fitted once (``--steps``, under ``--out``) and then judged as recorded three ways,
in memory, from its own frames and actions:

* ``20 Hz``      - as recorded;
* ``10 Hz``      - every other record (a drive loop at 10 Hz), record times 100 ms apart;
* ``40 Hz x2``   - each record twice, 25 ms apart (a 40 Hz loop over a camera that still delivers
                   20 images a second: donkeycar records the latest image on every loop).

Each is decided twice by ``tub_decision.decide_tub``: ``rate read`` (the record times are read:
``offline/frame_rate.py``) and ``taken as 20 Hz`` (the record times removed, as before the rate
was read). Prints events caught (``tests/data/events``, source ``label``, their records mapped to
the new ones), false events and false frames per 10,000 clean frames, per tub and in all.

    python benchmarks/frame_rate.py --out runs/rates --steps 800      # about 5 minutes on 2 cores

The detector (its CAE, its static baselines) is the one fitted at 20 Hz for every variant, so the
rows differ by the decision alone.
"""
import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TUBS = ("ccloud_office_wood", "tlz_vinyl_blacktape", "cl3m3nt_cups_home", "yuki_carpet_dark")
VARIANTS = (("20 Hz", 1, 1), ("10 Hz", 2, 1), ("40 Hz x2", 1, 2))     # (name, every, repeat)


def derived(tub, every, repeat):
    """(TubFrames of ``tub``'s live records as a loop at another rate records them, old -> new _index).

    Every ``every``-th live record of each gap-free stretch, each written ``repeat`` times, 50 /
    ``repeat`` ms apart; each stretch keeps a gap to the next (an erased run stays a cut); frames are
    copied into memory. The map takes an old _index to the new one of the kept record at or before it."""
    from donkey_latref.offline.frame_cache import FrameCache
    from donkey_latref.offline.tub_frames import TubFrames
    from donkey_latref.offline.tubs import TubIndex, segments
    idx = tub.index
    live = np.flatnonzero(idx.live)
    keep, first_new, base = [], [], 0
    for seg in segments(idx.indexes[live]):
        sel = live[seg][::every]
        keep.extend(sel.tolist())
        first_new.extend((base + repeat * np.arange(len(sel))).tolist())
        base += repeat * len(sel) + 1                            # one _index left out: a cut
    keep, first_new = np.asarray(keep, dtype=np.int64), np.asarray(first_new, dtype=np.int64)
    step = np.tile(np.arange(repeat), len(keep))
    rows = np.repeat(keep, repeat)
    index = TubIndex(path=idx.path, indexes=np.repeat(first_new, repeat) + step, positions=np.arange(len(rows)),
                     images=[idx.images[p] for p in rows], angles=idx.angles[rows], throttles=idx.throttles[rows],
                     drive_throttles=None if idx.drive_throttles is None else idx.drive_throttles[rows],
                     times=idx.times[rows] + step * (50.0 / repeat))
    cache = FrameCache(np.asarray(tub.cache.frames[rows]), tub.cache.valid[rows], {}, tub.cache.source_size, True,
                       tub.cache.source_depth)
    old = idx.indexes[keep]

    def to_new(i):
        return int(first_new[max(0, int(np.searchsorted(old, i, side="right")) - 1)])
    return TubFrames(index, cache), to_new


def judge(tub, det, events, to_new, repeat, rate_read):
    from donkey_latref.events import evaluate
    from donkey_latref.offline.tub_decision import decide_tub
    if not rate_read:
        tub = dataclasses.replace(tub, index=dataclasses.replace(tub.index, times=None))
    r = decide_tub(tub, det)
    mapped = [e._replace(first=to_new(e.first), last=to_new(e.last) + repeat - 1) for e in events]
    return evaluate(r.indexes, (r.anomaly == 1).astype(np.int8), mapped, margin=10)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="a folder for the fitted tubs' caches")
    ap.add_argument("--steps", type=int, default=800, help="CAE training steps per tub")
    ap.add_argument("--tubs", nargs="*", default=TUBS)
    ap.add_argument("--shared", default=str(ROOT.parent / "shared" / "tubs"))
    args = ap.parse_args(argv)
    from donkey_latref.events import read_events
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.training import TrainConfig
    out = Path(args.out)
    rows, totals = [], {}
    for name in args.tubs:
        t0 = time.perf_counter()
        det = LatrefDetector(train=TrainConfig(steps=args.steps, seed=0))
        det, tubs, _ = pipeline.fit([Path(args.shared) / name], det, workdir=out / "work", progress=False)
        events = [e for e in read_events(ROOT / "tests" / "data" / "events" / ("%s.csv" % name)) if e.source == "label"]
        for variant, every, repeat in VARIANTS:
            tub, to_new = derived(tubs[0], every, repeat)
            for rate_read in (True, False):
                r = judge(tub, det, events, to_new, repeat, rate_read)
                how = "rate read" if rate_read else "taken as 20 Hz"
                rows.append((name, variant, how, r))
                totals.setdefault((variant, how), np.zeros(3, int))[:] += [r["n_caught"], r["n_events"],
                                                                           r["false_events"]]
        print("%s: %.0f s" % (name, time.perf_counter() - t0), file=sys.stderr, flush=True)
    print("| tub | recorded | decision | events caught | false events /10k | false frames /10k |")
    print("|---|---|---|---|---|---|")
    for name, variant, how, r in rows:
        print("| %s | %s | %s | %d/%d | %.1f | %.0f |" % (name, variant, how, r["n_caught"], r["n_events"],
                                                         r["false_events_per_10k"], r["false_frames_per_10k"]))
    print()
    print("| recorded | decision | events caught (all tubs) | false events |")
    print("|---|---|---|---|")
    for (variant, how), (caught, n, false_events) in totals.items():
        print("| %s | %s | %d/%d | %d |" % (variant, how, caught, n, false_events))
    return 0


if __name__ == "__main__":
    sys.exit(main())
