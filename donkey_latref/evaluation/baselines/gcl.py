"""A GCL-like baseline: GCL (Zaheer et al., CVPR 2022, "Generative Cooperative
Learning for Unsupervised Video Anomaly Detection") loosely adapted to single
frames, as the latref paper compares against it "with the same structure and
hyperparameters". It is not GCL as published - the tables call its rows
"GCL-like (loose adaptation)": GCL's G and D both read features of a frozen
pre-trained extractor; here there is none (G reconstructs pixels) and D reads
G's own latent, which G's training moves under D's feet.

Adaptations (all written down in docs/research/2026-12-19-detection-grid.md):

* Generator G = the paper's Table I CAE on 64x64 frames (GCL's G is an FC
  autoencoder on frozen ResNext clip features; here it reconstructs pixels).
* Discriminator D = a small MLP (latent 256 -> 128 -> 32 -> 1, ReLU,
  sigmoid) on G's latent, detached (GCL's D is an FC net on the same clip
  features G takes; a frame-level D on pixels would add a second CNN).
* Schedule: G is first pre-trained with the plain reconstruction loss for
  ``pretrain`` epochs (GCL pre-trains G and then D); then, for every batch,
  (1) G's per-sample reconstruction error gives pseudo-labels
  ``err > mean + sigma_g * sd`` (batch statistics, GCL's threshold), D takes
  one BCE step on them; (2) D's outputs give pseudo-labels
  ``p > mean + sigma_d * sd``; G takes one step with negative learning: the
  reconstruction target of a pseudo-anomalous frame is an all-ones image
  (GCL's "ones" pseudo-target), of a pseudo-normal frame the frame itself.
* Batches are shuffled frames (GCL builds batches from consecutive clip
  segments of random videos; a tub is one long video).
* No negative-clustering or other GCL extras.
* Score: per-frame PCC of G's reconstruction, as the latref paper's Figure 4
  plots for GCL, thresholded with the paper's rule; D's anomaly probability is
  kept as ``discriminator_scores`` (GCL's own test-time score) for AUROC.

The class exposes ``contract``, ``thresholds`` and ``score_samples`` so
``offline.tub_decision.decide_tub`` scores it on exactly the path LatrefDetector
takes.
"""
import logging
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from donkey_latref.contract import FrameContract
from donkey_latref.offline.model import CAE, CAEConfig
from donkey_latref.offline.thresholds import DecisionConfig
from donkey_latref.offline.training import epsilon, reconstruction_pcc, to_batch

logger = logging.getLogger(__name__)


@dataclass
class GCLConfig:
    epochs: int = 10
    pretrain: int = 0          # 0 = a third of ``epochs`` (at least 1 when epochs > 1)
    batch_size: int = 256
    lr: float = 5e-4           # G (the paper's CAE learning rate)
    lr_d: float = 1e-4         # D
    loss: str = "l2"
    sigma_g: float = 1.0
    sigma_d: float = 1.0
    seed: int = 0

    def pretrain_epochs(self):
        if self.pretrain:
            return min(self.pretrain, self.epochs)
        return 0 if self.epochs <= 1 else max(1, self.epochs // 3)

    def to_dict(self):
        return asdict(self)


class Discriminator(nn.Module):
    def __init__(self, latent_dim):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(latent_dim, 128), nn.ReLU(inplace=True),
                                 nn.Linear(128, 32), nn.ReLU(inplace=True), nn.Linear(32, 1))

    def forward(self, h):
        return torch.sigmoid(self.net(h)).squeeze(1)


def batch_pseudo_labels(values, sigma):
    """GCL's in-batch rule: 1 where value > mean + sigma * sd (sd with Bessel's correction)."""
    return (values > values.mean() + sigma * values.std()).float()


def negative_targets(x, pseudo_anomalous):
    """GCL's negative learning: the reconstruction target of a pseudo-anomalous frame is an all-ones
    image, of a pseudo-normal frame the frame itself."""
    return torch.where(pseudo_anomalous.view(-1, 1, 1, 1) > 0, torch.ones_like(x), x)


