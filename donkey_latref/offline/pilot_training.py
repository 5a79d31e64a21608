"""`latref train-pilot`: a small steering (+ throttle) CNN for the car's OnnxPilot, no TensorFlow.

Pure models (``PilotCNN``, the small default, and ``PaperPilotCNN``, the
paper's Table I controller; ``nn.Module``s mapping Nx3xHxW in [0, 1] to
N x outputs) apart from the training glue (``train_pilot``): any module with
that forward works with ``train_pilot`` and ``export_pilot``.
``PilotConfig.arch`` picks one; ``PilotConfig.paper()`` gives the paper's
training settings (Adam 5e-5, batch 512, 100 epochs, steering only).

Data: the live records of each tub (soft-deleted excluded, by ``_index``),
minus those latref tagged anomalous (the same rule as the ``donkey train``
filter hook), decoded once through the frame cache at the contract's size.
"""
import hashlib
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import List

import numpy as np
import torch
from torch import nn

from donkey_latref.contract import FrameContract
from donkey_latref.offline.tub_frames import one_kind_of_camera
from donkey_latref.errors import LatrefError
from donkey_latref.offline.training import seeded

logger = logging.getLogger(__name__)


@dataclass
class PilotConfig:
    width: int = 64
    height: int = 64
    throttle: bool = True       # also learn throttle (else steering only)
    epochs: int = 10
    batch_size: int = 128
    lr: float = 1e-3
    val_fraction: float = 0.1   # the last part of the data (in record order) is held out
    seed: int = 0
    threads: int = 0            # 0 = torch's default
    arch: str = "small"         # "small" (PilotCNN) or "paper" (PaperPilotCNN, Table I)
    patience: int = 0           # early stopping: stop after this many epochs without a better
                                # validation MSE and keep the best epoch (0 = off)
    dropout: float = 0.2        # paper arch only

    def __post_init__(self):
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError("epochs and batch_size must be >= 1")
        if self.arch not in ARCHS:
            raise ValueError("unknown pilot arch %r; choose one of %s" % (self.arch, ", ".join(ARCHS)))
        if self.patience < 0:
            raise ValueError("patience must be >= 0")
        if self.patience and self.val_fraction <= 0:
            raise ValueError("early stopping (patience > 0) needs a held-out split (val_fraction > 0)")
        if not 0.0 <= self.val_fraction < 0.5:
            raise ValueError("val_fraction must be in [0, 0.5)")

    @classmethod
    def paper(cls, **overrides):
        """The paper's controller settings: Table I model, Adam lr 5e-5, batch 512, 100 epochs, steering only."""
        kw = dict(arch="paper", width=160, height=120, throttle=False, epochs=100, batch_size=512, lr=5e-5)
        kw.update(overrides)
        return cls(**kw)

    @property
    def outputs(self):
        return ["angle", "throttle"] if self.throttle else ["angle"]

    def to_dict(self):
        return asdict(self)


# -- the model -----------------------------------------------------------------
class PilotCNN(nn.Module):
    """A small DonkeyCar-style CNN: 4 convs, 2 FC, one linear output per control."""

    def __init__(self, width=64, height=64, n_outputs=2):
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(3, 24, 5, stride=2, padding=2), nn.ReLU(inplace=True),
            nn.Conv2d(24, 32, 5, stride=2, padding=2), nn.ReLU(inplace=True),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(64, 64, 3, stride=1, padding=1), nn.ReLU(inplace=True),
        )
        flat = 64 * ((height + 7) // 8) * ((width + 7) // 8)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(flat, 100), nn.ReLU(inplace=True), nn.Dropout(0.1),
                                  nn.Linear(100, 50), nn.ReLU(inplace=True), nn.Linear(50, n_outputs))

    def forward(self, x):
        return self.head(self.features(x))


class PaperPilotCNN(nn.Module):
    """The paper's CNN controller (Table I), with the strides and flatten size it leaves open.

    conv1 24@5x5 stride 2 + ReLU -> BatchNorm -> MaxPool 2 -> conv2 32@3x3 stride 2 + ReLU
    -> conv3 64@3x3 stride 2 + ReLU -> flatten -> FC 128 + ReLU -> FC 64 + ReLU -> dropout
    -> one tanh output per control (steering in [-1, 1]; throttle as a second head if asked).
    "FC 128->64" is read as the FC widths after the flatten (flatten -> 128 -> 64). At the
    camera's 160x120 the maps are 58x78 -> 29x39 -> 14x19 -> 6x9, flatten 64*6*9 = 3456.
    """

    def __init__(self, width=160, height=120, n_outputs=1, dropout=0.2):
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(3, 24, 5, stride=2), nn.ReLU(inplace=True), nn.BatchNorm2d(24), nn.MaxPool2d(2),
            nn.Conv2d(24, 32, 3, stride=2), nn.ReLU(inplace=True),
            nn.Conv2d(32, 64, 3, stride=2), nn.ReLU(inplace=True),
        )
        h, w = self.feature_shape(width, height)
        if h < 1 or w < 1:
            raise ValueError("input %dx%d is too small for the paper's controller (needs >= 36x36)" % (width, height))
        self.flatten_size = 64 * h * w
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(self.flatten_size, 128), nn.ReLU(inplace=True),
                                  nn.Linear(128, 64), nn.ReLU(inplace=True), nn.Dropout(dropout),
                                  nn.Linear(64, n_outputs), nn.Tanh())

    @staticmethod
    def feature_shape(width, height):
        """(h, w) of conv3's output for an input of width x height."""
        def out(n):
            n = (n - 5) // 2 + 1      # conv1
            n = n // 2                # pool
            n = (n - 3) // 2 + 1      # conv2
            return (n - 3) // 2 + 1   # conv3
        return out(height), out(width)

    def forward(self, x):
        return self.head(self.features(x))


