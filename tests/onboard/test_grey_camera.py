"""A grayscale camera (donkeycar's IMAGE_DEPTH = 1), from its tub to the car and back to donkey train.

The tubs are real frames of tlz_vinyl_blacktape made grey as donkeycar's cameras make them
(``donkeycar.utils.rgb2gray``) and written by donkeycar's own Tub, so their JPEGs are one-channel
as a grey car records them. Every model here is fitted on such a tub; the RGB fixtures of conftest
are the other kind of camera.
"""
import contextlib
import io
import json
import logging

import numpy as np
import pytest

from donkey_latref.errors import LatrefError

from tests.onboard.conftest import N_FRAMES, OCCLUDED, SOURCE_TUB, _quiet_import_donkeycar, needs_shared
from tests.onboard.test_template import car_template  # noqa: F401  (the template, installed once: a fixture)


def _grey(frame):
    """What donkeycar 4.5's cameras hand on at IMAGE_DEPTH = 1: its ``rgb2gray``, float HxW grey levels
    (donkeycar 5.3's own fails on a uint8 frame: ``round`` of an array)."""
    return np.dot(frame[..., :3], [0.299, 0.587, 0.114])


@pytest.fixture(scope="module")
def grey_tub(tmp_path_factory):
    needs_shared()
    from donkey_latref.evaluation.tub_subset import copy_subset
    _quiet_import_donkeycar()
    dst = tmp_path_factory.mktemp("grey") / "grey_tub"
    copy_subset(SOURCE_TUB, dst, start=0, count=N_FRAMES, transform=lambda k, f: _grey(f))
    return dst


@pytest.fixture(scope="module")
def grey_replay(tmp_path_factory):
    """250 later frames, grey, 100 of them covered by a wall (as conftest's RGB replay)."""
    needs_shared()
    from donkey_latref.evaluation.tub_subset import copy_subset, occlusion
    dst = tmp_path_factory.mktemp("grey") / "grey_replay"
    copy_subset(SOURCE_TUB, dst, start=N_FRAMES, count=250,
                transform=lambda k, f: _grey(occlusion(f, seed=k) if k in OCCLUDED else f))
    return dst


@pytest.fixture(scope="module")
def grey_model(grey_tub, tmp_path_factory):
    """(the fitted detector, its folder, its float32 .onnx)."""
    pytest.importorskip("torch")
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.export import export_model_dir
    from donkey_latref.offline.training import TrainConfig
    det = LatrefDetector(train=TrainConfig(epochs=2, threads=1))
    pipeline.fit([grey_tub], det, progress=False)
    folder = det.save(tmp_path_factory.mktemp("grey") / "cae")
    _, onnx = export_model_dir(folder, tmp_path_factory.mktemp("grey") / "detector.onnx", int8=False)
    return det, folder, onnx


def test_a_grey_cameras_tub_is_cached_as_r_equal_g_equal_b(grey_tub):
    import cv2
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.frame_cache import build_or_load
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.sidecar import sidecar_dir
    index = open_tub(grey_tub)
    first = cv2.imread(index.images[0], cv2.IMREAD_UNCHANGED)
    assert first.ndim == 2                                     # donkeycar wrote a one-channel JPEG
    contract = FrameContract()
    cache = build_or_load(index, contract, sidecar_dir(grey_tub), progress=False)
    assert cache.valid.all() and cache.source_depth == 1 and cache.source_size == (160, 120)
    frames = np.asarray(cache.frames)
    assert (frames[..., 0] == frames[..., 1]).all() and (frames[..., 1] == frames[..., 2]).all()
    assert (frames[0] == contract.resize(np.repeat(first[:, :, None], 3, axis=2))).all()   # the car's resize
    again = build_or_load(index, contract, sidecar_dir(grey_tub), progress=False)
    assert again.reused and again.source_depth == 1


def test_a_copy_of_a_grey_cameras_tub_is_a_grey_cameras_tub(grey_tub, tmp_path):
    """The benchmarks' copies (``copy_subset``): grey stays grey unless a transform, which takes RGB, is given."""
    import cv2
    from donkey_latref.evaluation.tub_subset import copy_subset
    from donkey_latref.offline.tubs import open_tub
    copy_subset(grey_tub, tmp_path / "copy", start=0, count=20)
    assert cv2.imread(open_tub(tmp_path / "copy").images[0], cv2.IMREAD_UNCHANGED).shape == (120, 160)
    seen = []
    copy_subset(grey_tub, tmp_path / "seen", start=0, count=5, transform=lambda k, f: seen.append(f.shape) or f)
    assert seen == [(120, 160, 3)] * 5


