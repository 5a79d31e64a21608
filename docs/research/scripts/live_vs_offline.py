"""How well do the car's live tags agree with the offline tags of the same tub?

Offline (`latref score`): PCC (and sharpness, for the fused signal) per live
record, a *centred* median filter per gap-free segment, the tub's label-free
decision. Live (the car's AnomalyDetector): the exported ONNX model on every
frame the camera gave, in recording order (soft-deleted records included - the
owner deleted them after the drive), a *trailing* median of the last W frames,
the decision calibrated on the training tubs (carried in the model). Frames are decoded with PIL for the live side (as
donkeycar's ImageListCamera replays them) and with OpenCV offline.

    python docs/research/scripts/live_vs_offline.py --tub ../shared/tubs/cl3m3nt_cups_home --epochs 15 [--json]
    python docs/research/scripts/live_vs_offline.py --tub ../shared/tubs/ccloud_office_wood --subset 4000:1500 --occlude 700:850
    ... --int8     # the car on the int8 export of the same model (what `latref export` writes by default)

Nothing is written into the tub: the frame cache and scores go to a temp dir.
"""
import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from donkey_latref.evaluation.detect_datasets import default_tubs_root

DEFAULT_TUB = default_tubs_root() / "cl3m3nt_cups_home"


def spans(flags):
    """[start, end) runs of True."""
    f = np.concatenate([[False], np.asarray(flags, bool), [False]])
    d = np.flatnonzero(np.diff(f.astype(np.int8)))
    return list(zip(d[::2], d[1::2]))


