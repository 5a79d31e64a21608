"""`latref bench detect`: the paper's Table II and Figures 4-6 on our data, side by side.

The grid is (dataset, method, seed). Each finished cell is one JSON file under
``OUT/cells/<dataset>/`` whose name carries a hash of everything that defines
it (method config, epochs, profile, dataset), so a finished cell is never
recomputed and a changed default detector gets new cells instead of stale ones.

Datasets: ``detect_datasets`` (10 clean : 1 corrupted, in contiguous stretches, drawn
several times); the tables and figures: ``detect_report``. Every variant's frame metrics
(``metrics.detection``) come with event-level ones (``events.evaluate`` against
``detect_datasets.dataset_events``): event recall, false events and false frames per 10,000
clean frames, boundary error.

Methods: ``paper`` (Table I CAE, lambda 1, M 200, PCC, median 100, median -
0.05), ``latref`` (``LatrefDetector()`` as it is at run time, only epochs and
seed set), ``ablation`` (lambda 0, paper threshold), ``gcl``
(baselines.gcl: a loose, GCL-like adaptation), ``cleanvision`` (baselines.cleanvision_baseline) and
``stats`` (cheap per-frame image statistics, diagnostics). CAE methods are
read through ``offline.pipeline`` (fit -> TubResult).
"""
import dataclasses
import hashlib
import json
import logging
import time
from pathlib import Path

import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import read_json_object
from donkey_latref.evaluation import metrics
from donkey_latref.evaluation.detect_datasets import (BENCH_VERSION, CORRUPTIONS, EVENT_MARGIN, PROFILES, WINDOW,
                                                      Dataset, Profile, base_name, build_dataset, dataset_events,
                                                      dataset_names, default_tubs_root, select, write_json)
from donkey_latref.evaluation.detect_report import TSNE_METHODS, write_report

logger = logging.getLogger(__name__)

#: what a finished cell holds; one without them is an interrupted or damaged write
CELL_KEYS = {"dataset", "kind", "method", "seed", "epochs", "config", "variants"}

CAE_METHODS = ("paper", "latref", "latref-central", "ablation", "gcl")
METHODS = CAE_METHODS + ("cleanvision", "stats")
DETERMINISTIC = ("cleanvision", "stats")    # run once (seed 0): no randomness to average over


# -- methods ---------------------------------------------------------------------------------
def make_detector(method, epochs, seed):
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.model import CAEConfig
    from donkey_latref.offline.thresholds import DecisionConfig
    from donkey_latref.offline.training import TrainConfig
    # The paper decides on the median-filtered PCC alone: pin every decision option the
    # default detector may have grown since (e.g. the fused PCC + sharpness signal).
    fields = {f.name for f in dataclasses.fields(DecisionConfig)}
    pcc_only = {k: v for k, v in (("signal", "pcc"), ("pcc_pixels", "all")) if k in fields}
    paper_thr = DecisionConfig(window=WINDOW, rule="margin", margin=0.05, **pcc_only)
    table1 = CAEConfig(width=64, height=64, latent_dim=256, channels=(16, 32, 64))
    if method in ("latref", "latref-central"):
        det = LatrefDetector()
        # latref-central: the default with its references re-drawn among typical frames
        # (TrainConfig.references), against the contamination the diagnostics table shows
        refs = {"references": "central"} if method == "latref-central" else {}
        det.train = dataclasses.replace(det.train, epochs=epochs, seed=seed, **refs)
        return det
    if method in ("paper", "ablation"):
        lam = 1.0 if method == "paper" else 0.0
        train = TrainConfig(epochs=epochs, batch_size=256, lr=5e-4, lam=lam, n_references=200, loss="l2", seed=seed)
        return LatrefDetector(cae=table1, train=train, decision_config=paper_thr)
    if method == "gcl":
        from donkey_latref.evaluation.baselines.gcl import GCLConfig, GCLDetector
        return GCLDetector(cae=table1, config=GCLConfig(epochs=epochs, seed=seed), decision_config=paper_thr)
    raise LatrefError("unknown method %r" % method)


