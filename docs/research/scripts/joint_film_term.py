"""A joint term for a weak film (blur + haze + still creases at once): what it catches, and its margin.

    python docs/research/scripts/joint_film_term.py --out /tmp/latref-bench/quick            # after a grid run
    python docs/research/scripts/joint_film_term.py --out /tmp/latref-bench/quick --z 4.5 5.0

A plastic film moves three of the default's signals at once: sharpness down, brightness (haze)
and static structure (its creases) up. A weak one moves each by 2-3 of the 4 calibrated sigmas the
decision needs, and is missed. This experiment adds to the fused decision one more term, the root
sum of squares of those three terms below zero (each already in units where -4 is its threshold),
flagged beyond ``--z``. It is not in the package (docs/research/ says why): the script adds it to
``thresholds.fused_terms`` for its own run. Two tables: recall / precision per dataset (draws
pooled) and flags on the full shared tubs, as ``latref bench redecide`` prints them, for the default and each
z; then the margin - the largest joint value on clean frames (further than 60 frames from any
stretch, and on the full tubs) beside the joint value of the weakest film stretches. Uses
the caches of ``latref bench redecide`` (seed-0 PCC of the grid's default cells, image signals from the tubs).
"""
import argparse
import contextlib
import io
import logging
import sys
from pathlib import Path

import numpy as np

MEMBERS = ("sharpness", "brightness", "static")


def joint_value(terms, members=MEMBERS):
    """RSS of the members' negative parts, as a positive number (NaN where all are NaN)."""
    neg = np.array([np.minimum(terms[m], 0.0) for m in members])
    out = np.sqrt(np.nansum(neg * neg, axis=0))
    out[np.all(np.isnan(neg), axis=0)] = np.nan
    return out


def with_joint(fused_terms, z_joint):
    """``fused_terms`` plus the long-scale joint term, scaled so that -cfg.z is its threshold."""
    def terms_with_joint(curves, cfg, z_for=None):
        terms = fused_terms(curves, cfg, z_for)
        if z_for is None and all(m in terms for m in MEMBERS):
            terms["joint"] = -joint_value(terms) * (cfg.z / z_joint)
        return terms
    return terms_with_joint


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="the --out folder of a finished `latref bench detect` run")
    ap.add_argument("--z", type=float, nargs="+", default=[4.5, 5.0], help="joint thresholds to try")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401  (banner)
    from donkey_latref.evaluation import redecide
    from donkey_latref.evaluation import bench_detect as bd
    from donkey_latref.evaluation import detect_datasets as dd
    from donkey_latref.offline import thresholds
    from donkey_latref.offline.tubs import segments
    out = Path(args.out).expanduser().resolve()
    data, _ = redecide.load_grid(out)
    names = list(data)
    columns = list(dict.fromkeys(dd.base_name(n) if ":" not in n else n for n in names))
    draws = {c: [n for n in names if n == c or (":" not in n and dd.base_name(n) == c)] for c in columns}
    cfg = bd.default_decision_config()
    original = thresholds.fused_terms
    thresholds.DIRECTIONS.setdefault("joint", "low")
    print("| decision | " + " | ".join(columns) + " |")
    print("|---|" + "---|" * len(columns))
    try:
        for z in [None] + list(args.z):
            thresholds.fused_terms = original if z is None else with_joint(original, z)
            result = redecide.decide_all(data, cfg)
            print("| %s | %s |" % ("default" if z is None else "+ joint term at %.2f" % z,
                                   " | ".join(redecide.pooled_cell([result[n] for n in draws[c]]) for c in columns)))
    finally:
        thresholds.fused_terms = original
    clean, film = [], []
    for name, d in data.items():
        segs = segments(d["indexes"])
        smoothed = {m: thresholds.smooth_segments(d[m], segs, cfg.window, hold=m in cfg.hold_edges) for m in MEMBERS}
        value = joint_value(original(smoothed, cfg)) * (4.0 / cfg.z)
        truth = d.get("truth")
        far = np.ones(len(value), bool) if truth is None else ~truth.astype(bool)
        if truth is not None and truth.any():
            edges = np.flatnonzero(np.diff(np.concatenate([[0], truth.astype(int), [0]])))
            for a, b in zip(edges[::2], edges[1::2]):
                far[max(0, a - 60):b + 60] = False
                if dd.split_name(name)[1] == "plastic":
                    film.append((float(np.nanmedian(value[a:b])), "%s %d-%d" % (name, a, b)))
        clean.append((float(np.nanmax(value[far])), name))
    print()
    print("largest joint value on clean frames: " + ", ".join("%s %.2f" % (n, v) for v, n in sorted(clean)[::-1][:5]))
    print("weakest film stretches (median joint value): " + ", ".join("%s %.2f" % (n, v) for v, n in sorted(film)[:5]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
