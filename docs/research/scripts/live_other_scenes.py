"""How many clean frames does the car tag on a part of the track its model was not fitted on?

    python docs/research/scripts/live_other_scenes.py [--tub ../shared/tubs/tlz_vinyl_blacktape] [--epochs 2]

The car judges every signal against the calibration of the training tubs (docs/research/), so a
model fitted on one part of a drive meets scenes it has not seen on another. This fits the default
on N frames of a real tub (``--fit``, several sizes), exports it, runs the car's ``AnomalyDetector``
over 1,000 clean frames from elsewhere in the same tub, and prints the frames tagged - with every
signal the model was calibrated with, and with each one left out - for the model's own window and a
20-frame one. Nothing is corrupted: every tag is a false one. Nothing is written to the tub.
"""
import argparse
import contextlib
import io
import logging
import tempfile
from pathlib import Path

import numpy as np

from donkey_latref.evaluation.detect_datasets import default_tubs_root



def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tub", default=str(default_tubs_root() / "tlz_vinyl_blacktape"))
    ap.add_argument("--fit", nargs="+", default=["0:300", "1300:1500"], metavar="START:COUNT",
                    help="live records the model is fitted on (each a model of its own)")
    ap.add_argument("--drive", default="300:1000", metavar="START:COUNT", help="the clean frames the car sees")
    ap.add_argument("--epochs", type=int, default=2, help="CAE epochs (the image signals decide clean frames)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401  (banner)
    import cv2
    from donkey_latref.evaluation.tub_subset import copy_subset
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.export import export_detector
    from donkey_latref.offline.training import TrainConfig
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.onboard.detector import AnomalyDetector
    index = open_tub(args.tub)
    live = np.flatnonzero(index.live)
    start, count = (int(v) for v in args.drive.split(":"))
    frames = [cv2.cvtColor(cv2.imread(index.images[i]), cv2.COLOR_BGR2RGB) for i in live[start:start + count]]
    print("| fitted on | window | tags, every signal | tags with one signal left out |")
    print("|---|---|---|---|")
    for fit in args.fit:
        a, n = (int(v) for v in fit.split(":"))
        with tempfile.TemporaryDirectory() as tmp:
            copy_subset(args.tub, Path(tmp) / "train", start=a, count=n)
            det = LatrefDetector(train=TrainConfig(epochs=args.epochs, threads=1))
            pipeline.fit([Path(tmp) / "train"], det, progress=False)
            onnx = str(export_detector(det, Path(tmp) / "detector.onnx"))
            signals = [s for s in det.calibration_ if s in ("pcc",) + det.decision_config.image_signals]
            for window in (det.decision_config.window, 20):
                def tags(subset=None):
                    part = AnomalyDetector(onnx, window=window, min_frames=window // 2,
                                           signals=",".join(signals if subset is None else subset))
                    return sum(bool(part.run(f)[1]) for f in frames)
                without = ["%s %d" % (s, tags([t for t in signals if t != s])) for s in signals if s != "pcc"]
                print("| records %d-%d | %d | %d of %d | %s |" % (live[a], live[a + n - 1], window, tags(), len(frames),
                                                                  ", ".join(without)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
