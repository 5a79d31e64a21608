"""Three probes of the short tubs' false events, re-decided on cached grids and the shared tubs cut in pieces.

    python docs/research/scripts/short_tub_probes.py hold --natural runs/natural GRID [GRID ...]
    python docs/research/scripts/short_tub_probes.py static-sum --natural runs/natural GRID ...
    python docs/research/scripts/short_tub_probes.py min-run --frames 33 --natural runs/natural GRID ...

* ``hold``: the sharpness's 100-frame median held at a segment's edges too (``hold_edges``), as the
  static signal's is.
* ``static-sum``: a second summed evidence of the static-structure signals alone (static + spots),
  judged as the summed lens evidence is, at its z; the lower of the two sums is the term.
* ``min-run``: a flagged run whose frames were all decided by a long-scale signal or the summed
  evidence (no rule, no 1-s scale), shorter than ``--frames``, is dropped.

Per grid (``rules_redecide``'s caches; see ``spread_error.py --constant-pcc`` for data-only grid
folders) the pooled injected numbers, and with ``--natural`` the false events of the four tubs cut in
pieces of 500-2,000 records and whole (``benchmarks/tub_length.py``).
"""
import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parents[2] / "benchmarks"))
import rules_redecide as rr  # noqa: E402

LONG_SCALE = {"pcc", "sharpness", "static", "spots", "lens", "brightness", "warmth", "tint"}


def static_sum(original):
    """``thresholds.lens_term`` with a second sum of static + spots beside the three-signal one."""
    from donkey_latref.offline import thresholds as T

    def lens_term(terms, cfg, judged=None, reference=None):
        base = original(terms, cfg, judged, reference)
        if base is None or any(n not in terms for n in ("static", "spots")):
            return base
        total = sum(terms[n] * (cfg.z_for(n) / cfg.z) for n in ("static", "spots"))
        if judged is not None:
            total = np.where(judged, total, np.nan)
        return np.fmin(base, T.robust_z(total, T.LENS_FLOOR, "low", reference) * (cfg.z / cfg.lens_z))
    return lens_term


def min_run(original, frames):
    """``thresholds.decide`` with the long-scale-only runs shorter than ``frames`` dropped."""
    def decide(raw, segments, cfg, actions=None):
        r = original(raw, segments, cfg, actions)
        flags = r["anomaly"].astype(bool)
        named = np.asarray(r["decided_by"], dtype=object)
        f = np.flatnonzero(flags)
        for run in (np.split(f, np.flatnonzero(np.diff(f) > 1) + 1) if len(f) else []):
            if len(run) < frames and set(str(n) for n in named[run]) <= LONG_SCALE:
                flags[run] = False
        r["anomaly"] = flags.astype(np.int64)
        return r
    return decide


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("probe", choices=("hold", "static-sum", "min-run"))
    ap.add_argument("grids", nargs="*")
    ap.add_argument("--frames", type=int, default=33, help="min-run: the shortest long-scale run kept")
    ap.add_argument("--natural", help="benchmarks/natural_events.py's --out: the short pieces too")
    args = ap.parse_args(argv)
    from donkey_latref.events import read_events
    from donkey_latref.offline import thresholds as T
    import tub_length
    cfg = T.DecisionConfig()
    saved = T.lens_term, T.decide
    if args.probe == "hold":
        cfg = dataclasses.replace(cfg, hold_edges=tuple(cfg.hold_edges) + ("sharpness",))
    elif args.probe == "static-sum":
        T.lens_term = static_sum(T.lens_term)
    else:
        T.decide = min_run(T.decide, args.frames)
    try:
        for out in args.grids:
            print(Path(out).name)
            rr.injected(out, cfg)
        for name in rr.TUBS if args.natural else ():
            path = Path(args.natural) / ("signals_%s.npz" % name)
            if not path.is_file():
                continue
            z = {key: v for key, v in np.load(path).items() if key != "meta"}
            events = read_events(rr.ROOT / "tests" / "data" / "events" / ("%s.csv" % name))
            for length in (500, 1000, 1500, 2000, len(z["indexes"])):
                fe, ff, clean, caught, nev = tub_length.piece_metrics(z, events, length, cfg)
                print("  %-22s pieces of %5d: %d false events, %d false frames, events %d/%d"
                      % (name, length, fe, ff, caught, nev))
    finally:
        T.lens_term, T.decide = saved


if __name__ == "__main__":
    main()
