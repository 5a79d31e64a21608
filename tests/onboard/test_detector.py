"""AnomalyDetector: live PCC and causal tags; never raises in run; threaded mode never stalls."""
import contextlib
import io
import logging
import threading
import time

import numpy as np
import pytest

from donkey_latref.offline.export import read_metadata
from donkey_latref.onboard.detector import AnomalyDetector, LiveDecision, TrailingMedian, causal_tags
from donkey_latref.onboard.image_signals import FrameSignals, decode_map, frame_sharpness
from donkey_latref.onboard.runner import OnboardModelError


@pytest.fixture()
def detector(detector_onnx):
    return AnomalyDetector(str(detector_onnx), window=10, min_frames=5, camera_size=(160, 120, 3))


def test_trailing_median_matches_numpy():
    rng = np.random.RandomState(0)
    values = rng.rand(300)
    for w in (1, 2, 7, 100):
        m = TrailingMedian(w)
        for i, v in enumerate(values):
            assert m.push(v) == pytest.approx(np.median(values[max(0, i - w + 1):i + 1]))
    with pytest.raises(ValueError):
        TrailingMedian(0)


def test_causal_tags_only_use_the_past():
    pcc = np.array([0.9] * 20 + [0.1] * 20 + [0.9] * 20)
    med, tags = causal_tags({"pcc": pcc}, window=10, threshold=0.5, min_frames=5)
    assert (tags[:4] == -1).all() and (tags[4:25] == 0).all()
    assert tags[25] == 1            # the trailing median flips W/2 frames after the onset
    assert (tags[25:44] == 1).all() and (tags[44:] == 0).all()   # and clears W/2 frames after the end
    changed = pcc.copy()
    changed[30:] = 0.0              # the future does not change the past
    assert (causal_tags({"pcc": changed}, 10, 0.5, 5)[1][:30] == tags[:30]).all()


def test_outputs_on_real_frames(detector, real_frames):
    out = [detector.run(f) for f in real_frames[:20]]
    assert all(isinstance(p, float) and -1.0 <= p <= 1.0 for p, _ in out)
    assert [a for _, a in out[:4]] == [None] * 4                  # fewer than min_frames scored
    assert all(isinstance(a, bool) for _, a in out[4:])
    signals = {"pcc": np.array([p for p, _ in out])}
    offline = FrameSignals(static_baseline=decode_map(read_metadata(detector._runner.model_path)[
        "latref.static_baseline"]))
    for f in real_frames[:20]:                      # the offline extractor, frame by frame
        for name, v in offline(detector.contract.resize(f)).items():
            signals.setdefault(name, []).append(v)
    assert detector.last_signals["static"] == signals["static"][-1]
    _, tags = causal_tags(signals, 10, None, 5, signal=detector.signal, calibration=detector.calibration)
    assert [bool(t) for t in tags[4:]] == [a for _, a in out[4:]]
    assert detector.frames == 20 and detector.last_ms is not None


def test_defaults_come_from_the_model(detector_onnx, model_dir):
    import json
    d = AnomalyDetector(str(detector_onnx))
    assert d.window == 100 and d.min_frames == 100 and d.camera_frames == 50   # a full window; the camera at W/2
    cal = json.loads((model_dir / "config.json").read_text())["calibration"]
    assert d.signal == "fused" and d.calibration == cal               # latref's offline default decision
    assert cal["pcc"]["z"] == 7.0 and cal["z"] == 4.0                   # the PCC has its own, stricter z
    assert cal["short"]["pcc"]["z"] == 7.875 and cal["short"]["z"] == 4.5   # on both scales
    assert d.threshold is None and "pcc" not in d._decision.names       # the car reports the PCC, judges it not
    assert "pcc" not in d._decision._short.signals and d._decision._short.signals["sharpness"][3] == 4.5
    w = AnomalyDetector(str(detector_onnx), signals="pcc,sharpness,static,spots")   # asked for: both scales
    assert w._decision._short.signals["pcc"][3] == 7.875
    assert w.threshold == pytest.approx(cal["pcc"]["median"] - cal["pcc"]["z"] * cal["pcc"]["sigma"])
    p = AnomalyDetector(str(detector_onnx), decision="pcc")             # the PCC threshold alone
    assert p.threshold == pytest.approx(float(read_metadata(detector_onnx)["latref.threshold"]))


def test_frame_sharpness_is_the_offline_one(real_frames):
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.features import sharpness
    c = FrameContract()
    small = np.stack([c.resize(f) for f in real_frames[:16]])
    assert [frame_sharpness(f) for f in small] == list(sharpness(small))


def test_fused_signal_flags_a_blurred_view(detector, real_frames):
    import cv2
    blurred = [cv2.GaussianBlur(f, (0, 0), 4) for f in real_frames[:30]]
    clear = [detector.run(f)[1] for f in real_frames[:10]]
    tags = [detector.run(f)[1] for f in blurred]
    assert clear[4:] == [False] * 6
    assert tags[-1] is True and detector.last_signals["sharpness"] < detector.calibration["sharpness"]["median"]


