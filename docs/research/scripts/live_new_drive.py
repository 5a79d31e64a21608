"""The car's live tags on a new drive of the same track: a model fitted on a tub's first records, the
car's part run over the same tub's later clean driving, with the PCC judged and without.

    python docs/research/scripts/live_new_drive.py --out runs/live                # office, tlz, yuki
    python docs/research/scripts/live_new_drive.py --out runs/live --tub ../shared/tubs/tlz_vinyl_blacktape \
        --fit 2000 --drive 3000:7000

Each model is `latref clean COPY --model-out` at defaults on a copy of the tub's first N live
records, exported by `latref export` (int8, what the car runs). The car's `AnomalyDetector` then
sees the tub's later live frames in order, with their recorded throttle, at its default signals (the
image signals; the PCC reported, not judged) and with `pcc` named. A tagged run that touches no
labelled event (``tests/data/events/<tub>.csv``, its rows other than clean, 10 frames either side)
is a false one; office holds no event. Beside each cell: the signals whose verdict stood on the tagged
frames (either scale; "rules" where none did: a physical rule tagged), and the median PCC of the
driven frames against the calibration's (the fitted frames'), as a robust z. Nothing is written into
the tub. Last: the frames the default did not tag but donkey train leaves out for a physical rule
the car recorded (``latref/rule``: stuck, reversing, not driving, and the records a rule's run
reaches back to), away from labelled events. Needs main at eea0479 or later: before it the default judged the PCC too.
"""
import argparse
import collections
import contextlib
import io
import subprocess
import sys
from pathlib import Path

import numpy as np

from donkey_latref.evaluation.detect_datasets import default_tubs_root

ROOT = Path(__file__).resolve().parents[3]

RUNS = (("ccloud_office_wood", 1000, (7000, 14000)), ("ccloud_office_wood", 2000, (7000, 14000)),
        ("ccloud_office_wood", 6000, (7000, 14000)), ("tlz_vinyl_blacktape", 2000, (3000, 7000)),
        ("yuki_carpet_dark", 2000, (2500, 5854)))


def model_for(tub, n, out):
    """The exported detector of `latref clean --model-out` on a copy of ``tub``'s first ``n`` live records."""
    from donkey_latref.evaluation.tub_subset import copy_subset
    name = "%s-first%d" % (tub.name, n)
    onnx = out / (name + ".onnx")
    if not onnx.is_file():
        copy = out / name
        if not copy.exists():
            copy_subset(tub, copy, start=0, count=n)
        model = out / (name + "-model")
        for cmd in (["clean", str(copy), "--model-out", str(model), "--workdir", str(out / (name + "-work")),
                     "--quiet"], ["export", str(model), "--out", str(onnx)]):
            subprocess.run([sys.executable, "-m", "donkey_latref"] + cmd, check=True, stdout=subprocess.DEVNULL)
    return onnx


def verdicts(part):
    """The signals (and the summed lens evidence) whose verdict stands on the part's last frame, on
    either scale of its decision."""
    scales = [part._decision._long] + ([part._decision._short] if part._decision._short is not None else [])
    return set(name for scale in scales for name, bad in scale._held.items() if bad)


