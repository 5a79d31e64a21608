"""A crash begins with an impact: the `stuck` rule with and without its reach to the view's jumps.

    python docs/research/scripts/impact_probe.py OUT/data/*-wallhit* \
        ccloud_office_wood tlz_vinyl_blacktape cl3m3nt_cups_home yuki_carpet_dark

A source is a ``latref bench detect`` dataset folder (its injected stretches are the truth) or a
shared tub's name (its labelled events, tests/data/events/). Prints, per source, the largest
frame-to-frame view change (over the tub's typical one while driving) in the half second before and
after each stuck run found without the reach, and where it lies against the injected stretch; the
clean frames' 99th and 99.9th percentiles; then, per (IMPACT_RATIO, reach), the share of the
stretches' frames that ``stuck`` flags, its frames outside the truth and, on the shared tubs, the
frames of each labelled event and the stuck frames on clean frames. Uses ``detection_probes.Source``.
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detection_probes import Source, source_parser  # noqa: E402


def main(argv=None):
    from donkey_latref.onboard import driving
    ap = source_parser(__doc__)
    ap.add_argument("--grid", default="1e9:10,2:10,3:5,3:10,3:15,5:10,8:10",
                    help="IMPACT_RATIO:reach pairs (1e9: no reach)")
    args = ap.parse_args(argv)
    grid = [(float(a), int(b)) for a, b in (p.split(":") for p in args.grid.split(","))]
    shipped, to_impacts = driving.IMPACT_RATIO, driving.to_impacts
    totals = {g: [0, 0, 0] for g in grid}
    for arg in args.sources:
        src = Source(arg, args.workdir)
        progress, repeat, jitter, segs, profile = src.motion()
        typical = driving.driving_progress(jitter, src.throttle, profile, driving.DEFAULTS["stop_share"])
        half = driving.DEFAULTS["stuck_frames"] // 2           # the shipped reach
        jump = jitter / typical
        clean = src.clean(margin=0)
        driving.IMPACT_RATIO = 1e9
        bare = driving.rule_masks(progress, repeat, src.throttle, segs, jitter=jitter)[0]["stuck"]
        print("%s: clean jump p99 %.1f, p99.9 %.1f" % ((src.name,) + tuple(np.nanpercentile(jump[clean], [99, 99.9]))))
        for a, b in driving.runs(bare):
            pre, post = np.nan_to_num(jump[max(0, a - half):a]), np.nan_to_num(jump[b:b + half])
            hit = [(s, e) for s, e in src.stretches() if s <= b and e >= a]
            print("  stuck %d-%d, stretch %s: largest jump before %.1f at %d, after %.1f at %d" % (
                a, b, hit or "-", pre.max() if pre.size else 0, a - pre.size + int(np.argmax(pre)) if pre.size else a,
                post.max() if post.size else 0, b + int(np.argmax(post)) if post.size else b))
        for ratio, reach in grid:
            driving.IMPACT_RATIO = ratio
            # the reach alone changes (shipped: stuck_frames // 2); the run length test stays as it is
            driving.to_impacts = lambda m, j, s, _, t, b, reach=reach: to_impacts(m, j, s, reach, t, b)
            stuck = driving.rule_masks(progress, repeat, src.throttle, segs, jitter=jitter)[0]["stuck"]
            driving.to_impacts = to_impacts
            t = totals[(ratio, reach)]
            t[0] += int((stuck & src.truth).sum())
            t[1] += int(src.truth.sum())
            t[2] += int((stuck & ~src.truth & ~bare).sum())
            events = ["%s %d-%d %.2f" % (e.kind, e.first, e.last, stuck[m].mean()) for e in src.events
                      for m in [(src.indexes >= e.first) & (src.indexes <= e.last)]
                      if e.source == "label" and e.kind != "clean" and m.any()]
            if events:
                print("  ratio %g reach %d: clean stuck frames %d; events %s" % (
                    ratio, reach, int((stuck & clean).sum()), "; ".join(events)))
    driving.IMPACT_RATIO = shipped
    print("\n| IMPACT_RATIO | reach | stretch frames flagged by stuck | frames grown outside the truth |")
    print("|---|---|---|---|")
    for (ratio, reach), (tp, pos, out) in totals.items():
        if pos:
            print("| %g | %d | %.3f (%d/%d) | %d |" % (ratio, reach, tp / pos, tp, pos, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