def test_live_decision_rules():
    cal = {"z": 4.0, "pcc": {"median": 0.8, "sigma": 0.01}, "sharpness": {"median": 5.0, "sigma": 0.1}}
    d = LiveDecision(3, signal="fused", calibration=cal)
    assert d.threshold is None and d.names == ("sharpness",)          # the PCC reported, not judged
    push = lambda d, p, s: d.push({"pcc": p, "sharpness": s})  # noqa: E731
    assert [push(d, 0.8, 5.0), push(d, 0.8, 4.5), push(d, 0.8, 4.5)] == [False, False, True]   # sharpness side
    d = LiveDecision(1, signal="fused", calibration=cal)
    assert push(d, 0.5, 5.0) is False                                  # a PCC far below its calibration
    d = LiveDecision(3, signal="fused", calibration=cal, signals="pcc,sharpness")
    assert d.threshold == pytest.approx(0.76)
    assert push(d, 0.75, 5.0) is True                                  # named: judged against its calibration
    d = LiveDecision(1, signal="fused", calibration=cal, threshold=0.9)
    assert push(d, 0.85, 5.0) is True                                                        # explicit PCC threshold
    both = dict(cal, brightness={"median": 120.0, "sigma": 2.0}, static={"median": 0.6, "sigma": 0.02, "window": 20})
    d = LiveDecision(1, signal="fused", calibration=both)
    assert d.image_signals == ("sharpness", "brightness", "static")
    frame = {"pcc": 0.8, "sharpness": 5.0, "brightness": 120.0, "static": 0.6}
    assert d.push(frame) is False
    assert d.push(dict(frame, brightness=60.0)) is True and d.push(dict(frame, brightness=180.0)) is True
    assert d.push(dict(frame, static=0.8)) is True and d.push(dict(frame, static=0.3)) is False
    assert d.push(dict(frame, static=float("nan"))) is False        # unknown: the last known median stands
    d = LiveDecision(1, signal="fused", calibration=dict(both, static={"median": 0.6, "sigma": 0.02, "z": 3.5}))
    assert d.push(dict(frame, static=0.6 + 3.7 * 0.02)) is True      # its own z (3.5), not the scale's 4
    assert d.push(dict(frame, static=0.6 + 3.3 * 0.02)) is False
    d = LiveDecision(1, signal="fused", calibration=dict(both, pcc={"median": 0.8, "sigma": 0.01, "z": 5.0}),
                     signals="pcc,sharpness,brightness,static")
    assert d.threshold == pytest.approx(0.75)
    assert d.push(dict(frame, pcc=0.8 - 4.5 * 0.01)) is False and d.push(dict(frame, pcc=0.8 - 5.5 * 0.01)) is True
    with pytest.raises(ValueError, match="calibration"):
        LiveDecision(3, signal="fused", calibration={"z": 4})
    with pytest.raises(ValueError, match="needs a threshold"):
        LiveDecision(3, signal="pcc")
    with pytest.raises(ValueError, match="signal must be"):
        LiveDecision(3, signal="magic", threshold=0.5)


def test_camera_none_on_first_frames(detector, real_frames, caplog):
    with caplog.at_level(logging.WARNING):
        assert [detector.run(None) for _ in range(5)] == [(None, None)] * 5
    assert sum("camera warming up" in r.message for r in caplog.records) == 1    # logged once
    pcc, _ = detector.run(real_frames[0])
    assert isinstance(pcc, float)
    assert detector.frames == 1                                                  # None frames are not counted


@pytest.mark.parametrize("frame", [np.zeros((120, 160), np.uint8), np.zeros((120, 160, 1), np.uint8),
                                   np.zeros((120, 160, 3), np.float32), np.asarray(None), "not a frame"])
def test_unusable_frames_give_none(detector, frame):
    assert detector.run(frame) == (None, None)


def test_frames_of_another_size_are_checked_like_the_camera(detector, real_frames, caplog):
    """A camera giving other frames than IMAGE_W x IMAGE_H said: same aspect is resized, another
    aspect (it would distort every frame) or smaller than the model input gives None, one warning each."""
    frame = real_frames[0]                                           # 160x120, the training camera's
    big = np.ascontiguousarray(np.repeat(np.repeat(frame, 4, axis=0), 4, axis=1))      # 640x480, same aspect
    with caplog.at_level(logging.WARNING):
        assert isinstance(detector.run(big)[0], float)
        for _ in range(3):
            assert detector.run(np.ascontiguousarray(frame.transpose(1, 0, 2))) == (None, None)   # 120x160
            assert detector.run(np.zeros((1080, 1920, 3), np.uint8)) == (None, None)            # 16:9
            assert detector.run(np.zeros((48, 64, 3), np.uint8)) == (None, None)                # too small
    messages = [r.message for r in caplog.records]
    assert sum("gives 120x160" in m and "aspect" in m for m in messages) == 1
    assert sum("gives 1920x1080" in m for m in messages) == 1
    assert sum("smaller than the model input" in m for m in messages) == 1
    assert sum("640x480 (same aspect; resized)" in m for m in messages) == 1
    assert detector.frames == 1 and isinstance(detector.run(frame)[0], float)


def test_pilot_refuses_frames_of_another_aspect(pilot_onnx, real_frames):
    from donkey_latref.onboard.pilot import OnnxPilot
    pilot = OnnxPilot(str(pilot_onnx), camera_size=(160, 120, 3))
    assert isinstance(pilot.run(real_frames[0])[0], float)
    assert pilot.run(np.ascontiguousarray(real_frames[0].transpose(1, 0, 2))) == (None, None)


def test_a_fresh_part_judges_its_image_signals_on_a_full_window(detector_onnx, real_frames):
    """Switched on mid-track, the part gives no tag until its trailing medians hold a full window: a
    median of a drive's first 50 frames is of a few seconds of one stretch, wider than the calibration's
    full-window spread (it tagged fresh starts of a clean real tub, docs/car.md). Set lower, it decides
    earlier."""
    driven = _driven(detector_onnx)
    drive = list(real_frames) + list(real_frames)[::-1]
    det = AnomalyDetector(str(detector_onnx))
    tags = [det.run(f, driven)[1] for f in drive]
    assert tags[:99] == [None] * 99 and all(t is not None for t in tags[99:])
    early = AnomalyDetector(str(detector_onnx), min_frames=50)
    tags = [early.run(f, driven)[1] for f in drive]
    assert tags[:49] == [None] * 49 and all(t is not None for t in tags[49:])


def test_min_frames_above_the_window_still_decides(detector_onnx, real_frames, caplog):
    with caplog.at_level(logging.WARNING):
        det = AnomalyDetector(str(detector_onnx), window=8, min_frames=30)
    assert det.min_frames == 8 and any("more than the 8-frame window" in r.message for r in caplog.records)
    tags = [det.run(real_frames[i % len(real_frames)])[1] for i in range(12)]
    assert tags[:7] == [None] * 7 and all(isinstance(t, bool) for t in tags[7:])


def test_model_path_may_start_with_a_tilde(detector_onnx, monkeypatch):
    monkeypatch.setenv("HOME", str(detector_onnx.parent))
    assert AnomalyDetector("~/" + detector_onnx.name).model_id


