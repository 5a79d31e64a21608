"""One tub's decision: the detector's signals over a tub's ordered frames -> ``thresholds.decide``.

``decide_tub`` is what ``LatrefDetector.decide`` / ``predict`` run per tub: the
PCC per usable frame, the image signals per gap-free stretch, the physical
rules' inputs, then the median filters and the threshold. ``calibration`` is
what the car takes from the training tubs' decisions (medians, robust sigmas,
the driving profile); ``fit_static_baselines`` the static-structure maps.
"""
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import List

import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.offline import frame_rate
from donkey_latref.offline.features import image_signals, motion_signals, static_baselines, usable_groups
from donkey_latref.offline.thresholds import LENS_FLOOR, decide, robust_stats
from donkey_latref.offline.tub_frames import TubFrames, check_windows, driven_throttles
from donkey_latref.offline.tubs import segments
from donkey_latref.onboard.driving import judge_every
from donkey_latref.onboard.image_signals import DIRECTIONS, LENS, STATIC_SIGNALS, signed_z, uses_static_maps

logger = logging.getLogger(__name__)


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
    actions: dict = None              # fused signal: the rules' inputs per live record (progress, repeat, jitter, throttle)
    recording: dict = None            # the tub's recording rate and how the decision kept its seconds (frame_rate)
    summary: dict = field(default_factory=dict)

    @property
    def flagged(self):
        return self.indexes[self.anomaly == 1]

    def margin(self, cfg):
        """Per live record, how far inside normal it is (negative: past the threshold; NaN: unscored):
        the fused decision's lowest robust z plus ``cfg.z``, or the smoothed PCC minus the threshold."""
        if self.decision is not None:
            out = np.asarray(self.decision, np.float64) + cfg.z
        else:
            out = np.asarray(self.smoothed, np.float64) - self.threshold
        return np.where(self.anomaly >= 0, out, np.nan)


def decide_tub(tub: TubFrames, detector) -> TubResult:
    """Score one tub: PCC per usable live frame, smoothing per segment, threshold, flags.
    ``detector``: a fitted LatrefDetector (or any scorer with ``thresholds`` and ``score_samples``;
    the static signals also read its ``static_baseline_`` and ``spots_baseline_``). The fused decision
    is kept in seconds at the tub's own recording rate (``frame_rate``)."""
    live = np.flatnonzero(tub.index.live)
    indexes = tub.index.indexes[live]
    usable_mask = tub.cache.valid[live]
    cfg = detector.decision_config
    check_windows([tub], cfg)
    segs = segments(indexes)
    pcc = tub_pcc(tub, detector)
    rate = frame_rate.tub_rate(tub.index) if cfg.signal == "fused" else float("nan")
    cfg = frame_rate.at_rate(cfg, rate)
    m = judge_every(rate)
    if m == 1:
        d, actions, raw_images = _decide_records(tub, detector, cfg, live, usable_mask, segs, pcc)
    else:
        judged, judged_segs, owner = frame_rate.judged_records(segs, usable_mask, m)
        owner[~usable_mask] = -1                  # an unreadable record takes no judge's values: NaN, as at 20 Hz
        d, actions, raw_images = _decide_records(tub, detector, cfg, live[judged], usable_mask[judged], judged_segs,
                                                 pcc[judged])
        d, actions, raw_images = (frame_rate.spread(x, owner) for x in (d, actions, raw_images))
    scaled = cfg is not detector.decision_config
    if m > 1 or scaled:
        logger.info("%s: recorded at %.0f Hz: %s", tub.index.path.name, rate,
                    "judged on every %d records" % m if m > 1 else "the decision's durations scaled to it")
    recording = {"hz": round(rate, 1) if np.isfinite(rate) else None, "judged_every": m,
                 "durations_scaled": bool(scaled)}
    if scaled:                                   # the durations the decision counted, in this tub's records
        recording["durations"] = {name: getattr(cfg, name) for name in frame_rate.TIME_COUNTS}
    anomaly = d["anomaly"]
    anomaly[~usable_mask] = -1
    smoothed = d["smoothed"]
    return TubResult(tub.index.path, tub.sidecar, indexes, pcc, smoothed.pop("pcc"), anomaly, d["threshold"],
                     signals=smoothed or None, decision=d["decision"], short=d["short"], raw=raw_images or None,
                     decided_by=d["decided_by"], rules=d["rules"], actions=actions, recording=recording)


def _decide_records(tub, detector, cfg, live, usable_mask, segs, pcc):
    """``thresholds.decide`` over the live records at positions ``live`` (``segs``: their gap-free
    slices, ``pcc``: theirs): (decision, the rules' inputs, the raw image signals)."""
    usable = live[usable_mask]
    # an unreadable frame is absent: the usable frames of a gap-free stretch stay one stretch
    groups = usable_groups(segs, usable_mask)
    raw = {"pcc": pcc}
    raw_images = {}
    if cfg.image_signals:
        use_static = uses_static_maps(cfg.image_signals)
        baseline = detector.static_baseline_ if use_static else None
        own_spots = cfg.spots_own_window is not None
        spots_baseline = detector.spots_baseline_ if own_spots else None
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
        actions = {"throttle": driven_throttles(tub.index)[live]}
        for name, values in motion_signals(tub.cache.frames, usable, groups).items():
            actions[name] = np.full(len(live), np.nan)
            actions[name][usable_mask] = values
    return decide(raw, segs, cfg, actions), actions, raw_images


