"""The car's live tags on injected corruptions, with the PCC judged and without (the default).

    python docs/research/scripts/live_injected.py --models runs/live          # after live_new_drive.py
    python docs/research/scripts/live_injected.py --models runs/live --kinds wallhit,plastic --tubs tlz

A car's model is fitted on minutes of its track and then drives new laps. This takes the models
``live_new_drive.py`` makes (`latref clean --model-out` on a tub's first 2,000 live records, exported
int8), and drives the car's ``AnomalyDetector`` over 2,420 later live records of the same tub, in order,
with their recorded throttle, into which one kind of corruption is written the way `latref bench
detect` writes it (the same stretch lengths, placement off labelled events, and generators). Each
kind is driven twice: at the part's default signals (the PCC reported, not judged) and with the PCC
named; the default's drive is also read as the train filter reads its records: tagged, with a
physical rule in ``latref/rule`` (stuck, reversing, not driving, which the car reports but does not
tag), or reached back to by a rule's run (``train_filter.live_reached``). Columns: default / PCC
judged / left out of training. A stretch is caught when at least half of its frames are tagged;
the live tag lags the stretch by up to half the window, so short stretches are caught less often
live than offline whatever is judged. A tagged run touching no stretch (10 frames either side) nor
a labelled event is a false one; its frames are the clean frames tagged. Nothing is written into the tubs.
"""
import argparse
import contextlib
import io
import zlib
from pathlib import Path

import numpy as np

from donkey_latref.evaluation.detect_datasets import default_tubs_root

TUBS = {"office": ("ccloud_office_wood", 7000), "tlz": ("tlz_vinyl_blacktape", 3000),
        "yuki": ("yuki_carpet_dark", 2500)}
KINDS = ("wallhit", "plastic", "raindrop", "softdrop", "frozen", "frozen_noisy",
         "film_b", "drops_b", "softdrops_b", "crash_c", "blank_c")
N, N_CORRUPT, MARGIN = 2420, 220, 10


def spans(flags):
    f = np.concatenate([[False], np.asarray(flags, bool), [False]])
    d = np.flatnonzero(np.diff(f.astype(np.int8)))
    return list(zip(d[::2], d[1::2]))


def drive(frames, throttle, onnx, **settings):
    """(the part's tags, the frames donkey train leaves out: tagged, a rule recorded, or reached back
    to by a rule's run), bool per frame, over ``frames`` (RGB) with their ``throttle``."""
    from donkey_latref.onboard.detector import AnomalyDetector
    from donkey_latref.onboard.train_filter import live_reached
    part = AnomalyDetector(str(onnx), camera_size=(frames[0].shape[1], frames[0].shape[0], 3), report_rule=True,
                           **settings)
    out = [part.run(f, float(t)) for f, t in zip(frames, throttle)]
    reached = live_reached((k, r) for k, (_, _, r) in enumerate(out))
    tags = np.array([bool(a) for _, a, _ in out])
    return tags, tags | np.array([r is not None and (bool(r) or k in reached) for k, (_, _, r) in enumerate(out)])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", required=True, help="the --out folder of live_new_drive.py")
    ap.add_argument("--tubs", default="office,tlz,yuki")
    ap.add_argument("--kinds", default=",".join(KINDS))
    args = ap.parse_args(argv)
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401  (banner)
    import cv2
    from donkey_latref.evaluation import detect_datasets as dd
    from donkey_latref.offline.tub_frames import driven_throttles
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.onboard.detector import AnomalyDetector
    print("| tub | kind | stretches | caught: default (PCC not judged) / PCC judged / default's records left "
          "out of training | frames tagged in stretches | false runs | clean frames tagged |")
    print("|---|---|---|---|---|---|---|")
    totals = np.zeros(12, int)
    for key in args.tubs.split(","):
        name, first = TUBS[key]
        tub = default_tubs_root() / name
        onnx = Path(args.models) / ("%s-first2000.onnx" % name)
        index = open_tub(tub)
        rows = np.flatnonzero(index.live)[first:first + N]
        throttle = driven_throttles(index)[rows]
        clean = [cv2.cvtColor(cv2.imread(index.images[p]), cv2.COLOR_BGR2RGB) for p in rows]
        events = dd.natural_mask(tub, index.indexes[rows])
        judged = ",".join(("pcc",) + AnomalyDetector(str(onnx))._decision.image_signals)
        for kind in args.kinds.split(","):
            rng = dd._rng("live-injected", key, kind)
            stretches = dd.place_away(len(rows), dd.stretch_lengths(kind, N_CORRUPT, rng), rng, events)
            transform, _ = dd._corrupting_transform(kind, stretches, zlib.crc32(("%s-%s" % (key, kind)).encode()) % 10000)
            frames = [transform(k, f) for k, f in enumerate(clean)]
            truth = np.zeros(len(rows), bool)
            for a, b in stretches:
                truth[a:b] = True
            near = np.convolve(truth | events, np.ones(2 * MARGIN + 1), "same") > 0
            default, left_out = drive(frames, throttle, onnx)
            cells = []
            for tags in (default, drive(frames, throttle, onnx, signals=judged)[0], left_out):
                caught = sum(tags[a:b].mean() >= 0.5 for a, b in stretches)
                false = sum(1 for a, b in spans(tags) if not near[a:b].any())
                cells.append((caught, int(tags[truth].sum()), false, int(tags[~near].sum())))
            cells = np.array(cells).T                 # rows: caught, in stretches, false runs, clean tagged
            totals += cells.ravel()
            print("| %s | %s | %d (%d frames) | %s | %s of %d |" % (
                key, kind, len(stretches), truth.sum(), " | ".join(" / ".join(str(v) for v in row) for row in cells[:3]),
                " / ".join(str(v) for v in cells[3]), (~near).sum()), flush=True)
    print("| all | | | %s |" % " | ".join(" / ".join(str(v) for v in totals[i:i + 3]) for i in range(0, 12, 3)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
