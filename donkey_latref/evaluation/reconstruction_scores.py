"""Reconstruction scores other than the paper's global PCC, for the detection benchmark (issue 5).

The issue lists what might catch what one global PCC misses: a local (patch-wise)
correlation, a structural score (SSIM, gradient correlation), latent density. Each
is a function of the input batch and the CAE's reconstruction (or latents), higher =
more normal like the PCC, so any of them can stand in for the PCC in the default's
fused decision. ``docs/research/scripts/score_choice.py`` measures them; docs/research/
has the table. None became the default (they do not lift recall), so they live here,
not in the onboard graph.
"""
import numpy as np
import torch
import torch.nn.functional as F

from donkey_latref.offline.model import batch_pcc

#: a patch whose input varies less than this (0-1 scale, about 5 gray levels) has no correlation to speak of
FLAT_PATCH_SD = 0.02
#: latent density ignores neighbours closer than this in time (consecutive frames are near-copies)
KNN_EXCLUDE = 100

_SOBEL = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]])[None, None]


def _gaussian(size=7, sigma=1.5):
    t = torch.arange(size, dtype=torch.float32) - size // 2
    k = torch.exp(-t * t / (2 * sigma * sigma))
    k = k / k.sum()
    return (k[:, None] * k[None, :])[None, None]


_GAUSS7 = _gaussian()


def _rows_pcc(a, b):
    """batch_pcc along the last axis of N x ... x P arrays (one PCC per row)."""
    return batch_pcc(a.reshape(-1, a.shape[-1]), b.reshape(-1, b.shape[-1])).reshape(a.shape[:-1])


def _gray(x):
    return (0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]).unsqueeze(1)


def patch_pcc(x, rec, patch):
    """PCC of each ``patch`` x ``patch`` tile (RGB); NaN for textureless tiles. N x tiles."""
    a = F.unfold(x, patch, stride=patch).transpose(1, 2)
    b = F.unfold(rec, patch, stride=patch).transpose(1, 2)
    pcc = _rows_pcc(a, b)
    return torch.where(a.std(-1) < FLAT_PATCH_SD, torch.full_like(pcc, float("nan")), pcc)


def _nanmin(v):
    return torch.nan_to_num(v, nan=float("inf")).min(1).values.nan_to_num(posinf=1.0)


def gradient_pcc(x, rec):
    """PCC of the Sobel gradient magnitudes of the gray input and reconstruction."""
    def magnitude(g):
        gx = F.conv2d(g, _SOBEL, padding=1)
        gy = F.conv2d(g, _SOBEL.transpose(2, 3), padding=1)
        return torch.sqrt(gx * gx + gy * gy + 1e-12)
    return batch_pcc(magnitude(_gray(x)), magnitude(_gray(rec)))


def ssim_map(x, rec, c1=0.01 ** 2, c2=0.03 ** 2):
    """SSIM (Wang et al. 2004; 7x7 Gaussian, sigma 1.5) of the gray images, per pixel (valid part)."""
    a, b = _gray(x), _gray(rec)
    mu_a, mu_b = F.conv2d(a, _GAUSS7), F.conv2d(b, _GAUSS7)
    var_a = F.conv2d(a * a, _GAUSS7) - mu_a ** 2
    var_b = F.conv2d(b * b, _GAUSS7) - mu_b ** 2
    cov = F.conv2d(a * b, _GAUSS7) - mu_a * mu_b
    return ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (var_a + var_b + c2))


@torch.no_grad()
def reconstruction_scores(x, rec):
    """{name: N scores, higher = more normal} for float batches N x 3 x H x W in [0, 1]."""
    sm = ssim_map(x, rec)
    tiles = max(1, sm.shape[-1] // 4)
    out = {
        "pcc": batch_pcc(x, rec),
        "mse": -((x - rec) ** 2).flatten(1).mean(1),
        "patch16_mean": torch.nanmean(patch_pcc(x, rec, 16), 1),
        "patch16_min": _nanmin(patch_pcc(x, rec, 16)),
        "patch8_min": _nanmin(patch_pcc(x, rec, 8)),
        "grad_pcc": gradient_pcc(x, rec),
        "ssim": sm.flatten(1).mean(1),
        "ssim_patch_min": F.avg_pool2d(sm, tiles).flatten(1).min(1).values,   # 4 x 4 tiles
    }
    return {k: v.double().numpy() for k, v in out.items()}


def latent_rarity(latents, exclude=KNN_EXCLUDE):
    """Minus the distance to the nearest latent at least ``exclude`` frames away, over the median of those
    distances: a place on the track recurs every lap, a lens stretch does not. Higher = more normal.

    ``latents``: N x D in driving order (one segment). O(N^2) memory: meant for benchmark-sized tubs."""
    z = torch.as_tensor(np.asarray(latents, np.float32))
    d = torch.cdist(z, z)
    t = torch.arange(len(z))
    d[(t[:, None] - t[None, :]).abs() < int(exclude)] = float("inf")
    nearest = d.min(1).values.double().numpy()
    finite = np.isfinite(nearest)
    if not finite.any():
        return np.zeros(len(z))
    nearest[~finite] = np.median(nearest[finite])
    return -nearest / max(float(np.median(nearest)), 1e-12)


def score_frames(detector, frames_u8, batch=512):
    """Every variant for a fitted LatrefDetector over uint8 frames (driving order): {name: N}."""
    from donkey_latref.offline.training import to_batch
    cols = {}
    for s in range(0, len(frames_u8), batch):
        x = to_batch(frames_u8, slice(s, s + batch))
        with torch.no_grad():
            rec = detector.model_(x)[0]
        for k, v in reconstruction_scores(x, rec).items():
            cols.setdefault(k, []).append(v)
    out = {k: np.concatenate(v) for k, v in cols.items()}
    out["latent_rarity"] = latent_rarity(detector.transform(frames_u8))
    return out
