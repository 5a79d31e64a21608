"""Detection metrics against per-frame ground truth, and their summary over seeds.

Everything takes a boolean ``truth`` (True = corrupted frame) aligned with the
per-frame arrays. Scores follow the detector convention: *higher = more
normal* (PCC); AUROC is computed for the anomaly score ``-score``.
"""
import math

import numpy as np

from donkey_latref.runs import runs


def auroc(truth, anomaly_score):
    """Area under the ROC curve of ``anomaly_score`` (higher = more anomalous); NaN if one class is missing."""
    truth = np.asarray(truth, dtype=bool)
    s = np.asarray(anomaly_score, dtype=np.float64)
    ok = np.isfinite(s)
    truth, s = truth[ok], s[ok]
    if truth.all() or not truth.any():
        return float("nan")
    from sklearn.metrics import roc_auc_score
    return float(roc_auc_score(truth, s))


def near_anomaly(truth, distance):
    """Frames within ``distance`` frames of a corrupted frame (the median filter's bleed zone)."""
    truth = np.asarray(truth, dtype=bool)
    if distance <= 0 or not truth.any():
        return truth.copy()
    k = np.ones(2 * distance + 1)
    return np.convolve(truth.astype(float), k, mode="same") > 0


def stretch_recall(truth, flagged):
    """Fraction flagged of each contiguous corrupted stretch, in order: which stretch a miss is in."""
    return [float(np.mean(flagged[a:b])) for a, b in runs(truth)]


def detection(truth, flagged, score=None, smoothed=None, bleed=50):
    """Recall, precision, false-flag rates and AUROCs of one run on one tub.

    ``ff_rate``: flagged clean frames / clean frames. ``ff_far``: the same
    over clean frames more than ``bleed`` frames from any corrupted frame, so
    the median filter's smearing at stretch edges is told apart from false
    alarms in the middle of clean driving. Precision is 0 when nothing is flagged
    (as the paper's Table II writes it for the ablation).
    """
    truth = np.asarray(truth, dtype=bool)
    flagged = np.asarray(flagged, dtype=bool)
    if truth.shape != flagged.shape:
        raise ValueError("truth and flags differ in length: %d vs %d" % (len(truth), len(flagged)))
    tp = int((truth & flagged).sum())
    n_pos, n_flag = int(truth.sum()), int(flagged.sum())
    clean = ~truth
    far = ~near_anomaly(truth, bleed)
    out = {
        "recall": tp / n_pos if n_pos else float("nan"),
        "precision": tp / n_flag if n_flag else 0.0,
        "ff_rate": float((flagged & clean).sum() / max(clean.sum(), 1)),
        "ff_far": float((flagged & far).sum() / max(far.sum(), 1)),
        "n": int(len(truth)), "n_corrupt": n_pos, "n_flagged": n_flag, "tp": tp,
        "stretch_recall": stretch_recall(truth, flagged),
    }
    if score is not None:
        out["auroc"] = auroc(truth, -np.asarray(score, dtype=np.float64))
    if smoothed is not None:
        out["auroc_smoothed"] = auroc(truth, -np.asarray(smoothed, dtype=np.float64))
    return out


def summarize(values):
    """mean, sd (ddof 0), min, max and n of the finite values (NaN mean when none)."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"mean": float("nan"), "sd": float("nan"), "min": float("nan"), "max": float("nan"), "n": 0}
    return {"mean": float(v.mean()), "sd": float(v.std()), "min": float(v.min()), "max": float(v.max()),
            "n": int(v.size)}


def fmt(summary, digits=3):
    """'0.964 ± 0.012' (the ± is the sd over seeds; omitted for a single run)."""
    m = summary["mean"]
    if m is None or (isinstance(m, float) and math.isnan(m)):
        return "–"
    if summary["n"] <= 1:
        return "%.*f" % (digits, m)
    return "%.*f ± %.*f" % (digits, m, digits, summary["sd"])
