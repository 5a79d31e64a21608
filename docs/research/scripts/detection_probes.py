"""Three probes of issue #20's misses, none shipped (docs/research/2026-12-22-detection-probes.md).

``smudge``   - a soft-drop signal: each frame's local-contrast map against the same place on other
               laps (nearest frames by a 16x16 normalised thumbnail, none within 5 s), optionally
               aligned by the best of 25 shifts of +-2 px; the 1-s mean deficit's lowest 5 % of pixels.
               Prints, per tub or dataset, the smoothed signal's median and robust sigma, the median
               over each injected stretch (relative to the median) and the lowest clean value.
``frozen``   - a noise-proof frozen camera: runs of a normalised-view change < LIMIT from the previous
               frame while driven forward. Prints each injected stretch's coverage and the clean runs.
``progress`` - the ``stuck`` rule with the view's progress computed another way (a coarse area-resized
               view, or another PROGRESS_EPS). Prints each stretch's and labelled event's coverage.

An argument with a "/" is a dataset built by ``latref bench detect`` (DIR/dataset.json + DIR/tub),
anything else the name of a shared tub (../shared/tubs, or $LATREF_SHARED_TUBS) (labels from tests/data/events/).

    python docs/research/scripts/detection_probes.py smudge --align --stat min OUT/data/*-softdrop tlz_vinyl_blacktape
    python docs/research/scripts/detection_probes.py frozen OUT/data/*-frozen_noisy cl3m3nt_cups_home
    python docs/research/scripts/detection_probes.py progress --coarse 16 OUT/data/*-wallhit ccloud_office_wood
"""
import argparse
import json
import logging
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
SIZE, THUMB, EXCLUDE, WINDOW, SHARE, SHIFT = 32, 16, 100, 20, 0.05, 2


class Source(object):
    """The usable frames of a dataset or a shared tub, with their groups, truth and labelled events."""

    def __init__(self, arg, workdir):
        from donkey_latref.contract import FrameContract
        from donkey_latref.evaluation.detect_datasets import default_tubs_root
        from donkey_latref.events import read_events
        from donkey_latref.offline.features import usable_groups
        from donkey_latref.offline.frame_cache import build_or_load
        from donkey_latref.offline.tubs import open_tub, segments
        from donkey_latref.sidecar import sidecar_dir
        home = Path(arg)
        self.name = home.name
        truth, self.events = None, []
        if "/" in arg:
            truth = np.asarray(json.loads((home / "dataset.json").read_text())["truth"], bool)
            index = open_tub(home / "tub")
        else:
            index = open_tub(default_tubs_root() / arg)
            self.events = read_events(ROOT / "tests" / "data" / "events" / ("%s.csv" % arg))
        cache = build_or_load(index, FrameContract(), sidecar_dir(index.path, Path(workdir)), progress=False)
        live = np.flatnonzero(index.live)
        usable = cache.valid[live]
        self.positions = live[usable]
        self.groups = usable_groups(segments(index.indexes[live]), usable)
        self.frames = np.asarray(cache.frames[self.positions])
        self.indexes = index.indexes[self.positions]
        self.throttle = np.asarray(index.drive_throttles, float)[self.positions]
        self.truth = truth[self.positions] if truth is not None else np.zeros(len(self.positions), bool)

    def clean(self, margin=40):
        """Frames more than ``margin`` from an injected stretch and 10 from a labelled event."""
        keep = ~np.convolve(self.truth, np.ones(2 * margin + 1), "same").astype(bool)
        for e in self.events:
            keep &= ~((self.indexes >= e.first - 10) & (self.indexes <= e.last + 10))
        return keep

    def stretches(self):
        from donkey_latref.onboard.driving import runs
        return runs(self.truth)

    def motion(self):
        """The physical rules' inputs as the decision computes them: (progress, repeat, jitter),
        the gap-free segments and the throttle profile (None without one)."""
        from donkey_latref.offline.features import motion_signals
        from donkey_latref.offline.tubs import segments
        from donkey_latref.onboard.driving import ThrottleProfile
        got = motion_signals(self.frames, np.arange(len(self.frames)), self.groups)
        progress, repeat, jitter = got["progress"], got["repeat"], got["jitter"]
        return progress, repeat, jitter, segments(self.indexes), ThrottleProfile.learn(self.throttle)


