"""The round-spots signal read off static maps of other lengths: what the spots' window trades.

    python docs/research/scripts/spots_window.py --out /tmp/latref-bench/quick --window 20 --spots-z 4 4.5 5

The default reads ``spots`` off a 10-frame static map with a baseline of its own (``spots_window``;
the 20-frame static map's +-10-frame time resolution flagged the frames just before and after a
shower, docs/research/). This recomputes ``spots`` on each grid dataset and full shared tub with
another window (and a baseline of that window, fitted on the tub itself), re-decides the grid's
seed-0 cells with it in place of the default's (everything else as ``latref bench redecide``
does) and prints recall / precision per dataset, draws pooled.
"""
import argparse
import contextlib
import dataclasses
import io
import logging
import sys
from pathlib import Path

import numpy as np

from donkey_latref.evaluation import redecide  # the grid's per-dataset signals and clean-tub fits, cached


def spots_with_window(tub_path, window, cache_dir, workdir=None, live_length=False):
    """``spots`` of a tub with a ``window``-frame static map, over its usable frames - or over all its
    live records with NaN where a frame is unusable (``live_length``, the layout of the full-tub fits)."""
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.features import image_signals, static_baseline
    from donkey_latref.offline.tubs import segments
    cache = cache_dir / ("%s-%s-%s.npy" % (tub_path.parent.name, tub_path.name, "live" if live_length else "usable"))
    if cache.is_file() and cache.stat().st_mtime >= Path(__file__).stat().st_mtime:
        return np.load(cache)
    tub = pipeline.load_tubs([tub_path], FrameContract(), workdir, progress=False)[0]
    usable = tub.usable
    segs = segments(tub.index.indexes[usable])
    baseline = static_baseline(tub.cache.frames, usable, segs, window)
    values = image_signals(tub.cache.frames, usable, segs, baseline, window)["spots"]
    if live_length:                     # as tub_decision.decide_tub lays out a full tub's raw signals
        live = np.flatnonzero(tub.index.live)
        out = np.full(len(live), np.nan)
        out[tub.cache.valid[live]] = values
        values = out
    np.save(cache, values)
    return values


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="the --out folder of a finished `latref bench detect` run")
    ap.add_argument("--window", type=int, default=10, help="frames in the static map the spots are read off")
    ap.add_argument("--spots-z", type=float, nargs="+", default=[4.0, 4.5, 5.0])
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401  (banner)
    from donkey_latref.evaluation import bench_detect as bd
    from donkey_latref.evaluation import detect_datasets as dd
    out = Path(args.out).expanduser().resolve()
    cache_dir = out / "spots_window" / ("w%d" % args.window)
    cache_dir.mkdir(parents=True, exist_ok=True)
    data, tubs = redecide.load_grid(out)
    spots = {name: spots_with_window(path, args.window, cache_dir, workdir, live_length)
             for name, (path, workdir, live_length) in tubs.items()}
    columns = list(dict.fromkeys(n if ":" in n else dd.base_name(n) for n in data))
    print("| decision | " + " | ".join(columns) + " |")
    print("|---|" + "---|" * len(columns))
    base = bd.default_decision_config()
    rows = [("default (%d-frame spots, z %g)" % (base.spots_window, base.spots_z), base, None)]
    rows += [("%d-frame spots, z %g" % (args.window, z), dataclasses.replace(base, spots_z=z, spots_window=args.window),
              {"spots": spots})
             for z in args.spots_z]
    for label, cfg, signal in rows:
        result = redecide.decide_all(data, cfg, signal)
        cells = [redecide.pooled_cell([v for n, v in result.items() if (n if ":" in n else dd.base_name(n)) == c])
                 for c in columns]
        print("| %s | %s |" % (label, " | ".join(cells)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