def compare(off, on, window):
    """Frame- and span-level agreement of live tags ``on`` with offline tags ``off`` (1/0, -1 unknown)."""
    both = (off >= 0) & (on >= 0)
    off_pos, on_pos = off[both] == 1, on[both] == 1
    out = {"agreement": float(np.mean(off[both] == on[both])), "frames_compared": int(both.sum()),
           "live_flagged": int((on == 1).sum()),
           "recall": float(np.mean(on_pos[off_pos])) if off_pos.any() else float("nan"),
           "precision": float(np.mean(off_pos[on_pos])) if on_pos.any() else float("nan")}
    # the trailing window reacts late: the shift that best aligns live with offline
    best_shift, best = 0, out["agreement"]
    for s in range(5, window + 1, 5):
        a, b = off[:len(off) - s], on[s:]
        m = (a >= 0) & (b >= 0)
        val = float(np.mean(a[m] == b[m]))
        if val > best:
            best_shift, best = s, val
    out["best_shift_frames"], out["agreement_at_best_shift"] = best_shift, best
    # an offline span of >= 20 frames is caught if live flags any of its frames or of the W/2 after it
    long_spans = [sp for sp in spans(off == 1) if sp[1] - sp[0] >= 20]
    out["offline_spans_ge20"] = len(long_spans)
    out["offline_spans_caught"] = int(sum(bool((on[a:min(len(on), b + window // 2)] == 1).any())
                                          for a, b in long_spans))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tub", default=str(DEFAULT_TUB))
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--subset", default=None, metavar="START:COUNT",
                    help="use COUNT records of the tub from START, copied to a temp tub")
    ap.add_argument("--occlude", default=None, metavar="A:B",
                    help="with --subset: corrupt subset positions A..B-1 (a known corruption)")
    ap.add_argument("--corruption", default="wall", choices=["wall", "plastic", "raindrop"],
                    help="what --occlude puts there: a close-up wall, plastic film or raindrops on the lens")
    ap.add_argument("--int8", action="store_true", help="the car runs the int8 export (`latref export`'s default; without it: --weights float32)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401
    from PIL import Image

    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.export import export_detector
    from donkey_latref.offline.training import TrainConfig
    from donkey_latref.onboard.detector import AnomalyDetector

    t0 = time.time()
    with tempfile.TemporaryDirectory() as work:
        tub_path, truth = args.tub, None
        if args.subset:
            from donkey_latref.evaluation.tub_subset import copy_subset, occlusion
            start, count = (int(v) for v in args.subset.split(":"))
            a, b = (int(v) for v in args.occlude.split(":")) if args.occlude else (0, 0)
            tub_path = str(Path(work) / Path(args.tub).name)
            if args.corruption == "wall":
                def corrupt(k, f):
                    return occlusion(f, seed=k)
            else:
                from donkey_latref.evaluation.corruptions import make_lens
                lens = make_lens(args.corruption, seed=0)

                def corrupt(k, f):
                    return lens.apply(f, k - a)
            copy_subset(args.tub, tub_path, start, count,
                        transform=lambda k, f: corrupt(k, f) if a <= k < b else f)
            truth = (a, b)
        det = LatrefDetector(train=TrainConfig(epochs=args.epochs, threads=args.threads))
        det, tubs, results = pipeline.fit([tub_path], det, workdir=work, progress=False)
        tub, res = tubs[0], results[0]
        window = det.decision_config.window
        onnx_path = export_detector(det, Path(work) / "detector.onnx", int8=args.int8)
        part = AnomalyDetector(str(onnx_path), threads=1)         # model's window, threshold, min_frames
        index = tub.index
        live_pcc = np.full(len(index), np.nan)
        live_signals = {}                                             # the part's image signals per frame
        live_tag = np.full(len(index), -1)
        for i, path in enumerate(index.images):                      # every frame, in recording order
            try:
                frame = np.asarray(Image.open(path).convert("RGB"))
            except (OSError, ValueError, AttributeError):
                frame = None                                          # a frame the camera did not give
            pcc, anomaly = part.run(frame)
            live_pcc[i] = np.nan if pcc is None else pcc
            if pcc is not None:
                for name, v in part.last_signals.items():
                    if name != "pcc":
                        live_signals.setdefault(name, np.full(len(index), np.nan))[i] = v
            live_tag[i] = -1 if anomaly is None else int(anomaly)
        fit_s = time.time() - t0

    from donkey_latref.offline.tubs import segments
    from donkey_latref.onboard.detector import causal_tags
    live_rows = np.flatnonzero(index.live)                           # offline scores live records only
    off = res.anomaly
    # (a) the car as it drove: every frame in recording order, soft-deleted crash runs included
    car = compare(off, live_tag[live_rows], window)
    # (b) the same frames as offline: live records only, the trailing filter restarted at every gap
    same = np.full(len(live_rows), -1)
    for seg in segments(index.indexes[live_rows]):
        signals = {name: v[live_rows][seg] for name, v in live_signals.items()}
        signals["pcc"] = live_pcc[live_rows][seg]
        same[seg] = causal_tags(signals, window, part.threshold, part.min_frames, signal=part.signal,
                                calibration=part.calibration)[1]
    filt = compare(off, same, window)
    pcc_diff = np.abs(live_pcc[live_rows] - res.pcc)
    onsets = None
    if truth and truth[1] > truth[0]:
        def first_last(tags):
            hit = np.flatnonzero(tags[truth[0]:] == 1) + truth[0]
            return (int(hit[0]), int(hit[-1])) if hit.size else (None, None)
        onsets = {"corrupted": [truth[0], truth[1] - 1], "offline_first_last": first_last(off),
                  "live_first_last": first_last(live_tag[live_rows])}
    result = {
        "tub": Path(args.tub).name, "records": int(len(index)), "live_records": int(len(live_rows)),
        "epochs": args.epochs, "window": window, "threshold": float(det.threshold_),
        "threshold_rule": det.decision_config.rule, "signal": part.signal, "model_id": det.model_id,
        "min_frames": part.min_frames,
        "offline_flagged": int((off == 1).sum()),
        "as_driven": car, "same_frames": filt, "agreement": car["agreement"],
        "pcc_abs_diff_median": float(np.nanmedian(pcc_diff)), "pcc_abs_diff_max": float(np.nanmax(pcc_diff)),
        "seconds": round(fit_s, 1), "subset": args.subset, "occlude": args.occlude, "onsets": onsets,
        "corruption": args.corruption if args.occlude else None, "int8": bool(args.int8),
    }
    if args.json:
        print(json.dumps(result, sort_keys=True))
        return 0
    print("%s: %d records (%d live), window %d, %s signal, PCC threshold %.4f (%s rule), %d epochs; "
          "offline flagged %d" % (result["tub"], result["records"], result["live_records"], window, part.signal,
                                  result["threshold"], result["threshold_rule"], args.epochs,
                                  result["offline_flagged"]))
    print("%-44s %9s %9s %8s %9s %6s %11s" % ("live tags vs offline tags", "agreement", "flagged", "recall",
                                              "precision", "lag", "agree@lag"))
    for name, m in (("as driven (all frames, deleted included)", car),
                    ("same frames (live records, per segment)", filt)):
        print("%-44s %9.3f %9d %8.3f %9.3f %6d %11.3f" % (name, m["agreement"], m["live_flagged"], m["recall"],
                                                          m["precision"], m["best_shift_frames"],
                                                          m["agreement_at_best_shift"]))
        print("%-44s offline spans >= 20 frames: %d, caught live: %d" % ("", m["offline_spans_ge20"],
                                                                         m["offline_spans_caught"]))
    if onsets:
        print("%s at positions %s: offline flags %s .. %s, live flags %s .. %s"
              % (args.corruption, onsets["corrupted"], onsets["offline_first_last"][0], onsets["offline_first_last"][1],
                 onsets["live_first_last"][0], onsets["live_first_last"][1]))
    print("per-frame PCC live (PIL decode) vs offline (OpenCV decode): |diff| median %.2e, max %.2e"
          % (result["pcc_abs_diff_median"], result["pcc_abs_diff_max"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