ARCHS = ("small", "paper")


def build_model(cfg):
    """The untrained model ``cfg.arch`` names, sized for ``cfg``."""
    n_out = len(cfg.outputs)
    if cfg.arch == "paper":
        return PaperPilotCNN(cfg.width, cfg.height, n_out, dropout=cfg.dropout)
    return PilotCNN(cfg.width, cfg.height, n_out)


class NamedOutputs(nn.Module):
    """N x k -> k tensors of shape (N,), so the ONNX outputs are named angle[, throttle]."""

    def __init__(self, model, n_outputs):
        super().__init__()
        self.model = model
        self.n_outputs = n_outputs

    def forward(self, x):
        y = self.model(x)
        return tuple(y[:, i] for i in range(self.n_outputs))


# -- data ----------------------------------------------------------------------
@dataclass
class PilotData:
    frames: np.ndarray          # uint8 N x H x W x 3
    angles: np.ndarray          # float32 N
    throttles: np.ndarray       # float32 N
    per_tub: List[dict] = field(default_factory=list)


def _live_tags(tub_path):
    """{_index: the record's live keys (``train_filter.live_records``)} for every record of the tub,
    deleted ones too: what the train filter reads off a record."""
    from donkey_latref.onboard.train_filter import live_records
    return dict((int(r["_index"]), r) for r in live_records(tub_path) if "_index" in r)


def load_pilot_data(paths, contract: FrameContract, workdir=None, keep_tagged=False, progress=True) -> PilotData:
    """Frames and controls of the live, untagged records of ``paths``."""
    from donkey_latref.offline.frame_cache import build_or_load
    from donkey_latref.offline.pipeline import check_source_size
    from donkey_latref.offline.tubs import open_tub, unique_tubs
    from donkey_latref.sidecar import sidecar_dir
    from donkey_latref.onboard.train_filter import LatrefTrainFilter
    if not paths:
        raise LatrefError("no tub given")
    frames, angles, throttles, per_tub = [], [], [], []
    for p in unique_tubs(paths):
        index = open_tub(p)
        sidecar = sidecar_dir(index.path, workdir)
        cache = build_or_load(index, contract, sidecar, progress=progress)
        check_source_size(index.path, cache.source_size, contract)
        keep = index.live & cache.valid
        dropped_tags = 0
        if not keep_tagged:
            filt = LatrefTrainFilter(workdir=workdir, loadable=False)   # the cache and the controls are checked here
            live = _live_tags(index.path)
            for i in np.flatnonzero(keep):
                rec = dict(live.get(int(index.indexes[i]), {}), _index=int(index.indexes[i]))
                if not filt(_Record(str(index.path), rec)):
                    keep[i] = False
                    dropped_tags += 1
        ok = np.isfinite(index.angles) & np.isfinite(index.throttles)
        no_controls = int((keep & ~ok).sum())       # steering or throttle missing, null or not finite
        keep &= ok
        pos = np.flatnonzero(keep)
        per_tub.append({"tub": str(index.path), "records": len(index), "used": int(len(pos)),
                        "deleted": int((~index.live).sum()), "tagged_dropped": dropped_tags,
                        "unusable": int((index.live & ~cache.valid).sum()), "no_controls": no_controls,
                        "source_size": "%dx%d" % tuple(cache.source_size[:2]) if cache.source_size else None,
                        "source_depth": cache.source_depth})
        if len(pos):
            frames.append(np.asarray(cache.frames[pos]))
            angles.append(index.angles[pos])
            throttles.append(index.throttles[pos])
    if not frames:
        raise LatrefError("no usable live records in %s" % ", ".join(str(p) for p in paths))
    one_kind_of_camera([(Path(t["tub"]).name, t["source_depth"]) for t in per_tub if t["used"]])
    return PilotData(np.concatenate(frames), np.concatenate(angles).astype(np.float32),
                     np.concatenate(throttles).astype(np.float32), per_tub)


class _Record(object):
    """The two attributes of donkeycar's TubRecord the filter hook reads."""

    def __init__(self, base_path, underlying):
        self.base_path = base_path
        self.underlying = underlying


# -- training ------------------------------------------------------------------
def _to_tensor(frames_u8):
    return torch.from_numpy(np.ascontiguousarray(frames_u8)).permute(0, 3, 1, 2).float().div_(255.0)


