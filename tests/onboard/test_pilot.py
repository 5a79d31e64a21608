"""OnnxPilot and `latref train-pilot`: steering (+ throttle) on the same frame contract."""
import json

import numpy as np
import pytest

from donkey_latref.onboard.pilot import OnnxPilot
from donkey_latref.onboard.runner import OnboardModelError


def test_pilot_outputs(pilot_onnx, real_frames):
    p = OnnxPilot(str(pilot_onnx), camera_size=(160, 120, 3))
    out = [p.run(f) for f in real_frames[:10]]
    assert all(-1.0 <= a <= 1.0 and -1.0 <= t <= 1.0 for a, t in out)
    assert p.run(None) == (None, None)
    assert p.run(np.zeros((120, 160), np.uint8)) == (None, None)


def test_pilot_metadata(pilot_onnx):
    onnx = pytest.importorskip("onnx")
    model = onnx.load(str(pilot_onnx))
    meta = {m.key: m.value for m in model.metadata_props}
    assert meta["latref.kind"] == "pilot" and meta["latref.outputs"] == "angle,throttle"
    assert json.loads(meta["latref.pilot_config"])["epochs"] == 2
    assert model.ir_version <= 7 and model.opset_import[0].version <= 13


def test_detector_is_not_a_pilot(detector_onnx):
    with pytest.raises(OnboardModelError, match="not a pilot model"):
        OnnxPilot(str(detector_onnx))


def test_pilot_matches_torch(small_tub, tmp_path, real_frames):
    torch = pytest.importorskip("torch")
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.pilot_training import PilotConfig, PilotData, export_pilot, train_pilot
    rng = np.random.RandomState(0)
    data = PilotData(rng.randint(0, 255, (32, 64, 64, 3)).astype(np.uint8), rng.rand(32).astype(np.float32) - 0.5,
                     rng.rand(32).astype(np.float32) * 0.3)
    cfg = PilotConfig(epochs=1, throttle=False, threads=1)
    model, _ = train_pilot(data, cfg, progress=False)
    path = export_pilot(model, cfg, tmp_path / "steer.onnx")
    pilot = OnnxPilot(str(path), fixed_throttle=0.25)
    c = FrameContract()
    with torch.no_grad():
        want = model(torch.from_numpy(c.preprocess(real_frames[0])))[0, 0].item()
    angle, throttle = pilot.run(real_frames[0])
    assert throttle == 0.25                                     # steering-only model
    assert angle == pytest.approx(float(np.clip(want, -1, 1)), abs=1e-5)


def test_train_pilot_leaves_out_deleted_and_tagged_records(small_tub, tmp_path, capsys):
    pytest.importorskip("torch")
    import shutil
    from donkey_latref.cli import main
    from donkey_latref.sidecar import write_scores
    tub = tmp_path / "tub"
    shutil.copytree(str(small_tub), str(tub), ignore=shutil.ignore_patterns("latref"))
    manifest = tub / "manifest.json"
    lines = manifest.read_text().splitlines()
    meta = json.loads(lines[4])
    meta["deleted_indexes"] = list(range(0, 20))
    lines[4] = json.dumps(meta)
    manifest.write_text("\n".join(lines) + "\n")
    (tub / "latref").mkdir()
    idx = np.arange(300)
    flags = np.where((idx >= 100) & (idx < 130), 1, 0)
    write_scores(tub / "latref", idx, np.zeros(300), np.zeros(300), flags)
    out = tmp_path / "p.onnx"
    assert main(["train-pilot", str(tub), "--out", str(out), "--epochs", "1", "--threads", "1", "--quiet",
                 "--steering-only"]) == 0
    text = capsys.readouterr().out
    assert "250 records used (20 soft-deleted, 30 tagged anomalous" in text
    assert OnnxPilot(str(out)).run(np.zeros((120, 160, 3), np.uint8))[1] == 0.0


def test_train_pilot_bad_input(tmp_path, capsys):
    from donkey_latref.cli import main
    assert main(["train-pilot", str(tmp_path / "nope"), "--out", str(tmp_path / "p.onnx")]) == 2
    assert "does not exist" in capsys.readouterr().err