#: what a label-free rule on one curve depends on (the rest of DecisionConfig is the fused decision's)
CURVE_RULE_KEYS = ("window", "rule", "margin", "z", "margin_floor", "signal")


def _rule_config(thresholds, fused_too=False):
    """The threshold settings a cell's numbers depend on, so that growing the fused decision does not
    invalidate the cells of methods that never use it; the fused one's also hold the physical rules'
    module constants (``driving.rule_constants``), which no field of the config names."""
    from donkey_latref.onboard.driving import rule_constants
    d = thresholds.to_dict()
    return dict(d, rule_constants=rule_constants()) if fused_too else {k: d[k] for k in CURVE_RULE_KEYS}


def method_config(method, epochs, seed):
    if method in CAE_METHODS:
        det = make_detector(method, epochs, seed)
        thr = _rule_config(det.decision_config, fused_too=det.decision_config.signal == "fused")
        if method == "gcl":
            return {"cae": det.cae.to_dict(), "gcl": det.config.to_dict(), "thresholds": thr}
        return {"cae": det.cae.to_dict(), "train": det.train.to_dict(), "thresholds": thr}
    if method == "cleanvision":
        import cleanvision
        return {"cleanvision": cleanvision.__version__, "thresholds": _rule_config(default_decision_config())}
    # the static-structure statistics use the fused decision's static windows and centring
    return {"stats": ["laplacian_var", "contrast", "brightness", "static", "spots"],
            "thresholds": _rule_config(default_decision_config()),
            "static": {k: default_decision_config().to_dict()[k] for k in ("static_window", "static_centred", "spots_window")}}


def default_decision_config():
    from donkey_latref.offline.estimator import LatrefDetector
    return LatrefDetector().decision_config


def _curves(score, smoothed, thr, flagged, indexes):
    """A variant's curves over the judged records: ``flagged`` holds positions in them, ``indexes``
    their ``_index`` in the dataset's tub (not the same where the copy keeps an owner's erased run)."""
    r = lambda a: [None if not np.isfinite(v) else round(float(v), 5) for v in np.asarray(a, np.float64)]
    return {"score": r(score), "smoothed": r(smoothed), "threshold": float(thr),
            "flagged": np.flatnonzero(flagged).tolist(), "indexes": np.asarray(indexes, np.int64).tolist()}


#: the event-level numbers kept at a variant's top level (so that they are summarised over seeds)
EVENT_KEYS = ("event_recall", "false_events_10k", "false_frames_10k", "boundary_error", "event_frame_recall",
              "event_frame_precision", "n_events", "n_caught", "false_events", "false_frames", "n_clean")


def detection(ds, indexes, truth, flagged, score=None, smoothed=None):
    """``metrics.detection`` of one variant, with the event-level metrics against the dataset's events
    (``indexes``: the ``_index`` of each judged record of the dataset's tub)."""
    from donkey_latref.events import evaluate
    flagged = np.asarray(flagged, bool)
    m = metrics.detection(truth, flagged, score, smoothed)
    r = evaluate(indexes, flagged.astype(np.int8), dataset_events(ds), margin=EVENT_MARGIN)
    m.update(zip(EVENT_KEYS, (r["event_recall"], r["false_events_per_10k"], r["false_frames_per_10k"],
                              r["boundary_error"], r["frame_recall"], r["frame_precision"], r["n_events"],
                              r["n_caught"], r["false_events"], r["false_frames"], r["n_clean"])))
    m["events"] = {"margin": EVENT_MARGIN, "per_kind": r["per_kind"], "n_absent": r["n_absent"],
                   "false_runs": r["false_runs"][:100]}
    return m


