"""LatrefDetector: the CAE and the decision on top of it, an estimator in scikit-learn's sense.

``__init__`` stores parameters only. ``fit`` takes the training tubs' ordered
frames (``tub_frames.TubFrames``, or one frame array) and learns every piece of
state itself, each ending in ``_``: the CAE (``model_``, ``reference_index_``,
``history_``), the static-structure maps, the offline threshold, the car's
calibration (with the driving profile), the camera size. Then, on a tub's
ordered frames: ``score_samples`` (per-frame PCC, higher = more normal) ->
``decision_function`` (per frame, negative past the threshold) -> ``predict``
(1 / 0, -1 unscored: scores.csv's ``anomaly``). ``decide`` gives the whole
per-tub decision (``tub_decision.TubResult``) the three are read from.

A saved model is a folder: ``model.pt`` (weights) and ``config.json`` (every
parameter, the frame contract, the offline threshold, a model id), so any
model folder can be rebuilt and checked. Beside them, the static-structure
baselines the image signals are judged against (``static_baseline.npy``, and
``spots_baseline.npy`` for the spots' own shorter window), and the weight of each pixel in the PCC
(``pixel_weights.npy``, ``DecisionConfig.pcc_pixels``).
"""
import contextlib
import hashlib
import io
import json
import logging
import os
import warnings
from pathlib import Path

import numpy as np
import torch

from donkey_latref import __version__
from donkey_latref.contract import CAMERA_DEPTHS, ContractError, FrameContract
from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import commit_file, fsync_folder, read_json_object, stage_file, writer_lock
from donkey_latref.offline.model import CAE, CAEConfig
from donkey_latref.offline.thresholds import DecisionConfig, driving_frames
from donkey_latref.offline.training import (TrainConfig, pixel_weights, reconstruction_pcc, to_batch, train_cae,
                                             warn_few_pixels)
from donkey_latref.offline.tub_decision import calibration, decide_tub, fit_static_baselines, tub_pcc
from donkey_latref.offline.tub_frames import TubFrames, as_tubs, camera_depth, camera_size, check_windows, \
    training_frames
from donkey_latref.onboard.image_signals import STATIC_WINDOW, uses_static_maps

logger = logging.getLogger(__name__)

MODEL_FORMAT = "latref-cae"
#: the newest model folder this package reads; a folder is saved at the oldest that says all it holds:
#: 2 only for a grayscale camera's model (an older package, which knows no grey camera, refuses it
#: rather than score or export it as an RGB camera's: 0.1.0 checks this version), 1 for every other
MODEL_FORMAT_VERSION = 2
RGB_MODEL_FORMAT_VERSION = 1
STATIC_BASELINE_FILE = "static_baseline.npy"
SPOTS_BASELINE_FILE = "spots_baseline.npy"   # the spots' own static window's usual map (DecisionConfig.spots_window)
PIXEL_WEIGHTS_FILE = "pixel_weights.npy"       # each pixel's weight in the PCC, 3 x H x W summing to 1
MAP_FILES = (STATIC_BASELINE_FILE, SPOTS_BASELINE_FILE, PIXEL_WEIGHTS_FILE)   # what a fit may save beside its weights
COMMIT_FILE = ".config.json.commit"            # a save's staged config.json once committed (``save``)
LEGACY_FUSED_SIGNALS = ("pcc", "sharpness")


def _read_weights(path):
    """The state dict in a model.pt, or one line on what is wrong with the file: torch raises
    pickle, zip, EOF and OS errors of its own for a truncated, emptied or foreign file."""
    try:
        state = torch.load(io.BytesIO(_read_bytes(path)), map_location="cpu", weights_only=True)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise LatrefError("%s is not a readable latref weights file (%s: %s); refit the model"
                          % (path, type(exc).__name__, first[:200]))
    if not isinstance(state, dict) or not isinstance(state.get("state_dict"), dict):
        raise LatrefError("%s is not a latref weights file (no state_dict in it); refit the model" % path)
    return state["state_dict"]


