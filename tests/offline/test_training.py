"""The CAE and its latent-reference training: exact maths, reproducibility, persistence."""
import dataclasses
import hashlib
import io
import json

import numpy as np
import pytest
import torch

from donkey_latref.errors import LatrefError
from donkey_latref.offline.estimator import LatrefDetector
from donkey_latref.offline.model import CAE, CAEConfig, batch_pcc
from donkey_latref.offline.thresholds import DecisionConfig
from donkey_latref.offline.training import TrainConfig, epsilon, nearest_reference, pixel_weights
from donkey_latref.onboard.pcc import pcc as onboard_pcc

#: these frames have no order worth filtering: the CAE and its folder are what is tested here
PCC_ONLY = DecisionConfig(signal="pcc", window=10)


def _det(**train):
    return LatrefDetector(train=TrainConfig(**train), decision_config=PCC_ONLY)


def _frames(n=64, seed=0, size=64):
    rng = np.random.RandomState(seed)
    base = rng.randint(0, 255, (4, size, size, 3))
    return np.clip(base[rng.randint(0, 4, n)] + rng.randint(-20, 20, (n, size, size, 3)), 0, 255).astype(np.uint8)


def test_architecture_is_table_one():
    m = CAE(CAEConfig())
    assert m.encoder_fc[0].in_features == 4096 and m.encoder_fc[0].out_features == 256
    assert [c.out_channels for c in m.encoder_conv if isinstance(c, torch.nn.Conv2d)] == [16, 32, 64]
    rec, h = m(torch.rand(2, 3, 64, 64))
    assert rec.shape == (2, 3, 64, 64) and h.shape == (2, 256)
    assert float(rec.detach().min()) >= 0 and float(rec.detach().max()) <= 1  # sigmoid output


def test_epsilon_is_per_sample_l2_norm_or_mse():
    a, b = torch.zeros(2, 3), torch.tensor([[3.0, 4.0, 0.0], [0.0, 0.0, 1.0]])
    assert epsilon(a, b, "l2").item() == pytest.approx((5.0 + 1.0) / 2)
    assert epsilon(a, b, "mse").item() == pytest.approx(26.0 / 6)


def test_nearest_reference_is_exact():
    rng = torch.Generator().manual_seed(0)
    h, refs = torch.randn(50, 8, generator=rng), torch.randn(20, 8, generator=rng)
    brute = torch.stack([((refs - x) ** 2).sum(1).argmin() for x in h])
    assert torch.equal(nearest_reference(h, refs), brute)


def test_same_seed_same_model_and_loss_goes_down():
    frames = _frames()
    cfg = TrainConfig(epochs=4, batch_size=16, n_references=8, seed=3)
    a = LatrefDetector(train=cfg, decision_config=PCC_ONLY).fit(frames, progress=False)
    b = LatrefDetector(train=cfg, decision_config=PCC_ONLY).fit(frames, progress=False)
    assert a.model_id == b.model_id
    assert np.array_equal(a.score_samples(frames), b.score_samples(frames))
    assert a.history_[-1]["loss"] < a.history_[0]["loss"]
    assert all(h["refer"] > 0 for h in a.history_)
    c = _det(epochs=1, batch_size=16, n_references=8, seed=4).fit(frames, progress=False)
    assert c.model_id != a.model_id


def test_lambda_zero_is_the_plain_autoencoder():
    det = _det(epochs=1, batch_size=16, lam=0.0).fit(_frames(), progress=False)
    assert det.history_[0]["refer"] == 0.0