def _label_free(score, window, thresholds, indexes):
    """Median-filter a higher-is-normal score per gap-free segment of the judged records' ``indexes``
    (never across an owner's erased run) and flag it with the detector's label-free rule."""
    from donkey_latref.offline.thresholds import smooth_segments, threshold
    from donkey_latref.offline.tubs import segments
    smoothed = smooth_segments(np.asarray(score, np.float64), segments(np.asarray(indexes)), window)
    thr = threshold(smoothed, thresholds)
    return smoothed, thr, smoothed < thr


def _reference_diagnostics(det, frames, truth):
    """How contaminated the reference set is and whom corrupted frames pick as nearest reference."""
    ref = det.reference_index_
    if ref is None or len(frames) != len(truth):
        return {}
    z = det.transform(np.asarray(frames))
    import torch
    nn_ref = torch.cdist(torch.from_numpy(z), torch.from_numpy(z[ref])).argmin(1).numpy()
    nn_corrupt = truth[ref][nn_ref]
    norms = np.linalg.norm(z, axis=1)
    return {"refs": int(len(ref)), "refs_corrupt": int(truth[ref].sum()),
            "corrupt_nearest_ref_corrupt": float(nn_corrupt[truth].mean()) if truth.any() else float("nan"),
            "clean_nearest_ref_corrupt": float(nn_corrupt[~truth].mean()),
            "latent_norm_clean": float(norms[~truth].mean()),
            "latent_norm_corrupt": float(norms[truth].mean()) if truth.any() else float("nan")}


def run_cae_cell(ds: Dataset, method, epochs, seed, snapshot_path=None):
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.tub_decision import decide_tub
    from donkey_latref.offline.tub_frames import training_frames
    det = make_detector(method, epochs, seed)
    snaps = {}
    tubs = pipeline.load_tubs([ds.tub], det.contract, None, progress=False)
    frames = training_frames(tubs)
    if method == "gcl":
        det.fit(frames)
        res = decide_tub(tubs[0], det)
        extra = {"history": det.history_}
    else:
        on_epoch = (_snapshots(frames, ds.truth[tubs[0].usable], epochs, seed, snaps)   # over the frames trained on
                    if snapshot_path is not None else None)
        res = det.fit_decide(tubs, progress=False, on_epoch=on_epoch)[0]
        extra = {"history": det.history_}
        try:
            extra["references"] = _reference_diagnostics(det, frames, ds.truth[tubs[0].usable])
        except Exception as exc:  # the default detector may change under us: report, do not fail the cell
            extra["references"] = {"error": "%s: %s" % (type(exc).__name__, exc)}
    truth = ds.truth[res.indexes]
    flagged = res.anomaly == 1
    variants = {method: detection(ds, res.indexes, truth, flagged, res.pcc, res.smoothed)}
    variants[method]["threshold"] = float(res.threshold)
    if method == "latref" and res.raw:
        variants.update(_signal_ablations(det, res, truth, ds))
    curves = {method: _curves(res.pcc, res.smoothed, res.threshold, flagged, res.indexes)}
    if method == "gcl":
        p = det.discriminator_scores(np.asarray(frames))
        full = np.full(len(res.indexes), np.nan)
        full[res.anomaly >= 0] = p
        sm, _, _ = _label_free(-full, WINDOW, det.decision_config, res.indexes)
        fl = -sm > 0.5   # D is a classifier: its own 0.5 decision, on the median-filtered probability
        variants["gcl-D"] = detection(ds, res.indexes, truth, fl, -full, sm)
        variants["gcl-D"]["threshold"] = 0.5
    if snaps:
        np.savez_compressed(snapshot_path, **snaps)
    return variants, curves, extra


def _default_without(*names):
    from donkey_latref.offline.thresholds import FUSED_SIGNALS
    return tuple(n for n in FUSED_SIGNALS if n not in names)


