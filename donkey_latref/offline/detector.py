"""LatrefDetector: the CAE with its training and scoring, scikit-learn style.

``__init__`` stores configuration only; ``fit`` learns ``model_``,
``reference_index_`` and ``history_``; ``score_samples`` returns the per-frame
PCC (higher = more normal). Sequence-level decisions (median filter,
threshold) live in ``thresholds`` and the pipeline, because they need the
frames' order within a tub.

A saved model is a folder: ``model.pt`` (weights) and ``config.json`` (every
parameter, the frame contract, the offline threshold, a model id), so any
model folder can be rebuilt and checked. Beside them, the still-structure
baselines the image signals are judged against (``static_baseline.npy``, and
``spots_baseline.npy`` for the spots' own shorter window).
"""
import hashlib
import json
import logging
import os
from pathlib import Path

import numpy as np
import torch

from donkey_latref import __version__
from donkey_latref.contract import ContractError, FrameContract
from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import read_json_object
from donkey_latref.offline.model import CAE, CAEConfig
from donkey_latref.offline.thresholds import ThresholdConfig
from donkey_latref.offline.training import TrainConfig, reconstruction_pcc, to_batch, train_cae
from donkey_latref.onboard.image_signals import STATIC_WINDOW

logger = logging.getLogger(__name__)

MODEL_FORMAT = "latref-cae"
MODEL_FORMAT_VERSION = 1
STATIC_BASELINE_FILE = "static_baseline.npy"
SPOTS_BASELINE_FILE = "spots_baseline.npy"   # the spots' own still window's usual map (ThresholdConfig.spots_window)
LEGACY_FUSED_SIGNALS = ("pcc", "sharpness")


