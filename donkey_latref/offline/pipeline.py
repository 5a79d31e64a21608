"""fit -> score -> tag, over one or many tubs: what `latref fit/score/clean` run.

Data flows one way: tubs.open_tub -> frame_cache.build_or_load -> TubFrames ->
the detector's ``fit`` / ``decide`` (``estimator``) -> the sidecar (scores.csv,
summary.json, optional --apply). The detector learns its own state; this
module reads tub folders and writes what the detector decided.
"""
import logging
import time
from pathlib import Path
from typing import List, Optional

import numpy as np

from donkey_latref.contract import same_aspect
from donkey_latref.errors import LatrefError
from donkey_latref.offline import ledger
from donkey_latref.offline.estimator import LatrefDetector
from donkey_latref.offline.frame_cache import build_or_load
from donkey_latref.offline.tub_decision import TubResult
from donkey_latref.offline.tub_frames import TubFrames, check_windows, parse_wxh
from donkey_latref.offline.tubs import open_tub, segments, unique_tubs
from donkey_latref.sidecar import (FOLDER, MODEL_DIR, sidecar_dir, spans, tub_identity, write_scores, write_signals,
                                   write_summary)

logger = logging.getLogger(__name__)


def load_tubs(paths, contract, workdir=None, progress=True) -> List[TubFrames]:
    if not paths:
        raise LatrefError("no tub given")
    out = []
    for p in unique_tubs(paths):
        index = open_tub(p)
        if len(index) == 0:
            raise LatrefError("%s is empty (no records)" % index.path)
        sidecar = sidecar_dir(index.path, workdir)
        sidecars = {Path(sidecar), index.path / FOLDER}            # the workdir's ledger and the tub's own
        ours = set().union(*(ledger.latref_deletions(sc, index.path) for sc in sidecars)) & index.deleted
        if ours:
            # latref's own soft-deletions are scored again, with the rest (not trained on: ``usable``):
            # scores.csv keeps covering them, so after `latref restore` the filter hook still knows them
            index.deleted = index.deleted - ours
            logger.info("%s: %d record(s) latref soft-deleted earlier are scored again (the owner's %d "
                        "deletions stay out)", index.path.name, len(ours), len(index.deleted))
        if not index.live.any():
            raise LatrefError("%s: all %d records are deleted; nothing to score" % (index.path, len(index)))
        cache = build_or_load(index, contract, sidecar, progress=progress)
        if not (index.live & cache.valid).any():
            reasons = sorted(set((cache.problems or {}).values()))
            raise LatrefError("%s: none of its live frames could be decoded%s" % (
                index.path, " (%s)" % ", ".join(reasons[:3]) if reasons else ""))
        check_source_size(index.path, cache.source_size, contract)
        out.append(TubFrames(index, cache, sidecar, frozenset(ours)))
    return out


def check_source_size(tub_path, source_size, contract):
    """Refuse a model input larger than the tub's camera frames: the frame contract only shrinks
    (the car refuses such a model at start-up), and an upscaled frame carries nothing more."""
    if not source_size:
        return
    width, height = int(source_size[0]), int(source_size[1])
    if width and height and (width < contract.width or height < contract.height):
        side = min(width, height) // 8 * 8
        remedy = ("fit a model of at most that size (latref clean or fit --size %d; a fitted model keeps its "
                  "size)" % side if side >= 8 else "no model is that small (8x8 at least)")
        raise LatrefError("%s: its camera frames are %dx%d, smaller than the model input %dx%d; frames are only "
                          "ever shrunk (the car refuses such a model): %s"
                          % (tub_path, width, height, contract.width, contract.height, remedy))


def check_other_camera(tubs: List[TubFrames], detector):
    """Refuse a tub of the other kind of camera than the model's (grey or RGB: a grey tub's R = G = B
    frames are nothing an RGB model has seen); warn of one of another aspect ratio (every frame is
    squeezed)."""
    trained_depth = getattr(detector, "source_depth_", 3)
    for t in tubs:
        depth = t.cache.source_depth
        if depth != trained_depth:
            raise LatrefError("%s is a%s camera's tub but the model was fitted on a%s camera's tubs; fit one model "
                              "per camera" % (t.index.path, " grayscale" if depth == 1 else "n RGB",
                                              " grayscale" if trained_depth == 1 else "n RGB"))
    trained = detector.source_size_
    for t in tubs:
        if trained and t.cache.source_size and all(t.cache.source_size) and \
                not same_aspect(t.cache.source_size, parse_wxh(trained)):
            logger.warning("%s: its camera frames are %dx%d, another aspect ratio than the %s frames the model was "
                           "fitted on; its scores compare squeezed frames", t.index.path.name,
                           t.cache.source_size[0], t.cache.source_size[1], trained)


