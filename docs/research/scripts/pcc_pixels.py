"""How the PCC's pixels are weighed, on a copy `camera_overlays.py` made (its saved model and cache).

    python docs/research/scripts/camera_overlays.py yuki fisheye --out runs/overlays
    python docs/research/scripts/pcc_pixels.py runs/overlays/yuki-fisheye

Per variant of the PCC (plain: eq. 8; centred: frame and reconstruction less the copy's mean frame;
masked: pixels whose standard deviation over the copy is under 0.2 of the median left out; weighted:
each pixel weighed by its standard deviation, the default since 2026-12-24) it prints the median,
the robust sigma of the 100-frame median, the largest PCC term as a share of its threshold at 100
and at 20 frames (1.0 flags), the frames the PCC alone would flag, and what a blank camera (sensor
noise on black and on grey) scores through the same model. Research only (2026-12-24 log).
"""
import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))


def weighted(a, b, w):
    from donkey_latref.onboard.pcc import pcc
    return pcc(a, b, w / w.sum())


def main():
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.thresholds import DecisionConfig, fused_terms, smooth_segments
    from donkey_latref.onboard.pcc import pcc
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("copy", help="a folder camera_overlays.py wrote (latref/model, latref/cache)")
    args = ap.parse_args()
    side = Path(args.copy) / "latref"
    det = LatrefDetector.load(side / "model")
    frames = np.asarray(np.memmap(side / "cache" / "frames_64x64.u8", np.uint8, "r").reshape(-1, 64, 64, 3))
    x = frames.astype(np.float32).transpose(0, 3, 1, 2) / 255.0
    rec = det.reconstruct(frames)
    mean, std = x.mean(0, keepdims=True), x.std(0)
    gray = std.mean(0)
    mask = np.broadcast_to((gray > 0.2 * np.median(gray)).astype(np.float64), (3, 64, 64))
    variants = {"plain": lambda a, b: pcc(a, b), "centred": lambda a, b: pcc(a - mean, b - mean),
                "masked": lambda a, b: weighted(a, b, mask), "weighted": lambda a, b: weighted(a, b, std)}
    cfg = DecisionConfig()
    rng = np.random.RandomState(0)
    blanks = [np.clip(level + rng.randn(20, 64, 64, 3) * 3, 0, 255).astype(np.uint8) for level in (8, 128)]
    print("masked share of pixels %.3f" % (1 - mask.mean()))
    for name, f in variants.items():
        v = np.asarray(f(x, rec), float)
        seg = [slice(0, len(v))]
        long_, short = smooth_segments(v, seg, cfg.window), smooth_segments(v, seg, cfg.short_window)
        tl = fused_terms({"pcc": long_}, cfg)["pcc"]
        ts = fused_terms({"pcc": short}, cfg, cfg.short_z_for)["pcc"]
        flagged = np.flatnonzero(np.fmin(tl, ts) < -cfg.z)
        med = np.median(long_)
        sigma = 1.4826 * np.median(np.abs(long_ - med))
        blank = [float(np.median(f(b.astype(np.float32).transpose(0, 3, 1, 2) / 255.0, det.reconstruct(b))))
                 for b in blanks]
        print("%-8s median %.3f sigma %.4f  largest term / threshold: 100 frames %.2f, 20 frames %.2f  "
              "flagged %d %s  blank camera: dark %.3f grey %.3f"
              % (name, med, sigma, -np.nanmin(tl) / cfg.z, -np.nanmin(ts) / cfg.z, len(flagged),
                 "(%d-%d)" % (flagged.min(), flagged.max()) if len(flagged) else "", blank[0], blank[1]))


if __name__ == "__main__":
    main()