#: the default's fused decision with one signal left out, or the previous default (PCC + sharpness)
SIGNAL_ABLATIONS = {"latref-pcc+sharpness": ("pcc", "sharpness"),
                    "latref-no-brightness": _default_without("brightness"),
                    "latref-no-static": _default_without("static"),
                    "latref-no-colour": _default_without("warmth", "tint"),
                    "latref-no-spots": _default_without("spots")}
#: the default's decision without one of its options, on the same cells (docs/method.md)
DECISION_OPTIONS = {"latref-no-extend": {"extend_z": 0.0}, "latref-no-hold": {"hold_edges": ()},
                    "latref-no-lens": {"lens_z": 0.0}}


def _signal_ablations(det, res, truth, ds):
    """The same cell's scores under other fused decisions: fewer signals (which signal earns its
    place) and the decision options."""
    from donkey_latref.offline.thresholds import decide
    from donkey_latref.offline.tubs import segments
    out = {}
    raw = dict(res.raw, pcc=res.pcc)
    changes = {name: {"signals": signals} for name, signals in SIGNAL_ABLATIONS.items()
               if set(signals) <= set(raw) and set(signals) != set(det.decision_config.signals)}
    changes.update(DECISION_OPTIONS)
    for name, change in changes.items():
        cfg = dataclasses.replace(det.decision_config, **change)
        d = decide(raw, segments(res.indexes), cfg, res.actions)     # the same rules as the default
        out[name] = detection(ds, res.indexes, truth, d["anomaly"] == 1, res.pcc, res.smoothed)
    return out


def _snapshots(frames, truth, epochs, seed, snaps):
    """A training ``on_epoch`` callback that records into ``snaps`` the latents of a fixed sample of
    the training ``frames`` early and late in training (Figs 5/6)."""
    import torch
    from donkey_latref.offline.training import to_batch
    early = max(1, int(round(0.05 * epochs)))
    keep = sorted({early, epochs})
    rng = np.random.default_rng(seed)
    pos, neg = np.flatnonzero(truth), np.flatnonzero(~truth)
    k = min(300, len(pos))
    sample = np.sort(np.concatenate([rng.choice(pos, k, replace=False) if k else pos[:0],
                                     rng.choice(neg, min(len(neg), max(k, 300)), replace=False)]))
    snaps["sample"] = sample
    snaps["truth"] = truth[sample]

    def on_epoch(epoch, model, ref_idx):
        if epoch in keep:
            with torch.no_grad():
                snaps["epoch_%d" % epoch] = model.encode(to_batch(frames, sample)).numpy()
    return on_epoch


def run_cleanvision_cell(ds: Dataset):
    from donkey_latref.evaluation.baselines import cleanvision_baseline as cvb
    from donkey_latref.offline.tubs import open_tub
    index = open_tub(ds.tub)
    live = index.live                     # the owner's erased records are judged by no method
    indexes = index.indexes[live]
    issues = cvb.run_cleanvision([im for im, keep in zip(index.images, live) if keep])
    any_flag, prop_flag, counts = cvb.readings(issues)
    truth = ds.truth[indexes]
    variants = {"cleanvision": detection(ds, indexes, truth, any_flag),
                "cleanvision-props": detection(ds, indexes, truth, prop_flag)}
    variants["cleanvision"]["issue_counts"] = counts
    scores = {c: issues[c].astype(float).to_numpy() for c in cvb.score_columns(issues)}
    aucs = {c: metrics.auroc(truth, -s) for c, s in scores.items()}
    finite = {c: a for c, a in aucs.items() if np.isfinite(a)}
    curves = {}
    if finite:
        best = max(finite, key=finite.get)
        thr_cfg = default_decision_config()
        sm, thr, fl = _label_free(scores[best], WINDOW, thr_cfg, indexes)
        variants["cleanvision-best"] = detection(ds, indexes, truth, fl, scores[best], sm)
        variants["cleanvision-best"].update(score_name=best, threshold=float(thr), all_auroc=aucs)
        curves["cleanvision-best"] = _curves(scores[best], sm, thr, fl, indexes)
    return variants, curves, {}