def test_score_samples_is_the_pcc_of_the_reconstruction_with_each_pixel_weighed_by_its_change():
    """The default weighs each pixel by its standard deviation over the training frames; "all" is the
    paper's eq. 8."""
    frames = _frames(20)
    det = _det(epochs=1, batch_size=16, n_references=4).fit(frames, progress=False)
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255
    std = (x * 255).std(0, unbiased=False)
    assert np.allclose(det.pixel_weights_, (std / std.sum()).numpy(), atol=1e-9)
    rec = torch.from_numpy(det.reconstruct(frames))
    w = std / std.sum()
    xm = x.flatten(1) - (x.flatten(1) * w.flatten()).sum(1, keepdim=True)
    rm = rec.flatten(1) - (rec.flatten(1) * w.flatten()).sum(1, keepdim=True)
    want = (w.flatten() * xm * rm).sum(1) / torch.sqrt((w.flatten() * xm ** 2).sum(1) * (w.flatten() * rm ** 2).sum(1))
    assert np.allclose(det.score_samples(frames), want.numpy(), atol=1e-5)
    paper = LatrefDetector(train=det.train, decision_config=dataclasses.replace(PCC_ONLY, pcc_pixels="all"))
    paper.fit(frames, progress=False)
    assert paper.pixel_weights_ is None
    rec = torch.from_numpy(paper.reconstruct(frames))
    assert np.allclose(paper.score_samples(frames), batch_pcc(x, rec).numpy(), atol=1e-6)


def test_pixels_that_never_change_weigh_nothing_and_a_blank_camera_still_scores_about_zero():
    """A fisheye's black corners are reconstructed perfectly: weighed in, they pull the PCC of every
    frame towards 1 (and squeeze its spread); weighed by their change, which is none, they count for
    nothing. A dark or grey frame of sensor noise has nothing the reconstruction can follow: about 0."""
    rng = np.random.RandomState(0)
    x = rng.rand(50, 3, 16, 16)
    rec = x + 0.3 * rng.randn(*x.shape)
    corners = np.zeros((1, 1, 16, 16), bool)
    corners[..., :6, :] = True
    xb, recb = np.where(corners, 0.0, x), np.where(corners, 0.0, rec)
    assert np.median(onboard_pcc(xb, recb)) > np.median(onboard_pcc(x, rec)) + 0.05   # "reconstructed" perfectly
    frames = (xb.transpose(0, 2, 3, 1) * 255).round().astype(np.uint8)
    w = pixel_weights(frames)
    assert w.shape == (3, 16, 16) and abs(w.sum() - 1) < 1e-6 and (w[:, :6] == 0).all()
    inner = onboard_pcc(x[..., 6:, :], rec[..., 6:, :], w[:, 6:] / w[:, 6:].sum())
    assert np.abs(onboard_pcc(xb, recb, w) - inner).max() < 1e-6          # the corners add nothing
    t = torch.from_numpy(xb).float()
    assert np.allclose(batch_pcc(t, torch.from_numpy(recb).float(), torch.from_numpy(w)).numpy(),
                       onboard_pcc(xb, recb, w), atol=1e-5)
    # a blank camera: dark and grey noise against a smooth "reconstruction" of it
    for level in (8 / 255, 0.5):
        blank = level + rng.randn(20, 3, 16, 16) * 3 / 255
        smooth = np.full_like(blank, level) + np.linspace(0, 0.02, 16)
        assert np.abs(onboard_pcc(blank, smooth, w)).max() < 0.3
    assert np.allclose(pixel_weights(np.zeros((5, 4, 4, 3), np.uint8)), 1 / 48)   # nothing changes: all equal


def test_a_fit_where_only_a_few_pixels_change_warns_that_the_pcc_is_judged_on_them(caplog):
    """A tub whose view barely changed (the car stood, only a blinking LED moves) puts the PCC's whole
    weight on a few pixels: the fit says so, once, and a normal tub's fit says nothing."""
    from donkey_latref.offline.training import FEW_PIXELS, weighed_share
    still = np.full((40, 64, 64, 3), 90, np.uint8)
    still[::2, 10:14, 10:14] = 250                            # an LED blinking in a corner
    assert weighed_share(pixel_weights(still)) < FEW_PIXELS
    assert weighed_share(np.full((3, 8, 8), 1 / 192)) == pytest.approx(1.0)
    with caplog.at_level("WARNING", logger="donkey_latref.offline.training"):
        _det(steps=2, batch_size=16, n_references=4).fit(still, progress=False)
    warned = [r for r in caplog.records if "pixels" in r.getMessage()]
    assert len(warned) == 1 and "--pcc-pixels all" in warned[0].getMessage()
    caplog.clear()
    with caplog.at_level("WARNING", logger="donkey_latref.offline.training"):
        _det(steps=2, batch_size=16, n_references=4).fit(_frames(40), progress=False)
    assert not [r for r in caplog.records if "pixels" in r.getMessage()]


