"""`latref export`: the ONNX graph is the torch scoring forward, with its calibration, for old runtimes."""
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from donkey_latref.contract import CONTRACT_VERSION, FrameContract  # noqa: E402
from donkey_latref.errors import LatrefError  # noqa: E402


def _session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def test_onnx_matches_torch_on_real_frames(model_dir, detector_onnx, real_frames):
    from donkey_latref.offline.estimator import LatrefDetector
    det = LatrefDetector.load(model_dir)
    contract = det.contract
    batch = np.concatenate([contract.preprocess(f) for f in real_frames])      # 64 real frames, car-side maths
    rec, pcc = _session(detector_onnx).run(["reconstruction", "pcc"], {"image": batch})
    frames_u8 = np.stack([contract.resize(f) for f in real_frames])
    t_rec = det.reconstruct(frames_u8)
    t_pcc = det.score_samples(frames_u8)
    assert rec.shape == t_rec.shape == (64, 3, 64, 64)
    assert np.abs(rec - t_rec).max() < 1e-4
    assert np.abs(pcc - t_pcc).max() < 1e-5
    # the onboard numpy reference agrees too, its pixels weighed as the graph weighs them
    from donkey_latref.onboard.pcc import pcc as np_pcc
    assert det.decision_config.pcc_pixels == "changing" and det.pixel_weights_.shape == (3, 64, 64)
    assert np.abs(np_pcc(batch, rec, det.pixel_weights_) - pcc).max() < 1e-5
    assert np.abs(np_pcc(batch, rec) - pcc).max() > 1e-4        # the graph does not compute the plain PCC


def test_opset_ir_and_metadata(model_dir, detector_onnx):
    model = onnx.load(str(detector_onnx))
    assert model.ir_version <= 7
    assert [(o.domain, o.version) for o in model.opset_import] == [("", 13)]
    onnx.checker.check_model(model)
    meta = {p.key: p.value for p in model.metadata_props}
    cfg = json.loads((model_dir / "config.json").read_text())
    assert FrameContract.from_json(meta["latref.contract"]) == FrameContract.from_dict(cfg["contract"])
    assert meta["latref.contract"] == FrameContract.from_dict(cfg["contract"]).to_json()
    assert meta["latref.contract_version"] == str(CONTRACT_VERSION)
    assert float(meta["latref.threshold"]) == pytest.approx(cfg["threshold"], abs=1e-8)
    assert int(meta["latref.window"]) == cfg["decision_config"]["window"]
    assert meta["latref.model_id"] == cfg["model_id"]
    assert meta["latref.kind"] == "detector"
    assert meta["latref.signal"] == cfg["decision_config"]["signal"] == "fused"
    assert json.loads(meta["latref.thresholds"]) == cfg["decision_config"]          # 0.1.0's key, kept
    assert json.loads(meta["latref.calibration"]) == cfg["calibration"]
    from donkey_latref.onboard.image_signals import decode_map
    assert set(cfg["calibration"]) >= {"pcc", "sharpness", "static", "spots", "short", "driving"}
    driving = cfg["calibration"]["driving"]
    assert set(driving) == {"rules", "params", "profile", "progress", "jitter"}
    assert 0 < driving["jitter"] < driving["progress"]         # a frame's change is less than 5 frames'
    np.testing.assert_array_equal(decode_map(meta["latref.static_baseline"]),
                                  np.load(model_dir / "static_baseline.npy"))
    assert meta["latref.source_size"] == "160x120"
    assert [o.name for o in model.graph.output] == ["reconstruction", "pcc"]


def test_batch_axis_is_dynamic(detector_onnx):
    sess = _session(detector_onnx)
    for n in (1, 5):
        rec, pcc = sess.run(None, {"image": np.random.rand(n, 3, 64, 64).astype(np.float32)})
        assert rec.shape == (n, 3, 64, 64) and pcc.shape == (n,)