def fit(paths, detector: LatrefDetector, workdir=None, progress=True):
    """Fit the detector on the live frames of ``paths`` (unlabeled); returns (detector, the tubs
    loaded, their decisions)."""
    tubs = load_tubs(paths, detector.contract, workdir, progress)
    results = detector.fit_decide(tubs, progress=progress)
    return detector, tubs, results


def _finite_or_none(value):
    return float(value) if value is not None and np.isfinite(value) else None


def flagged_by(result: TubResult):
    """{signal: flagged frames it decided}, and per flagged span the signal that decided most of it."""
    if result.decided_by is None:
        return {}
    flagged = result.anomaly == 1
    names, counts = np.unique(result.decided_by[flagged].astype(str), return_counts=True)
    per_span = []
    for a, b in spans(result.indexes, result.anomaly):
        inside = flagged & (result.indexes >= a) & (result.indexes <= b)
        span_names, span_counts = np.unique(result.decided_by[inside].astype(str), return_counts=True)
        per_span.append(str(span_names[np.argmax(span_counts)]))
    return {"frames": {str(n): int(c) for n, c in zip(names, counts)}, "spans": per_span}


def describe_decision(cfg):
    if cfg.signal != "fused":
        return "median-filtered PCC (window %d) < threshold" % cfg.window
    own = ["%s %g" % (n, cfg.z_for(n)) for n in cfg.signals if cfg.z_for(n) != cfg.z]
    text = "%s, median-filtered over %d frames, more than %g robust sigmas off the tub's median%s" % (
        " or ".join(cfg.signals), cfg.window, cfg.z, " (%s)" % ", ".join(own) if own else "")
    if cfg.short_window:
        text += "; or over %d frames, more than %g sigmas" % (cfg.short_window, cfg.short_z)
        if "pcc" in cfg.short_signals and cfg.short_z_for("pcc") != cfg.short_z:
            text += " (pcc %g)" % cfg.short_z_for("pcc")
    if cfg.lens_signals:
        text += "; or %s summed, more than %g sigmas" % (" + ".join(cfg.lens_signals), cfg.lens_z)
    if cfg.extend_z:
        text += ("; each flagged run grown to its stretch's edges on %d-frame medians (never within %g sigmas)"
                 % (cfg.extend_window, cfg.extend_z))
    return text


def write_result(result: TubResult, tub: TubFrames, detector: LatrefDetector, seconds: float):
    write_scores(result.sidecar, result.indexes, result.pcc, result.smoothed, result.anomaly)
    write_signals(result.sidecar, result.indexes, result.signals or {}, result.decision)
    live = np.flatnonzero(tub.index.live)
    unscored = [{"_index": int(tub.index.indexes[p]), "reason": tub.cache.problems.get(int(p), "unusable")}
                for p in live if not tub.cache.valid[p]]
    summary = {
        "tub": str(result.path), "model_id": detector.model_id, "threshold": result.threshold,
        "decision_config": detector.decision_config.to_dict(),
        "decision": describe_decision(detector.decision_config),
        "records": int(len(tub.index)), "live": int(len(live)), "owner_deleted": len(tub.index.deleted),
        "scored": int((result.anomaly >= 0).sum()), "unscored": unscored,
        "flagged": int((result.anomaly == 1).sum()), "flagged_spans": spans(result.indexes, result.anomaly),
        "flagged_by": flagged_by(result),
        "pcc_median": float(np.nanmedian(result.pcc)), "seconds": round(seconds, 2),
        "pcc_median_clean": _finite_or_none(np.nanmedian(result.pcc[result.anomaly == 0]))
        if (result.anomaly == 0).any() else None,   # how well the CAE learned the tub's normal frames
        "segments": len(segments(result.indexes)), "applied": False, "tub_id": tub_identity(tub.index.path),
        "model_dir": str(detector.model_dir_ or ""),
    }
    if result.recording is not None:
        summary["recording"] = result.recording      # the rate the decision kept its seconds at
    if result.rules is not None:
        summary["driving"] = {"throttle_profile": result.rules["profile"],
                              "driving_progress": _finite_or_none(result.rules["progress"])}
    result.summary = summary
    write_summary(result.sidecar, summary)
    return summary