def _read_weights(path):
    """The state dict in a model.pt, or one line on what is wrong with the file: torch raises
    pickle, zip, EOF and OS errors of its own for a truncated, emptied or foreign file."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise LatrefError("%s is not a readable latref weights file (%s: %s); refit the model"
                          % (path, type(exc).__name__, first[:200]))
    if not isinstance(state, dict) or not isinstance(state.get("state_dict"), dict):
        raise LatrefError("%s is not a latref weights file (no state_dict in it); refit the model" % path)
    return state["state_dict"]


class LatrefDetector:
    def __init__(self, cae: CAEConfig = None, train: TrainConfig = None, thresholds: ThresholdConfig = None):
        self.cae = cae or CAEConfig()
        self.train = train or TrainConfig()
        self.thresholds = thresholds or ThresholdConfig()

    @property
    def contract(self):
        return FrameContract(width=self.cae.width, height=self.cae.height)

    # -- fit ----------------------------------------------------------------
    def fit(self, frames_u8, progress=True, on_epoch=None):
        """Train on uint8 N x H x W x 3 frames at the model's size (unlabeled)."""
        self._check_frames(frames_u8)
        torch.manual_seed(self.train.seed)
        self.model_ = CAE(self.cae)
        self.history_, self.reference_index_ = train_cae(self.model_, frames_u8, self.train,
                                                         progress=progress, on_epoch=on_epoch)
        self.threshold_ = None
        self.calibration_ = None
        self.static_baseline_ = None   # the still-structure map of the training tubs (pipeline.fit)
        self.spots_baseline_ = None    # ... of the spots' own window (None when it is the static window's)
        self.trained_on_ = []
        self.source_size_ = None       # 'WxH' of the training tubs' camera frames (pipeline.fit)
        return self

    # -- score --------------------------------------------------------------
    @torch.no_grad()
    def reconstruct(self, frames_u8, batch=1024):
        """uint8 frames -> float32 reconstructions N x 3 x H x W in [0, 1]."""
        self._check_fitted()
        self._check_frames(frames_u8)
        out = [self.model_(to_batch(frames_u8, slice(s, s + batch)))[0] for s in range(0, len(frames_u8), batch)]
        return torch.cat(out).numpy() if out else np.zeros((0, 3, self.cae.height, self.cae.width), np.float32)

    @torch.no_grad()
    def score_samples(self, frames_u8, batch=1024):
        """Per-frame PCC of input vs reconstruction (paper eq. 8); higher = more normal."""
        self._check_fitted()
        self._check_frames(frames_u8)
        return reconstruction_pcc(self.model_, frames_u8, batch)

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
        return h.hexdigest()[:12]

    def config_dict(self):
        return {"format": MODEL_FORMAT, "format_version": MODEL_FORMAT_VERSION,
                "package_version": __version__, "model_id": self.model_id,
                "contract": self.contract.to_dict(), "cae": self.cae.to_dict(),
                "train": self.train.to_dict(), "thresholds": self.thresholds.to_dict(),
                "threshold": self.threshold_, "calibration": getattr(self, "calibration_", None),
                "trained_on": self.trained_on_, "source_size": getattr(self, "source_size_", None),
                "history": self.history_}

    def save(self, model_dir):
        """Write the model folder so that a kill at any moment never leaves a mix that loads: every file
        is staged beside its final name (``.NAME.partial``) and renamed in, config.json last; config.json
        records the weights' model id and each baseline's checksum, which ``load`` checks. A kill before
        the first rename leaves the old model; one between the renames, a folder ``load`` refuses (refit
        into it)."""
        self._check_fitted()
        model_dir = Path(model_dir)
        model_dir.mkdir(parents=True, exist_ok=True)
        previous = _own_config(model_dir)          # a refit into a latref model folder: its files are ours
        staged = []

        def stage(name, write):
            tmp = model_dir / (".%s.partial" % name)
            with open(tmp, "wb") as fh:
                write(fh)
            staged.append((tmp, model_dir / name))
            return hashlib.sha1(tmp.read_bytes()).hexdigest()

        stage("model.pt", lambda fh: torch.save({"state_dict": self.model_.state_dict(), "cae": self.cae.to_dict()}, fh))
        cfg = self.config_dict()
        cfg["files"], stale = {}, []
        for name, attr in ((STATIC_BASELINE_FILE, "static_baseline_"), (SPOTS_BASELINE_FILE, "spots_baseline_")):
            baseline = getattr(self, attr, None)
            if baseline is not None:
                cfg["files"][name] = stage(name, lambda fh, b=baseline: np.save(fh, np.asarray(b, np.float32)))
            elif (model_dir / name).exists() and previous is not None and (
                    previous.get("files") is None or name in previous["files"]):
                stale.append(model_dir / name)   # the last fit's map this fit has not: no stale map (a file
                #                                  of that name latref did not write is left alone)
        stage("config.json", lambda fh: fh.write(json.dumps(cfg, indent=2).encode()))
        for tmp, final in staged[:-1]:
            os.replace(str(tmp), str(final))
        for path in stale:
            path.unlink()
        os.replace(str(staged[-1][0]), str(staged[-1][1]))
        return model_dir.resolve()

    @classmethod
    def load(cls, model_dir):
        model_dir = Path(model_dir)
        cfg_path, weights = model_dir / "config.json", model_dir / "model.pt"
        if not cfg_path.is_file() or not weights.is_file():
            raise LatrefError("%s is not a latref model folder (needs config.json and model.pt)" % model_dir)
        try:
            cfg = json.loads(cfg_path.read_text())
        except ValueError as exc:
            raise LatrefError("%s/config.json is not valid JSON: %s" % (model_dir, exc))
        if not isinstance(cfg, dict):
            raise LatrefError("%s is not a latref CAE model (config.json is not a JSON object)" % model_dir)
        if cfg.get("format") != MODEL_FORMAT:
            raise LatrefError("%s is not a latref CAE model (format %r)" % (model_dir, cfg.get("format")))
        if cfg.get("format_version") != MODEL_FORMAT_VERSION:
            raise LatrefError("%s was saved as model format v%s; this donkey-latref %s reads v%d - refit it"
                              % (model_dir, cfg.get("format_version"), __version__, MODEL_FORMAT_VERSION))
        try:
            contract = FrameContract.from_dict(cfg["contract"])
            cae = CAEConfig(**cfg["cae"])
            if (cae.width, cae.height) != (contract.width, contract.height):
                raise LatrefError("%s: architecture is %dx%d but its frame contract says %dx%d"
                                  % (model_dir, cae.width, cae.height, contract.width, contract.height))
            thr = dict(cfg["thresholds"])
            # models saved before brightness and still structure joined the fused decision
            thr.setdefault("signals", LEGACY_FUSED_SIGNALS)
            # ... and before the spots had a still window of their own and the static median held its edges
            thr.setdefault("spots_window", thr.get("static_window", STATIC_WINDOW))
            thr.setdefault("hold_edges", [])
            det = cls(cae=cae, train=TrainConfig(**cfg["train"]), thresholds=ThresholdConfig(**thr))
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
                                           or not isinstance(det.threshold_, (int, float))):
            raise LatrefError("%s does not match its config (threshold %r is not a number)"
                              % (model_dir, det.threshold_))
        det.calibration_ = cfg.get("calibration")
        if cfg.get("model_id") and cfg["model_id"] != det.model_id:
            raise LatrefError("%s: model.pt and config.json come from different fits (model %s, config %s: a save "
                              "cut off, or files copied by hand); refit the model" % (model_dir, det.model_id,
                                                                                     cfg["model_id"]))
        files = cfg.get("files")            # None: a model saved before checksums, every map present is its own
        det.static_baseline_ = _load_map(model_dir, STATIC_BASELINE_FILE, cae, files)
        det.spots_baseline_ = _load_map(model_dir, SPOTS_BASELINE_FILE, cae, files)
        det.trained_on_ = cfg.get("trained_on", [])
        det.source_size_ = cfg.get("source_size")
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


def _own_config(model_dir):
    """config.json of a latref model saved in ``model_dir`` before (a dict), or None."""
    cfg = read_json_object(Path(model_dir) / "config.json")
    return cfg if cfg is not None and cfg.get("format") == MODEL_FORMAT else None


def _load_map(model_dir, name, cae, files=None):
    """A still-structure baseline saved beside the model, or None; LatrefError if unreadable, mis-sized
    or not the one its config.json recorded (``files``: {name: sha1}; a map it does not list is not
    this model's)."""
    path = Path(model_dir) / name
    if files is not None and name not in files:
        return None
    if not path.is_file():
        if files is not None:
            raise LatrefError("%s/%s is missing; refit the model" % (model_dir, name))
        return None
    if files is not None and hashlib.sha1(path.read_bytes()).hexdigest() != files[name]:
        raise LatrefError("%s/%s is not the one saved with this model (a save cut off, or files copied by hand); "
                          "refit the model" % (model_dir, name))
    try:
        baseline = np.load(path).astype(np.float32)
    except (OSError, ValueError) as exc:
        raise LatrefError("%s/%s is unreadable (%s); refit the model" % (model_dir, name, exc))
    if baseline.shape != (cae.height, cae.width):
        raise LatrefError("%s/%s is %s, the model input %dx%d; refit the model"
                          % (model_dir, name, baseline.shape, cae.height, cae.width))
    return baseline