def test_inference_failure_and_nan_give_none_and_log_once(detector, real_frames, caplog):
    calls = {"n": 0}
    real = detector._runner.run

    def broken(x, outputs=None):
        calls["n"] += 1
        raise RuntimeError("device lost")
    detector._runner.run = broken
    with caplog.at_level(logging.WARNING):
        assert [detector.run(real_frames[0]) for _ in range(3)] == [(None, None)] * 3
    assert calls["n"] == 3 and sum("device lost" in r.message for r in caplog.records) == 1
    detector._runner.run = lambda x, outputs=None: [np.array([np.nan], np.float32)]
    with caplog.at_level(logging.WARNING):
        assert [detector.run(real_frames[0]) for _ in range(3)] == [(None, None)] * 3
    assert sum("non-finite" in r.message for r in caplog.records) == 1
    detector._runner.run = real
    assert detector.run(real_frames[0])[0] is not None                 # recovers
    assert detector.failures == 6


def _without(detector_onnx, path, *keys):
    onnx = pytest.importorskip("onnx")
    model = onnx.load(str(detector_onnx))
    for p in model.metadata_props:
        if p.key in keys:
            p.value = ""
    onnx.save(model, str(path))
    return str(path)


def test_model_without_threshold_needs_one(detector_onnx, tmp_path):
    path = _without(detector_onnx, tmp_path / "x.onnx", "latref.threshold")
    with pytest.raises(OnboardModelError, match="no offline threshold"):
        AnomalyDetector(path, decision="pcc")
    assert AnomalyDetector(path, decision="pcc", threshold=0.3).threshold == 0.3


def test_fused_model_without_calibration(detector_onnx, tmp_path):
    path = _without(detector_onnx, tmp_path / "x.onnx", "latref.calibration")
    with pytest.raises(OnboardModelError, match="fused signal needs the calibration"):
        AnomalyDetector(path)
    assert AnomalyDetector(path, decision="pcc").signal == "pcc"


@pytest.mark.parametrize("edit, says", [
    (lambda cal: cal["pcc"].update(median=float("nan")), "median, sigma and z must be finite"),
    (lambda cal: cal["sharpness"].update(sigma=float("inf")), "median, sigma and z must be finite"),
    (lambda cal: cal["static"].update(z=float("inf")), "median, sigma and z must be finite"),
    (lambda cal: cal["driving"]["params"].update(frozen_frames=0), "frozen_frames must be a whole number >= 2"),
    (lambda cal: cal["driving"]["params"].update(stuck_share=float("nan")), "stuck_share must be between 0 and 1"),
])
def test_a_calibration_edited_into_nonsense_stops_the_car_at_start_up(detector_onnx, tmp_path, edit, says):
    """A model card edited by hand (or damaged in transit) to a NaN median would never flag, a
    frozen_frames of 0 would flag every frame: refused at start-up in one line, never driven on."""
    import json
    onnx = pytest.importorskip("onnx")
    model = onnx.load(str(detector_onnx))
    for p in model.metadata_props:
        if p.key == "latref.calibration":
            cal = json.loads(p.value)
            edit(cal)
            p.value = json.dumps(cal)
    onnx.save(model, str(tmp_path / "edited.onnx"))
    with pytest.raises(OnboardModelError, match=says):
        AnomalyDetector(str(tmp_path / "edited.onnx"))
    AnomalyDetector(str(detector_onnx))                    # the model as exported loads


@pytest.mark.parametrize("scale", ["long", "short"])
def test_a_damaged_pcc_entry_is_refused_even_while_the_pcc_is_not_judged(scale):
    """The default judges no PCC, yet a card whose PCC entry was damaged is damaged: refused at start-up
    on either scale, so naming the PCC later never meets it for the first time on the track."""
    cal = {"z": 4.0, "pcc": {"median": 0.8, "sigma": 0.01}, "sharpness": {"median": 5.0, "sigma": 0.1},
           "short": {"window": 20, "z": 5.0, "pcc": {"median": 0.8, "sigma": 0.02},
                     "sharpness": {"median": 5.0, "sigma": 0.2}}}
    assert LiveDecision(10, "fused", calibration=cal).names == ("sharpness",)     # as written: loads
    (cal if scale == "long" else cal["short"])["pcc"]["sigma"] = -1.0
    with pytest.raises(ValueError, match="sigma and z > 0"):
        LiveDecision(10, "fused", calibration=cal)


def test_a_threshold_judges_the_pcc_even_where_the_signals_leave_it_out():
    """LATREF_THRESHOLD is an owner asking for the PCC by number: it is judged beside the named signals."""
    cal = {"z": 4.0, "pcc": {"median": 0.8, "sigma": 0.01}, "sharpness": {"median": 5.0, "sigma": 0.1}}
    d = LiveDecision(1, "fused", calibration=cal, threshold=0.7, signals="sharpness")
    assert d.names == ("pcc", "sharpness") and d.threshold == 0.7
    assert d.push({"pcc": 0.65, "sharpness": 5.0}) is True and d.push({"pcc": 0.75, "sharpness": 5.0}) is False


def test_causal_tags_give_the_median_pcc_while_the_default_does_not_judge_it():
    """The part reports its trailing median PCC either way; the replay of its tags gives the same curve."""
    cal = {"z": 4.0, "pcc": {"median": 0.8, "sigma": 0.01}, "sharpness": {"median": 5.0, "sigma": 0.1}}
    pcc = np.array([0.8] * 10 + [0.2] * 10)
    signals = {"pcc": pcc, "sharpness": np.full(20, 5.0)}
    med, tags = causal_tags(signals, 5, None, 1, signal="fused", calibration=cal)
    assert np.isfinite(med).all() and med[-1] == pytest.approx(0.2)
    assert not tags.any()                                              # the PCC reported, not judged
    _, judged = causal_tags(signals, 5, None, 1, signal="fused", calibration=cal, judged="pcc,sharpness")
    assert judged[-1] == 1                                             # LATREF_SIGNALS naming it


def test_a_nan_threshold_is_refused(detector_onnx):
    from donkey_latref.onboard.detector import LiveDecision
    with pytest.raises(ValueError, match="finite threshold"):
        LiveDecision(20, signal="pcc", threshold=float("nan"))


def test_the_old_signal_keyword_still_picks_the_decision(detector_onnx):
    """An installed car template of latref 0.1 passes signal=: it keeps working, with a DeprecationWarning."""
    with pytest.warns(DeprecationWarning, match="decision="):
        old = AnomalyDetector(str(detector_onnx), signal="pcc")
    new = AnomalyDetector(str(detector_onnx), decision="pcc")
    assert old.signal == new.signal == "pcc" and old.threshold == new.threshold


