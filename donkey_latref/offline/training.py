"""Training the CAE with L = L_rec + lambda * L_refer (paper eqs. 4-7).

The reference set is M frames drawn once before training (seeded); at the
start of every epoch it is re-encoded with the current encoder (no gradient)
and each training latent is pulled towards its exact Euclidean nearest
reference latent. ``loss="l2"`` is epsilon as the paper writes it, the
per-sample L2 norm ||a - b||_2 averaged over the batch; ``loss="mse"`` is the
mean squared error. lambda = 0 is the ablation (plain CAE).
"""
import logging
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from donkey_latref import defaults
from donkey_latref.errors import LatrefError
from donkey_latref.offline.model import CAE, batch_pcc

logger = logging.getLogger(__name__)


#: the default step budget: every tub, short or long, gets this many updates (2000 x 32 frames)
DEFAULT_STEPS = defaults.STEPS


@dataclass
class TrainConfig:
    """``epochs`` = 0 (default) trains a budget of ``steps`` updates whatever the tub's length (a
    1,500-frame tub gets 43 passes, a 14,000-frame one 5: a short tub is never left untrained);
    ``epochs`` > 0 trains that many passes (the paper's faithful mode: 100 epochs of batch 256)."""
    epochs: int = 0
    batch_size: int = defaults.BATCH_SIZE
    lr: float = defaults.LR
    steps: int = DEFAULT_STEPS
    lam: float = 1.0
    n_references: int = 200
    loss: str = "l2"          # "l2" (paper: per-sample L2 norm) or "mse"
    seed: int = 0
    threads: int = 0          # 0 = torch's default (all cores)
    references: str = "random"    # "random": drawn once (paper); "central": re-drawn once among typical frames
    warmup: float = 0.3           # "central": fraction of epochs before the re-draw
    per_tub_sample: int = 0       # > 0: train on at most this many frames of each tub (a fleet model)

    def __post_init__(self):
        if self.references not in ("random", "central"):
            raise ValueError("references must be 'random' or 'central', got %r" % self.references)
        if self.loss not in ("l2", "mse"):
            raise ValueError("loss must be 'l2' or 'mse', got %r" % self.loss)
        if self.epochs < 0 or self.batch_size < 1 or self.n_references < 1 or self.per_tub_sample < 0:
            raise ValueError("epochs and per_tub_sample must be >= 0, batch_size and n_references >= 1")
        if self.steps < 1 and not self.epochs:
            raise ValueError("steps must be >= 1 when epochs is 0 (a step budget), got %r" % self.steps)

    def epochs_for(self, n):
        """Passes over ``n`` frames: ``epochs``, or as many as the step budget needs."""
        if self.epochs:
            return self.epochs
        per_epoch = -(-int(n) // self.batch_size)
        return max(1, -(-self.steps // per_epoch))

    def to_dict(self):
        return asdict(self)


def use_threads(threads):
    """Run torch and numpy's BLAS on ``threads`` threads (0: leave both as they are). BLAS too, because
    a product sums in an order that depends on its thread count: the spots signal's last bits would
    differ between a Ray worker (given one BLAS thread per CPU) and this process at equal --threads."""
    if threads:
        torch.set_num_threads(threads)
        from threadpoolctl import threadpool_limits
        threadpool_limits(limits=threads, user_api="blas")


def seeded(seed, threads=0):
    """Seed torch (and set its and BLAS's thread count, 0 = default); returns the numpy RNG for the same run."""
    use_threads(threads)
    torch.manual_seed(seed)
    return np.random.RandomState(seed)


def epsilon(a, b, kind):
    """Per-batch mean of the per-sample distance between a and b."""
    diff = torch.flatten(a - b, 1)
    if kind == "l2":
        return diff.norm(dim=1).mean()
    return (diff * diff).mean()


def to_batch(frames_u8, idx):
    """Gather uint8 NHWC frames (memmap or array) -> float32 NCHW in [0, 1]."""
    sel = np.sort(idx) if not isinstance(idx, slice) else idx
    x = torch.from_numpy(np.array(frames_u8[sel]))  # copy: memmaps are read-only
    return x.permute(0, 3, 1, 2).float().div_(255.0)


def nearest_reference(h, ref_latents):
    """Exact Euclidean nearest neighbour of each latent among the references."""
    d = torch.cdist(h, ref_latents)
    return d.argmin(dim=1)


@torch.no_grad()
def reconstruction_pcc(model, frames_u8, batch=1024, weights=None):
    """PCC of each uint8 frame and ``model``'s reconstruction of it (any CAE-shaped model); ``weights``
    (C x H x W, summing to 1): each pixel's weight (``model.batch_pcc``), None for all the same."""
    scores = []
    weights = None if weights is None else torch.as_tensor(np.asarray(weights, np.float32))
    for s in range(0, len(frames_u8), batch):
        x = to_batch(frames_u8, slice(s, s + batch))
        scores.append(batch_pcc(x, model(x)[0], weights))
    return torch.cat(scores).numpy().astype(np.float32) if scores else np.zeros(0, np.float32)


def pixel_weights(frames_u8, chunk_bytes=1 << 26):
    """Each pixel's (and channel's) weight in the PCC: its standard deviation over uint8 N x H x W x 3
    frames, as C x H x W float32 summing to 1. A pixel that never changes (a fisheye's black corners,
    the car's hood) weighs nothing: the CAE reconstructs it perfectly, and left in it would pull every
    frame's PCC up and squeeze its spread. Frames where nothing changes at all weigh all pixels the
    same. Summed in integer chunks of about ``chunk_bytes``, so a memory-mapped tub is never copied."""
    n = len(frames_u8)
    total = np.zeros(frames_u8.shape[1:], np.int64)
    squares = np.zeros(frames_u8.shape[1:], np.int64)
    step = max(1, chunk_bytes // max(int(np.prod(frames_u8.shape[1:])) * 8, 1))
    for s in range(0, n, step):
        part = np.asarray(frames_u8[s:s + step]).astype(np.int64)
        total += part.sum(axis=0)
        squares += (part * part).sum(axis=0)
    mean = total / max(n, 1)
    std = np.sqrt(np.maximum(squares / max(n, 1) - mean * mean, 0.0)).transpose(2, 0, 1)
    if not std.sum() > 0:
        std = np.ones_like(std)
    return (std / std.sum()).astype(np.float32)


#: below this share of a frame's pixels (and channels) carrying the PCC's weight, the PCC judges a
#: handful of pixels: a tub whose view barely changed (a car that stood for all of it)
FEW_PIXELS = 0.05


def weighed_share(weights):
    """The share of the pixels (and channels) the PCC's weights effectively spread over: 1 / sum(w^2)
    of weights summing to 1, over their count (1.0 when all weigh the same)."""
    w = np.asarray(weights, np.float64).ravel()
    return float(1.0 / np.square(w).sum() / w.size) if w.size and np.square(w).sum() > 0 else 1.0


def warn_few_pixels(weights):
    """Log a warning when the PCC's weight lies on under ``FEW_PIXELS`` of the pixels; return the share."""
    share = weighed_share(weights)
    if share < FEW_PIXELS:
        logger.warning("latref: the view changed on only about %.1f%% of its pixels over the training frames "
                       "(a car that stood still?): the PCC is judged on those alone; --pcc-pixels all weighs "
                       "every pixel the same", 100 * share)
    return share


@torch.no_grad()
def encode_all(model, frames_u8, idx, batch=1024):
    out = []
    for s in range(0, len(idx), batch):
        out.append(model.encode(to_batch(frames_u8, idx[s:s + batch])))
    return torch.cat(out) if out else torch.zeros(0, model.config.latent_dim)


@torch.no_grad()
def central_references(model, frames_u8, m, rng, batch=1024, weights=None):
    """M references drawn among the most typical frames: both the reconstruction PCC (weighed by
    ``weights`` as the detector's, None for every pixel the same) and the sharpness within one robust
    sigma of their medians.

    The paper draws references at random, so with 10% contamination about one in ten
    references is itself corrupted and corrupted frames find corrupted neighbours (their own
    cluster). Drawing from the central mass of both signals keeps them out, so L_refer pulls
    corrupted latents towards normal ones, as the paper intends. Two-sided on purpose: blurred
    frames reconstruct *better* than clean ones and must not become references either.
    """
    from donkey_latref.offline.features import sharpness
    from donkey_latref.offline.thresholds import robust_stats
    n = len(frames_u8)
    pcc = reconstruction_pcc(model, frames_u8, batch, weights)
    sharp = sharpness(frames_u8)

    def central(v):
        med, sigma = robust_stats(v)
        return np.abs(v - med) <= sigma + 1e-12

    pool = np.flatnonzero(central(pcc) & central(sharp))
    if len(pool) < m:
        pool = np.arange(n)
    return np.sort(rng.choice(pool, size=min(m, len(pool)), replace=False))


def train_cae(model: CAE, frames_u8, cfg: TrainConfig, progress=True, on_epoch=None, weights=None):
    """Fit ``model`` in place on uint8 NHWC frames; returns the per-epoch history.

    ``on_epoch(epoch, model, reference_idx)`` is called after every epoch
    (the t-SNE figures of the benchmark use it). ``weights``: the PCC's pixel weights, which the
    ``central`` reference policy ranks frames by (None: every pixel the same, the paper's PCC).
    """
    n = len(frames_u8)
    if n < 2:
        raise ValueError("need at least 2 frames to train, got %d" % n)
    rng = seeded(cfg.seed, cfg.threads)
    ref_idx = np.sort(rng.choice(n, size=min(cfg.n_references, n), replace=False))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    history = []
    n_epochs = cfg.epochs_for(n)
    budget = None if cfg.epochs else cfg.steps      # updates left (None: whole epochs)
    epochs = range(n_epochs)
    updates = 0
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(epochs, desc="fit CAE", unit="epoch")
        epochs = bar
    redraw_at = max(1, int(round(cfg.warmup * n_epochs))) if cfg.references == "central" else None
    for epoch in epochs:
        t0 = time.perf_counter()
        model.eval()
        if epoch == redraw_at and cfg.lam > 0:
            ref_idx = central_references(model, frames_u8, len(ref_idx), rng, weights=weights)
        ref_latents = encode_all(model, frames_u8, ref_idx) if cfg.lam > 0 else None
        model.train()
        perm = rng.permutation(n)
        sums = np.zeros(3)
        seen = 0
        for s in range(0, n, cfg.batch_size):
            if budget is not None:
                if budget == 0:
                    break
                budget -= 1
            x = to_batch(frames_u8, perm[s:s + cfg.batch_size])
            x_rec, h = model(x)
            l_rec = epsilon(x_rec, x, cfg.loss)
            if ref_latents is not None:
                near = ref_latents[nearest_reference(h.detach(), ref_latents)]
                l_ref = epsilon(h, near, cfg.loss)
                loss = l_rec + cfg.lam * l_ref
            else:
                l_ref = torch.zeros(())
                loss = l_rec
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            k = len(x)
            seen += k
            updates += 1
            sums += np.array([loss.item(), l_rec.item(), l_ref.item()]) * k
        seen = max(seen, 1)
        rec = {"epoch": epoch + 1, "updates": updates, "loss": sums[0] / seen, "rec": sums[1] / seen, "refer": sums[2] / seen,
               "seconds": time.perf_counter() - t0}
        if not np.isfinite(rec["loss"]):      # nothing useful to save or score with: say so, not "threshold nan"
            raise LatrefError("training diverged in epoch %d (loss %s); lower --lr (now %g) and fit again"
                              % (epoch + 1, rec["loss"], cfg.lr))
        history.append(rec)
        if bar is not None:
            bar.set_postfix(loss="%.4f" % rec["loss"], rec="%.4f" % rec["rec"], refer="%.4f" % rec["refer"])
        logger.debug("epoch %d: %s", epoch + 1, rec)
        if on_epoch is not None:
            model.eval()
            on_epoch(epoch + 1, model, ref_idx)
    model.eval()
    return history, ref_idx
