"""`latref bench detect`: the paper's Table II and Figures 4-6 on our data, side by side.

The grid is (dataset, method, seed). Each finished cell is one JSON file under
``OUT/cells/<dataset>/`` whose name carries a hash of everything that defines
it (method config, epochs, profile, dataset), so a finished cell is never
recomputed and a changed default detector gets new cells instead of stale ones.

Datasets (built once under ``OUT/data/``, from read-only source tubs via
``tub_subset.copy_subset``; 10 clean : 1 corrupted, in contiguous stretches):

* ``<tub>-plastic`` / ``<tub>-raindrop``: lens stretches longer than the
  filter window, each stretch its own ``corruptions.random_lens`` look;
* ``<tub>-wallhit``: several short crashes of 40-100 frames (2-5 s at 20 Hz):
  the view freezes and a blurred close-up wall of varied colour, texture, tilt
  and coverage fills it, approaching and backing off (``wall_hit``);
* ``cups-natural``: every record of cl3m3nt_cups_home (soft-deleted ones
  included) with the owner's deletions as weak labels (reported, not tuned to);
* ``sim-*``: the simulator's corruption sessions, when its recording API exists.
* ``<tub>-<corruption>-d<k>`` (``--draws N`` adds k = 1 .. N-1): the same
  corruption drawn again - other stretches, other looks, another part of the
  source tub - so a result is not one look's luck (the draws table pools them).

Methods: ``paper`` (Table I CAE, lambda 1, M 200, PCC, median 100, median -
0.05), ``latref`` (``LatrefDetector()`` as it is at run time, only epochs and
seed set), ``ablation`` (lambda 0, paper threshold), ``gcl``
(baselines.gcl), ``cleanvision`` (baselines.cleanvision_baseline) and
``stats`` (cheap per-frame image statistics, diagnostics). CAE methods are
read through ``offline.pipeline`` (fit -> TubResult).
"""
import dataclasses
import hashlib
import json
import logging
import os
import shutil
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation import metrics

logger = logging.getLogger(__name__)

BENCH_VERSION = 1
TUBS = {"office": "ccloud_office_wood", "tlz": "tlz_vinyl_blacktape", "cups": "cl3m3nt_cups_home"}
CORRUPTIONS = ("wallhit", "plastic", "raindrop")
CAE_METHODS = ("paper", "latref", "latref-central", "ablation", "gcl")
METHODS = CAE_METHODS + ("cleanvision", "stats")
DETERMINISTIC = ("cleanvision", "stats")    # run once (seed 0): no randomness to average over
TSNE_METHODS = ("paper", "ablation")
WINDOW = 100                                # the paper's median filter (5 s at 20 Hz)
PAPER_TABLE2 = {  # recall, precision (paper, Table II)
    "paper": {"wallhit": (1.0, 0.964), "raindrop": (1.0, 1.0), "plastic": (1.0, 0.924)},
    "gcl": {"wallhit": (1.0, 0.972), "raindrop": (0.188, 0.108), "plastic": (0.067, 0.035)},
    "ablation": {"wallhit": (0.0, 0.0), "raindrop": (0.0, 0.0), "plastic": (0.0, 0.0)},
}
LABELS = {"wallhit": "Wall hit", "plastic": "Plastic film", "raindrop": "Raindrop"}


@dataclass(frozen=True)
class Profile:
    name: str
    n_clean: int
    n_corrupt: int
    epochs_lens: int
    epochs_wall: int
    start: int               # first live record of the source tub that is used
    natural_count: int       # records of cups_home (0 = all)
    data: str = ""           # the profile whose datasets (stretches, looks) it draws; "" = its own

    def epochs(self, kind):
        return self.epochs_wall if kind == "wallhit" else self.epochs_lens


PROFILES = {
    # tests: one short stretch, one epoch
    "tiny": Profile("tiny", 360, 40, 1, 1, 2000, 400),
    # a 2-core CPU: about 2,400 frames per dataset, a few epochs
    "quick": Profile("quick", 2200, 220, 5, 4, 1000, 2420),
    # the quick profile's very datasets, trained longer: the paper's 10 wall-hit epochs, 30 lens epochs
    # (a third of its 100); checks that what the quick grid shows is not an under-training artefact
    "long": Profile("long", 2200, 220, 30, 10, 1000, 2420, data="quick"),
    # the paper's setup (16,000 + 1,600 frames, 100 / 10 epochs) for a GPU machine; tubs with fewer
    # frames use all they have at the same 10:1 ratio
    "paper": Profile("paper", 16000, 1600, 100, 10, 0, 0),
}


# -- datasets ------------------------------------------------------------------------------
@dataclass
class Dataset:
    name: str
    kind: str                 # wallhit / plastic / raindrop / natural
    tub: Path
    truth: np.ndarray         # bool per record position of the tub copy
    info: dict


REAL_TUB_KEYS = ("office", "tlz")


def dataset_names(tubs_root=None, draws=1):
    """The grid's datasets; ``draws`` > 1 adds each real-tub corruption drawn again (``<name>-d<k>``)."""
    names = ["%s-%s" % (t, c) for t in REAL_TUB_KEYS for c in CORRUPTIONS]
    extra = ["%s-%s-d%d" % (t, c, k) for k in range(1, int(draws)) for t in REAL_TUB_KEYS for c in CORRUPTIONS]
    return names + ["cups-natural"] + ["sim-%s" % c for c in CORRUPTIONS] + extra


def split_name(name):
    """'office-raindrop-d2' -> ('office', 'raindrop', 2); a name without a draw suffix is draw 0."""
    parts = name.split("-")
    draw = 0
    if len(parts) == 3 and parts[2][:1] == "d" and parts[2][1:].isdigit():
        draw = int(parts[2][1:])
        parts = parts[:2]
    return parts[0], "-".join(parts[1:]), draw


def base_name(name):
    """The dataset a draw was drawn from: 'office-raindrop-d2' -> 'office-raindrop'."""
    src, kind, _ = split_name(name)
    return "%s-%s" % (src, kind)