def test_pilot_model_is_not_a_detector(pilot_onnx):
    with pytest.raises(OnboardModelError, match="not a detector model"):
        AnomalyDetector(str(pilot_onnx))


@contextlib.contextmanager
def worker_of(detector):
    """The Vehicle's side of run_threaded mode: update() in its own thread, stopped at the end."""
    worker = threading.Thread(target=detector.update, daemon=True)
    worker.start()
    try:
        yield worker
    finally:
        detector.shutdown()
        worker.join(1.0)
    assert not worker.is_alive()


def test_run_threaded_never_stalls_a_slow_board(detector, real_frames):
    real = detector._runner.run

    def slow(x, outputs=None):
        time.sleep(0.05)                        # a board 50x slower than this machine
        return real(x, outputs)
    detector._runner.run = slow
    detector.max_lag = 40                       # 0.4 s at this 100 Hz loop: slow, not stalled
    with worker_of(detector):
        waits = []
        results = []
        for i in range(40):
            t0 = time.perf_counter()
            results.append(detector.run_threaded(real_frames[i % len(real_frames)]))
            waits.append(time.perf_counter() - t0)
            time.sleep(0.01)                    # a 100 Hz drive loop
        assert max(waits) < 0.01                # the loop never waits for inference
        assert results[0] == (None, None)       # nothing finished yet
        assert isinstance(results[-1][0], float)
        assert 3 <= detector.frames < 40        # it skipped frames instead of queueing them


def test_run_threaded_stops_serving_a_stalled_result(detector, real_frames, caplog):
    """Inference hangs mid-drive: after max_lag loop frames the part says unknown, not the old tag."""
    real = detector._runner.run
    hang = threading.Event()

    def maybe_hang(x, outputs=None):
        if detector.frames >= 3:
            hang.wait(5.0)
        return real(x, outputs)
    detector._runner.run = maybe_hang
    try:
        with worker_of(detector):
            results = []
            with caplog.at_level(logging.WARNING):
                for i in range(60):
                    results.append(detector.run_threaded(real_frames[i % len(real_frames)]))
                    time.sleep(0.01)
            served = [r for r in results if r[0] is not None]
            assert served and results[-1] == (None, None)
            assert sum("frames old" in r.message for r in caplog.records) == 1
            hang.set()
    finally:
        hang.set()


def test_run_threaded_reset_and_a_camera_giving_none(detector, real_frames):
    """reset() while the worker runs: no result or frame from before it is served again; a camera
    that stops giving frames ages the last result out like a stalled inference."""
    def result_after(frame):
        """Hand ``frame`` over and wait for the worker's result of that very frame."""
        detector.run_threaded(frame)
        number = detector._submitted
        deadline = time.time() + 5.0
        while time.time() < deadline:
            with detector._lock:
                if detector._result_frame >= number:
                    return detector._result
            time.sleep(0.005)
        return None
    detector.max_lag = 10 ** 6                      # waiting on this shared machine must not age anything
    with worker_of(detector):
        for i in range(12):
            assert result_after(real_frames[i]) is not None
        detector.max_lag = 3
        served = [detector.run_threaded(None) for _ in range(6)]      # the camera gives nothing
        assert served[0][0] is not None and served[-1] == (None, None)
        detector.max_lag = 10 ** 6
        detector.reset()
        assert detector.run_threaded(None) == (None, None)           # the old result is gone at once
        assert isinstance(result_after(real_frames[20])[0], float)    # scoring again after it
    assert len(detector._decision) == 1                               # the window restarted at the reset


def test_max_lag_is_at_least_one_frame(detector_onnx):
    assert AnomalyDetector(str(detector_onnx), max_lag=0).max_lag == 1


def test_run_threaded_scores_a_frozen_camera_every_time(detector, real_frames):
    """A driver returning the same array each loop: scored every loop, as in run (not once)."""
    with worker_of(detector):
        frame = real_frames[0]
        for _ in range(20):
            detector.run_threaded(frame)
            time.sleep(0.02)
        time.sleep(0.1)
        assert detector.frames >= 5                 # scored again and again, not once (20 loops)


def test_in_a_real_donkeycar_vehicle(detector_onnx, real_frames):
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.vehicle import Vehicle
    frames = iter(real_frames * 2)

    class Camera(object):
        def run(self):
            return next(frames, None)

    seen = []

    class Sink(object):
        def run(self, pcc, anomaly):
            seen.append((pcc, anomaly))

    for threaded in (False, True):
        del seen[:]
        car = Vehicle()
        car.add(Camera(), outputs=["cam/image_array"])
        car.add(AnomalyDetector(str(detector_onnx), window=5, min_frames=1), inputs=["cam/image_array"],
                outputs=["latref/pcc", "latref/anomaly"], threaded=threaded)
        car.add(Sink(), inputs=["latref/pcc", "latref/anomaly"])
        car.start(rate_hz=200, max_loop_count=30)
        assert len(seen) == 30
        assert any(isinstance(p, float) for p, _ in seen)
        if not threaded:
            assert all(isinstance(p, float) and isinstance(a, bool) for p, a in seen)


