"""fit -> score -> tag, over one or many tubs: what `latref fit/score/clean` run.

Data flows one way: tubs.open_tub -> frame_cache.build_or_load -> detector
fit / score_samples -> thresholds (per tub, per gap-free segment) ->
tagging (scores.csv, summary.json, optional --apply).
"""
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

import numpy as np

from donkey_latref.contract import same_aspect
from donkey_latref.errors import LatrefError
from donkey_latref.offline import ledger
from donkey_latref.offline.estimator import LatrefDetector
from donkey_latref.offline.frame_cache import FrameCache, build_or_load
from donkey_latref.offline.features import image_signals, motion_signals, static_baselines, usable_groups
from donkey_latref.onboard.image_signals import STATIC_SIGNALS, uses_static_maps
from donkey_latref.offline.thresholds import decide, robust_stats
from donkey_latref.offline.tubs import TubIndex, open_tub, segments, unique_tubs
from donkey_latref.sidecar import (FOLDER, MODEL_DIR, sidecar_dir, spans, tub_identity, write_scores, write_signals,
                                   write_summary)

logger = logging.getLogger(__name__)


@dataclass
class LoadedTub:
    index: TubIndex
    cache: FrameCache
    sidecar: Path
    rescored: frozenset = frozenset()   # _index of latref's own earlier soft-deletions: scored, never trained on

    @property
    def usable(self):
        """Positions of the records to train and fit baselines on: live, with a usable frame, and not
        one latref soft-deleted before (a second `clean` must not learn the frames it removed)."""
        keep = self.index.live & self.cache.valid
        if self.rescored:
            keep &= ~np.isin(self.index.indexes, np.fromiter(self.rescored, dtype=np.int64))
        return np.flatnonzero(keep)


@dataclass
class TubResult:
    path: Path
    sidecar: Path
    indexes: np.ndarray       # _index of each live record
    pcc: np.ndarray           # NaN where unscored
    smoothed: np.ndarray
    anomaly: np.ndarray       # 1 / 0, -1 unscored
    threshold: float          # on the smoothed PCC (the rule's threshold)
    signals: dict = None              # fused signal: smoothed image signals {name: curve} per live record
    decision: np.ndarray = None       # fused signal: lowest oriented robust z of all signals
    short: dict = None                # fused signal: the short-window curves {name: curve}
    raw: dict = None                  # fused signal: the raw per-frame image signals {name: values}
    decided_by: np.ndarray = None     # fused signal: which signal (e.g. "static", "pcc@20") decided each frame
    rules: dict = None                # fused signal: the physical rules' masks, throttle profile, driving progress
    actions: dict = None              # fused signal: the rules' inputs per live record (progress, repeat, throttle)
    summary: dict = field(default_factory=dict)

    @property
    def flagged(self):
        return self.indexes[self.anomaly == 1]


def load_tubs(paths, contract, workdir=None, progress=True) -> List[LoadedTub]:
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
        out.append(LoadedTub(index, cache, sidecar, frozenset(ours)))
    return out