def cooperative_step(G, D, x, opt_g, opt_d, cfg, bce=None):
    """One cooperative batch: (1) G's reconstruction errors -> pseudo-labels -> one BCE step of D on
    G's (detached) latent; (2) D's outputs -> pseudo-labels -> one step of G towards
    ``negative_targets``. Returns (loss_g, loss_d, y_g, y_d)."""
    bce = bce or nn.BCELoss()
    x_rec, h = G(x)
    err = torch.flatten(x_rec.detach() - x, 1).norm(dim=1)
    y_g = batch_pseudo_labels(err, cfg.sigma_g)
    loss_d = bce(D(h.detach()), y_g)
    opt_d.zero_grad(set_to_none=True)
    loss_d.backward()
    opt_d.step()
    with torch.no_grad():
        y_d = batch_pseudo_labels(D(h.detach()), cfg.sigma_d)
    loss_g = epsilon(x_rec, negative_targets(x, y_d), cfg.loss)
    opt_g.zero_grad(set_to_none=True)
    loss_g.backward()
    opt_g.step()
    return loss_g, loss_d, y_g, y_d


class GCLDetector:
    def __init__(self, cae: CAEConfig = None, config: GCLConfig = None, decision_config: DecisionConfig = None):
        self.cae = cae or CAEConfig()
        self.config = config or GCLConfig()
        self.decision_config = decision_config or DecisionConfig(rule="margin", margin=0.05, signal="pcc",
                                                                 pcc_pixels="all")

    @property
    def contract(self):
        return FrameContract(width=self.cae.width, height=self.cae.height)

    def fit(self, frames_u8, progress=False):
        cfg = self.config
        n = len(frames_u8)
        torch.manual_seed(cfg.seed)
        rng = np.random.RandomState(cfg.seed)
        self.model_ = G = CAE(self.cae)
        self.disc_ = D = Discriminator(self.cae.latent_dim)
        opt_g = torch.optim.Adam(G.parameters(), lr=cfg.lr)
        opt_d = torch.optim.Adam(D.parameters(), lr=cfg.lr_d)
        bce = nn.BCELoss()
        self.history_ = []
        n_pre = cfg.pretrain_epochs()
        for epoch in range(cfg.epochs):
            G.train()
            D.train()
            cooperative = epoch >= n_pre
            sums = np.zeros(4)
            perm = rng.permutation(n)
            for s in range(0, n, cfg.batch_size):
                x = to_batch(frames_u8, perm[s:s + cfg.batch_size])
                if not cooperative:
                    x_rec, _ = G(x)
                    loss_g = epsilon(x_rec, x, cfg.loss)
                    opt_g.zero_grad(set_to_none=True)
                    loss_g.backward()
                    opt_g.step()
                    sums += np.array([loss_g.item(), 0.0, 0.0, 0.0]) * len(x)
                    continue
                loss_g, loss_d, y_g, y_d = cooperative_step(G, D, x, opt_g, opt_d, cfg, bce)
                sums += np.array([loss_g.item(), loss_d.item(), y_g.mean().item(), y_d.mean().item()]) * len(x)
            rec = dict(zip(("loss_g", "loss_d", "pseudo_g", "pseudo_d"), (sums / n).tolist()))
            rec.update(epoch=epoch + 1, cooperative=cooperative)
            self.history_.append(rec)
            logger.debug("GCL epoch %d: %s", epoch + 1, rec)
        G.eval()
        D.eval()
        return self

    @torch.no_grad()
    def score_samples(self, frames_u8, batch=1024):
        """PCC of G's reconstruction (higher = more normal), the score the latref paper plots for GCL."""
        return reconstruction_pcc(self.model_, frames_u8, batch)

    @torch.no_grad()
    def discriminator_scores(self, frames_u8, batch=1024):
        """D's anomaly probability per frame (GCL's own test-time score; higher = more anomalous)."""
        out = []
        for s in range(0, len(frames_u8), batch):
            out.append(self.disc_(self.model_.encode(to_batch(frames_u8, slice(s, s + batch)))))
        return torch.cat(out).numpy().astype(np.float32) if out else np.zeros(0, np.float32)

