"""The car's live tags in the first seconds after it starts: the part started afresh at many points of
a tub's later clean driving, as a car is switched on wherever it stands.

    python docs/research/scripts/live_fresh_starts.py --out runs/live     # office, tlz, yuki; --min-frames 50 100

The models are live_new_drive.py's (a tub's first 2,000 live records, `latref clean --model-out`,
exported int8). From every ``--every``-th live record after them the car's `AnomalyDetector` starts
fresh (a new part, as at power-on) and sees ``--frames`` records in order with their throttle. Per
``min_frames`` (LATREF_MIN_FRAMES; half the 100-frame window was the default, a full one is): starts with a tag in
their first 100 frames, in frames 100 to 200, and the signals behind them. yuki's labelled stops are
left out of the counts (a start whose 200 frames touch one is skipped).
"""
import argparse
import collections
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from live_new_drive import ROOT, model_for, verdicts  # noqa: E402

from donkey_latref.evaluation.detect_datasets import default_tubs_root  # noqa: E402

TUBS = (("ccloud_office_wood", 2000), ("tlz_vinyl_blacktape", 2000), ("yuki_carpet_dark", 2000))


def starts(tub, onnx, fitted, every, frames, min_frames):
    """{min_frames: [(tagged in the first 100, tagged in 100..frames, signals behind)]} per start."""
    import cv2
    from donkey_latref.events import read_events
    from donkey_latref.offline.tub_frames import driven_throttles
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.onboard.detector import AnomalyDetector
    index = open_tub(tub)
    live = np.flatnonzero(index.live)
    throttle = driven_throttles(index)
    labels = ROOT / "tests" / "data" / "events" / ("%s.csv" % tub.name)
    events = [e for e in read_events(labels) if e.kind != "clean"] if labels.is_file() else []
    out = collections.defaultdict(list)
    for first in range(fitted + 500, len(live) - frames, every):
        span = live[first:first + frames]
        idx = index.indexes[span]
        if any(e.first - 10 <= idx[-1] and idx[0] <= e.last + 10 for e in events):
            continue
        images = [cv2.cvtColor(cv2.imread(index.images[p]), cv2.COLOR_BGR2RGB) for p in span]
        for mf in min_frames:
            part = AnomalyDetector(str(onnx), camera_size=(images[0].shape[1], images[0].shape[0], 3),
                                   report_rule=True, min_frames=mf)
            tags, behind = [], collections.Counter()
            for p, frame in zip(span, images):
                _, tag, _ = part.run(frame, float(throttle[p]))
                tags.append(bool(tag))
                if tag:
                    behind.update(verdicts(part) or {"rules"})
            t = np.asarray(tags)
            out[mf].append((int(t[:100].sum()), int(t[100:].sum()), dict(behind)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="folder for the copies and models (live_new_drive.py's)")
    ap.add_argument("--every", type=int, default=250, help="live records between starts")
    ap.add_argument("--frames", type=int, default=200, help="records driven from each start")
    ap.add_argument("--min-frames", type=int, nargs="+", default=[50, 100])
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    root = default_tubs_root()
    print("| tub | min_frames | starts | tagged in frames 0-99 | in 100-199 | tagged frames 0-99 / 100-199 | signals |")
    print("|---|---|---|---|---|---|---|")
    for name, n in TUBS:
        tub = root / name
        onnx = model_for(tub, n, out)
        res = starts(tub, onnx, n, args.every, args.frames, args.min_frames)
        for mf in args.min_frames:
            rows = res[mf]
            behind = collections.Counter()
            for _, _, b in rows:
                behind.update(b)
            print("| %s | %d | %d | %d | %d | %d / %d | %s |" % (
                name, mf, len(rows), sum(1 for a, _, _ in rows if a), sum(1 for _, b, _ in rows if b),
                sum(a for a, _, _ in rows), sum(b for _, b, _ in rows),
                ", ".join("%s %d" % kv for kv in behind.most_common()) or "-"))
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
