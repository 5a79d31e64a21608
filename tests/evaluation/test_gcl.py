"""The GCL-like baseline (a loose adaptation, baselines/gcl.py): its pseudo-labels and its negative
learning do what GCL's do, on cases whose answer is known."""
import numpy as np
import pytest
import torch

from donkey_latref.evaluation.baselines.gcl import (Discriminator, GCLConfig, GCLDetector, batch_pseudo_labels,
                                                    cooperative_step, negative_targets)
from donkey_latref.offline.model import CAE, CAEConfig
from donkey_latref.offline.training import to_batch

SMALL = CAEConfig(width=32, height=32, latent_dim=16, channels=(8, 16, 16))


def test_pseudo_labels_are_above_mean_plus_sigma_sd_of_the_batch():
    v = torch.tensor([1.0] * 7 + [10.0])     # mean 2.125, sd (n-1) 3.18
    assert batch_pseudo_labels(v, 1.0).tolist() == [0.0] * 7 + [1.0]      # 10 > 5.31
    assert batch_pseudo_labels(v, 2.4).tolist() == [0.0] * 7 + [1.0]      # 10 > 9.76
    assert batch_pseudo_labels(v, 2.5).tolist() == [0.0] * 8              # 10 < 10.08: the rule is strict
    assert batch_pseudo_labels(torch.full((5,), 3.0), 0.0).sum() == 0     # all equal: nobody above the mean


def test_negative_learning_targets_ones_for_pseudo_anomalous_frames_only():
    x = torch.rand(3, 3, 8, 8)
    t = negative_targets(x, torch.tensor([0.0, 1.0, 0.0]))
    assert torch.equal(t[1], torch.ones(3, 8, 8))
    assert torch.equal(t[0], x[0]) and torch.equal(t[2], x[2])


@pytest.fixture
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)            # tiny tensors: threads only add overhead on a shared machine
    yield
    torch.set_num_threads(n)


def _batch():
    """15 frames of a grey gradient and one of dark noise (position 5): the odd one GCL must single out."""
    rng = np.random.RandomState(0)
    frames = np.clip(np.linspace(90, 160, 32)[None, :, None] + rng.normal(0, 2, (16, 32, 32, 3)), 0, 255)
    frames = frames.astype(np.uint8)
    frames[5] = rng.randint(0, 40, (32, 32, 3))
    return frames


def test_cooperative_steps_single_out_the_odd_frame_and_push_its_reconstruction_to_ones(one_thread):
    import copy
    from donkey_latref.offline.training import epsilon
    torch.manual_seed(1)
    x = to_batch(_batch(), np.arange(16))
    G, D = CAE(SMALL), Discriminator(SMALL.latent_dim)
    opt_g = torch.optim.Adam(G.parameters(), 3e-3)
    for _ in range(80):                                   # pre-train G on plain reconstruction
        loss = epsilon(G(x)[0], x, "l2")
        opt_g.zero_grad()
        loss.backward()
        opt_g.step()
    plain = copy.deepcopy(G)                              # the control: goes on without negative learning
    opt_plain = torch.optim.Adam(plain.parameters(), 3e-3)
    opt_plain.load_state_dict(opt_g.state_dict())
    opt_d = torch.optim.Adam(D.parameters(), 1e-2)
    labels_g, labels_d = [], []
    for _ in range(40):
        _, _, y_g, y_d = cooperative_step(G, D, x, opt_g, opt_d, GCLConfig(sigma_g=1.0, sigma_d=1.0))
        labels_g.append(y_g.numpy())
        labels_d.append(y_d.numpy())
        loss = epsilon(plain(x)[0], x, "l2")
        opt_plain.zero_grad()
        loss.backward()
        opt_plain.step()
    one_hot = np.eye(16)[5]
    assert all(np.array_equal(y, one_hot) for y in labels_g)        # G's error marks the dark noise frame
    assert np.array_equal(labels_d[-1], one_hot)                     # D learnt it from G's pseudo-labels
    with torch.no_grad():
        rec, h = G(x)
        p = D(h)
        control = plain(x)[0]
    assert float(p[5]) > 0.9 > 0.1 > float(p[np.arange(16) != 5].max())
    # negative learning: the pseudo-anomalous frame is reconstructed brighter (towards all ones) than
    # plain reconstruction makes it; the normal frames are reconstructed as before
    assert rec[5].mean().item() > control[5].mean().item() + 0.05
    assert abs(rec[0].mean().item() - control[0].mean().item()) < 0.02


def test_fit_records_pretraining_then_cooperative_epochs_and_scores_every_frame(one_thread):
    frames = np.repeat(_batch(), 4, axis=0)                            # 64 frames, 4 of them noise
    det = GCLDetector(cae=SMALL, config=GCLConfig(epochs=3, batch_size=16, seed=1)).fit(frames)
    assert [h["cooperative"] for h in det.history_] == [False, True, True]    # a third pre-trains G
    assert det.history_[0]["pseudo_g"] == 0.0 and 0 < det.history_[1]["pseudo_g"] < 0.5
    pcc, p = det.score_samples(frames), det.discriminator_scores(frames)
    assert pcc.shape == p.shape == (64,) and np.isfinite(pcc).all() and ((p >= 0) & (p <= 1)).all()
    with pytest.raises(AttributeError):
        GCLDetector(cae=SMALL).score_samples(frames)                 # not fitted: no model
