"""Short tubs: the default decision on each shared real tub cut into contiguous pieces of N records.

A tub's typical values and spreads are read off the tub itself, so a short tub reads them off few
independent windows (a 1,000-record tub holds ten 100-frame windows) and its clean stretches cross
the z more often. Per tub and piece length, every piece is decided on its own and judged against the
committed labels (``tests/data/events/<tub>.csv``, source ``label``): false events and false frames
per 10,000 clean frames, and the labelled events caught. No constant is chosen here.

The per-record signals are ``benchmarks/natural_events.py``'s (its ``--out`` cache, fitted there if
missing): the autoencoder, the static-structure baseline and the per-record signals (whose rolling
windows run across a piece's edges) are the full tub's, where a short tub would be fitted, baselined
and read on its own records. A tub's last partial piece is left out, so the rows of longer pieces
cover fewer of its frames; an event split between two pieces counts in both.

    python benchmarks/tub_length.py --out runs/natural                       # 500 1000 1500 2000 3000
    python benchmarks/tub_length.py --out runs/natural --lengths 1000 2000
"""
import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from natural_events import TUBS, signals_of  # noqa: E402


def piece_metrics(z, events, length, cfg):
    """(false events, false frames, clean frames, events caught, events) summed over the tub's
    contiguous pieces of ``length`` records (the last, shorter one left out), each decided alone."""
    from donkey_latref.events import evaluate
    from donkey_latref.offline.features import RULE_INPUTS
    from donkey_latref.offline.thresholds import decide
    from donkey_latref.offline.tubs import segments
    total = np.zeros(5, int)
    n = len(z["indexes"])
    for start in range(0, n - length + 1, length):
        part = {k: v[start:start + length] for k, v in z.items()}
        raw = dict({"pcc": part["pcc"]}, **{s: part["raw_" + s] for s in cfg.image_signals})
        actions = {k: part[k] for k in ("throttle",) + RULE_INPUTS if k in part}
        flags = decide(raw, segments(part["indexes"]), cfg, actions)["anomaly"]
        r = evaluate(part["indexes"], flags.astype(np.int8), events, margin=10, sources=("label",))
        total += [r["false_events"], r["false_frames"], r["n_clean"], r.get("n_caught", 0), r.get("n_events", 0)]
    return total


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="benchmarks/natural_events.py's --out (its signal cache)")
    ap.add_argument("--tubs", default=str(ROOT.parent / "shared" / "tubs"), help="folder of the shared tubs")
    ap.add_argument("--lengths", type=int, nargs="+", default=[500, 1000, 1500, 2000, 3000],
                    help="piece lengths in records (the whole tub is always added)")
    ap.add_argument("--steps", type=int, default=800, help="training updates when a tub must be fitted")
    args = ap.parse_args(argv)
    from donkey_latref.events import read_events
    from donkey_latref.offline.thresholds import DecisionConfig
    cfg = DecisionConfig()
    print("| tub | piece (records) | pieces | false events / 10k clean | false frames / 10k clean "
          "| labelled events caught |")
    print("|---|---|---|---|---|---|")
    for name in TUBS:
        tub = Path(args.tubs) / name
        if not tub.is_dir():
            print("skip %s: not found under %s" % (name, args.tubs), file=sys.stderr)
            continue
        z, _ = signals_of(tub, Path(args.out), args.steps, 0)
        events = read_events(ROOT / "tests" / "data" / "events" / ("%s.csv" % name))
        n = len(z["indexes"])
        for length in sorted(set(L for L in args.lengths if L < n)) + [n]:
            fe, ff, clean, caught, nev = piece_metrics(z, events, length, cfg)
            per = lambda v: 1e4 * v / clean if clean else float("nan")   # noqa: E731
            print("| %s | %d | %d | %.1f (%d) | %.0f | %s |" % (
                name, length, n // length, per(fe), fe, per(ff), "%d/%d" % (caught, nev) if nev else "-"))


if __name__ == "__main__":
    main()