def test_central_references_rank_frames_by_the_detectors_own_pcc(monkeypatch):
    """The ``central`` policy draws references among frames typical by the PCC the detector scores
    with: with pixel weights, the weighted one."""
    from donkey_latref.offline import training
    seen = []
    real = training.reconstruction_pcc

    def spy(model, frames_u8, batch=1024, weights=None):
        seen.append(weights)
        return real(model, frames_u8, batch, weights)
    monkeypatch.setattr(training, "reconstruction_pcc", spy)
    frames = _frames(40)
    det = _det(epochs=3, batch_size=16, n_references=8, references="central").fit(frames, progress=False)
    assert len(seen) == 1 and seen[0] is not None and np.array_equal(seen[0], det.pixel_weights_)


def test_save_load_roundtrip_and_refusals(tmp_path):
    frames = _frames(20)
    det = _det(epochs=1, batch_size=16, n_references=4).fit(frames, progress=False)
    d = det.save(tmp_path / "m")
    back = LatrefDetector.load(d)
    assert back.model_id == det.model_id and back.threshold_ == det.threshold_ and np.isfinite(det.threshold_)
    assert np.array_equal(back.score_samples(frames), det.score_samples(frames))
    cfg = json.loads((d / "config.json").read_text())
    assert cfg["train"]["lam"] == 1.0 and cfg["cae"]["latent_dim"] == 256 and cfg["contract"]["width"] == 64
    assert np.array_equal(back.pixel_weights_, det.pixel_weights_) and "pixel_weights.npy" in cfg["files"]

    with pytest.raises(LatrefError, match="input size mismatch"):
        back.score_samples(_frames(4, size=32))
    old = dict(cfg, format_version=0)
    (d / "config.json").write_text(json.dumps(old))
    with pytest.raises(LatrefError, match="format v0"):
        LatrefDetector.load(d)
    wrong = dict(cfg, cae=dict(cfg["cae"], width=32, height=32), contract=dict(cfg["contract"], width=32, height=32))
    (d / "config.json").write_text(json.dumps(wrong))
    with pytest.raises(LatrefError, match="does not match its config"):
        LatrefDetector.load(d)
    with pytest.raises(LatrefError, match="not a latref model"):
        LatrefDetector.load(tmp_path)


def test_a_model_saved_before_pixel_weights_keeps_the_papers_pcc_and_lost_weights_are_refused(tmp_path):
    frames = _frames(20)
    det = _det(epochs=1, batch_size=16, n_references=4).fit(frames, progress=False)
    d = det.save(tmp_path / "m")
    cfg = json.loads((d / "config.json").read_text())
    old = dict(cfg, decision_config={k: v for k, v in cfg["decision_config"].items() if k != "pcc_pixels"})
    old["files"] = {k: v for k, v in cfg["files"].items() if k != "pixel_weights.npy"}
    det.pixel_weights_ = None
    old["model_id"] = det.model_id                   # an old model's id: its CAE's weights alone
    (d / "config.json").write_text(json.dumps(old))
    back = LatrefDetector.load(d)
    assert back.decision_config.pcc_pixels == "all" and back.pixel_weights_ is None
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255
    assert np.allclose(back.score_samples(frames), batch_pcc(x, torch.from_numpy(back.reconstruct(frames))).numpy(),
                       atol=1e-6)
    (d / "config.json").write_text(json.dumps(cfg))
    (d / "pixel_weights.npy").unlink()
    with pytest.raises(LatrefError, match="pixel_weights.npy is missing; refit"):
        LatrefDetector.load(d)