def test_the_model_and_its_card_say_grey_and_the_car_takes_grey_frames_as_offline(grey_model, grey_tub, real_frames):
    """The same PCC live as offline, frame by frame, from the camera's HxW frames."""
    import cv2
    from donkey_latref.offline.export import read_metadata
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.onboard.detector import AnomalyDetector
    det, folder, onnx = grey_model
    saved = json.loads((folder / "config.json").read_text())
    assert (saved["source_depth"], saved["format_version"]) == (1, 2)     # a package without grey cameras refuses it
    meta = read_metadata(onnx)
    assert meta["latref.camera_depth"] == "1" and meta["latref.card_version"] == "2"
    part = AnomalyDetector(str(onnx), camera_size=(160, 120, 1), providers=["CPUExecutionProvider"])
    index = open_tub(grey_tub)
    camera = [cv2.imread(p, cv2.IMREAD_UNCHANGED) for p in index.images[:20]]
    live = [part.score(f)["pcc"] for f in camera]
    offline = det.score_samples(np.stack([det.contract.resize(np.repeat(f[:, :, None], 3, axis=2)) for f in camera]))
    assert np.allclose(live, offline, atol=1e-4)
    assert part.score(camera[0][:, :, None])["pcc"] == pytest.approx(live[0], abs=1e-6)   # HxWx1 too
    # donkeycar 4.5's float grey frame: the bytes its Tub records of it
    frame = _grey(real_frames[0])
    assert part.score(frame)["pcc"] == pytest.approx(part.score(np.uint8(frame))["pcc"], abs=1e-6)


def test_one_model_sees_one_kind_of_camera(grey_model, grey_tub, small_tub, model_dir, detector_onnx, real_frames,
                                           tmp_path, caplog):
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.training import TrainConfig
    from donkey_latref.onboard.detector import AnomalyDetector
    from donkey_latref.onboard.runner import OnboardModelError
    _, _, grey_onnx = grey_model
    with pytest.raises(OnboardModelError, match=r"RGB \(3-channel\) frames; detector.onnx was fitted on a grayscale "
                                                r"camera's tubs: set IMAGE_DEPTH = 1"):
        AnomalyDetector(str(grey_onnx), camera_size=(160, 120, 3), providers=["CPUExecutionProvider"])
    # a camera that ignores IMAGE_DEPTH: each frame of the other kind gets no result, the loop goes on
    part = AnomalyDetector(str(grey_onnx), camera_size=(160, 120, 1), providers=["CPUExecutionProvider"])
    with caplog.at_level(logging.WARNING):
        assert part.run(real_frames[0], 0.3)[0] is None
        assert part.run(np.uint8(_grey(real_frames[0])), 0.3)[0] is not None
        assert part.run(np.zeros((160,), np.uint8), 0.3)[0] is None            # no image at all
    said = caplog.text
    assert "the camera gives RGB (3-channel) frames; detector.onnx was fitted on a grayscale camera's tubs and " \
           "IMAGE_DEPTH = 1 says so, but the camera hands on other frames" in said
    assert "frame has shape (160,); latref needs HxWx3 (RGB) or HxW (grey)" in said
    rgb_part = AnomalyDetector(str(detector_onnx), camera_size=(160, 120, 3), providers=["CPUExecutionProvider"])
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        assert rgb_part.run(np.uint8(_grey(real_frames[0])), 0.3)[0] is None
        assert rgb_part.run(real_frames[0], 0.3)[0] is not None
    assert "the camera gives grey (1-channel) frames; detector.onnx was fitted on an RGB camera's tubs" in caplog.text
    # offline: tubs of both kinds are never fitted together, nor scored by the other kind's model
    with pytest.raises(LatrefError, match="grey_tub is a grayscale camera's and train_tub an RGB camera's: one model "
                                          "sees one kind of camera"):
        pipeline.fit([grey_tub, small_tub], LatrefDetector(train=TrainConfig(epochs=1, threads=1)), progress=False)
    with pytest.raises(LatrefError, match="is a grayscale camera's tub but the model was fitted on an RGB camera's"):
        pipeline.score([grey_tub], LatrefDetector.load(model_dir), progress=False)
    from donkey_latref.offline.pilot_training import PilotConfig, train_pilot_tubs
    with pytest.raises(LatrefError, match="grey_tub is a grayscale camera's and train_tub an RGB camera's"):
        train_pilot_tubs([grey_tub, small_tub], tmp_path / "p.onnx", PilotConfig(epochs=1, threads=1), progress=False)
    assert not (tmp_path / "p.onnx").exists()


def test_a_stray_frame_of_the_other_kind_is_unscored_and_a_grey_jpeg_is_no_unreadable_one(grey_tub, tmp_path):
    import shutil
    import cv2
    from PIL import Image
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.frame_cache import build_or_load
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.onboard.train_filter import image_unloadable
    from donkey_latref.sidecar import sidecar_dir
    tub = tmp_path / "grey"
    shutil.copytree(str(grey_tub), str(tub), ignore=shutil.ignore_patterns("latref"))
    index = open_tub(tub)
    grey = cv2.imread(index.images[5], cv2.IMREAD_UNCHANGED)
    cv2.imwrite(index.images[5], cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))        # one RGB frame in a grey tub
    Image.fromarray(grey).convert("P").save(index.images[6], format="PNG")   # a palette: neither
    cache = build_or_load(index, FrameContract(), sidecar_dir(tub), progress=False)
    assert cache.source_depth == 1 and np.flatnonzero(~cache.valid).tolist() == [5, 6]
    assert cache.problems[5] == "an RGB frame, the tub's camera is grayscale"
    assert cache.problems[6] == "a P image, neither RGB nor grey"
    assert image_unloadable(index.images[0], depth=None) is None                 # latref's own reading
    assert image_unloadable(index.images[0]) == "a L image, not RGB"            # an RGB car's donkey train
    assert image_unloadable(index.images[0], depth=1) is None                    # a grey car's
    assert image_unloadable(index.images[6], depth="3") == "a P image, not RGB"


