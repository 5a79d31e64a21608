"""Shared fixtures: one small real tub, one quick detector and pilot per session (anomalib-style).

Models are made with torch (the training side); the parts under test run on
onnxruntime only. Fixtures that need ../shared skip with the reason.
"""
import contextlib
import io
import logging
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared"
TUBS = SHARED / "tubs"
SOURCE_TUB = TUBS / "tlz_vinyl_blacktape"
N_FRAMES = 300
OCCLUDED = range(150, 250)   # positions of the e2e replay tub that show a wall


def needs_shared():
    if not SOURCE_TUB.is_dir():
        pytest.skip("needs the real tubs at %s (../shared is absent)" % TUBS)


def _quiet_import_donkeycar():
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401  (prints a banner)


@pytest.fixture(scope="session")
def small_tub(tmp_path_factory):
    """300 real frames of tlz_vinyl_blacktape as a writable tub v2."""
    needs_shared()
    from donkey_latref.evaluation.tub_subset import copy_subset
    _quiet_import_donkeycar()
    dst = tmp_path_factory.mktemp("tubs") / "train_tub"
    copy_subset(SOURCE_TUB, dst, start=0, count=N_FRAMES)
    return dst


@pytest.fixture(scope="session")
def replay_tub(tmp_path_factory):
    """250 later real frames, 100 of them covered by a wall: what the e2e car replays."""
    needs_shared()
    from donkey_latref.evaluation.tub_subset import copy_subset, occlusion
    dst = tmp_path_factory.mktemp("tubs") / "replay_tub"

    def wall(k, frame):
        return occlusion(frame, seed=k) if k in OCCLUDED else frame
    copy_subset(SOURCE_TUB, dst, start=N_FRAMES, count=250, transform=wall)
    return dst


@pytest.fixture(scope="session")
def model_dir(small_tub, tmp_path_factory):
    """A detector fitted for 2 epochs (with its offline threshold) and saved."""
    pytest.importorskip("torch")
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.training import TrainConfig
    logging.getLogger("donkeycar").setLevel(logging.WARNING)
    det = LatrefDetector(train=TrainConfig(epochs=2, threads=1))
    pipeline.fit([small_tub], det, progress=False)
    return det.save(tmp_path_factory.mktemp("models") / "cae")


@pytest.fixture(scope="session")
def detector_onnx(model_dir, tmp_path_factory):
    from donkey_latref.offline.export import export_model_dir
    _, path = export_model_dir(model_dir, tmp_path_factory.mktemp("onnx") / "detector.onnx")
    return path


@pytest.fixture(scope="session")
def pilot_onnx(small_tub, tmp_path_factory):
    pytest.importorskip("torch")
    from donkey_latref.offline.pilot_training import PilotConfig, train_pilot_tubs
    path, _ = train_pilot_tubs([small_tub], tmp_path_factory.mktemp("onnx") / "pilot.onnx",
                               PilotConfig(epochs=2, threads=1), progress=False)
    return path


@pytest.fixture(scope="session")
def real_frames():
    """The first 64 camera frames (uint8 120x160x3 RGB) of the source tub, decoded like the car's camera."""
    needs_shared()
    from PIL import Image
    images = sorted((SOURCE_TUB / "images").glob("*.jpg"), key=lambda p: int(p.name.split("_")[0]))[:64]
    return [np.asarray(Image.open(str(p)).convert("RGB")) for p in images]