def test_a_constant_frame_scores_zero_in_the_graph_as_in_torch(model_dir, detector_onnx):
    """A frozen black or grey camera has no correlation to give: 0 (never NaN, never "perfect"),
    its pixels weighed (the default) as the paper's."""
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.model import batch_pcc
    from donkey_latref.onboard.pcc import pcc as np_pcc
    w = LatrefDetector.load(model_dir).pixel_weights_
    frames = np.stack([np.zeros((3, 64, 64), np.float32), np.full((3, 64, 64), 0.5, np.float32)])
    rec, pcc = _session(detector_onnx).run(None, {"image": frames})
    assert np.abs(pcc).max() < 1e-6 and np.isfinite(pcc).all()        # 0 up to the weighted mean's rounding
    assert np.abs(np_pcc(frames, rec, w)).max() < 1e-6
    t, trec = torch.from_numpy(frames), torch.from_numpy(rec)
    assert batch_pcc(t, trec).tolist() == [0.0, 0.0]
    assert batch_pcc(t, trec, torch.from_numpy(w)).abs().max() < 1e-6


def test_a_blank_camera_scores_about_zero_and_a_model_without_pixel_weights_exports_the_papers_pcc(
        model_dir, tmp_path):
    """Sensor noise on black or grey has nothing the reconstruction follows (the centred PCC, tried
    before, scored it as normal as a clean frame); a paper model's graph is eq. 8 itself."""
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.export import export_detector
    from donkey_latref.offline.model import batch_pcc
    det = LatrefDetector.load(model_dir)
    rng = np.random.RandomState(0)
    blank = np.concatenate([np.clip(level + rng.randn(10, 3, 64, 64) * 3 / 255, 0, 1)
                            for level in (8 / 255, 0.5)]).astype(np.float32)
    _, pcc = _session(export_detector(det, tmp_path / "weighted.onnx")).run(None, {"image": blank})
    assert np.abs(pcc).max() < 0.2
    det.pixel_weights_ = None                         # what a --paper fit or a model from before has
    rec, pcc = _session(export_detector(det, tmp_path / "plain.onnx")).run(None, {"image": blank})
    assert np.abs(pcc - batch_pcc(torch.from_numpy(blank), torch.from_numpy(rec)).numpy()).max() < 1e-5


