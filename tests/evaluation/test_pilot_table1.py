"""The paper's Table I controller: shapes, tanh range, ONNX parity, early stopping, `train-pilot --arch paper`."""
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from donkey_latref.offline.pilot_training import (PaperPilotCNN, PilotConfig, PilotData, build_model, export_pilot,  # noqa: E402
                                         train_pilot)


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


def test_table1_layers_and_shapes():
    m = PaperPilotCNN(160, 120, 1)
    convs = [l for l in m.features if isinstance(l, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size) for c in convs] == [(24, (5, 5)), (32, (3, 3)), (64, (3, 3))]
    assert any(isinstance(l, torch.nn.BatchNorm2d) for l in m.features)
    assert any(isinstance(l, torch.nn.MaxPool2d) for l in m.features)
    fcs = [l for l in m.head if isinstance(l, torch.nn.Linear)]
    assert [(f.in_features, f.out_features) for f in fcs] == [(3456, 128), (128, 64), (64, 1)]
    assert any(isinstance(l, torch.nn.Dropout) for l in m.head) and isinstance(m.head[-1], torch.nn.Tanh)
    m.eval()
    x = torch.rand(3, 3, 120, 160)
    assert tuple(m.features(x).shape) == (3, 64, 6, 9) == (3, 64) + PaperPilotCNN.feature_shape(160, 120)
    y = m(x * 50 - 20)
    assert tuple(y.shape) == (3, 1) and float(y.detach().abs().max()) <= 1.0
    two = build_model(PilotConfig.paper(width=80, height=60, throttle=True))
    assert isinstance(two, PaperPilotCNN) and tuple(two.eval()(torch.rand(2, 3, 60, 80)).shape) == (2, 2)
    with pytest.raises(ValueError):
        PaperPilotCNN(30, 30)


def test_paper_defaults():
    c = PilotConfig.paper()
    assert (c.arch, c.lr, c.batch_size, c.epochs, c.width, c.height, c.throttle) == \
        ("paper", 5e-5, 512, 100, 160, 120, False)
    with pytest.raises(ValueError):
        PilotConfig(arch="nope")
    with pytest.raises(ValueError):
        PilotConfig(patience=2, val_fraction=0.0)


def _data(n=96, w=80, h=60, seed=0):
    rng = np.random.RandomState(seed)
    frames = rng.randint(0, 255, (n, h, w, 3)).astype(np.uint8)
    angles = (frames[:, :, : w // 2].mean(axis=(1, 2, 3)) - frames[:, :, w // 2:].mean(axis=(1, 2, 3))) / 20.0
    return PilotData(frames, np.tanh(angles).astype(np.float32), np.full(n, 0.3, np.float32))


def test_onnx_export_parity(tmp_path):
    from donkey_latref.contract import FrameContract
    from donkey_latref.onboard.pilot import OnnxPilot
    cfg = PilotConfig.paper(width=80, height=60, epochs=1, batch_size=32, lr=1e-3, threads=1)
    model, _ = train_pilot(_data(), cfg, progress=False)
    path = export_pilot(model, cfg, tmp_path / "paper.onnx")
    pilot = OnnxPilot(str(path), fixed_throttle=0.3)
    rng = np.random.RandomState(1)
    c = FrameContract(80, 60)
    for _ in range(5):
        frame = rng.randint(0, 255, (120, 160, 3)).astype(np.uint8)
        with torch.no_grad():
            want = float(model(torch.from_numpy(c.preprocess(frame)))[0, 0])
        angle, throttle = pilot.run(frame)
        assert abs(angle - want) < 1e-4 and throttle == 0.3
    onnx = pytest.importorskip("onnx")
    meta = {m.key: m.value for m in onnx.load(str(path)).metadata_props}
    assert meta["latref.pilot_model"] == "PaperPilotCNN" and json.loads(meta["latref.pilot_config"])["arch"] == "paper"


def test_early_stopping_keeps_the_best_epoch():
    d = _data(n=120)
    d.angles[-12:] = np.random.RandomState(3).uniform(-1, 1, 12)     # held-out part unlike training: val gets worse
    cfg = PilotConfig.paper(width=80, height=60, epochs=30, batch_size=16, lr=3e-3, val_fraction=0.1, patience=2,
                            threads=1)
    model, hist = train_pilot(d, cfg, progress=False)
    assert len(hist) < 30
    best = [h for h in hist if h.get("best")]
    assert len(best) == 1 and best[0]["val_mse"] == min(h["val_mse"] for h in hist)


def test_train_pilot_cli_paper_arch(tmp_path, capsys):
    from donkey_latref.cli import main
    from donkey_latref.evaluation.sim.recorder import record_session
    tub = tmp_path / "tub"
    record_session(str(tub), 120, "none", 0.0, seed=1)
    out = tmp_path / "p.onnx"
    assert main(["train-pilot", str(tub), "--out", str(out), "--arch", "paper", "--epochs", "2", "--width", "80",
                 "--height", "60", "--batch-size", "32", "--threads", "1", "--quiet"]) == 0
    printed = capsys.readouterr().out
    # the printed numbers are those of the epoch the file holds (early stopping keeps the best one)
    import json
    import onnxruntime
    meta = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"]).get_modelmeta()
    history = json.loads(meta.custom_metadata_map["latref.history"])
    kept = next((k for k, h in enumerate(history) if h.get("best")), len(history) - 1)
    assert "paper arch, epoch %d of 2 kept" % (kept + 1) in printed
    assert "validation MSE %.4f" % history[kept]["val_mse"] in printed


def test_pilot_config_refuses_a_bad_held_out_split():
    from donkey_latref.offline.pilot_training import PilotConfig
    with pytest.raises(ValueError, match="val_fraction"):
        PilotConfig(val_fraction=0.7)
    assert PilotConfig.paper().lr == 5e-5
