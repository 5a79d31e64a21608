"""LatrefDetector as a scikit-learn estimator: parameters in __init__, every learned piece of state
learned by fit, score_samples -> decision_function -> predict on a tub's ordered frames, and a save
that round-trips all of it. On simulated tubs recorded through donkeycar's own Tub writer."""
import numpy as np
import pytest

from donkey_latref import sidecar
from donkey_latref.errors import LatrefError
from donkey_latref.offline import pipeline
from donkey_latref.offline.estimator import LatrefDetector
from donkey_latref.offline.tub_frames import TubFrames
from donkey_latref.offline.training import TrainConfig

LEARNED = {"model_", "history_", "reference_index_", "trained_on_", "source_size_", "source_depth_", "model_dir_",
           "static_baseline_", "spots_baseline_", "pixel_weights_", "threshold_", "calibration_"}


@pytest.fixture(scope="module")
def sim_tubs(tmp_path_factory):
    """Two 400-frame simulated sessions with mixed corruptions: one to fit on, one to score."""
    from donkey_latref.evaluation.sim.recorder import record_session
    root = tmp_path_factory.mktemp("sim")
    for name, seed in (("train", 3), ("other", 5)):
        record_session(str(root / name), 400, "mixed", seed=seed)
    return root / "train", root / "other"


def _quick():
    return LatrefDetector(train=TrainConfig(steps=60, epochs=0, threads=1, seed=0))


def test_the_old_thresholds_keyword_still_sets_the_decision_config():
    from donkey_latref.offline.thresholds import DecisionConfig
    with pytest.warns(DeprecationWarning, match="decision_config="):
        old = LatrefDetector(thresholds=DecisionConfig(window=20))
    assert old.decision_config.window == 20 and set(vars(old)) == {"cae", "train", "decision_config"}


def test_init_stores_parameters_only():
    det = LatrefDetector()
    assert set(vars(det)) == {"cae", "train", "decision_config"}
    with pytest.raises(LatrefError, match="not fitted"):
        det.predict(np.zeros((200, 64, 64, 3), np.uint8))


def test_fit_learns_its_whole_state_and_a_saved_model_predicts_the_same(sim_tubs, tmp_path):
    train, other = sim_tubs
    tubs = pipeline.load_tubs([train], _quick().contract, tmp_path / "work", progress=False)
    det = _quick().fit(tubs, progress=False)
    assert {k for k in vars(det) if k.endswith("_")} == LEARNED
    assert det.trained_on_ == [str(train.resolve())] and det.source_size_ == "160x120" and det.source_depth_ == 3
    assert det.static_baseline_.shape == (64, 64) and np.isfinite(det.threshold_)
    assert det.pixel_weights_.shape == (3, 64, 64) and abs(float(det.pixel_weights_.sum()) - 1) < 1e-5
    assert det.calibration_["driving"]["profile"]["sign"] == 1.0       # the driving profile, learned by fit
    assert {"pcc", "sharpness", "static", "spots", "short", "lens"} <= set(det.calibration_)
    lens = det.calibration_["lens"]                  # the summed lens evidence the car judges
    assert lens["signals"] == ["sharpness", "static", "spots"] and lens["z"] == 6.0 and lens["sigma"] > 0

    tub = pipeline.load_tubs([other], det.contract, tmp_path / "work", progress=False)[0]
    pcc, margin, flags = det.score_samples(tub), det.decision_function(tub), det.predict(tub)
    live = int(tub.index.live.sum())
    assert len(pcc) == len(margin) == len(flags) == live
    assert set(np.unique(flags)) <= {-1, 0, 1} and 0 < (flags == 1).sum() < live
    np.testing.assert_array_equal(pcc, det.decide(tub).pcc)
    assert np.all(flags[margin < 0] == 1)            # past the threshold is flagged (rules and grown runs add more)

    back = LatrefDetector.load(det.save(tmp_path / "model"))
    assert back.model_dir_ == (tmp_path / "model").resolve() == det.model_dir_
    assert (back.threshold_, back.calibration_, back.source_size_, back.source_depth_) == (
        det.threshold_, det.calibration_, det.source_size_, 3)
    np.testing.assert_array_equal(back.predict(tub), flags)
    np.testing.assert_array_equal(back.decision_function(tub), margin)
    # a model saved before the lens signals' sum and the judged share keeps the decision it was saved with
    import json
    config = tmp_path / "model" / "config.json"
    saved = json.loads(config.read_text())
    for key in ("lens_z", "judged_share"):
        del saved["decision_config"][key]
    config.write_text(json.dumps(saved))
    old = LatrefDetector.load(tmp_path / "model").decision_config
    assert (old.lens_z, old.judged_share) == (0.0, 1.0)
    # a model saved before grey cameras were fitted on is an RGB camera's; a damaged depth is refused
    del saved["source_depth"]
    config.write_text(json.dumps(saved))
    assert LatrefDetector.load(tmp_path / "model").source_depth_ == 3
    assert saved["format_version"] == 1                 # an RGB camera's folder: what every release reads
    for bad in (dict(saved, source_depth=2), dict(saved, source_depth=1), dict(saved, format_version=2)):
        config.write_text(json.dumps(bad))              # a depth no camera has, or grey in an RGB folder and back
        with pytest.raises(LatrefError, match="source_depth .* is not 1 \\(grey, model format v2\\) or 3"):
            LatrefDetector.load(tmp_path / "model")
    config.write_text(json.dumps(saved))
    # what `latref score` writes to scores.csv is predict's 0/1
    result = pipeline.score([other], back, tmp_path / "work", progress=False)[0]
    written = sidecar.read_scores(result.sidecar)
    np.testing.assert_array_equal(written["anomaly"], flags)


def test_a_frame_array_is_one_gap_free_tub_and_must_fill_the_window(sim_tubs, tmp_path):
    train, _ = sim_tubs
    tub = pipeline.load_tubs([train], _quick().contract, tmp_path / "work", progress=False)[0]
    frames = np.asarray(tub.cache.frames[tub.usable])
    from_array = _quick().fit(frames, progress=False)
    as_tub = _quick().fit(TubFrames.from_array(frames), progress=False)
    assert from_array.model_id == as_tub.model_id and from_array.threshold_ == as_tub.threshold_
    assert from_array.trained_on_ == [] and from_array.source_size_ is None
    np.testing.assert_array_equal(from_array.predict(frames), as_tub.predict(frames))
    with pytest.raises(LatrefError, match="fewer than the filter window 100"):
        _quick().fit(frames[:50], progress=False)