def test_the_tubs_camera_is_the_one_of_the_records_the_owner_kept(grey_tub, tmp_path):
    """Two thirds of the records, in colour, deleted by the owner: the tub is still the grey camera's."""
    import shutil
    import cv2
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.frame_cache import build_or_load
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.sidecar import sidecar_dir
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.tub_v2 import Tub
    tub = tmp_path / "grey"
    shutil.copytree(str(grey_tub), str(tub), ignore=shutil.ignore_patterns("latref"))
    index = open_tub(tub)
    for image in index.images[:200]:
        cv2.imwrite(image, cv2.cvtColor(cv2.imread(image, cv2.IMREAD_UNCHANGED), cv2.COLOR_GRAY2BGR))
    before = build_or_load(open_tub(tub), FrameContract(), sidecar_dir(tub), progress=False)
    assert before.source_depth == 3 and before.valid[:200].all() and not before.valid[200:].any()
    writer = Tub(str(tub))
    writer.delete_records(list(range(200)))               # the owner deletes them after a first clean
    writer.close()
    cache = build_or_load(open_tub(tub), FrameContract(), sidecar_dir(tub), progress=False)
    assert cache.reused                                   # judged again on the live records, not re-decoded
    assert cache.source_depth == 1 and cache.valid[200:].all() and not cache.valid[:200].any()
    assert cache.problems[0] == "an RGB frame, the tub's camera is grayscale"


def test_a_grey_car_tags_live_and_donkey_train_leaves_the_tags_out(car_template, grey_model, grey_tub, grey_replay,
                                                                   tmp_path):
    """The template car at IMAGE_DEPTH = 1 over a grey replay (donkeycar's ImageListCamera hands on the
    one-channel JPEGs as HxW arrays), with a grey detector and a grey pilot; then donkeycar's TubDataset
    at that car's config reads the tub it recorded, without the tagged records."""
    from donkey_latref.offline.pilot_training import PilotConfig, train_pilot_tubs
    from donkey_latref.offline.export import read_metadata
    from tests.onboard.test_template import _create_car, _drive, _left_out_by_rules, _records
    _, _, detector = grey_model
    pilot, _ = train_pilot_tubs([grey_tub], tmp_path / "pilot.onnx", PilotConfig(epochs=1, threads=1), progress=False)
    assert read_metadata(pilot)["latref.camera_depth"] == "1"
    car = _create_car(tmp_path / "greycar", CAMERA_TYPE="IMAGE_LIST", IMAGE_DEPTH=1,
                      PATH_MASK=str(grey_replay / "images" / "*.jpg"), MAX_LOOPS=200, DRIVE_LOOP_HZ=200,
                      LATREF_MODEL_PATH=str(detector), LATREF_PILOT_PATH=str(pilot),
                      LATREF_WINDOW=20, LATREF_MIN_FRAMES=10, LATREF_SIGNALS="pcc,sharpness,static",
                      WEB_INIT_MODE="local", RECORD_DURING_AI=True)
    proc = _drive(car)
    assert proc.returncode == 0 and "Traceback" not in proc.stdout, proc.stdout[-4000:]
    assert "no result" not in proc.stdout and "ContractError" not in proc.stdout, proc.stdout[-4000:]
    records = _records(car / "data")
    assert len(records) == 200
    assert all(isinstance(r.get("latref/pcc"), float) for r in records)
    assert all(isinstance(r.get("pilot/angle"), float) for r in records)
    tagged = [r["_index"] for r in records if r.get("latref/anomaly") is True]
    assert len(tagged) >= 20 and min(tagged) >= OCCLUDED[0] - 1      # the wall, never before it
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar as dk
        from donkeycar.pipeline.types import TubDataset
    cfg = dk.load_config(str(car / "config.py"))
    assert cfg.IMAGE_DEPTH == 1
    ds = TubDataset(cfg, [str(car / "data")])
    kept = [r.underlying["_index"] for r in ds.get_records()]
    first = ds.get_records()[0].image()
    ds.close()
    assert first.shape == (120, 160, 1)           # donkey train reads the car's one-channel frames
    ruled = _left_out_by_rules(records)
    assert kept == [r["_index"] for r in records if r.get("latref/anomaly") is not True and r["_index"] not in ruled]
