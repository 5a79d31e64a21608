"""Other ways to compute the sharpness and static-structure signals, re-decided on the detection grid.

    python docs/research/scripts/signal_variants.py --out /tmp/latref-bench/quick
    python docs/research/scripts/signal_variants.py --out /tmp/latref-bench/quick --static-windows 40 100

The weakest plastic film of the grid (strength 0.28, office-plastic-d2's first stretch) moves the
default's sharpness and static-structure terms to 3.0 of the 4 sigmas the decision needs, and is
missed on every seed (docs/research/). This asks whether either signal, computed another way,
reaches it without flagging clean frames. Sharpness (log variance of the Laplacian of the gray
frame, at model size 64x64) against:

* the same at the camera's size (160x120, the tub's own JPEG): the film's blur is 2-3 pixels there,
  under one pixel at 64x64;
* ``lap/grad``: the Laplacian's log energy minus the gradient's (Sobel), a spectral slope: haze
  scales both and cancels, blur lowers the finer band more, and a textured or a bare scene moves
  both alike - so it should vary less with the scene than the Laplacian alone;
* ``fine/coarse``: the Laplacian's log variance minus that of the frame halved (``pyrDown``);

each at model and at camera size; and the static-structure map (``static``) over other windows than
the default's 20 frames (with a baseline of that window, fitted on the tub itself). Each variant
replaces the default's signal in the decision (the same calibration on the tub itself, the same z);
recall / precision per dataset, draws pooled, and frames flagged on the full shared tubs, as
``latref bench redecide`` prints them.
"""
import argparse
import contextlib
import io
import logging
import math
import sys
from pathlib import Path

import numpy as np

from donkey_latref.evaluation import redecide  # the grid's per-dataset signals and clean-tub fits, cached

SHARPNESS_VARIANTS = ("laplacian", "lap/grad", "fine/coarse")


def _log_var_laplacian(gray):
    import cv2
    sd = float(cv2.meanStdDev(cv2.Laplacian(gray, cv2.CV_32F))[1][0, 0])
    return math.log(sd * sd + 1e-3)


def sharpness_variants(gray):
    """{variant: value} of one gray uint8 frame."""
    import cv2
    gx, gy = cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1)
    lap = _log_var_laplacian(gray)
    return {"laplacian": lap, "lap/grad": lap - math.log(float((gx * gx + gy * gy).mean()) + 1e-3),
            "fine/coarse": lap - _log_var_laplacian(cv2.pyrDown(gray))}


def tub_variants(tub_path, workdir, live_length, static_windows):
    """{"sharpness laplacian@64x64": values, ..., "static@W": values} of one tub, laid out as
    ``redecide.load_grid`` lays out its signals."""
    import cv2
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.features import image_signals
    from donkey_latref.offline.tub_decision import fit_static_baselines
    from donkey_latref.offline.tubs import segments
    tub = pipeline.load_tubs([tub_path], FrameContract(), workdir, progress=False)[0]
    usable = tub.usable
    out = {}
    for k in usable:
        small = cv2.cvtColor(np.asarray(tub.cache.frames[k]), cv2.COLOR_RGB2GRAY)
        camera = cv2.cvtColor(cv2.imread(tub.index.images[k]), cv2.COLOR_BGR2GRAY)
        for size, gray in (("model", small), ("camera", camera)):
            for variant, value in sharpness_variants(gray).items():
                out.setdefault("sharpness %s@%s" % (variant, size), []).append(value)
    out = {k: np.asarray(v) for k, v in out.items()}
    segs = segments(tub.index.indexes[usable])
    for w in static_windows:
        baseline, _ = fit_static_baselines([tub], w, None)
        out["static@%d" % w] = image_signals(tub.cache.frames, usable, segs, baseline, w, spots=False)["static"]
    if live_length:                     # as tub_decision.decide_tub lays out a full tub's raw signals
        live = np.flatnonzero(tub.index.live)
        for key, values in out.items():
            full = np.full(len(live), np.nan)
            full[np.isin(live, usable)] = values
            out[key] = full
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="the --out folder of a finished `latref bench detect` run")
    ap.add_argument("--static-windows", type=int, nargs="*", default=[40, 100],
                    help="static-map windows to try in place of the default's")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401  (banner)
    from donkey_latref.evaluation import bench_detect as bd
    from donkey_latref.evaluation import detect_datasets as dd
    out = Path(args.out).expanduser().resolve()
    data, tubs = redecide.load_grid(out)
    variants = {name: tub_variants(path, workdir, live_length, args.static_windows)
                for name, (path, workdir, live_length) in tubs.items()}
    columns = list(dict.fromkeys(n if ":" in n else dd.base_name(n) for n in data))
    print("| signal | " + " | ".join(columns) + " |")
    print("|---|" + "---|" * len(columns))
    cfg = bd.default_decision_config()
    keys = ["default (sharpness laplacian@model, static@%d)" % cfg.static_window] + list(next(iter(variants.values())))
    for key in keys:
        signal = None if key.startswith("default") else {key.split(" ")[0].split("@")[0]: {
            n: variants[n][key] for n in data}}
        result = redecide.decide_all(data, cfg, signal)
        cells = [redecide.pooled_cell([v for n, v in result.items() if (n if ":" in n else dd.base_name(n)) == c])
                 for c in columns]
        print("| %s | %s |" % (key, " | ".join(cells)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