def test_live_summed_lens_evidence_flags_what_no_lens_signal_does_alone():
    """The car sums the lens signals' oriented z as offline and judges the sum against the calibration
    ``latref fit`` stores; a frame where the static signals are not judged has no sum."""
    cal = {"z": 4.0, "pcc": {"median": 0.8, "sigma": 0.01}, "sharpness": {"median": 6.0, "sigma": 0.5},
           "static": {"median": 0.4, "sigma": 0.1, "z": 3.5}, "spots": {"median": 0.1, "sigma": 0.02}}
    lens = {"median": 0.0, "sigma": 1.2, "z": 6.0, "signals": ["sharpness", "static", "spots"]}
    clean = {"pcc": 0.8, "sharpness": 6.0, "static": 0.4, "spots": 0.1}
    film = {"pcc": 0.8, "sharpness": 6.0 - 2.6 * 0.5, "static": 0.4 + 2.6 * 0.1, "spots": 0.1 + 2.6 * 0.02}
    without = LiveDecision(1, "fused", calibration=cal)
    with_lens = LiveDecision(1, "fused", calibration=dict(cal, lens=lens))
    assert [without.push(clean), without.push(film)] == [False, False]        # each signal 2.6 sigmas off: under
    assert [with_lens.push(clean), with_lens.push(film)] == [False, True]     # summed: 7.8 / 1.2 = 6.5 > 6
    assert with_lens.push(film, unjudged=("static", "spots")) is True         # the view stood: the sum stands
    assert with_lens.push(dict(film, spots=0.1)) is False                     # two of three: 5.2 / 1.2 < 6
    assert with_lens.push(film, unjudged=("static", "spots")) is False        # ... and that verdict stands
    fresh = LiveDecision(1, "fused", calibration=dict(cal, lens=lens))
    assert fresh.push(film, unjudged=("static", "spots")) is False            # never judged: nothing to hold
    other = LiveDecision(1, "fused", calibration=dict(cal, lens=lens), signals="pcc,sharpness,static")
    assert other.push(film) is False                     # a lens signal outside the decision: no sum
    for bad in ({"median": 0.0, "z": 6.0}, dict(lens, signals="sharpness,static"), dict(lens, sigma=float("inf")),
                dict(lens, median=float("nan")), dict(lens, z=0.0), dict(lens, signals=["sharpness", "blur"])):
        with pytest.raises(ValueError, match="lens"):              # damaged: refused at start-up, named
            LiveDecision(1, "fused", calibration=dict(cal, lens=bad))


def test_a_lens_verdict_stands_while_the_view_cannot_judge_it():
    """Static structure is not judged while the view stands; the verdict it last gave stands meanwhile,
    on both scales, until a judged frame changes it. Signals judged on every frame are not held."""
    cal = {"z": 4.0, "pcc": {"median": 0.8, "sigma": 0.01}, "sharpness": {"median": 5.0, "sigma": 0.1},
           "static": {"median": 0.4, "sigma": 0.1, "z": 3.5},
           "short": {"window": 2, "z": 6.0, "pcc": {"median": 0.8, "sigma": 0.01},
                     "static": {"median": 0.4, "sigma": 0.1}}}
    d = LiveDecision(3, "fused", calibration=cal)
    clean, lens = {"pcc": 0.8, "sharpness": 5.0, "static": 0.4}, {"pcc": 0.8, "sharpness": 5.0, "static": 1.2}
    stood = ("static", "spots")
    assert [d.push(lens) for _ in range(3)] == [True] * 3                     # 0.8 / 0.1 = 8 sigmas: both scales
    assert d._short.push(clean, stood) is True and d._long.push(clean, stood) is True   # each scale holds its own
    assert all(d.push(clean, stood) for _ in range(20))                       # the car stopped: the lens stays
    assert d.push(clean) is False             # judged again: its median took the frames of the stop meanwhile
    assert not any(d.push(lens, stood) for _ in range(5))                     # a lens first seen unjudged: none
    blur = {"pcc": 0.8, "sharpness": 3.0, "static": 0.4}
    d.clear()
    assert [d.push(blur) for _ in range(2)] == [True, True]
    assert [d.push(clean, stood) for _ in range(3)] == [True, False, False]   # sharpness is judged: not held
    d.push(lens), d.push(lens), d.clear()
    assert d.push(clean, stood) is False                                      # clear() forgets what it held


def _driven(detector_onnx):
    """A forward command of the model's tub (its own sign and typical size)."""
    profile = AnomalyDetector(str(detector_onnx)).calibration["driving"]["profile"]
    return profile["sign"] * profile["typical"]