def check_source_size(tub_path, source_size, contract):
    """Refuse a model input larger than the tub's camera frames: the frame contract only shrinks
    (the car refuses such a model at start-up), and an upscaled frame carries nothing more."""
    if not source_size:
        return
    width, height = int(source_size[0]), int(source_size[1])
    if width and height and (width < contract.width or height < contract.height):
        raise LatrefError("%s: its camera frames are %dx%d, smaller than the model input %dx%d; frames are only "
                          "ever shrunk (the car refuses such a model): choose a size of at most %dx%d (--size %d)"
                          % (tub_path, width, height, contract.width, contract.height, width, height,
                             min(width, height) // 8 * 8))


def camera_size(tubs: List[LoadedTub]):
    """'WxH' of the tubs' camera frames (the most common size over their usable frames), or None:
    what the car checks its camera against."""
    sizes = {}
    for t in tubs:
        if t.cache.source_size and all(t.cache.source_size):
            key = "%dx%d" % tuple(t.cache.source_size[:2])
            sizes[key] = sizes.get(key, 0) + len(t.usable)
    size = max(sizes, key=sizes.get) if sizes else None
    for t in tubs:
        if size and t.cache.source_size and all(t.cache.source_size) and \
                not same_aspect(t.cache.source_size, parse_wxh(size)):
            logger.warning("%s: its camera frames are %dx%d, another aspect ratio than the %s the model will ask "
                           "of the car's camera (the most common among the tubs); fit one model per camera",
                           t.index.path.name, t.cache.source_size[0], t.cache.source_size[1], size)
    return size


def parse_wxh(text):
    width, _, height = str(text).partition("x")
    return int(width), int(height)


def warn_other_aspect(tubs: List[LoadedTub], detector):
    """A tub scored by a model fitted on another camera's aspect ratio: every frame is squeezed."""
    trained = getattr(detector, "source_size_", None)
    for t in tubs:
        if trained and t.cache.source_size and all(t.cache.source_size) and \
                not same_aspect(t.cache.source_size, parse_wxh(trained)):
            logger.warning("%s: its camera frames are %dx%d, another aspect ratio than the %s frames the model was "
                           "fitted on; its scores compare squeezed frames", t.index.path.name,
                           t.cache.source_size[0], t.cache.source_size[1], trained)


def training_frames(tubs: List[LoadedTub]):
    """The usable live frames of all tubs: the memory-mapped cache itself when one tub is wholly
    usable (a 2-hour tub is then paged in batch by batch, never copied), else a copy in RAM."""
    if len(tubs) == 1 and len(tubs[0].usable) == len(tubs[0].cache.frames):
        return tubs[0].cache.frames
    return np.concatenate([np.asarray(t.cache.frames[t.usable]) for t in tubs])


def check_windows(tubs: List[LoadedTub], cfg):
    """Refuse a tub with fewer scorable frames than the filter window - for every tub given, before
    any training or any write to a tub, not minutes later or after the tubs before it were changed."""
    for t in tubs:
        n_scored = int((t.index.live & t.cache.valid).sum())
        if n_scored < cfg.window:
            raise LatrefError("%s has %d scorable frames, fewer than the filter window %d; pass a smaller --window"
                              % (t.index.path, n_scored, cfg.window))


def fit(paths, detector: LatrefDetector, workdir=None, progress=True):
    """Fit the detector on the live frames of ``paths`` (unlabeled)."""
    tubs = load_tubs(paths, detector.contract, workdir, progress)
    check_windows(tubs, detector.thresholds)
    frames = training_frames(tubs)
    logger.info("fitting on %d frames from %d tub(s)", len(frames), len(tubs))
    detector.fit(frames, progress=progress)
    detector.trained_on_ = [str(t.index.path) for t in tubs]
    detector.source_size_ = camera_size(tubs)
    cfg = detector.thresholds
    if uses_static_maps(cfg.image_signals):
        detector.static_baseline_, detector.spots_baseline_ = fit_static_baselines(
            tubs, cfg.static_window, cfg.spots_own_window)
    # The offline threshold that travels with the model to the car: the median of the
    # per-tub thresholds of the training tubs.
    results = [score_tub(t, detector) for t in tubs]
    detector.threshold_ = float(np.median([r.threshold for r in results]))
    # the car's calibration: what the training frames look like (latref's earlier deletions left out)
    kept = [~np.isin(r.indexes, np.fromiter(t.rescored, dtype=np.int64)) for r, t in zip(results, tubs)]
    detector.calibration_ = calibration(results, detector.thresholds, kept)
    return detector, tubs, results


def score_tub(tub: LoadedTub, detector: LatrefDetector) -> TubResult:
    """Score one tub: PCC per usable live frame, smoothing per segment, threshold, flags."""
    live = np.flatnonzero(tub.index.live)
    indexes = tub.index.indexes[live]
    usable_mask = tub.cache.valid[live]
    cfg = detector.thresholds
    check_windows([tub], cfg)
    usable = live[usable_mask]
    segs = segments(indexes)
    # an unreadable frame is absent: the usable frames of a gap-free stretch stay one stretch
    groups = usable_groups(segs, usable_mask)
    raw = {"pcc": np.full(len(live), np.nan)}
    raw["pcc"][usable_mask] = _pcc(tub.cache.frames, usable, detector)
    raw_images = {}
    if cfg.image_signals:
        use_static = uses_static_maps(cfg.image_signals)
        baseline = getattr(detector, "static_baseline_", None) if use_static else None
        own_spots = cfg.spots_own_window is not None
        spots_baseline = getattr(detector, "spots_baseline_", None) if own_spots else None
        if use_static and (baseline is None or (own_spots and spots_baseline is None)):
            raise LatrefError("this model has no static-structure baseline (fitted before the static signal or the "
                              "spots' own window, or saved without it); refit it, or score with --signals without "
                              "static and spots")
        values = image_signals(tub.cache.frames, usable, groups, baseline,
                               cfg.static_window, centred=cfg.static_centred, static=use_static,
                               spots="spots" in cfg.image_signals, spots_window=cfg.spots_own_window,
                               spots_baseline=spots_baseline)
        for name in cfg.image_signals:
            raw[name] = raw_images[name] = np.full(len(live), np.nan)
            raw[name][usable_mask] = values[name]
    actions = None
    if cfg.active_rules:
        actions = {"progress": np.full(len(live), np.nan), "repeat": np.full(len(live), np.nan),
                   "throttle": driven_throttles(tub.index)[live]}
        actions["progress"][usable_mask], actions["repeat"][usable_mask] = motion_signals(
            tub.cache.frames, usable, groups)
    d = decide(raw, segs, cfg, actions)
    anomaly = d["anomaly"]
    anomaly[~usable_mask] = -1
    smoothed = d["smoothed"]
    return TubResult(tub.index.path, tub.sidecar, indexes, raw["pcc"], smoothed.pop("pcc"), anomaly, d["threshold"],
                     signals=smoothed or None, decision=d["decision"], short=d["short"], raw=raw_images or None,
                     decided_by=d["decided_by"], rules=d["rules"], actions=actions)


def driven_throttles(index: TubIndex):
    """The throttle that drove the car on each record (NaN where none was recorded)."""
    t = index.drive_throttles
    return np.asarray(index.throttles if t is None else t, dtype=np.float64)


def fit_static_baselines(tubs: List[LoadedTub], static_window, spots_window=None):
    """(static, spots) static-structure baselines over the usable frames of the training tubs, in
    driving order; the spots' is None when they share the static window (``features.static_baselines``)."""
    pairs = []
    for t in tubs:
        usable = t.usable
        pair = static_baselines(t.cache.frames, usable, segments(t.index.indexes[usable]), static_window, spots_window)
        if pair[0] is not None:
            pairs.append(pair)
    if not pairs:
        return None, None

    def vote(maps):   # one tub: its own median; several: the per-pixel median of the tubs' medians
        if maps[0] is None:
            return None
        return maps[0] if len(maps) == 1 else np.median(np.stack(maps), axis=0).astype(np.float32)
    return vote([p[0] for p in pairs]), vote([p[1] for p in pairs])


def _pcc(frames, positions, detector, chunk=8192):
    """PCC of the frames at ``positions``, read from the memory-mapped cache in chunks so a
    long tub is never copied into RAM whole."""
    out = [detector.score_samples(np.asarray(frames[positions[s:s + chunk]]))
           for s in range(0, len(positions), chunk)]
    return np.concatenate(out) if out else np.zeros(0, np.float32)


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
    if cfg.extend_z:
        text += ("; each flagged run grown to its stretch's edges on %d-frame medians (never within %g sigmas)"
                 % (cfg.extend_window, cfg.extend_z))
    return text


def calibration(results, cfg, kept=None):
    """Medians and robust sigmas of the smoothed signals over the training tubs.

    They travel with the model (config.json, ONNX metadata) so the car can make the
    fused decision live without seeing the whole tub. ``kept``: per result, a mask of the
    records to count (default all).
    """
    kept = kept or [np.ones(len(r.smoothed), bool) for r in results]

    def stats(curves, name, z):   # each signal's own z travels with it (the car reads it)
        med, sigma = robust_stats(np.concatenate([c[k] for c, k in zip(curves, kept)]))
        return {"median": med, "sigma": max(sigma, cfg.floor(name) / z), "z": z}

    out = {"signal": cfg.signal, "z": cfg.z, "window": cfg.window,
           "pcc": stats([r.smoothed for r in results], "pcc", cfg.z_for("pcc"))}
    for name in cfg.image_signals:
        st = stats([r.signals[name] for r in results], name, cfg.z_for(name))
        if not np.isfinite(st["median"]):   # e.g. spots on tubs whose segments never fill the static window
            logger.warning("no %s value on the training tubs: the model's calibration leaves it out", name)
            continue
        out[name] = st
    for name in STATIC_SIGNALS:
        if name in out:
            out[name]["window"] = cfg.map_window(name)
    driving = [r.rules for r in results if getattr(r, "rules", None) is not None]
    if cfg.active_rules and driving:
        out["driving"] = driving_calibration(driving, cfg, [len(r.indexes) for r in results
                                                            if getattr(r, "rules", None) is not None])
    if cfg.short_window and all(r.short for r in results):
        out["short"] = {"window": cfg.short_window, "z": cfg.short_z}
        for name in cfg.short_signals:
            out["short"][name] = stats([r.short[name] for r in results], name, cfg.short_z_for(name))
    return out


def driving_calibration(rules, cfg, sizes):
    """What the car's physical rules need (``onboard.driving.LiveRules``): the rules, their
    constants, the training tubs' throttle profile (the longest tub's sign, the median of their
    typical throttles) and their typical view progress."""
    profiles = [(r["profile"], n) for r, n in zip(rules, sizes) if r["profile"]]
    profile = None
    if profiles:
        signs = set(p["sign"] for p, _ in profiles)
        sign = max(profiles, key=lambda pn: pn[1])[0]["sign"]
        if len(signs) > 1:
            logger.warning("the training tubs drive on throttles of both signs; the car takes %+g (the longest "
                           "tub's): fit one model per car", sign)
        profile = {"sign": sign, "typical": float(np.median([p["typical"] for p, _ in profiles]))}
    progress = [r["progress"] for r in rules if r["progress"] is not None and np.isfinite(r["progress"])]
    return {"rules": list(cfg.active_rules), "params": cfg.rule_params(), "profile": profile,
            "progress": float(np.median(progress)) if progress else None}


def write_result(result: TubResult, tub: LoadedTub, detector: LatrefDetector, seconds: float):
    write_scores(result.sidecar, result.indexes, result.pcc, result.smoothed, result.anomaly)
    write_signals(result.sidecar, result.indexes, result.signals or {}, result.decision)
    live = np.flatnonzero(tub.index.live)
    unscored = [{"_index": int(tub.index.indexes[p]), "reason": tub.cache.problems.get(int(p), "unusable")}
                for p in live if not tub.cache.valid[p]]
    summary = {
        "tub": str(result.path), "model_id": detector.model_id, "threshold": result.threshold,
        "threshold_rule": detector.thresholds.to_dict(),
        "decision": describe_decision(detector.thresholds),
        "records": int(len(tub.index)), "live": int(len(live)), "owner_deleted": len(tub.index.deleted),
        "scored": int((result.anomaly >= 0).sum()), "unscored": unscored,
        "flagged": int((result.anomaly == 1).sum()), "flagged_spans": spans(result.indexes, result.anomaly),
        "flagged_by": flagged_by(result),
        "pcc_median": float(np.nanmedian(result.pcc)), "seconds": round(seconds, 2),
        "pcc_median_clean": _finite_or_none(np.nanmedian(result.pcc[result.anomaly == 0]))
        if (result.anomaly == 0).any() else None,   # how well the CAE learned the tub's normal frames
        "segments": len(segments(result.indexes)), "applied": False, "tub_id": tub_identity(tub.index.path),
        "model_dir": str(getattr(detector, "model_dir_", "") or ""),
    }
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
        warn_other_aspect(tubs, detector)
    check_windows(tubs, detector.thresholds)
    if apply:
        for t in tubs:  # refuse before writing anything
            ledger.check_can_apply(t.index, t.sidecar)
    scored = []
    for i, t in enumerate(tubs):     # every tub scored before any is written: one that fails changes none
        t0 = time.perf_counter()
        scored.append((precomputed[i] if precomputed else score_tub(t, detector), time.perf_counter() - t0))
    results = []
    for t, (res, seconds) in zip(tubs, scored):
        write_result(res, t, detector, seconds)
        if apply:
            try:
                # unusable records go too (reversibly, as latref's own): a stock `donkey train`
                # crashes on a missing, truncated or odd-sized image (summary "unscored" says which)
                unusable = res.indexes[res.anomaly == -1]
                added, undone = ledger.apply_tags(t.index, t.sidecar, np.concatenate([res.flagged, unusable]),
                                                  detector.model_id)
                res.summary["unusable_soft_deleted"] = int(len(unusable))
            except LatrefError:
                if results:     # what was already changed, so the error is not read as "nothing changed"
                    logger.error("--apply already ran on %s; %s and the tubs after it are not changed",
                                 ", ".join("%s (%d newly soft-deleted)" % (r.path.name, r.summary["newly_deleted"])
                                           for r in results), t.index.path.name)
                raise
            res.summary["applied"] = True
            res.summary["newly_deleted"] = added
            res.summary["undeleted"] = undone      # latref's earlier deletions this run calls clean
            write_summary(t.sidecar, res.summary)
        results.append(res)
    return results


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
    detector.model_dir_ = detector.save(model_out or tubs[0].sidecar / MODEL_DIR)
    return detector, score(paths, detector, workdir, apply=apply, progress=progress, tubs=tubs,
                           precomputed=results)