def fit_static_baselines(tubs: List[TubFrames], static_window, spots_window=None):
    """(static, spots) static-structure baselines over the usable frames of the training tubs, in
    driving order; the spots' is None when they share the static window (``features.static_baselines``)."""
    pairs = []
    for t in tubs:
        positions, groups = _baseline_frames(t)
        pair = static_baselines(t.cache.frames, positions, groups, static_window, spots_window)
        if pair[0] is not None:
            pairs.append(pair)
    if not pairs:
        return None, None

    def vote(maps):   # one tub: its own median; several: the per-pixel median of the tubs' medians
        if maps[0] is None:
            return None
        return maps[0] if len(maps) == 1 else np.median(np.stack(maps), axis=0).astype(np.float32)
    return vote([p[0] for p in pairs]), vote([p[1] for p in pairs])


def _baseline_frames(t: TubFrames):
    """(positions, their gap-free slices) of the usable frames the static maps are fitted on: every
    judged record of a tub recorded fast (``onboard.driving.judge_every``), as its decision reads them."""
    usable = t.usable
    m = judge_every(frame_rate.tub_rate(t.index))
    if m == 1:
        return usable, segments(t.index.indexes[usable])
    live = np.flatnonzero(t.index.live)
    judged, judged_segs, _ = frame_rate.judged_records(segments(t.index.indexes[live]), np.isin(live, usable), m)
    return live[judged], judged_segs


def tub_pcc(tub: TubFrames, detector, chunk=8192):
    """PCC per live record of ``tub`` (NaN where the frame is unusable), read from the memory-mapped
    cache in chunks so a long tub is never copied into RAM whole."""
    live = np.flatnonzero(tub.index.live)
    usable_mask = tub.cache.valid[live]
    positions = live[usable_mask]
    out = [detector.score_samples(np.asarray(tub.cache.frames[positions[s:s + chunk]]))
           for s in range(0, len(positions), chunk)]
    pcc = np.full(len(live), np.nan)
    pcc[usable_mask] = np.concatenate(out) if out else np.zeros(0, np.float32)
    return pcc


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
    lens = lens_calibration(results, cfg, out, kept)
    if lens is not None:
        out[LENS] = lens
    driving = [r.rules for r in results if r.rules is not None]
    if cfg.active_rules and driving:
        out["driving"] = driving_calibration(driving, cfg, [len(r.indexes) for r in results
                                                            if r.rules is not None])
    if cfg.short_window and all(r.short for r in results):
        out["short"] = {"window": cfg.short_window, "z": cfg.short_z}
        for name in cfg.short_signals:
            out["short"][name] = stats([r.short[name] for r in results], name, cfg.short_z_for(name))
    return out


def lens_calibration(results, cfg, stats, kept):
    """The car's summed lens evidence: the median and robust sigma, over the training tubs' frames where
    the static signals are judged, of the sum of the lens signals' oriented z against their calibration
    (``stats``); None when the decision sums none or the tubs never judged them."""
    names = cfg.lens_signals
    if not names or any(n not in stats for n in names):
        return None
    totals = []
    for r, k in zip(results, kept):
        total = sum(signed_z(r.signals[n], stats[n]["median"], stats[n]["sigma"], DIRECTIONS[n]) for n in names)
        judged = (r.rules or {}).get("judged")
        totals.append(total[k if judged is None else k & judged])
    med, sigma = robust_stats(np.concatenate(totals))
    if not np.isfinite(med):
        logger.warning("no judged frames for the summed lens evidence on the training tubs: the car leaves it out")
        return None
    return {"median": med, "sigma": max(sigma, LENS_FLOOR), "z": cfg.lens_z, "signals": list(names)}


def driving_calibration(rules, cfg, sizes):
    """What the car's physical rules need (``onboard.driving.LiveRules``): the rules, their
    constants, the training tubs' throttle profile (the longest tub's sign, the median of their
    typical throttles) and their typical view progress and change per frame (the median over tubs)."""
    profiles = [(r["profile"], n) for r, n in zip(rules, sizes) if r["profile"]]
    profile = None
    if profiles:
        signs = set(p["sign"] for p, _ in profiles)
        sign = max(profiles, key=lambda pn: pn[1])[0]["sign"]
        if len(signs) > 1:
            logger.warning("the training tubs drive on throttles of both signs; the car takes %+g (the longest "
                           "tub's): fit one model per car", sign)
        profile = {"sign": sign, "typical": float(np.median([p["typical"] for p, _ in profiles]))}
    def typical(key):
        values = [r.get(key) for r in rules if r.get(key) is not None and np.isfinite(r.get(key))]
        return float(np.median(values)) if values else None
    return {"rules": list(cfg.active_rules), "params": cfg.rule_params(), "profile": profile,
            "progress": typical("progress"), "jitter": typical("jitter")}