def _standing(frame, rng):
    """The car stands: the same view, with the sensor's noise (not a frozen camera)."""
    return np.clip(frame + rng.integers(-2, 3, frame.shape), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def covered(real_frames):
    """The real frames with drops on the lens."""
    from donkey_latref.evaluation.corruptions import corrupt_frames
    return list(corrupt_frames(list(real_frames), "raindrop", seed=3))


def test_the_guard_keeps_a_car_stopped_while_its_lens_is_covered(detector_onnx, real_frames, covered):
    """The closed loop of the car: drops on the lens, the guard stops the autopilot, the view stands, so
    the static structure that saw the drops cannot be judged. Its verdict stands and the car stays
    stopped; were it dropped, the guard would release the car and it would drive on blind until the
    view had moved long enough to see the drops again, and stop again."""
    from donkey_latref.onboard.guard import AnomalyGuard
    driven = _driven(detector_onnx)
    rng = np.random.default_rng(0)

    def drive(frames, loops=120):
        """(guard engagements, engaged at the end, frames driven past) of the autopilot on ``frames``;
        the detector reads the throttle the guard let through on the loop before, as in the template."""
        det = AnomalyDetector(str(detector_onnx), window=10, min_frames=5)
        guard = AnomalyGuard("stop", trigger_frames=5)
        at, throttle, engaged = 0, driven, False
        for _ in range(loops):
            if at == len(frames) - 1:
                break
            if engaged:       # the car stands
                image = _standing(frames[at], rng)
            else:
                at += 1
                image = frames[at]
            _, anomaly = det.run(image, throttle)
            throttle, engaged = guard.run("local", driven, anomaly)
        drive.held = det._decision._long._held
        return guard.engagements, engaged, at

    engagements, engaged, at = drive(covered)
    assert engagements == 1 and engaged and at < 30     # stopped within 1.5 s of the drops, and stays
    assert drive.held.get("spots") and not drive.held.get("sharpness")    # the drops' own signal holds it
    assert drive(list(real_frames[:40]))[0] == 0     # the frames this 2-epoch model tags clear


def test_giving_the_autopilot_back_lets_a_car_stopped_for_its_lens_go(detector_onnx, real_frames, covered):
    """The guard stopped the car for drops, and the held lens verdict keeps it stopped. The owner takes
    over (user mode), cleans the lens with the car standing, and gives the autopilot back: the held
    verdict is forgotten and the guard lets the car go. A detector not told the mode (``user/mode``
    not wired) keeps the car stopped."""
    from donkey_latref.onboard.guard import AnomalyGuard
    driven = _driven(detector_onnx)
    rng = np.random.default_rng(0)

    def standing(frame):
        return _standing(frame, rng)

    def drive(wired):
        det = AnomalyDetector(str(detector_onnx), window=10, min_frames=5)
        guard = AnomalyGuard("stop", trigger_frames=5)
        at, throttle, engaged = 0, driven, False
        while not engaged and at < len(covered) - 1:          # autopilot until the drops stop the car
            at += 1
            _, anomaly = det.run(covered[at], throttle, "local" if wired else None)
            throttle, engaged = guard.run("local", driven, anomaly)
        for _ in range(30):                                   # stopped, standing
            _, anomaly = det.run(standing(covered[at]), throttle, "local" if wired else None)
            throttle, engaged = guard.run("local", driven, anomaly)
        stopped = engaged
        for _ in range(20):                                   # the owner takes over and cleans the lens
            _, anomaly = det.run(standing(real_frames[at]), 0.0, "user" if wired else None)
            throttle, _ = guard.run("user", 0.0, anomaly)
        released = []
        for _ in range(15):                                   # ... and gives the autopilot back
            _, anomaly = det.run(standing(real_frames[at]), throttle, "local" if wired else None)
            throttle, engaged = guard.run("local", driven, anomaly)
            released.append(not engaged)
        return stopped, released

    stopped, released = drive(wired=True)
    assert stopped and all(released), released
    stopped, released = drive(wired=False)
    assert stopped and not released[-1]                      # the held verdict stops it again


def test_giving_the_autopilot_back_forgets_the_held_verdict_in_threaded_mode(detector_onnx, real_frames, covered):
    """run_threaded: the worker, the only thread that touches the decision, forgets the held lens
    verdicts once the autopilot is given back after user mode, and no tag from before is served."""
    driven = _driven(detector_onnx)
    rng = np.random.default_rng(0)
    det = AnomalyDetector(str(detector_onnx), window=10, min_frames=5, poll_s=0.001)

    def step(image, mode):
        """One loop with ``image``, waited for; then the tag run_threaded serves (a loop without a frame)."""
        done = det.frames
        det.run_threaded(image, driven, mode)
        deadline = time.time() + 5
        while det.frames == done and time.time() < deadline:
            time.sleep(0.002)
        return det.run_threaded(None, driven, mode)[1]

    with worker_of(det):
        for frame in covered[:30]:                            # the drops
            step(frame, "local")
        stood = [step(_standing(covered[29], rng), "local") for _ in range(20)]      # the car stands
        assert stood[-1] is True                              # the held verdict
        for _ in range(5):                                    # the owner takes over and cleans the lens
            step(_standing(real_frames[29], rng), "user")
        assert det.run_threaded(None, driven, "local")[1] is None      # given back: nothing from before
        back = [step(_standing(real_frames[29], rng), "local") for _ in range(3)]
        assert back == [False] * 3, back


def test_a_result_scored_before_a_hand_back_is_not_served_after_it(detector_onnx, covered):
    """run_threaded: the worker is still scoring a user-mode frame (the held verdict: tagged) when the
    autopilot is given back; that result is dropped, and the tag is unknown until a frame handed over
    after the hand-back is scored."""
    import threading
    driven = _driven(detector_onnx)
    rng = np.random.default_rng(0)
    det = AnomalyDetector(str(detector_onnx), window=10, min_frames=5, poll_s=0.001)
    scoring, release = threading.Event(), threading.Event()
    real = det._run_one

    def slow(image, throttle=None):
        if image is blocked:
            scoring.set()
            release.wait(5)
        return real(image, throttle)

    def scored(done):
        deadline = time.time() + 5
        while det.frames == done and time.time() < deadline:
            time.sleep(0.002)

    det._run_one = slow
    blocked = _standing(covered[29], rng)
    with worker_of(det):
        for frame in list(covered[:30]) + [_standing(covered[29], rng) for _ in range(20)]:
            done = det.frames
            det.run_threaded(frame, driven, "local")
            scored(done)
        assert det.run_threaded(None, driven, "user")[1] is True          # held while the car stands
        det.run_threaded(blocked, driven, "user")
        assert scoring.wait(5)
        assert det.run_threaded(None, driven, "local")[1] is None          # the hand-back, mid-scoring
        done = det.frames
        release.set()
        scored(done)
        time.sleep(0.02)
        assert det.run_threaded(None, driven, "local")[1] is None          # its result was dropped


def test_only_a_hand_back_after_user_mode_forgets_the_held_verdicts(detector_onnx):
    """``user/mode`` None (not wired, or not yet) is ignored; user -> local_angle or local is a hand-back;
    one autopilot mode to another is not; a fast loop's repeated result after it is unknown."""
    det = AnomalyDetector(str(detector_onnx))
    assert [det._handed_back(m) for m in (None, "local", "user", None, "local_angle", "local", "user", "local")] \
        == [False, False, False, False, True, False, False, True]
    fast = AnomalyDetector(str(detector_onnx), loop_hz=40, report_rule=True)
    fast._last = (0.9, True, "stuck")
    fast._loops = 1                                           # the next loop is not judged: the last result
    fast._mode = "user"
    assert fast.run(np.zeros((120, 160, 3), np.uint8), 0.5, "local") == (0.9, None, None)


def test_live_short_scale_catches_a_two_second_crash():
    from donkey_latref.onboard.detector import LiveDecision
    cal = {"z": 4.0, "pcc": {"median": 0.8, "sigma": 0.03}, "sharpness": {"median": 5.0, "sigma": 0.1}}
    short = dict(cal, short={"window": 20, "z": 5.0, "pcc": {"median": 0.8, "sigma": 0.05},
                             "sharpness": {"median": 5.0, "sigma": 0.2}})
    pcc = [0.8] * 200 + [0.3] * 40 + [0.8] * 200
    long_only, both = (LiveDecision(100, "fused", calibration=c, signals="pcc,sharpness") for c in (cal, short))
    tags_long = [long_only.push({"pcc": p, "sharpness": 5.0}) for p in pcc]
    tags_both = [both.push({"pcc": p, "sharpness": 5.0}) for p in pcc]
    assert not any(tags_long)                     # a 100-frame median never sees a 40-frame crash
    assert all(tags_both[215:240]) and not any(tags_both[:200]) and not any(tags_both[260:])


def test_live_signals_can_be_restricted_for_another_light(detector_onnx):
    """LATREF_SIGNALS: an owner whose car drives in other light than the training tubs drops brightness."""
    full = AnomalyDetector(str(detector_onnx), window=10, min_frames=5)
    assert full._decision.image_signals == ("sharpness", "static", "spots")     # the default's signals
    # each signal's own z travels in the calibration (docs/method.md)
    assert [full._decision.z_of(n) for n in ("sharpness", "static", "spots")] == [4, 3.5, 4]
    part = AnomalyDetector(str(detector_onnx), window=10, min_frames=5, signals="pcc,sharpness,static")
    assert part._decision.image_signals == ("sharpness", "static") and part._decision.z_of("pcc") == 7
    assert isinstance(part.run(np.zeros((120, 160, 3), np.uint8) + 90)[0], float)
    with pytest.raises(OnboardModelError, match="unknown signal"):
        AnomalyDetector(str(detector_onnx), signals="pcc,colour")
    with pytest.raises(OnboardModelError, match="at least one image signal"):
        AnomalyDetector(str(detector_onnx), signals="pcc")
    cal = {"z": 4.0, "pcc": {"median": 0.8, "sigma": 0.01}, "sharpness": {"median": 5.0, "sigma": 0.1},
           "brightness": {"median": 120.0, "sigma": 3.0}}
    lit = {"pcc": 0.8, "sharpness": 5.0, "brightness": 160.0}    # the same view, in brighter light
    assert LiveDecision(1, "fused", calibration=cal).push(lit) is True
    assert LiveDecision(1, "fused", calibration=cal, signals=["pcc", "sharpness"]).push(lit) is False


def test_throttle_rules_are_reported_but_never_hold_the_guard(detector_onnx, real_frames):
    """A released (or guard-zeroed) throttle is 'not driving' in the log, never a latref/anomaly tag
    (the guard acts on that tag: it would hold itself on); a frozen camera is tagged."""
    driven = _driven(detector_onnx)
    released, driving = (AnomalyDetector(str(detector_onnx), window=10, min_frames=5) for _ in range(2))
    tags_released = [released.run(f, 0.0)[1] for f in real_frames]
    tags_driving = [driving.run(f, driven)[1] for f in real_frames]
    assert released.last_rule == "not_driving" and driving.last_rule == ""
    assert all(tb or not ta for ta, tb in zip(tags_released, tags_driving))     # no tag added by the throttle
    frozen = [driving.run(real_frames[-1], driven) for _ in range(6)]
    assert driving.last_rule == "frozen" and frozen[-1][1] is True


def test_the_rule_is_a_third_output_for_the_tub_and_none_without_a_result(detector_onnx, real_frames):
    """report_rule (what the template asks for): latref/rule names the rule that held, "" for none, None
    where the frame gave no result; without it the part keeps its two outputs (an older car's wiring)."""
    driven = _driven(detector_onnx)
    part = AnomalyDetector(str(detector_onnx), window=10, min_frames=5, report_rule=True)
    released = [part.run(f, 0.0) for f in real_frames]
    assert all(len(out) == 3 for out in released)
    assert released[-1][2] == "not_driving" and released[-1][1] is False     # reported, never tagged
    assert part.run(real_frames[0], driven)[2] == ""                        # driven again: no rule
    assert part.run(None, driven) == (None, None, None)                      # no camera frame: unknown
    threaded = AnomalyDetector(str(detector_onnx), window=10, min_frames=5, report_rule=True)
    assert threaded.run_threaded(real_frames[0], 0.0) == (None, None, None)  # no result yet
    with worker_of(threaded):                                                 # the worker's rule is served
        for f in real_frames:
            out = threaded.run_threaded(f, 0.0)
            time.sleep(0.01)
        deadline = time.time() + 5
        while out[2] != "not_driving" and time.time() < deadline:
            out = threaded.run_threaded(real_frames[-1], 0.0)
            time.sleep(0.01)
    assert len(out) == 3 and out[2] == "not_driving"
    fast = AnomalyDetector(str(detector_onnx), window=10, min_frames=5, report_rule=True, loop_hz=40)
    served = [fast.run(f, 0.0) for f in real_frames]                          # every 2nd frame judged
    assert served[-1][2] == "not_driving" and served[-2][2] == "not_driving"  # and served between
    assert len(AnomalyDetector(str(detector_onnx), window=10, min_frames=5).run(real_frames[0], 0.0)) == 2


def test_the_views_after_a_frozen_camera_are_not_judged_against_its_image(detector_onnx, real_frames):
    """A camera frozen on a blurred view (it stuck mid-crash) for 150 frames, then live again: the
    repeats are tagged (the frozen rule) and kept out of the trailing medians, so the clean views after
    it are judged against the driving before it. Counted in, the frozen image filled the 100-frame
    median of sharpness and the first 59 clean frames after the freeze were tagged."""
    import cv2
    driven = _driven(detector_onnx)
    det = AnomalyDetector(str(detector_onnx))
    drive = list(real_frames) + list(real_frames)[::-1]
    assert not any(det.run(f, driven)[1] for f in drive)
    before = det._decision.median("sharpness")
    stuck = cv2.GaussianBlur(real_frames[10], (0, 0), 4)
    frozen = [det.run(stuck, driven)[1] for _ in range(150)]
    assert det.last_rule == "frozen" and sum(bool(t) for t in frozen) >= 145
    assert det._decision.median("sharpness") == pytest.approx(before, rel=0.01)    # the repeats stayed out
    assert not any(det.run(f, driven)[1] for f in drive)
    fresh = AnomalyDetector(str(detector_onnx))               # frozen from its first frame
    tags = [fresh.run(stuck, driven)[1] for _ in range(80)]
    cam = fresh.camera_frames                                 # the camera rules need no median: from W/2
    assert cam < fresh.min_frames and tags[:cam - 1] == [None] * (cam - 1) and all(tags[cam - 1:])
    after = [fresh.run(f, driven)[1] for f in drive]          # the camera comes back
    thin = fresh.min_frames - 5                               # the medians hold the freeze's first 4 values
    assert after[:thin] == [None] * thin and not any(after[thin:])      # unknown, not judged on a thin median


def test_a_frame_the_camera_left_part_unwritten_is_tagged_live(detector_onnx, real_frames):
    """A USB webcam whose MJPEG frames lose their last packets: libjpeg fills the rest with grey, rows
    no sensor delivers. The car tags each such frame and the 3 after it (the rule reads the camera alone,
    like the frozen test) and keeps them out of the trailing medians; then the camera's whole frames
    are judged as before. A link that fails every other frame keeps the guard's count of tags going."""
    import cv2
    driven = _driven(detector_onnx)
    det = AnomalyDetector(str(detector_onnx))
    drive = list(real_frames) + list(real_frames)[::-1]
    assert not any(det.run(f, driven)[1] for f in drive)
    before = det._decision.median("sharpness")

    def truncated(frame, keep):
        data = cv2.imencode(".jpg", frame[..., ::-1])[1].tobytes()
        cut = data[:int(len(data) * keep)] + b"\xff\xd9"          # the frame's end, as the driver marks it
        return cv2.imdecode(np.frombuffer(cut, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].copy()
    for k, f in enumerate(real_frames[:40]):
        tag = det.run(truncated(f, 0.3 + 0.01 * k), driven)[1]
        assert det.last_rule == "unwritten" and tag is True
    assert det._decision.median("sharpness") == before            # their values stayed out
    after = [det.run(f, driven)[1] for f in drive]
    assert after[:3] == [True] * 3 and not any(after[3:])
    from donkey_latref.onboard.guard import AnomalyGuard
    guard = AnomalyGuard(mode="stop", trigger_frames=5)
    out = [guard.run("local", 0.5, det.run(truncated(f, 0.4) if k % 2 else f, driven)[1])
           for k, f in enumerate(drive[:20])]
    assert out[-1] == (0.0, True)                                  # the guard stopped the car


def test_a_fast_loop_is_judged_on_every_mth_frame_as_offline(detector_onnx, real_frames):
    """A 40 Hz loop over a 20 fps camera hands each image over twice: judged on every other frame,
    the part gives the 20 Hz loop's tags, each twice (taken frame by frame, the repeats are a view
    that stopped dead)."""
    from donkey_latref.onboard.detector import AnomalyDetector
    at20 = AnomalyDetector(str(detector_onnx), loop_hz=20)
    at40 = AnomalyDetector(str(detector_onnx), loop_hz=40)
    frames = real_frames[:40]
    expected = [at20.run(f, 0.5) for f in frames]
    got = [at40.run(f, 0.5) for f in frames for _ in range(2)]
    assert got == [e for e in expected for _ in range(2)]
    assert at40.frames == at20.frames == len(frames)                 # half the inferences
    at40.reset()
    assert at40.run(frames[0], 0.5) == expected[0]                  # a reset starts on a judged frame


def test_a_fast_loop_in_threaded_mode_hands_over_every_mth_frame(detector_onnx, real_frames):
    import threading
    import time
    from donkey_latref.onboard.detector import AnomalyDetector
    det = AnomalyDetector(str(detector_onnx), loop_hz=60, poll_s=0.001)
    worker = threading.Thread(target=det.update, daemon=True)
    worker.start()
    try:
        for k in range(30):
            det.run_threaded(real_frames[k], 0.5)
            deadline = time.time() + 10
            while det._pending is not None and time.time() < deadline:     # the worker took it
                time.sleep(0.001)
    finally:
        det.shutdown()
        worker.join(10)
    assert det.judge_every == 3 and det.frames == 10


def test_a_loop_that_runs_fast_is_measured_and_thinned(detector_onnx, real_frames, monkeypatch):
    """loop_hz "auto" (the template's): the part times its own calls; a loop at 40 Hz (whatever
    DRIVE_LOOP_HZ says) is judged on every other frame once a few intervals are in, one at 20 Hz or
    30 Hz (where the thinning would change: it keeps what it has) on every frame; without loop_hz
    every frame is judged however fast they come (a replay)."""
    import time
    from types import SimpleNamespace
    from donkey_latref.onboard import detector as module
    from donkey_latref.onboard.detector import AnomalyDetector
    clock = [0.0]
    monkeypatch.setattr(module, "time", SimpleNamespace(perf_counter=lambda: clock[0], sleep=time.sleep))
    jitter = np.random.RandomState(0).uniform(-5e-4, 5e-4, 200)
    for step, every, loop_hz in ((0.025, 2, "auto"), (0.05, 1, "auto"), (1 / 30.0, 1, "auto"), (0.001, 1, None)):
        det = AnomalyDetector(str(detector_onnx), loop_hz=loop_hz)
        seen = set()
        for k in range(200):
            clock[0] += step + jitter[k] * (step < 0.04)
            det.run(real_frames[k % len(real_frames)], 0.5)
            seen.add(det.judge_every) if k >= 20 else None
        assert seen == {every}, (step, seen)


def test_a_loop_that_falls_behind_is_named_once(detector_onnx, real_frames, monkeypatch, caplog):
    """A board that cannot keep 20 Hz: once the part has a full sample of its loop at 10 Hz, one
    warning names the rate it keeps; the car drives on."""
    import time
    from types import SimpleNamespace
    from donkey_latref.onboard import detector as module
    from donkey_latref.onboard.detector import LOOP_SAMPLES, AnomalyDetector
    clock = [0.0]
    monkeypatch.setattr(module, "time", SimpleNamespace(perf_counter=lambda: clock[0], sleep=time.sleep))
    det = AnomalyDetector(str(detector_onnx), loop_hz="auto")
    for k in range(3 * LOOP_SAMPLES):
        clock[0] += 0.1
        assert det.run(real_frames[k % len(real_frames)], 0.5)[0] is not None
    assert caplog.text.count("the drive loop runs at 10 Hz: the live rules count frames at 20 Hz") == 1
    assert det.judge_every == 1


def test_a_thinned_threaded_loop_serves_its_result_as_long_as_an_every_frame_one(detector_onnx, real_frames):
    """max_lag counts loop frames; on a loop judged every m-th frame a result is m - 1 loops older
    before the next is even handed over, and is still served."""
    from donkey_latref.onboard.detector import AnomalyDetector
    det = AnomalyDetector(str(detector_onnx), loop_hz=60, max_lag=1)
    det._result, det._result_frame = (0.9, False), 1                 # the worker's result of loop 1
    det._submitted = 1
    assert [det.run_threaded(real_frames[0], 0.5) for _ in range(3)] == [(0.9, False)] * 3
    assert det.run_threaded(real_frames[0], 0.5) == (None, None)     # 4 loops old: past 1 + 3 - 1
