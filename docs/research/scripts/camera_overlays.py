"""Camera-borne structure drawn on every frame of a shared tub's first records, then `latref clean`.

    python docs/research/scripts/camera_overlays.py TUB OVERLAY [--out DIR] [--count 3000]

TUB: office, tlz, cups or yuki; OVERLAY: none, hood (a dark hood with a bright edge at the bottom),
fisheye (black corners), late_hood (the hood from record 1,500 on: a camera knocked half-way), size224
and size320 (the frames resized to 224x224 and 320x240, another camera's size). Prints
the flagged count, which signal or rule decided them, and the flagged spans (`_index` of the copy,
which is the source's live position). Research only (2026-12-24 log): many cars see their hood or a
fisheye lens's corners, none of the shared tubs does.
"""
import argparse
import json
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[3]
TUBS = {"office": "ccloud_office_wood", "tlz": "tlz_vinyl_blacktape", "cups": "cl3m3nt_cups_home",
        "yuki": "yuki_carpet_dark"}


def hood(k, f):
    f = f.copy()
    h, w = f.shape[:2]
    top = int(h * .82)
    pts = np.array([[0, h], [w, h], [int(w * .85), top], [int(w * .15), top]], np.int32)
    cv2.fillPoly(f, [pts], (40, 40, 45))
    cv2.line(f, (int(w * .15), top), (int(w * .85), top), (200, 200, 200), 1)
    return f


def fisheye(k, f):
    h, w = f.shape[:2]
    yy, xx = np.mgrid[:h, :w]
    r = np.hypot((xx - w / 2) / (w / 2), (yy - h / 2) / (h / 2) * 0.75)
    return (f * np.clip((1.15 - r) / 0.12, 0, 1)[..., None]).astype(np.uint8)


def late_hood(k, f):
    return hood(k, f) if k >= 1500 else f


def camera_of(w, h):
    """Another camera's frame size: the same view resized (224x224 changes the aspect too)."""
    return lambda k, f: cv2.resize(f, (w, h), interpolation=cv2.INTER_LINEAR)


OVERLAYS = {"none": None, "hood": hood, "fisheye": fisheye, "late_hood": late_hood,
            "size224": camera_of(224, 224), "size320": camera_of(320, 240)}


def main():
    from donkey_latref.evaluation.tub_subset import copy_subset
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("tub", choices=sorted(TUBS))
    ap.add_argument("overlay", choices=sorted(OVERLAYS))
    ap.add_argument("--out", default="runs/overlays")
    ap.add_argument("--count", type=int, default=3000)
    ap.add_argument("--tubs", default=str(ROOT.parent / "shared" / "tubs"))
    args = ap.parse_args()
    out = Path(args.out) / ("%s-%s" % (args.tub, args.overlay))
    if out.exists():
        shutil.rmtree(str(out))
    copy_subset(Path(args.tubs) / TUBS[args.tub], out, start=0, count=args.count, transform=OVERLAYS[args.overlay])
    subprocess.run(["latref", "clean", str(out), "--seed", "0", "--quiet"], check=True, stdout=subprocess.DEVNULL)
    s = json.loads((out / "latref" / "summary.json").read_text())
    print(args.tub, args.overlay, s["flagged"], s["flagged_by"]["frames"], s["flagged_spans"])


if __name__ == "__main__":
    main()