def run_stats_cell(ds: Dataset):
    from donkey_latref.evaluation.baselines.cleanvision_baseline import frame_statistics
    from donkey_latref.offline.tubs import open_tub
    index = open_tub(ds.tub)
    live = index.live                     # the owner's erased records are judged by no method
    indexes, truth = index.indexes[live], ds.truth[index.indexes[live]]
    stats = frame_statistics([im for im, keep in zip(index.images, live) if keep])
    stats.update({k: v[live] for k, v in _static_structure(ds).items()})
    thr_cfg = default_decision_config()
    variants, curves = {}, {}
    for name, v in stats.items():
        dev = -np.abs(v - np.nanmedian(v))   # label-free orientation: distance from the tub's typical frame
        sm, thr, fl = _label_free(dev, WINDOW, thr_cfg, indexes)
        m = detection(ds, indexes, truth, fl, dev, sm)
        m["auroc_low"] = metrics.auroc(truth, -v)   # "low value = corrupted" (e.g. blur lowers sharpness)
        m["threshold"] = float(thr)
        variants["stat:" + name] = m
    return variants, curves, {}


def tub_image_signals(tub_path):
    """(usable positions, their _index, {every image signal}) of a tub, the static-structure
    baselines fitted on the tub itself: the CAE-free half of the default's signals."""
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.features import image_signals
    from donkey_latref.offline.tub_decision import fit_static_baselines
    from donkey_latref.offline.tubs import segments
    tub = pipeline.load_tubs([tub_path], FrameContract(), None, progress=False)[0]
    cfg = default_decision_config()
    baseline, spots_baseline = fit_static_baselines([tub], cfg.static_window, cfg.spots_window)
    usable = tub.usable
    indexes = tub.index.indexes[usable]
    return usable, indexes, image_signals(tub.cache.frames, usable, segments(indexes), baseline, cfg.static_window,
                                          spots_window=cfg.spots_window, spots_baseline=spots_baseline)


def _static_structure(ds: Dataset):
    """{static, spots} of every record, baseline from the tub itself (no CAE needed)."""
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.onboard.image_signals import STATIC_SIGNALS
    usable, _, signals = tub_image_signals(ds.tub)
    records = len(open_tub(ds.tub))
    out = {}
    for name in STATIC_SIGNALS:
        out[name] = np.full(records, np.nan)
        out[name][usable] = signals[name]
    return out


# -- the grid -------------------------------------------------------------------------------
def cell_key(ds: Dataset, method, seed, profile: Profile):
    epochs = profile.epochs(ds.kind if ds.kind in CORRUPTIONS else "plastic")
    cfg = method_config(method, epochs, seed)
    blob = json.dumps([BENCH_VERSION, profile.name, ds.name, ds.info.get("n"), method, cfg], sort_keys=True)
    return "%s-%s-s%d" % (method, hashlib.sha1(blob.encode()).hexdigest()[:8], seed), epochs, cfg


def run_cell(ds, method, seed, profile, out: Path):
    key, epochs, cfg = cell_key(ds, method, seed, profile)
    cdir = out / "cells" / ds.name
    path = cdir / (key + ".json")
    if path.is_file():
        cell = read_json_object(path)
        if cell is not None and CELL_KEYS <= set(cell):
            cell["cached"] = True
            return cell
        logger.warning("cell %s is damaged; computing it again", path)
    cdir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    logger.info("cell %s / %s / seed %d (%d epochs) ...", ds.name, method, seed, epochs)
    if method in CAE_METHODS:
        snap = cdir / (key + ".tsne.npz") if (method in TSNE_METHODS and seed == 0 and ds.truth.any()) else None
        variants, curves, extra = run_cae_cell(ds, method, epochs, seed, snap)
    elif method == "cleanvision":
        variants, curves, extra = run_cleanvision_cell(ds)
    else:
        variants, curves, extra = run_stats_cell(ds)
    cell = {"dataset": ds.name, "kind": ds.kind, "method": method, "seed": seed, "epochs": epochs,
            "profile": profile.name, "config": cfg, "variants": variants, "extra": extra,
            "curves": curves if seed == 0 else {}, "seconds": round(time.perf_counter() - t0, 1),
            "bench_version": BENCH_VERSION}
    write_json(path, cell)
    logger.info("  done in %.0f s: %s", cell["seconds"],
                ", ".join("%s R %.3f P %.3f AUROC %.3f" % (v, m["recall"], m["precision"], m.get("auroc", float("nan")))
                          for v, m in variants.items()))
    cell["cached"] = False
    return cell


