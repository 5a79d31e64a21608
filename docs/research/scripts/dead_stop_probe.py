"""A view that stops dead while the car is driven on: ``driving.stopped_dead`` on its own.

    python docs/research/scripts/dead_stop_probe.py OUT/data/*-frozen_noisy* \
        ccloud_office_wood tlz_vinyl_blacktape cl3m3nt_cups_home yuki_carpet_dark

A source is a ``latref bench detect`` dataset folder (its injected stretches are the truth) or a
shared tub's name (its labelled events, tests/data/events/). Prints, per source and per (share,
frames) setting, the share of each injected stretch the test marks, and the runs it marks on a shared
tub's label-clean frames (more than 10 frames from a labelled event) and inside its events. ``share``
scales both the quiet test (the frame-to-frame change against the tub's while driving) and the
entry test (the progress of the frame before against the tub's driving progress); the default uses
``stuck_share`` (0.2) for both and ``frozen_frames`` (5). Uses ``detection_probes.Source``.
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detection_probes import Source, source_parser  # noqa: E402


def main(argv=None):
    from donkey_latref.onboard import driving
    from donkey_latref.runs import runs
    ap = source_parser(__doc__)
    ap.add_argument("--grid", default="0.1:5,0.2:5,0.3:5,0.2:10", help="share:frames pairs")
    args = ap.parse_args(argv)
    grid = [(float(a), int(b)) for a, b in (g.split(":") for g in args.grid.split(","))]
    stop_share = driving.DEFAULTS["stop_share"]
    for arg in args.sources:
        src = Source(arg, args.workdir)
        progress, _, jitter, segs, profile = src.motion()
        fwd = profile.forward(src.throttle, stop_share) if profile else np.ones(len(jitter), bool)
        step = driving.driving_progress(jitter, src.throttle, profile, stop_share)
        typical = driving.driving_progress(progress, src.throttle, profile, stop_share)
        clean = src.clean(margin=0)
        for share, frames in grid:
            dead = driving.stopped_dead(jitter, progress, fwd, segs, share * step, share * typical, frames)
            line = "%-24s share %.2f frames %2d" % (src.name, share, frames)
            if src.truth.any():
                line += " | stretches %s" % [(int(src.indexes[a]), b - a, round(float(dead[a:b].mean()), 2))
                                             for a, b in src.stretches()]
                line += " | outside them %d frames" % int((dead & ~src.truth).sum())
            else:
                line += " | clean runs %s | in events %s" % (
                    [(int(src.indexes[a]), b - a) for a, b in runs(dead) if clean[a:b].all()],
                    [(int(src.indexes[a]), b - a) for a, b in runs(dead) if not clean[a:b].all()])
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