def score(paths, detector: LatrefDetector, workdir=None, apply=False, progress=True, tubs=None,
          precomputed=None):
    """Score every tub, then tag and (optionally) soft-delete tub by tub; returns TubResults.

    ``tubs``/``precomputed`` let `clean` hand over what `fit` already loaded and scored.
    """
    if tubs is None:
        tubs = load_tubs(paths, detector.contract, workdir, progress)
        check_other_camera(tubs, detector)
    check_windows(tubs, detector.decision_config)
    if apply:
        for t in tubs:  # refuse before writing anything
            ledger.check_can_apply(t.index, t.sidecar)
    scored = []
    for i, t in enumerate(tubs):     # every tub scored before any is written: one that fails changes none
        t0 = time.perf_counter()
        scored.append((precomputed[i] if precomputed else detector.decide(t), time.perf_counter() - t0))
    results = []
    for t, (res, seconds) in zip(tubs, scored):
        write_result(res, t, detector, seconds)
        if apply:
            try:
                apply_flags(t.index, t.sidecar, res.indexes, res.anomaly, detector.model_id, res.summary)
            except LatrefError:
                if results:     # what was already changed, so the error is not read as "nothing changed"
                    logger.error("--apply already ran on %s; %s and the tubs after it are not changed",
                                 ", ".join("%s (%d newly soft-deleted)" % (r.path.name, r.summary["newly_deleted"])
                                           for r in results), t.index.path.name)
                raise
        results.append(res)
    return results


def apply_flags(index, sidecar, indexes, anomaly, model_id, summary):
    """--apply on one scored tub: soft-delete its flagged records (``ledger.apply_tags``) and say so in
    its ``summary`` (written again). Unusable records go too (reversibly, as latref's own): a stock
    `donkey train` crashes on a missing, truncated or odd-sized image (summary "unscored" says which),
    and on a record without a number for the steering or the throttle in a tub that records them
    (donkeycar leaves a None out of the record: a drive's first loops).
    `score` runs it after writing each tub; a fleet's driver runs it on what its workers wrote."""
    indexes, anomaly = np.asarray(indexes), np.asarray(anomaly)
    unusable = indexes[anomaly == -1]
    no_controls = _without_controls(index, indexes[anomaly == 0])
    if len(no_controls):
        logger.info("%s: %d record(s) without a number for user/angle or user/throttle are soft-deleted too "
                    "(donkey train's loaders fail on them)", index.path.name, len(no_controls))
    added, undone = ledger.apply_tags(index, sidecar, np.concatenate([indexes[anomaly == 1], unusable, no_controls]),
                                      model_id)
    summary["unusable_soft_deleted"] = int(len(unusable))
    summary["no_controls_soft_deleted"] = int(len(no_controls))
    summary["applied"] = True
    summary["newly_deleted"] = added
    summary["undeleted"] = undone      # latref's earlier deletions this run calls clean
    write_summary(sidecar, summary)
    return summary


def _without_controls(index, indexes):
    """Those of ``indexes`` without a finite ``user/angle`` or ``user/throttle``, in a tub whose live
    records hold both somewhere (a tub recorded without actions is not one donkey train reads)."""
    live = index.live
    if not (np.isfinite(index.angles[live]).any() and np.isfinite(index.throttles[live]).any()):
        return np.zeros(0, dtype=np.int64)
    missing = ~(np.isfinite(index.angles) & np.isfinite(index.throttles))
    return np.asarray(indexes, dtype=np.int64)[np.isin(indexes, index.indexes[missing])]


def clean(paths, detector: Optional[LatrefDetector] = None, workdir=None, apply=False, progress=True,
          model_out=None):
    """fit + score + tag in one go (the `latref clean` command)."""
    detector = detector or LatrefDetector()
    if apply:
        for p in paths:  # refuse a tub --apply cannot serve before spending minutes on training
            index = open_tub(p)
            ledger.check_can_apply(index, sidecar_dir(index.path, workdir, create=False))
    detector, tubs, results = fit(paths, detector, workdir, progress)
    # The report's reconstruction gallery needs the model: keep it beside the scores.
    detector.save(model_out or tubs[0].sidecar / MODEL_DIR)
    return detector, score(paths, detector, workdir, apply=apply, progress=progress, tubs=tubs,
                           precomputed=results)
