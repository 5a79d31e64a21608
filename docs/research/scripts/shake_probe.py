"""Shake is not travel: the `stuck` rule with and without the shake test, per SHAKE_RATIO.

    python docs/research/scripts/shake_probe.py OUT/data/*-wallhit* \
        ccloud_office_wood tlz_vinyl_blacktape cl3m3nt_cups_home yuki_carpet_dark

A source is a ``latref bench detect`` dataset folder (its injected stretches are the truth) or a
shared tub's name (its labelled events, tests/data/events/). Prints, per source and variant, the
share of each injected stretch and of each labelled event that ``stuck`` flags, and the stuck runs
on clean frames (no injected stretch, more than 10 frames from a labelled event). Also the
5-frame / 1-frame change ratio of the view over clean forward driving (percentiles 0.5, 1, 5, 50)
and inside each stretch (median). Uses ``detection_probes.Source`` (frame caches under --workdir).
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detection_probes import Source, source_parser  # noqa: E402


def main(argv=None):
    from donkey_latref.onboard import driving
    ap = source_parser(__doc__)
    ap.add_argument("--ratios", default="0,1.25,1.5,2", help="SHAKE_RATIO values (0: no shake test)")
    args = ap.parse_args(argv)
    for arg in args.sources:
        src = Source(arg, args.workdir)
        n = len(src.frames)
        progress, repeat, jitter, segs, profile = src.motion()
        fwd = profile.forward(src.throttle, 0.1) if profile else np.ones(n, bool)
        shake = driving.shake_level(jitter, src.groups)      # the median jitter over each progress's 5 steps
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = progress / shake
        clean = src.clean(margin=0)
        ok = clean & fwd & np.isfinite(ratio)
        print("%s: 5-frame / 1-frame change, clean forward driving: %s; stretches %s" % (
            src.name, np.round(np.percentile(ratio[ok], [0.5, 1, 5, 50]), 2),
            [round(float(np.nanmedian(ratio[a + 7:b - 5])), 2) for a, b in src.stretches()]))
        for r in [float(v) for v in args.ratios.split(",")]:
            driving.SHAKE_RATIO = r
            masks = driving.rule_masks(progress, repeat, src.throttle, segs, jitter=jitter if r else None)[0]
            stuck = masks["stuck"]
            events = []
            for e in src.events:
                m = (src.indexes >= e.first) & (src.indexes <= e.last)
                if e.source == "label" and e.kind != "clean" and m.any():
                    events.append("%s %d-%d %.2f" % (e.kind, e.first, e.last, stuck[m].mean()))
            print("  ratio %-4g stretches %s clean stuck runs %s%s" % (
                r, [round(float(stuck[a:b].mean()), 2) for a, b in src.stretches()],
                [(int(src.indexes[a]), b - a) for a, b in driving.runs(stuck) if clean[a:b].all()],
                ("\n    events: " + "; ".join(events)) if events else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
