"""The benchmark's reconstruction-score variants: each reads what it claims on real frames."""
import cv2
import numpy as np
import torch

from donkey_latref.evaluation.corruptions import Raindrops
from donkey_latref.evaluation.reconstruction_scores import latent_rarity, reconstruction_scores
from donkey_latref.offline.training import to_batch
from shared_tubs import OFFICE, needs_shared

pytestmark = needs_shared


def _frames(first=2000, n=8):
    out = []
    for i in range(first, first + n):
        img = cv2.imread(str(OFFICE / "images" / ("%d_cam_image_array_.jpg" % i)))[..., ::-1]
        out.append(cv2.resize(img, (64, 64), interpolation=cv2.INTER_AREA))
    return np.stack(out)


def test_a_perfect_reconstruction_scores_as_normal_as_possible():
    x = to_batch(_frames(), slice(0, 8))
    s = reconstruction_scores(x, x.clone())
    for name in ("pcc", "patch16_mean", "patch16_min", "patch8_min", "grad_pcc", "ssim", "ssim_patch_min"):
        assert np.allclose(s[name], 1.0, atol=1e-4), name
    assert np.allclose(s["mse"], 0.0)


def test_a_local_defect_moves_the_patch_scores_more_than_the_global_pcc():
    x = to_batch(_frames(), slice(0, 8))
    blurred = torch.from_numpy(cv2.GaussianBlur(x.numpy().transpose(0, 2, 3, 1).reshape(8 * 64, 64, 3), (5, 5), 0)
                               .reshape(8, 64, 64, 3).transpose(0, 3, 1, 2).copy())
    damaged = blurred.clone()
    damaged[:, :, 20:36, 20:36] = damaged[:, :, 20:36, 20:36].flip(-1).flip(-2)    # one tile seen upside down
    clean, bad = reconstruction_scores(x, blurred), reconstruction_scores(x, damaged)
    drop_global = clean["pcc"] - bad["pcc"]
    drop_local = clean["patch8_min"] - bad["patch8_min"]
    assert (drop_global > 0).all() and (drop_local > 5 * drop_global).all()
    # the lowest SSIM tile never rises, and falls wherever the damaged tile was not already the worst
    assert (bad["ssim_patch_min"] <= clean["ssim_patch_min"] + 1e-9).all()
    assert (bad["ssim_patch_min"] < clean["ssim_patch_min"] - 0.02).sum() >= 6


def test_drops_on_the_lens_lower_ssim_of_a_drop_free_reconstruction():
    frames = _frames()
    lens = Raindrops(count=25, seed=1)
    wet = np.stack([cv2.resize(lens.apply(cv2.resize(f, (160, 120)), t), (64, 64), interpolation=cv2.INTER_AREA)
                    for t, f in enumerate(frames)])
    clean = to_batch(frames, slice(0, 8))
    s_clean = reconstruction_scores(clean, clean)["ssim"]
    s_wet = reconstruction_scores(to_batch(wet, slice(0, 8)), clean)["ssim"]
    assert (s_wet < s_clean - 0.02).all()


def test_latent_rarity_finds_the_stretch_no_other_lap_has_and_ignores_its_own_neighbours():
    rng = np.random.default_rng(0)
    lap = np.cumsum(rng.normal(size=(150, 16)), axis=0)                 # a smooth path through latent space
    laps = np.concatenate([lap + rng.normal(scale=0.3, size=lap.shape) for _ in range(4)])
    laps[320:380] += 25.0                                               # one stretch unlike any lap
    rarity = latent_rarity(laps, exclude=100)
    assert rarity[320:380].max() < np.delete(rarity, np.s_[300:400]).min()
    # without the exclusion, the rare stretch's own neighbours would make it look common
    naive = latent_rarity(laps, exclude=1)
    assert np.median(naive[320:380]) > np.median(rarity[320:380])