def source_parser(doc):
    """The command line every probe of ``Source`` s shares: the sources and a workdir for the frame caches
    (``doc``: the probe's docstring, its first line the description)."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("sources", nargs="+", help="bench dataset folders (OUT/data/NAME) or shared tub names")
    ap.add_argument("--workdir", default="runs/probes")
    return ap


def _gray(frame):
    import cv2
    return cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)


def contrast_map(frame):
    import cv2
    g = cv2.resize(_gray(frame), (SIZE, SIZE), interpolation=cv2.INTER_AREA).astype(np.float32)
    m = cv2.GaussianBlur(g, (0, 0), 1.0)
    return np.log1p(np.sqrt(np.maximum(cv2.GaussianBlur((g - m) ** 2, (0, 0), 1.0), 0)))


def thumbnail(frame):
    import cv2
    t = cv2.resize(_gray(frame), (THUMB, THUMB), interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
    return (t - t.mean()) / (t.std() + 2.0)


def neighbours(thumbs, k):
    n, sq, rows = len(thumbs), (thumbs ** 2).sum(1), np.arange(len(thumbs))
    out = np.empty((n, k), np.int64)
    for s in range(0, n, 1024):
        i = rows[s:s + 1024]
        d = sq[i, None] + sq[None, :] - 2.0 * thumbs[i] @ thumbs.T
        d[np.abs(i[:, None] - rows[None, :]) < EXCLUDE] = np.inf
        out[i] = np.argpartition(d, k - 1, axis=1)[:, :k]
    return out


def deficits(maps, near, align, stat):
    n, h, w = maps.shape
    padded = np.pad(maps, ((0, 0), (SHIFT, SHIFT), (SHIFT, SHIFT)), mode="edge")
    out = np.empty_like(maps)
    reduce = {"median": lambda a: np.median(a, axis=0), "min": lambda a: a.min(axis=0)}[stat]
    for i in range(n):
        nb = near[i]
        if not align:
            out[i] = maps[i] - reduce(maps[nb])
            continue
        best, chosen = None, None
        for dy in range(-SHIFT, SHIFT + 1):
            for dx in range(-SHIFT, SHIFT + 1):
                cand = padded[nb, SHIFT + dy:SHIFT + dy + h, SHIFT + dx:SHIFT + dx + w]
                cost = np.abs(cand - maps[i]).mean(axis=(1, 2))
                if best is None:
                    best, chosen = cost, cand.copy()
                else:
                    better = cost < best
                    best, chosen[better] = np.where(better, cost, best), cand[better]
        out[i] = maps[i] - reduce(chosen)
    return out


def running_mean(maps, groups):
    out = np.empty_like(maps)
    for g in groups:
        part = maps[g].astype(np.float64)
        c = np.concatenate([np.zeros((1,) + part.shape[1:]), np.cumsum(part, axis=0)])
        a = np.clip(np.arange(len(part)) - WINDOW // 2, 0, None)
        b = np.clip(a + WINDOW, None, len(part))
        a = np.clip(b - WINDOW, 0, None)
        out[g] = (c[b] - c[a]) / (b - a)[:, None, None]
    return out


def smudge(src, args):
    from donkey_latref.offline.thresholds import robust_stats, smooth_segments
    from donkey_latref.offline.tubs import segments
    maps = np.stack([contrast_map(f) for f in src.frames])
    near = neighbours(np.stack([thumbnail(f) for f in src.frames]), args.neighbours)
    mean = running_mean(deficits(maps, near, args.align, args.stat), src.groups).reshape(len(maps), -1)
    k = int(SHARE * mean.shape[1])
    value = np.partition(mean, k - 1, axis=1)[:, :k].mean(axis=1)
    sm = smooth_segments(value, segments(src.indexes), 100)
    med, sigma = robust_stats(sm)
    stretch = [round(float(np.nanmedian(sm[a:b])) - med, 3) for a, b in src.stretches()]
    print("%-22s median %.3f sigma %.3f stretches %s lowest clean %.3f"
          % (src.name, med, sigma, stretch, float(np.nanmin(sm[src.clean()])) - med))


def frozen(src, args):
    from donkey_latref.onboard import driving
    views = [driving.normalised_view(_gray(f)) for f in src.frames]
    change = np.array([np.nan] + [driving.view_progress(a, b) for a, b in zip(views, views[1:])])
    profile = driving.ThrottleProfile.learn(src.throttle)
    fwd = profile.forward(src.throttle, 0.1) if profile else np.ones(len(change), bool)
    with np.errstate(invalid="ignore"):
        found = [(a, b) for a, b in driving.runs((change < args.limit) & fwd) if b - a >= args.frames]
    flag = np.zeros(len(change), bool)
    for a, b in found:
        flag[max(0, a - 1):b] = True
    clean = src.clean(margin=0)
    print("%-22s stretches %s clean runs %s" % (src.name, [round(float(flag[a:b].mean()), 2) for a, b in src.stretches()],
                                              [(int(src.indexes[a]), b - a) for a, b in found if clean[a:b].all()]))


def progress(src, args):
    import cv2
    from donkey_latref.offline.tubs import segments
    from donkey_latref.onboard import driving
    driving.PROGRESS_EPS = args.eps

    def view(frame):
        if not args.coarse:
            return driving.normalised_view(_gray(frame))
        b = cv2.resize(_gray(frame), (args.coarse, args.coarse), interpolation=cv2.INTER_AREA).astype(np.float32)
        return (b - b.mean()) / (b.std() + args.eps)
    views = [view(f) for f in src.frames]
    p = np.full(len(views), np.nan)
    for g in src.groups:
        for i in range(g.start + driving.PROGRESS_LAG, g.stop):
            p[i] = driving.view_progress(views[i - driving.PROGRESS_LAG], views[i])
    masks = driving.rule_masks(p, np.full(len(p), 9.0), src.throttle, segments(src.indexes))[0]
    stuck = masks["stuck"]
    events = [round(float(stuck[(src.indexes >= e.first) & (src.indexes <= e.last)].mean()), 2) for e in src.events
              if e.source == "label" and e.kind != "clean" and ((src.indexes >= e.first) & (src.indexes <= e.last)).any()]
    clean = src.clean(margin=0)
    print("%-22s stretches %s events %s clean stuck runs %s"
          % (src.name, [round(float(stuck[a:b].mean()), 2) for a, b in src.stretches()], events,
             [(int(src.indexes[a]), b - a) for a, b in driving.runs(stuck) if clean[a:b].all()]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("probe", choices=("smudge", "frozen", "progress"))
    ap.add_argument("sources", nargs="+")
    ap.add_argument("--workdir", default="runs/probes", help="frame caches of the shared tubs go here")
    ap.add_argument("--align", action="store_true", help="smudge: align each neighbour by the best shift")
    ap.add_argument("--stat", choices=("median", "min"), default="median", help="smudge: over the neighbours")
    ap.add_argument("--neighbours", type=int, default=7)
    ap.add_argument("--limit", type=float, default=0.005, help="frozen: the view change that is no change")
    ap.add_argument("--frames", type=int, default=10, help="frozen: the shortest run")
    ap.add_argument("--coarse", type=int, default=0, help="progress: compare SIZE x SIZE area-resized views")
    ap.add_argument("--eps", type=float, default=2.0, help="progress: PROGRESS_EPS")
    args = ap.parse_args(argv)
    logging.disable(logging.INFO)
    for arg in args.sources:
        {"smudge": smudge, "frozen": frozen, "progress": progress}[args.probe](Source(arg, args.workdir), args)


if __name__ == "__main__":
    main()