def drive(tub, onnx, first, last, **settings):
    """What the car's part did over live records ``first``..``last``-1, a dict: frames tagged, frames,
    tagged runs, false runs (touching no labelled event), {signal: tagged frames it stood on}, median
    PCC, untagged frames with a rule recorded off labelled events, and the labelled events driven with
    those caught (half of their driven frames tagged; or tagged or ruled: left out of training). An
    event is a label file's row of a kind other than clean (the owner's erased runs are not live),
    widened by 10 frames (``latref eval``'s margin) where runs are matched to it."""
    import cv2
    from donkey_latref.events import read_events
    from donkey_latref.offline.tub_frames import driven_throttles
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.onboard.detector import AnomalyDetector
    from donkey_latref.onboard.train_filter import live_reached
    index = open_tub(tub)
    live = np.flatnonzero(index.live)[first:last]
    throttle = driven_throttles(index)
    labels = ROOT / "tests" / "data" / "events" / ("%s.csv" % tub.name)
    events = [e for e in read_events(labels) if e.kind != "clean"] if labels.is_file() else []
    part = None
    tags, pccs, behind, ruled = [], [], collections.Counter(), []
    for p in live:
        frame = cv2.cvtColor(cv2.imread(index.images[p]), cv2.COLOR_BGR2RGB)
        if part is None:
            part = AnomalyDetector(str(onnx), camera_size=(frame.shape[1], frame.shape[0], 3), report_rule=True,
                                   **settings)
        pcc, tag, rule = part.run(frame, float(throttle[p]))
        tags.append(bool(tag))
        ruled.append(rule)
        if pcc is not None:
            pccs.append(pcc)
        if tag:
            behind.update(verdicts(part) or {"rules"})
    t = np.asarray(tags)
    starts = np.flatnonzero(np.diff(np.concatenate([[0], t.astype(int)])) == 1)
    ends = np.flatnonzero(np.diff(np.concatenate([t.astype(int), [0]])) == -1)
    indexes = index.indexes[live]
    false = sum(1 for a, b in zip(starts, ends)
                if not any(e.first - 10 <= indexes[b] and indexes[a] <= e.last + 10 for e in events))
    in_event = np.array([any(e.first - 10 <= i <= e.last + 10 for e in events) for i in indexes], bool)
    # what donkey train's filter leaves out of a tub only the car tagged: the tags, the rules' runs and
    # the records those reach back to (train_filter.live_reached)
    reached = live_reached(zip(indexes, ruled))
    rule_out = np.array([r is not None and (bool(r) or int(i) in reached) for i, r in zip(indexes, ruled)])
    left_out = t | rule_out
    spans = [(indexes >= e.first) & (indexes <= e.last) for e in events]
    spans = [m for m in spans if m.any()]
    return {"tagged": int(t.sum()), "frames": len(t), "runs": len(starts), "false": false, "behind": behind,
            "pcc": float(np.median(pccs)) if pccs else float("nan"), "ruled": int((rule_out & ~t & ~in_event).sum()),
            "events": len(spans), "caught": sum(t[m].mean() >= 0.5 for m in spans),
            "caught_left_out": sum(left_out[m].mean() >= 0.5 for m in spans)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="folder for the copies and models")
    ap.add_argument("--tub", help="one tub instead of the default runs")
    ap.add_argument("--fit", type=int, default=2000, help="with --tub: live records fitted on")
    ap.add_argument("--drive", default="3000:7000", metavar="FIRST:LAST", help="with --tub: live records driven")
    args = ap.parse_args(argv)
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401  (banner)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = RUNS
    if args.tub:
        first, last = (int(v) for v in args.drive.split(":"))
        runs = ((Path(args.tub).name, args.fit, (first, last)),)
    root = Path(args.tub).parent if args.tub else default_tubs_root()
    print("| fitted on | driven | tagged, the PCC judged | tagged, the default (PCC not judged) | median PCC, "
          "fitted / driven (z) | the default's untagged frames with a rule, off labelled events | labelled events "
          "caught: PCC judged / default / the default's records left out of training |")
    print("|---|---|---|---|---|---|---|")
    for name, n, (first, last) in runs:
        tub = root / name
        onnx = model_for(tub, n, out)
        from donkey_latref.onboard.detector import AnomalyDetector
        default = AnomalyDetector(str(onnx))
        judged = ",".join(("pcc",) + default._decision.image_signals)     # the default's signals, and the PCC
        cal = default.calibration["pcc"]
        cells, got = [], []
        for settings in ({"signals": judged}, {}):
            r = drive(tub, onnx, first, last, **settings)
            cells.append("%d of %d (%.1f%%), %d runs, %d touching no event; on: %s" % (
                r["tagged"], r["frames"], 100.0 * r["tagged"] / r["frames"], r["runs"], r["false"],
                ", ".join("%s %d" % kv for kv in sorted(r["behind"].items())) or "-"))
            got.append(r["caught"])
        z = (r["pcc"] - cal["median"]) / cal["sigma"]
        print("| %s, records 0-%d | %d-%d | %s | %s | %.3f / %.3f (%.1f) | %d | %d / %d / %d of %d |" % (
            name, n - 1, first, last - 1, cells[0], cells[1], cal["median"], r["pcc"], z, r["ruled"], got[0], got[1],
            r["caught_left_out"], r["events"]), flush=True)


if __name__ == "__main__":
    main()