def test_the_weighing_is_fixed_at_fit_part_of_the_model_id_and_damaged_weights_are_refused(tmp_path):
    frames = _frames(20)
    det = _det(epochs=1, batch_size=16, n_references=4).fit(frames, progress=False)
    plain = LatrefDetector(train=det.train, decision_config=dataclasses.replace(PCC_ONLY, pcc_pixels="all"))
    plain.fit(frames, progress=False)
    assert plain.model_id != det.model_id            # the same CAE, another PCC: another model
    det.decision_config = dataclasses.replace(det.decision_config, pcc_pixels="all")
    with pytest.raises(LatrefError, match="pcc_pixels is fixed at fit"):
        det.save(tmp_path / "changed")
    det.decision_config = dataclasses.replace(det.decision_config, pcc_pixels="changing")
    d = det.save(tmp_path / "m")
    cfg = json.loads((d / "config.json").read_text())
    bad = io.BytesIO()
    np.save(bad, -det.pixel_weights_)
    (d / "pixel_weights.npy").write_bytes(bad.getvalue())
    cfg["files"]["pixel_weights.npy"] = hashlib.sha1(bad.getvalue()).hexdigest()
    (d / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(LatrefError, match="holds no pixel weights"):
        LatrefDetector.load(d)


def test_a_damaged_or_mixed_model_folder_is_refused_with_one_line(tmp_path):
    """An emptied or foreign model.pt, weights from another fit, a baseline that is not the model's."""
    import shutil
    frames = _frames(20)
    fit = lambda seed: _det(epochs=1, batch_size=16, n_references=4, seed=seed).fit(
        frames, progress=False)
    det, other = fit(0), fit(1)
    det.static_baseline_ = np.full((64, 64), 0.5, np.float32)
    d = det.save(tmp_path / "m")
    assert not list(d.glob(".*.partial"))
    for name, content in (("empty", b""), ("random", bytes(range(256)) * 20), ("text", b"101\n")):
        bad = tmp_path / name
        shutil.copytree(str(d), str(bad))
        (bad / "model.pt").write_bytes(content)
        with pytest.raises(LatrefError, match="not a readable latref weights file|not a latref weights file"):
            LatrefDetector.load(bad)
    mixed = tmp_path / "mixed"
    shutil.copytree(str(d), str(mixed))
    shutil.copy(str(other.save(tmp_path / "other") / "model.pt"), str(mixed / "model.pt"))
    with pytest.raises(LatrefError, match="come from different fits"):
        LatrefDetector.load(mixed)
    (mixed / "model.pt").write_bytes((d / "model.pt").read_bytes())
    np.save(str(mixed / "static_baseline.npy"), np.zeros((64, 64), np.float32))
    with pytest.raises(LatrefError, match="not the one saved with this model"):
        LatrefDetector.load(mixed)
    assert LatrefDetector.load(d).model_id == det.model_id


def test_a_refit_cut_off_mid_save_loads_as_the_old_model_or_the_new_one(tmp_path, monkeypatch):
    """Each rename of a refit's save cut off in turn (the commit, model.pt, static_baseline.npy,
    config.json): the folder loads as the old model or as the new one, never refused, never a mix;
    the next save finishes or replaces it and leaves no staged file behind."""
    import os
    import shutil
    from donkey_latref.offline import estimator as estimator_mod
    frames = _frames(20)
    old = _det(epochs=1, batch_size=16, n_references=4, seed=0).fit(frames, progress=False)
    new = _det(epochs=1, batch_size=16, n_references=4, seed=1).fit(frames, progress=False)
    old.static_baseline_ = np.full((64, 64), 0.25, np.float32)
    new.static_baseline_ = np.full((64, 64), 0.75, np.float32)
    base = old.save(tmp_path / "base")
    real_replace, outcomes = os.replace, []
    for cut in range(4):
        d = tmp_path / ("cut%d" % cut)
        shutil.copytree(str(base), str(d))
        calls = []

        def replace(src, dst, calls=calls, cut=cut):
            if len(calls) == cut:
                raise KeyboardInterrupt
            calls.append(dst)
            real_replace(src, dst)
        monkeypatch.setattr(estimator_mod.os, "replace", replace)
        with pytest.raises(KeyboardInterrupt):
            new.save(d)
        monkeypatch.setattr(estimator_mod.os, "replace", real_replace)
        back = LatrefDetector.load(d)
        want = old if back.model_id == old.model_id else new
        assert back.model_id == want.model_id
        assert float(back.static_baseline_[0, 0]) == float(want.static_baseline_[0, 0])
        outcomes.append("old" if want is old else "new")
        again = new.save(d)                    # the next save over a cut-off one is whole
        assert LatrefDetector.load(again).model_id == new.model_id
        assert not list(again.glob(".*.partial")) and not list(again.glob(".*.commit"))
    assert outcomes == ["old", "new", "new", "new"]


def test_central_references_keep_corrupted_frames_out_of_the_reference_set():
    rng = np.random.RandomState(0)
    frames = _frames(200, seed=1)
    blurred = np.arange(180, 200)                       # a contiguous 10% stretch of "film"
    frames[blurred] = (frames[blurred] // 4 + 150).astype(np.uint8)
    import cv2
    for i in blurred:
        frames[i] = cv2.GaussianBlur(frames[i], (0, 0), 3)
    model = CAE(CAEConfig())
    model.eval()
    from donkey_latref.offline.training import central_references
    refs = central_references(model, frames, 40, rng)
    assert len(refs) == 40 and not set(refs.tolist()) & set(blurred.tolist())
    random_refs = np.random.RandomState(0).choice(200, 40, replace=False)
    assert set(random_refs.tolist()) & set(blurred.tolist())  # the paper's random draw takes some in
    det = _det(epochs=3, batch_size=32, n_references=40, references="central")
    det.fit(frames, progress=False)
    assert len(det.reference_index_) == 40 and not set(det.reference_index_.tolist()) & set(blurred.tolist())


def test_a_refit_drops_its_own_stale_map_and_never_a_file_latref_did_not_write(tmp_path):
    frames = _frames(20)
    det = _det(epochs=1, batch_size=16, n_references=4).fit(frames, progress=False)
    # a user's file of a baseline's name in a folder latref never wrote: left as it is
    mine = tmp_path / "m"
    mine.mkdir()
    np.save(str(mine / "static_baseline.npy"), np.ones((3, 3), np.float32))
    det.save(mine)
    assert np.array_equal(np.load(str(mine / "static_baseline.npy")), np.ones((3, 3), np.float32))
    assert LatrefDetector.load(mine).static_baseline_ is None          # not the model's: not listed, not read
    # a refit without the map the last fit saved: that map goes, so no stale one is ever read
    ours = tmp_path / "ours"
    det.static_baseline_ = np.full((64, 64), 0.5, np.float32)
    det.save(ours)
    det.static_baseline_ = None
    det.save(ours)
    assert not (ours / "static_baseline.npy").exists()
    assert LatrefDetector.load(ours).static_baseline_ is None


def test_the_default_trains_a_step_budget_whatever_the_tubs_length():
    """A short tub gets as many updates as a long one (batch 256 for 10 epochs was 60 updates on a
    1,500-frame tub: grey reconstructions); --epochs / the paper's mode train passes instead."""
    from donkey_latref.offline.model import CAE, CAEConfig
    from donkey_latref.offline.training import DEFAULT_STEPS, TrainConfig, train_cae
    default = TrainConfig()
    assert (default.batch_size, default.lr, default.epochs_for(1500), default.epochs_for(14135)) == (32, 1e-3, 43, 5)
    assert TrainConfig(epochs=100, batch_size=256).epochs_for(1500) == 100
    frames = _frames(n=100)
    history, _ = train_cae(CAE(CAEConfig()), frames, TrainConfig(steps=20, batch_size=16, n_references=4),
                           progress=False)
    assert len(history) == 3 and history[-1]["updates"] == 20          # 7 + 7 + 6 of 7 batches per pass
    history, _ = train_cae(CAE(CAEConfig()), frames, TrainConfig(epochs=2, batch_size=16, n_references=4),
                           progress=False)
    assert history[-1]["updates"] == 14
    assert DEFAULT_STEPS * default.batch_size >= 60000      # 4.5 passes over the 14,135-frame office tub