class LatrefDetector:
    def __init__(self, cae: CAEConfig = None, train: TrainConfig = None, decision_config: DecisionConfig = None,
                 thresholds: DecisionConfig = None):
        if thresholds is not None:
            warnings.warn("LatrefDetector(thresholds=) is now decision_config= (a DecisionConfig); thresholds= goes "
                          "in the next release", DeprecationWarning, stacklevel=2)
        self.cae = cae or CAEConfig()
        self.train = train or TrainConfig()
        self.decision_config = decision_config or thresholds or DecisionConfig()

    @property
    def contract(self):
        return FrameContract(width=self.cae.width, height=self.cae.height)

    # -- fit ----------------------------------------------------------------
    def fit(self, X, progress=True, on_epoch=None):
        """Learn from the training tubs' ordered frames ``X``, unlabeled: a TubFrames, a list of them
        (``pipeline.load_tubs``), or one uint8 N x H x W x 3 array at the model's size (one gap-free
        tub). Each tub needs at least ``decision_config.window`` scorable frames."""
        self.fit_decide(X, progress=progress, on_epoch=on_epoch)
        return self

    def fit_decide(self, X, progress=True, on_epoch=None):
        """``fit``, returning each training tub's decision (``decide``), which it computes anyway for
        the threshold and the calibration: `latref clean` writes them without scoring twice."""
        tubs = as_tubs(X)
        cfg = self.decision_config
        check_windows(tubs, cfg)
        frames = training_frames(tubs, self.train.per_tub_sample, self.train.seed)
        logger.info("fitting on %d frames from %d tub(s)", len(frames), len(tubs))
        self._check_frames(frames)
        depth = camera_depth(tubs)                # refuses tubs of both kinds of camera, before training
        if len(frames) < 2:
            raise LatrefError("need at least 2 usable frames to train the detector, got %d" % len(frames))
        # each pixel's weight in the PCC: pixels that never change (a hood, a fisheye's corners) are
        # reconstructed perfectly, and weighed in they pull every frame's PCC up and its spread down
        self.pixel_weights_ = pixel_weights(frames) if cfg.pcc_pixels == "changing" else None
        if self.pixel_weights_ is not None:
            warn_few_pixels(self.pixel_weights_)
        torch.manual_seed(self.train.seed)
        self.model_ = CAE(self.cae)
        self.history_, self.reference_index_ = train_cae(self.model_, frames, self.train, progress=progress,
                                                         on_epoch=on_epoch, weights=self.pixel_weights_)
        self.trained_on_ = [str(t.index.path) for t in tubs if t.sidecar is not None]   # tub folders, not arrays
        self.source_size_ = camera_size(tubs)     # 'WxH' of the training tubs' camera frames, or None
        self.source_depth_ = depth                # 3: RGB cameras' tubs; 1: a grayscale camera's
        self.model_dir_ = None                    # where ``save`` last wrote this fit
        # the static-structure maps the image signals are judged against (the spots' own is None when
        # they share the static window)
        self.static_baseline_ = self.spots_baseline_ = None
        if uses_static_maps(cfg.image_signals):
            self.static_baseline_, self.spots_baseline_ = fit_static_baselines(tubs, cfg.static_window,
                                                                               cfg.spots_own_window)
        # the offline threshold that travels with the model to the car: the median of the training
        # tubs' own thresholds (each tub is thresholded on itself, so none is needed to decide them)
        self.threshold_ = None
        self.calibration_ = None
        results = [decide_tub(t, self) for t in tubs]
        self.threshold_ = float(np.median([r.threshold for r in results]))
        # the car's calibration: what the training frames look like while driven (latref's earlier
        # deletions and the frames a physical rule flags left out, as each tub's own decision does)
        kept = [~np.isin(r.indexes, np.fromiter(t.rescored, dtype=np.int64)) & driving_frames(r)
                for r, t in zip(results, tubs)]
        self.calibration_ = calibration(results, cfg, kept)
        return results

    # -- score --------------------------------------------------------------
    def decide(self, X):
        """The whole decision on one tub's ordered frames ``X`` (a TubFrames or a frame array):
        a ``TubResult`` with per live record the PCC, the smoothed curves, the flags and what
        decided them. Each tub is thresholded on its own frames (the tub's median and spread)."""
        self._check_fitted()
        return decide_tub(_one_tub(X), self)

    def decision_function(self, X):
        """Per live record of the tub ``X``: how far inside normal it is, negative past the threshold
        (``TubResult.margin``), NaN where unscored. ``predict`` also flags what no margin says:
        runs grown to their stretch's edges and the physical rules' frames."""
        return self.decide(X).margin(self.decision_config)

    def predict(self, X):
        """Per live record of the tub ``X``: 1 anomalous, 0 normal, -1 unscored - scores.csv's ``anomaly``."""
        return self.decide(X).anomaly

    @torch.no_grad()
    def reconstruct(self, frames_u8, batch=1024):
        """uint8 frames -> float32 reconstructions N x 3 x H x W in [0, 1]."""
        self._check_fitted()
        self._check_frames(frames_u8)
        out = [self.model_(to_batch(frames_u8, slice(s, s + batch)))[0] for s in range(0, len(frames_u8), batch)]
        return torch.cat(out).numpy() if out else np.zeros((0, 3, self.cae.height, self.cae.width), np.float32)

    @torch.no_grad()
    def score_samples(self, X, batch=1024):
        """Per-frame PCC of input vs reconstruction (paper eq. 8); higher = more normal. ``X``: uint8
        frames at the model's size, or a TubFrames (then per live record, NaN where unusable)."""
        self._check_fitted()
        if isinstance(X, TubFrames):
            return tub_pcc(X, self)
        self._check_frames(X)
        return reconstruction_pcc(self.model_, X, batch, self.pixel_weights_)

    @torch.no_grad()
    def transform(self, frames_u8, batch=1024):
        """Latent vectors (for t-SNE and density baselines)."""
        self._check_fitted()
        out = [self.model_.encode(to_batch(frames_u8, slice(s, s + batch))) for s in range(0, len(frames_u8), batch)]
        return torch.cat(out).numpy() if out else np.zeros((0, self.cae.latent_dim), np.float32)

    # -- persistence ----------------------------------------------------------
    @property
    def model_id(self):
        self._check_fitted()
        h = hashlib.sha1()
        for k, v in sorted(self.model_.state_dict().items()):
            h.update(k.encode())
            h.update(v.detach().numpy().tobytes())
        weights = getattr(self, "pixel_weights_", None)
        if weights is not None:          # the same CAE scores another PCC with its pixels weighed
            h.update(b"pixel_weights")
            h.update(np.asarray(weights, np.float32).tobytes())
        return h.hexdigest()[:12]

    def config_dict(self):
        grey = getattr(self, "source_depth_", 3) == 1
        return {"format": MODEL_FORMAT, "format_version": MODEL_FORMAT_VERSION if grey else RGB_MODEL_FORMAT_VERSION,
                "package_version": __version__, "model_id": self.model_id,
                "contract": self.contract.to_dict(), "cae": self.cae.to_dict(),
                "train": self.train.to_dict(), "decision_config": self.decision_config.to_dict(),
                "threshold": self.threshold_, "calibration": self.calibration_,
                "trained_on": self.trained_on_, "source_size": self.source_size_,
                "source_depth": getattr(self, "source_depth_", 3),
                "history": self.history_}

    def _check_weighing(self):
        """The PCC's weights are learnt by ``fit`` as ``pcc_pixels`` said then: a config changed after it
        would be saved saying one PCC while the model scores another."""
        if (self.decision_config.pcc_pixels == "changing") != (getattr(self, "pixel_weights_", None) is not None):
            raise LatrefError("decision_config.pcc_pixels is %r but the model was fitted %s pixel weights; "
                              "pcc_pixels is fixed at fit: refit the model"
                              % (self.decision_config.pcc_pixels,
                                 "without" if self.pixel_weights_ is None else "with"))

    def save(self, model_dir):
        """Write the model folder so that a kill, a full disk or a second latref at any moment never
        leaves a folder that does not load: every file is staged beside its final name
        (``.NAME.partial``, fsynced), then the staged config.json is renamed to ``.config.json.commit``
        - the one step that makes the new model the folder's - and the files are renamed in,
        config.json last. Until the commit the folder is the old model; after it, the new one
        (``load`` reads a commit's staged files where they are not renamed in yet, and the next save
        finishes the renames). config.json records the weights' model id and each baseline's checksum,
        which ``load`` checks. One save at a time: the folder itself is locked (``fsutil.writer_lock``)."""
        self._check_fitted()
        self._check_weighing()
        model_dir = Path(model_dir)
        try:
            model_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise LatrefError("cannot write the model folder %s: %s" % (model_dir, exc.strerror or exc))
        with writer_lock(model_dir):
            _finish_save(model_dir)            # a save cut off after its commit is finished first
            staged = []

            def stage(name, data):
                staged.append(stage_file(model_dir / name, data, tmp=_partial(model_dir, name)))
                return hashlib.sha1(data).hexdigest()

            try:
                weights = io.BytesIO()
                torch.save({"state_dict": self.model_.state_dict(), "cae": self.cae.to_dict()}, weights)
                stage("model.pt", weights.getvalue())
                cfg = self.config_dict()
                cfg["files"] = {}
                for name, baseline in zip(MAP_FILES, (self.static_baseline_, self.spots_baseline_,
                                                      self.pixel_weights_)):
                    if baseline is not None:
                        data = io.BytesIO()
                        np.save(data, np.asarray(baseline, np.float32))
                        cfg["files"][name] = stage(name, data.getvalue())
                stage("config.json", json.dumps(cfg, indent=2).encode())
            except BaseException:
                for tmp in staged:
                    with contextlib.suppress(OSError):
                        os.unlink(tmp)
                raise
            try:
                commit_file(staged[-1], model_dir / COMMIT_FILE)  # from here on the folder is the new model
            except BaseException:
                if _committed(model_dir) is None:                 # not committed: the old model stays, whole
                    for tmp in staged[:-1]:
                        with contextlib.suppress(OSError):
                            os.unlink(tmp)
                raise
            _finish_save(model_dir)
        self.model_dir_ = model_dir.resolve()
        return self.model_dir_

    @classmethod
    def load(cls, model_dir):
        model_dir = Path(model_dir)
        committed = _committed(model_dir)          # a save cut off after its commit: that one is the model
        cfg_path = model_dir / (COMMIT_FILE if committed is not None else "config.json")
        weights = _saved_file(model_dir, "model.pt", committed is not None)
        if not cfg_path.is_file() or not weights.is_file():
            raise LatrefError("%s is not a latref model folder (needs config.json and model.pt)" % model_dir)
        try:
            cfg = committed if committed is not None else json.loads(cfg_path.read_text())
        except ValueError as exc:
            raise LatrefError("%s/config.json is not valid JSON: %s" % (model_dir, exc))
        except OSError as exc:
            raise LatrefError("cannot read %s: %s" % (cfg_path, exc.strerror or exc))
        if not isinstance(cfg, dict):
            raise LatrefError("%s is not a latref CAE model (config.json is not a JSON object)" % model_dir)
        if cfg.get("format") != MODEL_FORMAT:
            raise LatrefError("%s is not a latref CAE model (format %r)" % (model_dir, cfg.get("format")))
        if cfg.get("format_version") not in (RGB_MODEL_FORMAT_VERSION, MODEL_FORMAT_VERSION) or \
                isinstance(cfg.get("format_version"), bool):
            raise LatrefError("%s was saved as model format v%s; this donkey-latref %s reads v1 and v%d - refit it"
                              % (model_dir, cfg.get("format_version"), __version__, MODEL_FORMAT_VERSION))
        try:
            contract = FrameContract.from_dict(cfg["contract"])
            cae = CAEConfig(**cfg["cae"])
            if (cae.width, cae.height) != (contract.width, contract.height):
                raise LatrefError("%s: architecture is %dx%d but its frame contract says %dx%d"
                                  % (model_dir, cae.width, cae.height, contract.width, contract.height))
            thr = dict(cfg["decision_config"] if "decision_config" in cfg else cfg["thresholds"])   # 0.1.0's key
            # models saved before brightness and static structure joined the fused decision
            thr.setdefault("signals", LEGACY_FUSED_SIGNALS)
            # ... and before the spots had a static window of their own and the static median held its edges
            thr.setdefault("spots_window", thr.get("static_window", STATIC_WINDOW))
            thr.setdefault("hold_edges", [])
            # ... and before the physical rules: such a model keeps the decision it was saved with
            thr.setdefault("rules", [])
            # ... and before the lens signals were judged on three quarters of their window
            thr.setdefault("judged_share", 1.0)
            # ... and before the lens signals' summed evidence
            thr.setdefault("lens_z", 0.0)
            # ... and before the PCC weighed its pixels
            thr.setdefault("pcc_pixels", "all")
            det = cls(cae=cae, train=TrainConfig(**cfg["train"]), decision_config=DecisionConfig(**thr))
            state_dict = _read_weights(weights)
            det.model_ = CAE(cae)
            det.model_.load_state_dict(state_dict)
        except LatrefError:
            raise
        except (ContractError, KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise LatrefError("%s does not match its config (%s)" % (model_dir, first))
        det.model_.eval()
        det.history_ = cfg.get("history", [])
        det.threshold_ = cfg.get("threshold")
        if det.threshold_ is not None and (isinstance(det.threshold_, bool)
                                           or not isinstance(det.threshold_, (int, float))
                                           or not np.isfinite(det.threshold_)):
            raise LatrefError("%s does not match its config (threshold %r is not a number)"
                              % (model_dir, det.threshold_))
        det.calibration_ = cfg.get("calibration")
        files = cfg.get("files")            # None: a model saved before checksums, every map present is its own
        det.static_baseline_ = _load_map(model_dir, STATIC_BASELINE_FILE, cae, files, committed is not None)
        det.spots_baseline_ = _load_map(model_dir, SPOTS_BASELINE_FILE, cae, files, committed is not None)
        det.pixel_weights_ = None
        if det.decision_config.pcc_pixels == "changing":
            det.pixel_weights_ = _load_map(model_dir, PIXEL_WEIGHTS_FILE, cae, files, committed is not None,
                                           shape=(3, cae.height, cae.width))
            if det.pixel_weights_ is None:
                raise LatrefError("%s/%s is missing; refit the model" % (model_dir, PIXEL_WEIGHTS_FILE))
            if (det.pixel_weights_ < 0).any() or abs(float(det.pixel_weights_.sum()) - 1) > 1e-3:
                raise LatrefError("%s/%s holds no pixel weights (negative, or not summing to 1); refit the model"
                                  % (model_dir, PIXEL_WEIGHTS_FILE))
        if cfg.get("model_id") and cfg["model_id"] != det.model_id:
            raise LatrefError("%s: model.pt and config.json come from different fits (model %s, config %s: a save "
                              "cut off, or files copied by hand); refit the model" % (model_dir, det.model_id,
                                                                                     cfg["model_id"]))
        det.trained_on_ = cfg.get("trained_on", [])
        det.source_size_ = cfg.get("source_size")
        det.source_depth_ = cfg.get("source_depth", 3)          # saved before grey cameras: RGB tubs
        if det.source_depth_ not in CAMERA_DEPTHS or isinstance(det.source_depth_, bool) or \
                (det.source_depth_ == 1) != (cfg["format_version"] == MODEL_FORMAT_VERSION):
            raise LatrefError("%s/config.json: source_depth %r is not 1 (grey, model format v2) or 3 (RGB, v1); "
                              "refit the model" % (model_dir, det.source_depth_))
        det.reference_index_ = None
        det.model_dir_ = model_dir.resolve()
        return det

    # -- checks -------------------------------------------------------------
    def _check_fitted(self):
        if getattr(self, "model_", None) is None:
            raise LatrefError("detector is not fitted; call fit() or load a model")

    def _check_frames(self, frames_u8):
        shape = tuple(frames_u8.shape[1:])
        want = (self.cae.height, self.cae.width, 3)
        if shape != want:
            raise LatrefError("frames are %s but the model takes %s (input size mismatch)" % (shape, want))


def _one_tub(X):
    tubs = as_tubs(X)
    if len(tubs) != 1:
        raise LatrefError("decide, decision_function and predict take one tub at a time, got %d" % len(tubs))
    return tubs[0]


def _own_config(model_dir):
    """config.json of a latref model saved in ``model_dir`` before (a dict), or None."""
    cfg = read_json_object(Path(model_dir) / "config.json")
    return cfg if cfg is not None and cfg.get("format") == MODEL_FORMAT else None


def saved_config(model_dir):
    """The config of the latref model ``model_dir`` holds - a save's commit not finished yet, else
    config.json - or None when it holds none: how `latref fit --out` tells its own folder."""
    committed = _committed(Path(model_dir))
    return committed if committed is not None else _own_config(model_dir)


def _partial(model_dir, name):
    return Path(model_dir) / (".%s.partial" % name)


def _committed(model_dir):
    """The config a save committed and did not finish renaming in (``.config.json.commit``), or None."""
    cfg = read_json_object(Path(model_dir) / COMMIT_FILE)
    return cfg if cfg is not None and cfg.get("format") == MODEL_FORMAT else None


def _saved_file(model_dir, name, committed):
    """Where the model's ``name`` is: its staged copy while a commit has not renamed it in, else its own."""
    partial = _partial(model_dir, name)
    return partial if committed and partial.is_file() else Path(model_dir) / name


def _read_bytes(path):
    """The bytes of a model file; a staged one renamed in meanwhile (another save finishing) is read
    under its final name."""
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        if path.name.startswith(".") and path.name.endswith(".partial"):
            return (path.parent / path.name[1:-len(".partial")]).read_bytes()
        raise


def _finish_save(model_dir):
    """Complete a save cut off after its commit (rename its staged files in, drop the last fit's map
    this fit has not, config.json last); then remove what a save cut off before its commit left. Called
    with the folder locked, by ``save``."""
    model_dir = Path(model_dir)
    committed = _committed(model_dir)
    names = ("model.pt",) + MAP_FILES + ("config.json",)
    try:
        if committed is not None:
            previous = _own_config(model_dir)
            files = committed.get("files") or {}
            for name in ("model.pt",) + tuple(n for n in names if n in files):
                if _partial(model_dir, name).is_file():
                    os.replace(str(_partial(model_dir, name)), str(model_dir / name))
            for name in MAP_FILES:
                if name not in files and (model_dir / name).exists() and previous is not None and (
                        previous.get("files") is None or name in previous["files"]):
                    (model_dir / name).unlink()   # the last fit's map this fit has not: no stale map (a file of
                    #                               that name latref did not write is left alone)
            os.replace(str(model_dir / COMMIT_FILE), str(model_dir / "config.json"))
            fsync_folder(model_dir)
        elif (model_dir / COMMIT_FILE).exists():
            (model_dir / COMMIT_FILE).unlink()    # not a latref config: nothing was committed
        for name in names:
            with contextlib.suppress(FileNotFoundError):
                _partial(model_dir, name).unlink()
    except OSError as exc:
        raise LatrefError("cannot write the model folder %s: %s" % (model_dir, exc.strerror or exc))


def _load_map(model_dir, name, cae, files=None, committed=False, shape=None):
    """A map saved beside the model (a static-structure baseline; ``shape``, default H x W), or None;
    LatrefError if unreadable, mis-sized or not the one its config.json recorded (``files``: {name:
    sha1}; a map it does not list is not this model's)."""
    path = _saved_file(model_dir, name, committed)
    if files is not None and name not in files:
        return None
    if not path.is_file():
        if files is not None:
            raise LatrefError("%s/%s is missing; refit the model" % (model_dir, name))
        return None
    try:
        data = _read_bytes(path)
    except OSError as exc:
        raise LatrefError("%s/%s is unreadable (%s); refit the model" % (model_dir, name, exc.strerror or exc))
    if files is not None and hashlib.sha1(data).hexdigest() != files[name]:
        raise LatrefError("%s/%s is not the one saved with this model (a save cut off, or files copied by hand); "
                          "refit the model" % (model_dir, name))
    try:
        baseline = np.load(io.BytesIO(data)).astype(np.float32)
    except (OSError, ValueError) as exc:
        raise LatrefError("%s/%s is unreadable (%s); refit the model" % (model_dir, name, exc))
    shape = tuple(shape or (cae.height, cae.width))
    if baseline.shape != shape:
        raise LatrefError("%s/%s is %s, the model input's %s; refit the model"
                          % (model_dir, name, baseline.shape, shape))
    if not np.isfinite(baseline).all():
        raise LatrefError("%s/%s holds values that are not finite; refit the model" % (model_dir, name))
    return baseline