def run(profile="quick", out=None, methods=None, datasets=None, seeds=3, tubs_root=None, threads=0,
        figures=True, report_only=False, draws=1):
    """Run (or resume) the grid and write the table and figures; returns (cells, table_path).

    ``draws``: how many times each real-tub corruption is drawn (1 = the standard grid).

    ``report_only``: compute nothing; tabulate the finished cells already under ``out`` (for each
    dataset, method and seed the newest cell, whatever config it ran with - the config is in it).
    """
    if profile not in PROFILES:
        raise LatrefError("unknown profile %r; choose %s" % (profile, ", ".join(PROFILES)))
    if int(seeds) < 1:
        raise LatrefError("--seeds must be >= 1, got %s" % seeds)
    if int(draws) < 1:
        raise LatrefError("--draws must be >= 1, got %s" % draws)
    prof = PROFILES[profile]
    methods = select(list(METHODS), methods, "method")
    names = select(dataset_names(draws=draws, kinds=prof.kinds), datasets, "dataset", key=base_name)
    out = Path(out or ("latref-bench/detect-" + profile)).expanduser().resolve()
    tubs_root = Path(tubs_root or default_tubs_root())
    if threads:
        import torch
        torch.set_num_threads(int(threads))
    cells, skipped = [], {}
    if report_only:                            # creates nothing: tabulates what is there
        cells = finished_cells(out, names, methods, int(seeds))
        if not cells:
            raise LatrefError("no finished cells under %s for these datasets and methods" % out)
        return cells, write_report(out, cells, skipped, prof, figures=figures)
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        ds = build_dataset(name, prof, out, tubs_root)
        if isinstance(ds, dict):
            skipped[name] = ds["skipped"]
            logger.info("dataset %s skipped: %s", name, ds["skipped"])
            continue
        for method in methods:
            for seed in ([0] if method in DETERMINISTIC else range(int(seeds))):
                cells.append(run_cell(ds, method, seed, prof, out))
    table = write_report(out, cells, skipped, prof, figures=figures)
    return cells, table


def finished_cells(out, names, methods, seeds):
    """The newest finished cell per (dataset, method, seed < seeds) under ``out``."""
    newest = {}
    for name in names:
        for f in sorted((Path(out) / "cells" / name).glob("*.json")):
            c = read_json_object(f)
            if c is None or not CELL_KEYS <= set(c):   # an interrupted write: that cell is computed again
                logger.warning("skipping damaged cell %s", f)
                continue
            if c["method"] not in methods or c["seed"] >= seeds:
                continue
            if c["method"] in ("paper", "ablation", "gcl") and \
                    c["config"] != json.loads(json.dumps(method_config(c["method"], c["epochs"], c["seed"]))):
                continue  # ran with another recipe than the pinned one (e.g. before signal="pcc" was pinned)
            key = (name, c["method"], c["seed"])
            mt = f.stat().st_mtime
            if key not in newest or mt > newest[key][0]:
                newest[key] = (mt, c)
    cells = [c for _, c in (newest[k] for k in sorted(newest))]
    for c in cells:
        c["cached"] = True
    return cells
