"""Contact sheet of the held-out lens family B on real tub frames, to look at by eye.

Each cell is a clean frame beside the same frame corrupted; one row per seed, one
column pair per kind. Only for checking that each kind looks like the physical thing
and is visible but not absurd - never for choosing a detector constant.

    PYTHONPATH=. python docs/research/scripts/lens_b_sheet.py OUT.png [--seeds 6] [--scale 2] [--t 0]
"""
import argparse
import glob
import os
import sys

import cv2
import numpy as np

from donkey_latref.evaluation.heldout_lens_b import HELDOUT_B_KINDS, random_lens_b

TUBS = "/work/shared/tubs"


def _frames(count, rng):
    """`count` RGB frames spread over the shared tubs."""
    paths = sorted(glob.glob(os.path.join(TUBS, "*", "images", "*.jpg")))
    if not paths:
        sys.exit("no frames under %s/*/images" % TUBS)
    picks = rng.choice(len(paths), size=count, replace=False)
    return [cv2.cvtColor(cv2.imread(paths[i]), cv2.COLOR_BGR2RGB) for i in picks]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--first", type=int, default=0, help="first seed")
    ap.add_argument("--scale", type=int, default=2)
    ap.add_argument("--t", type=int, default=0, help="frame number within the stretch")
    args = ap.parse_args()
    rng = np.random.default_rng(7)
    frames = _frames(args.seeds * len(HELDOUT_B_KINDS), rng)
    rows = []
    for i in range(args.seeds):
        seed = args.first + i
        cells = []
        for k, kind in enumerate(HELDOUT_B_KINDS):
            clean = frames[i * len(HELDOUT_B_KINDS) + k]
            bad = random_lens_b(kind, seed).apply(clean, args.t)
            pair = np.hstack([clean, np.full((clean.shape[0], 2, 3), 255, np.uint8), bad])
            label = "%s s%d" % (kind, seed)
            cv2.putText(pair, label, (clean.shape[1] + 4, 10), cv2.FONT_HERSHEY_PLAIN, 0.7,
                        (255, 255, 0), 1, cv2.LINE_AA)
            cells.append(pair)
            cells.append(np.zeros((clean.shape[0], 8, 3), np.uint8))
        rows.append(np.hstack(cells[:-1]))
        rows.append(np.zeros((6, rows[-1].shape[1], 3), np.uint8))
    sheet = np.vstack(rows[:-1])
    if args.scale > 1:
        sheet = cv2.resize(sheet, None, fx=args.scale, fy=args.scale, interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(args.out, cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    print("wrote %s (%dx%d)" % (args.out, sheet.shape[1], sheet.shape[0]))


if __name__ == "__main__":
    main()