def select(names, wanted, what, key=None):
    """Names matching ``wanted`` (exact names or prefixes like 'office'); LatrefError on an unknown one.

    ``key`` maps a name to what prefixes and suffixes are matched against (datasets: the name
    without its draw, so 'raindrop' or 'office-raindrop' also select every draw of it)."""
    if not wanted:
        return list(names)
    key = key or (lambda n: n)
    out = []
    for w in wanted:
        # an exact name means that one ("latref", not also "latref-central"); else a prefix or suffix
        hit = [n for n in names if n == w or key(n) == w] or \
            [n for n in names if key(n).startswith(w + "-") or key(n).endswith("-" + w)]
        if not hit:
            raise LatrefError("unknown %s %r; choose from %s" % (what, w, ", ".join(names)))
        out += [n for n in hit if n not in out]
    return [n for n in names if n in out]


def _rng(*keys):
    return np.random.default_rng([zlib.crc32(str(k).encode()) for k in keys])


def stretch_lengths(kind, n_corrupt, rng):
    """Lens stretches > WINDOW frames (about 110 each); crashes of 40-100 frames."""
    if kind in ("plastic", "raindrop"):
        k = max(1, n_corrupt // (WINDOW + 10))
        base = [n_corrupt // k] * k
        for i in range(n_corrupt - sum(base)):
            base[i] += 1
        return base
    k = max(1, int(round(n_corrupt / 65.0)))
    lengths = [n_corrupt // k] * k
    for i in range(n_corrupt - sum(lengths)):
        lengths[i] += 1
    lo, hi = 40, 100
    for _ in range(20 * k):  # jitter while keeping the total and the 2-5 s bounds
        i, j = rng.integers(0, k, 2)
        d = int(rng.integers(1, 30))
        if i != j and lengths[i] - d >= lo and lengths[j] + d <= hi:
            lengths[i] -= d
            lengths[j] += d
    return lengths


def place_stretches(n, lengths, rng, gap=WINDOW):
    """Start positions of non-overlapping stretches, at least ``gap`` clean frames apart and from the ends."""
    free = n - sum(lengths)
    k = len(lengths)
    gap = min(gap, free // (k + 1))
    w = rng.uniform(0.2, 1.0, k + 1)
    gaps = gap + np.floor(w / w.sum() * (free - (k + 1) * gap)).astype(int)
    order = rng.permutation(k)
    starts, pos = [], 0
    for i in range(k):
        pos += int(gaps[i])
        starts.append(pos)
        pos += lengths[order[i]]
    return [(s, s + lengths[order[i]]) for i, s in enumerate(starts)]


class WallHit(object):
    """One crash: the car stops against a wall; a blurred close-up wall fills most of the view.

    Varied per crash (``seed``): wall colour and texture, edge tilt, how much of the view it
    covers, how fast the car closes in and backs off, camera shake and auto-exposure.
    """
    PALETTE = [(205, 195, 175), (235, 235, 230), (120, 120, 125), (95, 70, 50), (40, 40, 45),
               (170, 140, 100), (150, 170, 185), (190, 80, 60)]

    def __init__(self, length, seed=0):
        rng = np.random.default_rng([int(seed), 4242])
        self.length = int(length)
        self.colour = np.array(self.PALETTE[int(rng.integers(len(self.PALETTE)))], np.float32)
        self.colour += rng.uniform(-15, 15, 3).astype(np.float32)
        self.tilt = float(rng.uniform(-0.35, 0.35))            # edge slope
        self.cover = float(rng.uniform(0.7, 1.0))              # final fraction of the height covered
        self.ramp_in = int(rng.integers(2, 8))
        self.ramp_out = int(rng.integers(3, 12))
        self.grain = float(rng.uniform(4, 18))
        self.texture_seed = int(rng.integers(1 << 30))
        self.gain = float(rng.uniform(0.85, 1.25))
        self.shake = float(rng.uniform(0.3, 2.0))
        self._tex = {}

    def _texture(self, h, w):
        if (h, w) not in self._tex:
            rng = np.random.default_rng(self.texture_seed)
            coarse = cv2.resize(rng.standard_normal((6, 8)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
            fine = rng.standard_normal((h, w)).astype(np.float32)
            tex = self.colour[None, None, :] * (1 + 0.08 * coarse[..., None]) + self.grain * fine[..., None]
            shade = np.linspace(0.85, 1.1, h, dtype=np.float32)[:, None, None]   # the car's shadow at the bottom
            self._tex[(h, w)] = cv2.GaussianBlur(tex * shade, (0, 0), max(1.0, w / 80.0))
        return self._tex[(h, w)]

    def apply(self, frozen, t):
        """Frame ``t`` (0..length-1) of the crash, ``frozen`` = the last frame before impact."""
        h, w = frozen.shape[:2]
        rng = np.random.default_rng([self.texture_seed, t])
        progress = min(1.0, (t + 1) / self.ramp_in, (self.length - t) / self.ramp_out)
        cover = self.cover * (0.35 + 0.65 * max(progress, 0.0))
        dx, dy = rng.normal(0, self.shake, 2)
        M = np.float32([[1, 0, dx], [0, 1, dy]])
        scene = cv2.warpAffine(frozen, M, (w, h), borderMode=cv2.BORDER_REFLECT).astype(np.float32)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        edge = h * (1 - cover) + self.tilt * (xx - w / 2)
        alpha = np.clip((yy - edge) / max(2.0, h / 30.0), 0, 1)[..., None]
        out = scene * (1 - alpha) + self._texture(h, w) * alpha
        out = out * self.gain * (1 + rng.normal(0, 0.02)) + rng.normal(0, 2.0, out.shape)
        return np.clip(out, 0, 255).astype(np.uint8)


def _corrupting_transform(kind, stretches, seed):
    """``copy_subset`` transform that corrupts the frames inside ``stretches``."""
    from donkey_latref.evaluation.corruptions import random_lens
    starts = {a: (i, a, b) for i, (a, b) in enumerate(stretches)}
    state = {"cur": None}
    looks = []

    def transform(k, frame):
        if k in starts:
            i, a, b = starts[k]
            sseed = seed * 1000 + i
            if kind == "wallhit":
                state["cur"] = (a, b, WallHit(b - a, sseed), frame.copy())
            else:
                state["cur"] = (a, b, random_lens(kind, sseed), None)
            looks.append({"start": a, "end": b, "look": repr(state["cur"][2]) if kind != "wallhit"
                          else "WallHit(seed=%d, cover=%.2f, tilt=%.2f)" % (sseed, state["cur"][2].cover,
                                                                           state["cur"][2].tilt)})
        cur = state["cur"]
        if cur is None or not (cur[0] <= k < cur[1]):
            return frame
        a, b, effect, frozen = cur
        return effect.apply(frozen, k - a) if kind == "wallhit" else effect.apply(frame, k - a)
    return transform, looks


def _write_json(path, obj):
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=_jsonable))
    os.replace(tmp, path)


def _jsonable(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o).__name__)


def build_dataset(name, profile: Profile, out: Path, tubs_root: Path):
    """Build (or reuse) one dataset; returns a Dataset, or a dict {'skipped': reason}."""
    from donkey_latref.evaluation.tub_subset import copy_subset
    from donkey_latref.offline.tubs import open_tub
    home = out / "data" / name
    meta_path = home / "dataset.json"
    if meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        if meta.get("skipped"):
            return meta
        return Dataset(name, meta["kind"], home / "tub", np.asarray(meta["truth"], bool), meta)
    if home.exists():
        shutil.rmtree(home)  # a half-built dataset from an interrupted run
    src_key, kind, draw = split_name(name)
    if src_key == "sim":
        return _build_sim(name, kind, profile, home)
    src = Path(tubs_root) / TUBS[src_key]
    if not src.is_dir():
        raise LatrefError("source tub %s is missing; pass --tubs DIR (the folder holding %s)" % (src, TUBS[src_key]))
    index = open_tub(src)
    home.mkdir(parents=True)
    t0 = time.perf_counter()
    if kind == "natural":
        positions = np.arange(len(index))
        count = profile.natural_count or len(positions)
        start = min(profile.start, max(len(positions) - count, 0))
        sel = positions[start:start + count]
        deleted = np.fromiter(index.deleted, dtype=np.int64) if index.deleted else np.zeros(0, np.int64)
        truth = np.isin(index.indexes[sel], deleted)
        copy_subset(src, home / "tub", start=start, count=len(sel), live_only=False)
        meta = {"kind": kind, "source": str(src), "start": int(start), "n": int(len(sel)),
                "truth": truth.astype(int).tolist(), "stretches": [], "weak_labels": "owner soft-deletions"}
    else:
        n_live = int(index.live.sum())
        n_total = profile.n_clean + profile.n_corrupt
        if n_total > n_live - profile.start:   # keep 10:1 on what the tub has
            n_total = n_live - profile.start
        n_corrupt = int(round(n_total / 11.0))
        # a draw reads another part of the tub (wrapping round it) with its own stretches and looks
        start = profile.start if not draw else (profile.start + draw * n_total) % max(n_live - n_total, 1)
        rng = _rng(profile.data or profile.name, name)
        lengths = stretch_lengths(kind, n_corrupt, rng)
        stretches = place_stretches(n_total, lengths, rng)
        transform, looks = _corrupting_transform(kind, stretches, zlib.crc32(name.encode()) % 10000)
        copy_subset(src, home / "tub", start=start, count=n_total, transform=transform)
        truth = np.zeros(n_total, bool)
        for a, b in stretches:
            truth[a:b] = True
        meta = {"kind": kind, "source": str(src), "start": int(start), "n": n_total, "draw": draw,
                "truth": truth.astype(int).tolist(), "stretches": looks}
    meta.update(name=name, profile=profile.name, seconds=round(time.perf_counter() - t0, 1),
                bench_version=BENCH_VERSION)
    _write_json(meta_path, meta)
    return Dataset(name, kind, home / "tub", truth, meta)


def _build_sim(name, kind, profile, home):
    """The simulator's corruption session (``sim.recorder.record_session``), if it is in this tree."""
    try:
        from donkey_latref.evaluation.sim.recorder import read_truth, record_session
    except ImportError as exc:
        return {"skipped": "the simulator's record_session API is not importable here (%s)" % exc}
    from donkey_latref.offline.tubs import open_tub
    t0 = time.perf_counter()
    n_total = profile.n_clean + profile.n_corrupt
    home.mkdir(parents=True)
    record_session(str(home / "tub"), frames=int(n_total), corruption={"wallhit": "collision"}.get(kind, kind),
                   ratio=profile.n_corrupt / float(n_total), seed=0)
    table = read_truth(home / "tub")
    index = open_tub(home / "tub")
    label = dict(zip(table["_index"].astype(int), table["label"].astype(int)))
    truth = np.array([label.get(int(i), 0) == 1 for i in index.indexes], bool)
    meta = {"kind": kind, "source": "simulator record_session(seed=0)", "start": 0, "n": int(len(truth)),
            "truth": truth.astype(int).tolist(), "stretches": [[int(a), int(b)] for a, b in _spans(truth)],
            "name": name, "profile": profile.name, "seconds": round(time.perf_counter() - t0, 1),
            "bench_version": BENCH_VERSION}
    _write_json(home / "dataset.json", meta)
    return Dataset(name, kind, home / "tub", truth, meta)


# -- methods ---------------------------------------------------------------------------------
def make_detector(method, epochs, seed):
    from donkey_latref.offline.detector import LatrefDetector
    from donkey_latref.offline.model import CAEConfig
    from donkey_latref.offline.thresholds import ThresholdConfig
    from donkey_latref.offline.training import TrainConfig
    # The paper decides on the median-filtered PCC alone: pin every decision option the
    # default detector may have grown since (e.g. the fused PCC + sharpness signal).
    pcc_only = {"signal": "pcc"} if "signal" in {f.name for f in dataclasses.fields(ThresholdConfig)} else {}
    paper_thr = ThresholdConfig(window=WINDOW, rule="margin", margin=0.05, **pcc_only)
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
        return LatrefDetector(cae=table1, train=train, thresholds=paper_thr)
    if method == "gcl":
        from donkey_latref.evaluation.baselines.gcl import GCLConfig, GCLDetector
        return GCLDetector(cae=table1, config=GCLConfig(epochs=epochs, seed=seed), thresholds=paper_thr)
    raise LatrefError("unknown method %r" % method)


#: what a label-free rule on one curve depends on (the rest of ThresholdConfig is the fused decision's)
CURVE_RULE_KEYS = ("window", "rule", "margin", "z", "margin_floor", "signal")


def _rule_config(thresholds, fused_too=False):
    """The threshold settings a cell's numbers depend on, so that growing the fused decision does not
    invalidate the cells of methods that never use it."""
    d = thresholds.to_dict()
    return d if fused_too else {k: d[k] for k in CURVE_RULE_KEYS}


def method_config(method, epochs, seed):
    if method in CAE_METHODS:
        det = make_detector(method, epochs, seed)
        thr = _rule_config(det.thresholds, fused_too=det.thresholds.signal == "fused")
        if method == "gcl":
            return {"cae": det.cae.to_dict(), "gcl": det.config.to_dict(), "thresholds": thr}
        return {"cae": det.cae.to_dict(), "train": det.train.to_dict(), "thresholds": thr}
    if method == "cleanvision":
        import cleanvision
        return {"cleanvision": cleanvision.__version__, "thresholds": _rule_config(default_thresholds())}
    # the still-structure statistics use the fused decision's still windows and centring
    return {"stats": ["laplacian_var", "contrast", "brightness", "static", "spots"],
            "thresholds": _rule_config(default_thresholds()),
            "static": {k: default_thresholds().to_dict()[k] for k in ("static_window", "static_centred", "spots_window")}}


def default_thresholds():
    from donkey_latref.offline.detector import LatrefDetector
    return LatrefDetector().thresholds


def _curves(score, smoothed, thr, flagged):
    r = lambda a: [None if not np.isfinite(v) else round(float(v), 5) for v in np.asarray(a, np.float64)]
    return {"score": r(score), "smoothed": r(smoothed), "threshold": float(thr),
            "flagged": np.flatnonzero(flagged).tolist()}


def _label_free(score, window, thresholds):
    """Median-filter a higher-is-normal score and flag it with the detector's label-free rule."""
    from donkey_latref.offline.thresholds import smooth_segments, threshold
    smoothed = smooth_segments(np.asarray(score, np.float64), [slice(0, len(score))], window)
    thr = threshold(smoothed, thresholds)
    return smoothed, thr, smoothed < thr


def _reference_diagnostics(det, frames, truth):
    """How contaminated the reference set is and whom corrupted frames pick as nearest reference."""
    ref = getattr(det, "reference_index_", None)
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
    det = make_detector(method, epochs, seed)
    snaps = {}
    if method == "gcl":
        tubs = pipeline.load_tubs([ds.tub], det.contract, None, progress=False)
        frames = pipeline.training_frames(tubs)
        det.fit(frames)
        res = pipeline.score_tub(tubs[0], det)
        extra = {"history": det.history_}
    else:
        if snapshot_path is not None:
            snaps = _wrap_fit_for_snapshots(det, ds.truth, epochs, seed)
        det, tubs, results = pipeline.fit([ds.tub], det, workdir=None, progress=False)
        res = results[0]
        frames = pipeline.training_frames(tubs)
        extra = {"history": det.history_}
        try:
            extra["references"] = _reference_diagnostics(det, frames, ds.truth[tubs[0].usable])
        except Exception as exc:  # the default detector may change under us: report, do not fail the cell
            extra["references"] = {"error": "%s: %s" % (type(exc).__name__, exc)}
    truth = ds.truth[res.indexes]
    flagged = res.anomaly == 1
    variants = {method: metrics.detection(truth, flagged, res.pcc, res.smoothed)}
    variants[method]["threshold"] = float(res.threshold)
    if method == "latref" and res.raw:
        variants.update(_signal_ablations(det, res, truth))
    curves = {method: _curves(res.pcc, res.smoothed, res.threshold, flagged)}
    if method == "gcl":
        p = det.discriminator_scores(np.asarray(frames))
        full = np.full(len(res.indexes), np.nan)
        full[res.anomaly >= 0] = p
        sm, _, _ = _label_free(-full, WINDOW, det.thresholds)
        fl = -sm > 0.5   # D is a classifier: its own 0.5 decision, on the median-filtered probability
        variants["gcl-D"] = metrics.detection(truth, fl, -full, sm)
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
DECISION_OPTIONS = {"latref-no-extend": {"extend_z": 0.0}, "latref-no-hold": {"hold_edges": ()}}


def _signal_ablations(det, res, truth):
    """The same cell's scores under other fused decisions: fewer signals (which signal earns its
    place) and the decision options."""
    from donkey_latref.offline.thresholds import decide
    from donkey_latref.offline.tubs import segments
    out = {}
    raw = dict(res.raw, pcc=res.pcc)
    changes = {name: {"signals": signals} for name, signals in SIGNAL_ABLATIONS.items()
               if set(signals) <= set(raw) and set(signals) != set(det.thresholds.signals)}
    changes.update(DECISION_OPTIONS)
    for name, change in changes.items():
        cfg = dataclasses.replace(det.thresholds, **change)
        d = decide(raw, segments(res.indexes), cfg)
        out[name] = metrics.detection(truth, d["anomaly"] == 1, res.pcc, res.smoothed)
    return out


def _wrap_fit_for_snapshots(det, truth, epochs, seed):
    """Make ``det.fit`` record latents of a fixed frame sample early and late in training (Figs 5/6)."""
    import torch
    early = max(1, int(round(0.05 * epochs)))
    keep = sorted({early, epochs})
    snaps = {}
    orig = det.fit

    def fit(frames, progress=True, on_epoch=None):
        rng = np.random.default_rng(seed)
        pos, neg = np.flatnonzero(truth), np.flatnonzero(~truth)
        k = min(300, len(pos))
        sample = np.sort(np.concatenate([rng.choice(pos, k, replace=False) if k else pos[:0],
                                         rng.choice(neg, min(len(neg), max(k, 300)), replace=False)]))
        snaps["sample"] = sample
        snaps["truth"] = truth[sample]
        from donkey_latref.offline.training import to_batch

        def cb(epoch, model, ref_idx):
            if epoch in keep:
                with torch.no_grad():
                    snaps["epoch_%d" % epoch] = model.encode(to_batch(frames, sample)).numpy()
        return orig(frames, progress=progress, on_epoch=cb)
    det.fit = fit
    return snaps


def run_cleanvision_cell(ds: Dataset):
    from donkey_latref.evaluation.baselines import cleanvision_baseline as cvb
    from donkey_latref.offline.tubs import open_tub
    paths = open_tub(ds.tub).images
    issues = cvb.run_cleanvision(paths)
    any_flag, prop_flag, counts = cvb.readings(issues)
    truth = ds.truth
    variants = {"cleanvision": metrics.detection(truth, any_flag), "cleanvision-props": metrics.detection(truth, prop_flag)}
    variants["cleanvision"]["issue_counts"] = counts
    scores = {c: issues[c].astype(float).to_numpy() for c in cvb.score_columns(issues)}
    aucs = {c: metrics.auroc(truth, -s) for c, s in scores.items()}
    finite = {c: a for c, a in aucs.items() if np.isfinite(a)}
    curves = {}
    if finite:
        best = max(finite, key=finite.get)
        thr_cfg = default_thresholds()
        sm, thr, fl = _label_free(scores[best], WINDOW, thr_cfg)
        variants["cleanvision-best"] = metrics.detection(truth, fl, scores[best], sm)
        variants["cleanvision-best"].update(score_name=best, threshold=float(thr), all_auroc=aucs)
        curves["cleanvision-best"] = _curves(scores[best], sm, thr, fl)
    return variants, curves, {}


def run_stats_cell(ds: Dataset):
    from donkey_latref.evaluation.baselines.cleanvision_baseline import frame_statistics
    from donkey_latref.offline.tubs import open_tub
    stats = frame_statistics(open_tub(ds.tub).images)
    stats.update(_still_structure(ds))
    thr_cfg = default_thresholds()
    variants, curves = {}, {}
    for name, v in stats.items():
        dev = -np.abs(v - np.nanmedian(v))   # label-free orientation: distance from the tub's typical frame
        sm, thr, fl = _label_free(dev, WINDOW, thr_cfg)
        m = metrics.detection(ds.truth, fl, dev, sm)
        m["auroc_low"] = metrics.auroc(ds.truth, -v)   # "low value = corrupted" (e.g. blur lowers sharpness)
        m["threshold"] = float(thr)
        variants["stat:" + name] = m
    return variants, curves, {}


def tub_image_signals(tub_path):
    """(usable positions, their _index, {every image signal}) of a tub, the still-structure
    baselines fitted on the tub itself: the CAE-free half of the default's signals."""
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.features import image_signals
    from donkey_latref.offline.tubs import segments
    tub = pipeline.load_tubs([tub_path], FrameContract(), None, progress=False)[0]
    cfg = default_thresholds()
    baseline, spots_baseline = pipeline.fit_still_baselines([tub], cfg.static_window, cfg.spots_window)
    usable = tub.usable
    indexes = tub.index.indexes[usable]
    return usable, indexes, image_signals(tub.cache.frames, usable, segments(indexes), baseline, cfg.static_window,
                                          spots_window=cfg.spots_window, spots_baseline=spots_baseline)


def _still_structure(ds: Dataset):
    """{static, spots} of every record, baseline from the tub itself (no CAE needed)."""
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.onboard.image_signals import STILL_SIGNALS
    usable, _, signals = tub_image_signals(ds.tub)
    records = len(open_tub(ds.tub))
    out = {}
    for name in STILL_SIGNALS:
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
        cell = json.loads(path.read_text())
        cell["cached"] = True
        return cell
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
    _write_json(path, cell)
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
    names = select(dataset_names(draws=draws), datasets, "dataset", key=base_name)
    out = Path(out or ("latref-bench/detect-" + profile)).expanduser().resolve()
    tubs_root = Path(tubs_root or default_tubs_root())
    out.mkdir(parents=True, exist_ok=True)
    if threads:
        import torch
        torch.set_num_threads(int(threads))
    cells, skipped = [], {}
    if report_only:
        cells = finished_cells(out, names, methods, int(seeds))
        if not cells:
            raise LatrefError("no finished cells under %s for these datasets and methods" % out)
        return cells, write_report(out, cells, skipped, prof, figures=figures)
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
            c = json.loads(f.read_text())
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


def default_tubs_root():
    env = os.environ.get("LATREF_SHARED_TUBS")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parents[2] / ".." / "shared" / "tubs"
    return here.resolve() if here.is_dir() else Path("../shared/tubs").resolve()


#: a pixel counts as changed by a corruption when its gray level at model size moves more than this
VISIBLE_LEVELS = 12


def stretch_visibility(home: Path, step=5):
    """How much of the frame each corrupted stretch changes: the median over its frames (every ``step``-th)
    of the fraction of pixels whose gray level at model size moved > VISIBLE_LEVELS from the clean frame.

    Real-tub datasets only (the clean frame is the source tub's same record); cached in
    ``visibility.json`` beside the dataset. It tells an invisible corruption from a missed one.
    """
    import cv2
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.tubs import open_tub
    cache = home / "visibility.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    meta = json.loads((home / "dataset.json").read_text())
    if not meta.get("stretches") or not meta.get("source") or not Path(meta["source"]).is_dir():
        return None
    contract = FrameContract()
    src, dst = open_tub(meta["source"]), open_tub(home / "tub")
    src_images = [src.images[i] for i in np.flatnonzero(src.live)][meta["start"]:meta["start"] + meta["n"]]

    def gray(path):
        img = cv2.imread(str(path))
        if img is None:
            return None
        return cv2.cvtColor(contract.resize(cv2.cvtColor(img, cv2.COLOR_BGR2RGB)), cv2.COLOR_RGB2GRAY).astype(np.int16)
    out = []
    for st in meta["stretches"]:
        fractions = []
        for k in range(st["start"], st["end"], step):
            dirty, clean = gray(dst.images[k]), gray(src_images[k])
            if dirty is not None and clean is not None:     # an unreadable frame is left out, not fatal
                fractions.append(float(np.mean(np.abs(dirty - clean) > VISIBLE_LEVELS)))
        out.append(float(np.median(fractions)) if fractions else float("nan"))
    _write_json(cache, out)
    return out


def _stretches(agg, out: Path, variant):
    """Each injected-corruption dataset of ``variant``'s cells: (name, kind, edges, looks, frame changed
    per stretch or None, recall per stretch per seed); datasets whose spans do not line up are left out."""
    for (d, v), a in sorted(agg.items()):
        if v != variant or not all("stretch_recall" in r for r in a["runs"]):
            continue
        meta = json.loads((out / "data" / d / "dataset.json").read_text())
        if meta.get("kind") not in CORRUPTIONS:
            continue                                  # natural: weak labels, not injected stretches
        looks = meta.get("stretches") or []
        edges = _spans(np.asarray(meta["truth"], bool))
        per_seed = list(zip(*[r["stretch_recall"] for r in a["runs"]]))
        if len(per_seed) != len(edges) or (looks and len(looks) != len(edges)):
            continue  # stretches that touch, or one left unscored: recall per span would not line up
        vis = stretch_visibility(out / "data" / d) if not d.startswith("sim") else None
        yield d, meta["kind"], edges, looks, vis, per_seed


def stretches_markdown(agg, out: Path, variant="latref"):
    """Per corrupted stretch: its look, how much of the frame it changes, and the default's recall on it."""
    lines = ["| Dataset | stretch (frames) | look | frame changed | recall per seed |", "|---|---|---|---|---|"]
    for d, _, edges, looks, vis, per_seed in _stretches(agg, out, variant):
        for i, recalls in enumerate(per_seed):
            a_, b_ = edges[i]
            look = looks[i].get("look", "–") if i < len(looks) and isinstance(looks[i], dict) else "–"
            lines.append("| %s | %d-%d (%d) | `%s` | %s | %s |" % (
                d, a_, b_, b_ - a_, look, "%.1f%%" % (100 * vis[i]) if vis and np.isfinite(vis[i]) else "–",
                " / ".join("%.2f" % r for r in recalls)))
    return "\n".join(lines) if len(lines) > 2 else ""


def stretch_rows(agg, out: Path, variant="latref"):
    """One row per corrupted stretch of the real-tub datasets: dataset, kind, frame changed, mean recall over seeds."""
    rows = []
    for d, kind, _, _, vis, per_seed in _stretches(agg, out, variant):
        if d.split("-", 1)[0] not in REAL_TUB_KEYS or not vis or len(vis) != len(per_seed):
            continue
        for frac, recalls in zip(vis, per_seed):
            rows.append((d, kind, float(frac), float(np.nanmean(np.asarray(recalls, dtype=np.float64)))))
    return rows


#: the frame-changed bins of the detection-limit table (fractions of the frame)
VISIBILITY_BINS = (0.0, 0.03, 0.10, 0.30, 1.01)


def visibility_markdown(agg, out: Path, variant="latref"):
    """The detection limit: the default's recall per stretch, binned by how much of the frame it changes."""
    rows = stretch_rows(agg, out, variant)
    if not rows:
        return ""
    lines = ["| Corruption | frame changed | stretches | mean recall | caught whole (>= 0.98) | missed (< 0.5) |",
             "|---|---|---|---|---|---|"]
    for kind in CORRUPTIONS:
        for lo, hi in zip(VISIBILITY_BINS[:-1], VISIBILITY_BINS[1:]):
            r = np.asarray([rec for _, k, frac, rec in rows if k == kind and lo <= frac < hi])
            if r.size:
                lines.append("| %s | %d-%d%% | %d | %.3f | %d | %d |" % (
                    LABELS[kind], round(100 * lo), min(100, round(100 * hi)), r.size, r.mean(),
                    int((r >= 0.98).sum()), int((r < 0.5).sum())))
    return "\n".join(lines)


POOLED_VARIANTS = ("latref", "paper", "ablation", "gcl", "gcl-D", "cleanvision", "cleanvision-best")


def draws_markdown(agg, variants=POOLED_VARIANTS):
    """Each real-tub corruption pooled over its draws: mean ± sd over every (draw, seed) run."""
    pooled = {}
    for (d, v), a in agg.items():
        src = d.split("-", 1)[0]
        if src in REAL_TUB_KEYS and v in variants:
            pooled.setdefault((base_name(d), v), []).append(a)
    if not any(len(g) > 1 for g in pooled.values()):
        return ""
    lines = ["| Dataset | Method | draws | runs | R | P | FF | lowest R of a draw |", "|---|---|---|---|---|---|---|---|"]
    for (d, v) in sorted(pooled, key=lambda k: (k[0], variants.index(k[1]))):
        group = pooled[(d, v)]
        runs = [r for a in group for r in a["runs"]]
        s = lambda k: metrics.summarize([r.get(k) for r in runs])
        lines.append("| %s | %s | %d | %d | %s | %s | %s | %.3f |" % (
            d, v, len(group), len(runs), metrics.fmt(s("recall")), metrics.fmt(s("precision")),
            metrics.fmt(s("ff_rate"), 4), min(a["recall"]["mean"] for a in group)))
    return "\n".join(lines)


# -- the report -----------------------------------------------------------------------------
VARIANT_ORDER = ["paper", "latref", "latref-central", "latref-pcc+sharpness", "latref-no-brightness", "latref-no-static", "latref-no-colour", "latref-no-spots",
                 "latref-no-extend", "latref-no-hold", "ablation",
                 "gcl", "gcl-D", "cleanvision", "cleanvision-props", "cleanvision-best", "stat:laplacian_var", "stat:contrast", "stat:brightness", "stat:static",
                 "stat:spots"]
VARIANT_LABEL = {
    "paper": "CAE with L_refer, paper recipe (ours, faithful)",
    "latref": "latref default detector (`LatrefDetector()`)",
    "latref-central": "latref default, references among typical frames (`--ref-policy central`)",
    "latref-pcc+sharpness": "latref, fused PCC + sharpness only (previous default)",
    "latref-no-brightness": "latref without the brightness signal",
    "latref-no-static": "latref without the still-structure maximum (`static`; the spots stay)",
    "latref-no-colour": "latref without the mean-colour signals (warmth, tint)",
    "latref-no-spots": "latref without the round-spots signal (drops on the lens)",
    "latref-no-extend": "latref without growing flagged runs to their stretch's edges (`--extend-z 0`)",
    "latref-no-hold": "latref with the still-structure median shrinking at a tub's edges (`hold_edges=()`)",
    "ablation": "CAE without L_refer (ablation)",
    "gcl": "GCL (generator PCC, paper threshold)",
    "gcl-D": "GCL (discriminator score, p > 0.5)",
    "cleanvision": "CleanVision defaults, any issue",
    "cleanvision-props": "CleanVision defaults, property issues (no duplicates)",
    "cleanvision-best": "CleanVision best score (oracle pick) + label-free threshold",
    "stat:laplacian_var": "diag: Laplacian variance, abs. deviation + label-free threshold",
    "stat:contrast": "diag: contrast, abs. deviation + label-free threshold",
    "stat:brightness": "diag: brightness, abs. deviation + label-free threshold",
    "stat:static": "diag: still structure (lens), abs. deviation + label-free threshold",
    "stat:spots": "diag: round still spots (drops), abs. deviation + label-free threshold",
}


def aggregate(cells):
    """{(dataset, variant): {metric: summary over seeds}, plus 'seeds' and 'extra' lists}."""
    groups = {}
    for c in cells:
        for v, m in c["variants"].items():
            g = groups.setdefault((c["dataset"], v), {"runs": [], "cells": []})
            g["runs"].append(m)
            g["cells"].append(c)
    out = {}
    for key, g in groups.items():
        keys = [k for k, val in g["runs"][0].items() if isinstance(val, (int, float)) and not isinstance(val, bool)]
        summ = {k: metrics.summarize([r.get(k) for r in g["runs"]]) for k in keys}
        summ["seeds"] = len(g["runs"])
        summ["runs"] = g["runs"]
        summ["cells"] = g["cells"]
        out[key] = summ
    return out


def _variants_present(agg, datasets):
    present = {v for (d, v) in agg if d in datasets}
    return [v for v in VARIANT_ORDER if v in present] + sorted(present - set(VARIANT_ORDER))


def table_markdown(agg, tub, kinds=CORRUPTIONS):
    datasets = ["%s-%s" % (tub, k) for k in kinds]
    present = [d for d in datasets if any(key[0] == d for key in agg)]
    if not present:
        return ""
    lines = []
    head = "| Method |" + "".join(" %s R | P | AUROC | FF |" % LABELS[d.split("-", 1)[1]] for d in present)
    lines.append(head)
    lines.append("|---|" + "---|---|---|---|" * len(present))
    for v in _variants_present(agg, present):
        row = "| %s |" % VARIANT_LABEL.get(v, v)
        for d in present:
            a = agg.get((d, v))
            if a is None:
                row += " – | – | – | – |"
                continue
            row += " %s | %s | %s | %s |" % (metrics.fmt(a["recall"]), metrics.fmt(a["precision"]),
                                             metrics.fmt(a["auroc"]) if "auroc" in a else "–",
                                             metrics.fmt(a["ff_rate"]))
        lines.append(row)
    return "\n".join(lines)


def natural_markdown(agg, dataset="cups-natural"):
    rows = [(v, a) for (d, v), a in agg.items() if d == dataset]
    if not rows:
        return ""
    lines = ["| Method | R | P | AUROC | flagged | deleted by owner |", "|---|---|---|---|---|---|"]
    for v in _variants_present(agg, [dataset]):
        a = agg[(dataset, v)]
        frac = {"mean": a["n_flagged"]["mean"] / max(a["n"]["mean"], 1), "n": 1}
        lines.append("| %s | %s | %s | %s | %.1f%% | %.1f%% |" % (
            VARIANT_LABEL.get(v, v), metrics.fmt(a["recall"]), metrics.fmt(a["precision"]),
            metrics.fmt(a["auroc"]) if "auroc" in a else "–", 100 * frac["mean"],
            100 * a["n_corrupt"]["mean"] / max(a["n"]["mean"], 1)))
    return "\n".join(lines)


def diagnostics_markdown(agg, cells):
    """Extra per-dataset numbers: smoothed AUROC, far false flags, stats AUROC, reference contamination."""
    lines = ["| Dataset | Method | AUROC smoothed | FF far from stretches | n flagged / n corrupt | seeds |",
             "|---|---|---|---|---|---|"]
    for (d, v), a in sorted(agg.items()):
        lines.append("| %s | %s | %s | %s | %.0f / %.0f | %d |" % (
            d, v, metrics.fmt(a["auroc_smoothed"]) if "auroc_smoothed" in a else "–", metrics.fmt(a["ff_far"]),
            a["n_flagged"]["mean"], a["n_corrupt"]["mean"], a["seeds"]))
    stats = ["", "| Dataset | statistic | AUROC (low = corrupted) | AUROC (abs. deviation from median) |", "|---|---|---|---|"]
    for (d, v), a in sorted(agg.items()):
        if v.startswith("stat:"):
            stats.append("| %s | %s | %s | %s |" % (d, v[5:], metrics.fmt(a["auroc_low"]), metrics.fmt(a["auroc"])))
    best = ["", "| Dataset | CleanVision score picked (oracle) | its AUROC | all score AUROCs |", "|---|---|---|---|"]
    for (d, v), a in sorted(agg.items()):
        if v == "cleanvision-best":
            r = a["runs"][0]
            allv = ", ".join("%s %.2f" % (k.replace("_score", ""), x) for k, x in sorted(r["all_auroc"].items())
                             if x is not None and np.isfinite(x))
            best.append("| %s | %s | %.3f | %s |" % (d, r["score_name"], r["auroc"], allv))
    refs = ["", "| Dataset | Method | refs corrupted (of M) | corrupted frames whose nearest ref is corrupted | "
            "clean frames whose nearest ref is corrupted | latent norm clean / corrupted |", "|---|---|---|---|---|---|"]
    rgroups = {}
    for c in cells:
        r = c.get("extra", {}).get("references")
        if r and "refs" in r:
            rgroups.setdefault((c["dataset"], c["method"]), []).append(r)
    for (d, m), rs in sorted(rgroups.items()):
        s = lambda k: metrics.fmt(metrics.summarize([r[k] for r in rs]), 2)
        refs.append("| %s | %s | %s of %d | %s | %s | %s / %s |" % (
            d, m, s("refs_corrupt"), rs[0]["refs"], s("corrupt_nearest_ref_corrupt"), s("clean_nearest_ref_corrupt"),
            s("latent_norm_clean"), s("latent_norm_corrupt")))
    return "\n".join(lines + stats + best + refs)


def paper_beside_ours(agg, tub):
    lines = ["| Method | | " + " | ".join("%s R | %s P" % (LABELS[k], LABELS[k]) for k in CORRUPTIONS) + " |",
             "|---|---|" + "---|---|" * len(CORRUPTIONS)]
    for v in ("paper", "gcl", "ablation"):
        lines.append("| %s | paper Table II | " % v + " | ".join("%.3f | %.3f" % PAPER_TABLE2[v][k] for k in CORRUPTIONS) + " |")
        cells = []
        for k in CORRUPTIONS:
            a = agg.get(("%s-%s" % (tub, k), v))
            cells.append("%s | %s" % ((metrics.fmt(a["recall"]), metrics.fmt(a["precision"])) if a else ("–", "–")))
        lines.append("| %s | measured (%s) | " % (v, tub) + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(out: Path, cells, skipped, profile: Profile, figures=True):
    agg = aggregate(cells)
    parts = ["# latref bench detect: profile %s" % profile.name, "",
             "Recall (R), precision (P), AUROC of the raw per-frame score and false-flag rate on clean frames (FF); "
             "mean ± sd over seeds (deterministic methods: one run). Written by `latref bench detect`.", ""]
    for tub in ("office", "tlz", "sim"):
        t = table_markdown(agg, tub)
        if t:
            parts += ["## %s" % tub, "", t, "", "### paper's Table II beside ours (%s)" % tub, "",
                      paper_beside_ours(agg, tub), ""]
    nat = natural_markdown(agg)
    if nat:
        parts += ["## cups-natural (owner soft-deletions as weak labels; report only)", "", nat, ""]
    per_stretch = stretches_markdown(agg, out)
    if per_stretch:
        parts += ["## the default per corrupted stretch", "",
                  "Frame changed: the median fraction of the frame (gray, at model size) the corruption moves by "
                  "more than %d levels; real tubs only." % VISIBLE_LEVELS, "", per_stretch, ""]
    pooled = draws_markdown(agg)
    if pooled:
        parts += ["## every draw pooled (real tubs)", "",
                  "Each corruption drawn several times (`--draws`): other stretches, looks and parts of the tub; "
                  "mean ± sd over every draw and seed.", "", pooled, ""]
    limit = visibility_markdown(agg, out)
    if limit:
        parts += ["## the default's detection limit (real tubs, every draw)", "",
                  "Stretches binned by how much of the frame they change; recall is the mean over seeds.", "",
                  limit, ""]
    parts += ["## diagnostics", "", diagnostics_markdown(agg, cells), ""]
    if skipped:
        parts += ["## skipped", ""] + ["- %s: %s" % kv for kv in sorted(skipped.items())] + [""]
    timing = {}
    for c in cells:
        timing.setdefault(c["method"], []).append(c["seconds"])
    parts += ["## time per cell (s)", ""] + ["- %s: mean %.0f, total %.0f over %d cells" % (
        m, np.mean(t), np.sum(t), len(t)) for m, t in sorted(timing.items())] + [""]
    table = out / "table.md"
    table.write_text("\n".join(parts))
    _write_json(out / "summary.json", {"profile": profile.name, "skipped": skipped, "aggregate": {
        "%s|%s" % k: {m: s for m, s in a.items() if m not in ("runs", "cells")} for k, a in agg.items()}})
    if figures:
        img = out / "img"
        img.mkdir(exist_ok=True)
        for d in sorted({c["dataset"] for c in cells if split_name(c["dataset"])[2] == 0}):   # draw 0 only
            truth = np.asarray(json.loads((out / "data" / d / "dataset.json").read_text())["truth"], bool)
            plot_fig4(d, [c for c in cells if c["dataset"] == d], truth, img / ("bench_fig4_%s.png" % d))
            plot_tsne(d, out / "cells" / d, img / ("bench_tsne_%s.png" % d))
    return table


def _spans(mask):
    m = np.concatenate([[0], np.asarray(mask, int), [0]])
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def plot_fig4(dataset, cells, truth, path):
    """Figure 4 style: raw and median-filtered score per method, corrupted frames shaded, threshold drawn."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = [(v, c) for v in ("paper", "gcl", "ablation", "latref", "cleanvision-best")
            for c in cells if c["seed"] == 0 and v in c.get("curves", {})]
    if not rows:
        return None
    spans = _spans(truth)
    fig, axes = plt.subplots(len(rows), 1, figsize=(11, 2.1 * len(rows)), sharex=True, squeeze=False)
    for ax, (v, c) in zip(axes[:, 0], rows):
        cu = c["curves"][v]
        score = np.array([np.nan if x is None else x for x in cu["score"]], float)
        sm = np.array([np.nan if x is None else x for x in cu["smoothed"]], float)
        x = np.arange(len(score))
        ax.plot(x, score, lw=0.4, color="0.6", label="raw")
        ax.plot(x, sm, lw=1.2, color="C0", label="median %d" % WINDOW)
        ax.axhline(cu["threshold"], color="C3", lw=0.9, ls="--", label="threshold")
        for a, b in spans:
            ax.axvspan(a, b, color="C3", alpha=0.15, lw=0)
        fl = np.asarray(cu["flagged"], int)
        if fl.size:
            lo = np.nanmin(score) if np.isfinite(score).any() else 0
            ax.plot(fl, np.full(fl.size, lo), "|", color="C1", ms=6, label="flagged")
        m = c["variants"][v]
        ax.set_title("%s — %s: R %.3f P %.3f AUROC %.3f" % (dataset, VARIANT_LABEL.get(v, v), m["recall"],
                                                             m["precision"], m.get("auroc", float("nan"))),
                     fontsize=8, loc="left")
        ax.set_ylabel("PCC" if v != "cleanvision-best" else m.get("score_name", "score"), fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=7, loc="lower left", ncol=4)
    axes[-1, 0].set_xlabel("frame (record order); shaded = corrupted", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_tsne(dataset, cdir, path):
    """Figures 5/6 style: t-SNE of latents early and late in training, paper (L_refer) vs ablation."""
    snaps = {}
    for m in TSNE_METHODS:
        found = sorted(Path(cdir).glob("%s-*-s0.tsne.npz" % m))
        if found:
            snaps[m] = found[-1]
    if not snaps:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sklearn.manifold import TSNE
    fig, axes = plt.subplots(len(snaps), 2, figsize=(8, 3.8 * len(snaps)), squeeze=False)
    for row, (m, f) in enumerate(sorted(snaps.items(), key=lambda kv: TSNE_METHODS.index(kv[0]))):
        z = np.load(f)
        epochs = sorted(int(k.split("_")[1]) for k in z.files if k.startswith("epoch_"))
        truth = z["truth"].astype(bool)
        for col, ep in enumerate([epochs[0], epochs[-1]]):
            emb_path = f.with_name(f.name.replace(".tsne.npz", ".tsne-e%d.npy" % ep))
            if emb_path.is_file():
                emb = np.load(emb_path)
            else:
                lat = z["epoch_%d" % ep]
                emb = TSNE(n_components=2, perplexity=30, init="pca", random_state=0).fit_transform(lat)
                np.save(emb_path, emb)
            ax = axes[row, col]
            ax.scatter(emb[~truth, 0], emb[~truth, 1], s=4, c="C0", label="normal")
            ax.scatter(emb[truth, 0], emb[truth, 1], s=4, c="C3", label="corrupted")
            ax.set_title("%s, %s, epoch %d" % (dataset, "with L_refer (paper)" if m == "paper" else
                                                "without L_refer (ablation)", ep), fontsize=8)
            ax.set_xticks([]), ax.set_yticks([])
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
