"""`latref demo`: the whole job on a machine with no car - record, clean, score against the truth.

1. record a simulated session with contiguous corrupted stretches (wall hits,
   plastic film, raindrops; the paper's 10:1 mix) as a real tub v2;
2. run the cleaning pipeline on it exactly as on a tub from a car (unlabeled:
   nothing reads ``truth.csv``);
3. join the pipeline's ``scores.csv`` with ``truth.csv`` on ``_index`` and print
   recall and precision, overall and per corruption, then write the report;
4. (``pilots=True``, on in ``latref demo`` unless ``--no-pilots``) the short Table III: three Table I
   pilots trained on all / latref-filtered / truly clean records, each driven one
   lap in the same world (``latref bench drive`` is the full grid); about a third
   of the run time (``run_demo``'s own default is off).

The default (6,000 frames, mixed corruptions) takes about 2.5 minutes on 2 CPU
cores (148 s measured, the pilots about 55 s of it); ``--quick``
(1,500 frames, one plastic-film stretch) under one.
"""
import json
import os
import time

from donkey_latref.errors import LatrefError
from donkey_latref.sidecar import FOLDER, SESSION_JSON, read_scores, refuse_tub_path

# Frames recorded, training epochs, batch size (smaller batches = more updates for the same compute),
# and what goes wrong. --quick is a smoke run: a minute is too little driving for three kinds of
# stretches that each outlast the 100-frame score filter, so it records one plastic-film stretch.
PLANS = {"quick": {"frames": 1500, "epochs": 5, "batch_size": 256, "corruption": "plastic"},
         "full": {"frames": 6000, "epochs": 16, "batch_size": 256, "corruption": "mixed"}}


def evaluate(scores, truth):
    """Recall / precision of the pipeline's flags against the simulator's truth, joined on ``_index``.

    ``scores``: DataFrame with ``_index, anomaly`` (1 = flagged, -1 = unscored);
    ``truth``: DataFrame with ``_index, label, kind``. Returns a dict with
    ``overall`` and one entry per corruption kind (recall only: precision is
    a property of all flags, not of one kind).
    """
    m = truth.merge(scores[["_index", "anomaly"]], on="_index", how="left")
    flagged = (m["anomaly"] == 1).to_numpy()
    bad = (m["label"] == 1).to_numpy()
    tp = int((flagged & bad).sum())
    out = {"overall": {"frames": int(len(m)), "corrupted": int(bad.sum()), "flagged": int(flagged.sum()),
                       "recall": tp / bad.sum() if bad.any() else float("nan"),
                       "precision": tp / flagged.sum() if flagged.any() else 0.0,
                       "false_flags": int((flagged & ~bad).sum())}}
    for kind in sorted(set(m.loc[bad, "kind"])):
        k = (m["kind"] == kind).to_numpy()
        out[kind] = {"corrupted": int(k.sum()), "recall": float((flagged & k).sum() / k.sum())}
    return out


def _table(res):
    lines = ["| | corrupted frames | recall | precision |", "|---|---|---|---|"]
    o = res["overall"]
    lines.append("| all | %d of %d | %.3f | %.3f (%d false flags) |"
                 % (o["corrupted"], o["frames"], o["recall"], o["precision"], o["false_flags"]))
    for kind, r in res.items():
        if kind != "overall":
            lines.append("| %s | %d | %.3f | |" % (kind, r["corrupted"], r["recall"]))
    return "\n".join(lines)


def run_demo(out="latref-demo", quick=False, seed=0, frames=None, epochs=None, corruption=None,
             overwrite=True, log=print, pilots=False):
    """Record, clean and score one simulated session; returns the result dict (also in ``out/demo.json``)."""
    import pandas as pd
    from donkey_latref.evaluation.sim.recorder import read_truth, record_session
    from donkey_latref.evaluation.sim.schedule import PAPER_RATIO
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.report import write_report
    from donkey_latref.offline.training import TrainConfig

    plan = dict(PLANS["quick" if quick else "full"])
    if frames is not None:
        plan["frames"] = int(frames)
    if epochs is not None:
        plan["epochs"] = int(epochs)
    corruption = corruption or plan["corruption"]
    if plan["frames"] < 400:
        raise LatrefError("the demo needs at least 400 frames (the score filter spans 100), got %d" % plan["frames"])
    if plan["epochs"] < 1:
        raise LatrefError("--epochs must be >= 1, got %d" % plan["epochs"])
    if not str(out).strip():
        raise LatrefError("--out is empty; give the demo's folder (default latref-demo)")
    refuse_tub_path(out, "--out")                 # its tub and demo.json go in it: never into a car's tub
    if os.path.exists(str(out)) and not os.path.isdir(str(out)):
        raise LatrefError("--out %s is a file; give a folder for the demo" % out)
    tub = os.path.join(str(out), "sim_tub")
    t0 = time.time()
    log("1. recording %d frames (%.0f s of driving, %s corruptions, 10:1) -> %s"
        % (plan["frames"], plan["frames"] / 20.0, corruption, tub))
    record_session(tub, plan["frames"], corruption, PAPER_RATIO, seed, overwrite=overwrite)
    t_rec = time.time() - t0
    log("    %.0f s" % t_rec)
    log("2. cleaning (CAE with latent reference loss, %d epochs; the truth is not read)" % plan["epochs"])
    detector = LatrefDetector(train=TrainConfig(epochs=plan["epochs"], batch_size=plan["batch_size"], seed=seed))
    det, results = pipeline.clean([tub], detector, progress=False)
    t_clean = time.time() - t0 - t_rec
    log("    %.0f s" % t_clean)
    log("3. scoring against the simulator's ground truth (join on _index)")
    scores = pd.DataFrame(read_scores(results[0].sidecar))
    metrics = evaluate(scores, read_truth(tub))
    report = write_report(tub, detector=det)
    res = {"metrics": metrics, "plan": plan, "seed": seed, "corruption": corruption, "tub": tub,
           "report": str(report), "threshold": results[0].threshold,
           "seconds": {"record": round(t_rec, 1), "clean": round(t_clean, 1), "total": round(time.time() - t0, 1)}}
    if pilots:
        from donkey_latref.evaluation.bench_drive import compare_pilots
        log("4. pilots on all / latref-filtered / truly clean frames, one lap each (short Table III)")
        t1 = time.time()
        session = json.load(open(os.path.join(tub, FOLDER, SESSION_JSON)))
        flags = dict(zip(results[0].indexes.tolist(), results[0].anomaly.tolist()))
        res["pilots"] = compare_pilots(tub, flags, session["layout"], seed,
                                       epochs=min(plan["epochs"], 4 if quick else 8), log=log)
        res["seconds"]["pilots"] = round(time.time() - t1, 1)
        res["seconds"]["total"] = round(time.time() - t0, 1)
    with open(os.path.join(str(out), "demo.json"), "w") as fh:
        json.dump(res, fh, indent=1, default=float)
    log("")
    log(_table(metrics))
    log("")
    log("report: %s" % report)
    log("took %.0f s (record %.0f s, clean %.0f s)" % (res["seconds"]["total"], t_rec, t_clean))
    return res