def test_cli_export(model_dir, tmp_path, capsys):
    from donkey_latref.cli import main
    out = tmp_path / "d.onnx"
    assert main(["export", str(model_dir), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "opset 13, IR version 7" in text and "max |diff|" in text
    assert out.is_file()


def test_cli_export_bad_input(tmp_path, capsys):
    from donkey_latref.cli import main
    assert main(["export", str(tmp_path / "nope"), "--out", str(tmp_path / "x.onnx")]) == 2
    assert "not a latref model folder" in capsys.readouterr().err


def test_export_refuses_a_model_without_threshold(model_dir, tmp_path):
    """A model folder whose config.json lost its threshold (edited by hand, or saved by a fit that had none)."""
    import shutil
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.export import export_detector
    bare = tmp_path / "bare"
    shutil.copytree(str(model_dir), str(bare))
    cfg = json.loads((bare / "config.json").read_text())
    cfg["threshold"], cfg["calibration"] = None, None
    (bare / "config.json").write_text(json.dumps(cfg))
    det = LatrefDetector.load(bare)
    with pytest.raises(LatrefError, match="no offline threshold"):
        export_detector(det, tmp_path / "x.onnx")
    path = export_detector(det, tmp_path / "x.onnx", threshold=0.5)   # an explicit one is fine
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["latref.threshold"] == "0.5" and meta["latref.signal"] == "pcc"   # and means the PCC alone
    assert "latref.calibration" not in meta


def test_baseline_travels_and_old_models_still_load(model_dir, tmp_path):
    """A model folder keeps its static-structure baseline; one saved before it (PCC + sharpness) still
    loads, scores and exports with the decision it was fitted with."""
    import shutil
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.export import export_detector, read_metadata
    from donkey_latref.onboard.detector import AnomalyDetector
    det = LatrefDetector.load(model_dir)
    assert det.static_baseline_.shape == (64, 64) and "static" in det.decision_config.signals
    old = tmp_path / "old"
    shutil.copytree(str(model_dir), str(old))
    (old / "static_baseline.npy").unlink()
    cfg = json.loads((old / "config.json").read_text())
    cfg.pop("files")                # a model saved before the checksums
    cfg["thresholds"] = cfg.pop("decision_config")        # ... under 0.1.0's key
    del cfg["thresholds"]["signals"]
    for key in ("brightness", "static", "warmth", "tint", "spots", "driving"):
        cfg["calibration"].pop(key, None)
        cfg["calibration"]["short"].pop(key, None)
    (old / "config.json").write_text(json.dumps(cfg))
    legacy = LatrefDetector.load(old)
    assert legacy.decision_config.signals == ("pcc", "sharpness") and legacy.static_baseline_ is None
    path = export_detector(legacy, tmp_path / "old.onnx")
    assert "latref.static_baseline" not in read_metadata(path)
    part = AnomalyDetector(str(path))
    assert part._decision.image_signals == ("sharpness",)


def test_the_spots_own_baseline_travels_and_models_from_before_it_keep_theirs(model_dir, real_frames, tmp_path):
    """The spots' 10-frame map has a baseline of its own in the folder and the export, and the car reads
    the spots off it as offline; a session-7 model (spots off the 20-frame map, no held edges) keeps that."""
    import shutil
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.export import export_detector, read_metadata
    from donkey_latref.onboard.detector import AnomalyDetector
    from donkey_latref.onboard.image_signals import decode_map
    from donkey_latref.onboard.runner import OnboardModelError
    det = LatrefDetector.load(model_dir)
    assert det.decision_config.spots_window == 10 and det.calibration_["spots"]["window"] == 10
    assert det.spots_baseline_.shape == (64, 64) and not np.array_equal(det.spots_baseline_, det.static_baseline_)
    meta = read_metadata(export_detector(det, tmp_path / "new.onnx"))
    np.testing.assert_array_equal(decode_map(meta["latref.spots_baseline"]), det.spots_baseline_)
    part = AnomalyDetector(str(tmp_path / "new.onnx"))
    assert part._signals.static.spots_window == 10 and part._signals.static.window == 20
    old = tmp_path / "old"
    shutil.copytree(str(model_dir), str(old))
    (old / "spots_baseline.npy").unlink()
    cfg = json.loads((old / "config.json").read_text())
    cfg.pop("files")                # a model saved before the checksums
    cfg["thresholds"] = cfg.pop("decision_config")        # ... under 0.1.0's key
    for key in ("spots_window", "hold_edges"):
        del cfg["thresholds"][key]
    cfg["calibration"]["spots"]["window"] = 20
    (old / "config.json").write_text(json.dumps(cfg))
    legacy = LatrefDetector.load(old)
    assert legacy.decision_config.spots_window == 20 and legacy.decision_config.hold_edges == ()
    assert legacy.spots_baseline_ is None
    path = export_detector(legacy, tmp_path / "old.onnx")
    assert "latref.spots_baseline" not in read_metadata(path)
    part = AnomalyDetector(str(path))
    static = part._signals.static
    assert static.spots_window == 20 and static.spots_baseline is static.baseline
    values = [part.score(f) for f in real_frames[:25]]
    assert np.isnan(values[18]["spots"]) and np.isfinite(values[19]["spots"])     # a full 20-frame window
    det.spots_baseline_ = None
    with pytest.raises(LatrefError, match="spots_baseline.npy"):
        export_detector(det, tmp_path / "x.onnx")
    stripped = onnx.load(str(tmp_path / "new.onnx"))                     # the key lost in transit
    kept = [p for p in stripped.metadata_props if p.key != "latref.spots_baseline"]
    del stripped.metadata_props[:]
    stripped.metadata_props.extend(kept)
    onnx.save(stripped, str(tmp_path / "stripped.onnx"))
    with pytest.raises(OnboardModelError, match="spots_baseline"):
        AnomalyDetector(str(tmp_path / "stripped.onnx"))
    assert AnomalyDetector(str(tmp_path / "stripped.onnx"), signals="pcc,sharpness,static").frames == 0


def test_part_refuses_a_static_calibration_without_its_baseline(model_dir, tmp_path):
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.export import export_detector
    from donkey_latref.onboard.detector import AnomalyDetector
    from donkey_latref.onboard.runner import OnboardModelError
    det = LatrefDetector.load(model_dir)
    det.static_baseline_ = None
    with pytest.raises(LatrefError, match="static_baseline.npy"):
        export_detector(det, tmp_path / "x.onnx")
    det = LatrefDetector.load(model_dir)
    path = export_detector(det, tmp_path / "ok.onnx")
    model = onnx.load(str(path))
    for p in model.metadata_props:
        if p.key == "latref.static_baseline":
            p.value = "8x8:" + p.value.split(":", 1)[1][:40]            # damaged in transit
    onnx.save(model, str(tmp_path / "bad.onnx"))
    with pytest.raises(OnboardModelError, match="static"):
        AnomalyDetector(str(tmp_path / "bad.onnx"))
    assert AnomalyDetector(str(tmp_path / "bad.onnx"), signals="pcc,sharpness,brightness").frames == 0


def test_int8_export_keeps_the_car_contract_and_stays_close_to_torch(model_dir, real_frames, tmp_path):
    """`--int8`: standard ops at opset 13 / IR 7, every metadata key kept, the part loads it, and on real
    frames the PCC stays within 1e-2 of torch (fp32: 1e-5) - the FC weights are all that changed."""
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.export import export_model_dir, read_metadata
    from donkey_latref.onboard.runner import OnnxRunner
    det, fp32 = export_model_dir(model_dir, tmp_path / "fp32.onnx")
    _, int8 = export_model_dir(model_dir, tmp_path / "int8.onnx", int8=True)
    model = onnx.load(str(int8))
    assert model.ir_version <= 7 and [(o.domain, o.version) for o in model.opset_import] == [("", 13)]
    ops = {n.op_type for n in model.graph.node}
    assert "MatMulInteger" in ops and "Gemm" not in ops
    assert int8.stat().st_size < fp32.stat().st_size / 2.5
    m32, m8 = read_metadata(fp32), read_metadata(int8)
    assert m8.pop("latref.weights") == "int8" and m8 == m32
    assert OnnxRunner(int8, kind="detector", camera_size=(160, 120, 3)).weights == "int8"
    det = LatrefDetector.load(model_dir)
    batch = np.concatenate([det.contract.preprocess(f) for f in real_frames])
    pcc8 = _session(int8).run(["pcc"], {"image": batch})[0]
    t_pcc = det.score_samples(np.stack([det.contract.resize(f) for f in real_frames]))
    assert np.abs(pcc8 - t_pcc).max() < 1e-2


def test_cli_export_writes_int8_weights_unless_float32_is_asked(model_dir, tmp_path, capsys):
    """int8 is what keeps the car's part within its targets on a CPU (benchmarks/onboard_latency.py), so
    `latref export` writes it by default; `--weights float32` keeps the weights as trained, and `--int8`
    (what scripts wrote before it was the default) still means int8."""
    from donkey_latref import model_card
    from donkey_latref.cli import main
    from donkey_latref.offline.export import read_metadata

    def weights(*flags):
        out = tmp_path / ("d%s.onnx" % "".join(f.strip("-") for f in flags))
        assert main(["export", str(model_dir), "--out", str(out)] + list(flags)) == 0
        model = onnx.load(str(out))
        return (model_card.read(read_metadata(out)).weights, "MatMulInteger" in {n.op_type for n in model.graph.node},
                capsys.readouterr().out)

    default, quantized, text = weights()
    assert default == "int8" and quantized and "int8 fully connected weights" in text
    assert weights("--int8")[:2] == ("int8", True)
    fp32, quantized, text = weights("--weights", "float32")
    assert fp32 == "float32" and not quantized and "float32 weights, as trained" in text
    with pytest.raises(SystemExit) as exited:        # argparse's one-line usage error
        main(["export", str(model_dir), "--out", str(tmp_path / "x.onnx"), "--weights", "int4"])
    assert exited.value.code == 2 and "invalid choice: 'int4'" in capsys.readouterr().err