def train_pilot(data: PilotData, cfg: PilotConfig, model: nn.Module = None, progress=True):
    """Fit ``model`` (default: ``build_model(cfg)``) on the data by MSE; returns (model, history).

    With ``cfg.patience`` > 0 training stops once the held-out MSE has not improved for that
    many epochs, and the best epoch's weights are kept (its record has ``"best": True``).
    """
    n = len(data.frames)
    if n < 10:
        raise LatrefError("need at least 10 usable records to train a pilot, got %d" % n)
    rng = seeded(cfg.seed, cfg.threads)
    n_out = len(cfg.outputs)
    model = model if model is not None else build_model(cfg)
    targets = np.stack([data.angles, data.throttles], axis=1)[:, :n_out].astype(np.float32)
    n_val = int(round(n * cfg.val_fraction))
    train_idx, val_idx = np.arange(n - n_val), np.arange(n - n_val, n)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    history = []
    best, best_state, stale = float("inf"), None, 0
    epochs = range(cfg.epochs)
    if progress:
        from tqdm import tqdm
        epochs = tqdm(epochs, desc="train pilot", unit="epoch")
    for epoch in epochs:
        t0 = time.perf_counter()
        model.train()
        perm = rng.permutation(train_idx)
        total = 0.0
        for s in range(0, len(perm), cfg.batch_size):
            idx = np.sort(perm[s:s + cfg.batch_size])
            x = _to_tensor(data.frames[idx])
            y = torch.from_numpy(targets[idx])
            loss = nn.functional.mse_loss(model(x), y)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        rec = {"epoch": epoch + 1, "train_mse": total / max(1, len(train_idx)), "seconds": time.perf_counter() - t0}
        if not np.isfinite(rec["train_mse"]):
            raise LatrefError("pilot training diverged in epoch %d (MSE %s); lower --lr (now %g) and train again"
                              % (epoch + 1, rec["train_mse"], cfg.lr))
        if len(val_idx):
            rec["val_mse"] = evaluate(model, data.frames[val_idx], targets[val_idx])
        history.append(rec)
        logger.debug("pilot epoch %d: %s", epoch + 1, rec)
        if cfg.patience and len(val_idx):
            if rec["val_mse"] < best:
                best, stale = rec["val_mse"], 0
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
                best_epoch = len(history) - 1
            else:
                stale += 1
                if stale >= cfg.patience:
                    logger.info("pilot: early stop after epoch %d (best validation MSE %.5f at epoch %d)",
                                epoch + 1, best, best_epoch + 1)
                    break
    if best_state is not None:
        model.load_state_dict(best_state)
        history[best_epoch]["best"] = True
    model.eval()
    return model, history


@torch.no_grad()
def evaluate(model, frames_u8, targets, batch=512):
    model.eval()
    err, n = 0.0, 0
    for s in range(0, len(frames_u8), batch):
        y = model(_to_tensor(frames_u8[s:s + batch]))
        err += float(((y - torch.from_numpy(targets[s:s + batch])) ** 2).mean(dim=1).sum())
        n += len(y)
    return err / max(1, n)


def model_id(model: nn.Module):
    h = hashlib.sha1()
    for k, v in sorted(model.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().numpy().tobytes())
    return h.hexdigest()[:12]


def export_pilot(model: nn.Module, cfg: PilotConfig, out, history=None, source_size=None, camera_depth=3):
    """A trained pilot -> .onnx with outputs angle[, throttle] and the latref frame contract."""
    from donkey_latref.model_card import KIND_PILOT
    from donkey_latref.offline.export import export_module
    contract = FrameContract(width=cfg.width, height=cfg.height)
    card = {"kind": KIND_PILOT, "model_id": model_id(model), "pilot_config": cfg.to_dict(),
            "pilot_model": type(model).__name__, "history": history or [], "source_size": source_size or None,
            "camera_depth": camera_depth}
    return export_module(NamedOutputs(model, len(cfg.outputs)).eval(), contract, out, cfg.outputs, card)


def train_pilot_tubs(paths, out, cfg: PilotConfig, workdir=None, keep_tagged=False, progress=True):
    """`latref train-pilot TUB... --out pilot.onnx`: load, train, export; returns (path, summary)."""
    contract = FrameContract(width=cfg.width, height=cfg.height)
    data = load_pilot_data(paths, contract, workdir=workdir, keep_tagged=keep_tagged, progress=progress)
    logger.info("training the pilot on %d records from %d tub(s)", len(data.frames), len(data.per_tub))
    model, history = train_pilot(data, cfg, progress=progress)
    sizes = [t["source_size"] for t in data.per_tub if t.get("source_size") and t["used"]]
    size = max(set(sizes), key=sizes.count) if sizes else None          # what the car checks its camera against
    depth = one_kind_of_camera([(Path(t["tub"]).name, t["source_depth"]) for t in data.per_tub if t["used"]])
    path = export_pilot(model, cfg, out, history, source_size=size, camera_depth=depth)
    return Path(path), {"records": int(len(data.frames)), "tubs": data.per_tub, "history": history}
