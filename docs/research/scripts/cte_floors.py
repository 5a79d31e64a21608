"""The CTE tool against the simulator's exact CTE on every floor the simulator draws, before and after
the second (tape-contrast) pass of ``cte.orange_mask``, side by side.

    python docs/research/scripts/cte_floors.py --out /tmp/latref-bench/cte    # about 4 minutes

One row per clip (clean driving on layout seeds 0-7, wall hits on seeds 0 and 3, a mixed session on
seed 1's parquet floor): mean / p95 / max absolute error in mm and the share of frames the car was
found in, for the first pass alone (the colour test, pieces >= 30 px: the tool before its tape-contrast pass)
and for today's mask.
"""
import argparse
import os
import sys

import cv2
import numpy as np

from donkey_latref.evaluation import cross_track as cte


def first_pass_only(rgb, cfg):
    """The mask without the tape-contrast pass: the colour and local-contrast test, every piece >= line_min_px."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    m = cte._in_range(hsv, cfg.orange_lo, cfg.orange_hi)
    ds = hsv[..., 1].astype(np.int16) - cv2.medianBlur(hsv[..., 1], 15).astype(np.int16)
    dv = hsv[..., 2].astype(np.int16) - cv2.medianBlur(hsv[..., 2], 15).astype(np.int16)
    m &= (ds >= cfg.orange_contrast) | (dv >= cfg.orange_contrast)
    return cte._pieces(m, cfg.line_min_px)


CLIPS = [("none", s, 200) for s in range(8)] + [("collision", 0, 600), ("collision", 3, 600), ("mixed", 1, 400)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/latref-bench/cte", help="where the simulated clips are recorded (kept)")
    args = ap.parse_args(argv)
    import logging
    from donkey_latref.evaluation.sim.recorder import record_session
    logging.getLogger("donkeycar").setLevel(logging.WARNING)     # one line per tub written, not four
    os.makedirs(args.out, exist_ok=True)
    today = cte.orange_mask
    print("| clip | first pass only: mean / p95 / max mm (found) | today: mean / p95 / max mm (found) |")
    print("|---|---|---|")
    try:
        for kind, seed, n in CLIPS:
            tub = os.path.join(args.out, "%s-%d-%d" % (kind, seed, n))
            if not os.path.isdir(tub):
                record_session(tub, n, kind, 0.0 if kind == "none" else 0.2, seed=seed, overhead=True)
            row = []
            for mask in (first_pass_only, today):
                cte.orange_mask = mask
                # the old mask's many plank pieces would each warn; today's warnings are the ones to see
                logging.getLogger(cte.__name__).setLevel(logging.ERROR if mask is first_pass_only else logging.WARNING)
                v = cte.validate_on_sim(tub)
                row.append("%.1f / %.1f / %.1f (%.0f%%)" % (1000 * v["mean_abs_error_m"], 1000 * v["p95_abs_error_m"],
                                                            1000 * v["max_abs_error_m"], 100 * v["detection_rate"]))
            print("| %s, seed %d, %d frames | %s | %s |" % ("clean" if kind == "none" else kind, seed, n, *row),
                  flush=True)
    finally:
        cte.orange_mask = today
    return 0


if __name__ == "__main__":
    sys.exit(main())
