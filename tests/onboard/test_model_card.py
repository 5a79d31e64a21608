"""The model card: one writer and one reader of every metadata key, a version, and the car's refusal
of a card newer than it reads (one line, at start-up)."""
from pathlib import Path

import pytest

from donkey_latref import model_card
from donkey_latref.contract import FrameContract
from donkey_latref.onboard.runner import OnboardModelError, OnnxRunner

V010_ONNX = Path(__file__).resolve().parents[1] / "data" / "v0_1_0" / "detector.onnx"


def _with_metadata(src, dst, **changes):
    """A copy of ``src`` with some metadata values replaced (None removes the key)."""
    onnx = pytest.importorskip("onnx")
    model = onnx.load(str(src))
    props = dict((p.key, p.value) for p in model.metadata_props)
    for key, value in changes.items():
        props.pop(key, None) if value is None else props.__setitem__(key, value)
    del model.metadata_props[:]
    for key, value in sorted(props.items()):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(dst))
    return str(dst)


def test_what_the_writer_writes_the_reader_reads():
    contract = FrameContract(32, 24)
    cal = {"z": 4.0, "pcc": {"median": 0.8, "sigma": 0.01}}
    meta = model_card.to_metadata(model_card.KIND_DETECTOR, contract, ["reconstruction", "pcc"], "abc123",
                                  source_size="160x120", threshold=0.61234567891, window=40, decision="fused",
                                  calibration=cal, static_baseline="b64", decision_config={"window": 40})
    assert all(isinstance(v, str) for v in meta.values())
    assert meta[model_card.META_CARD_VERSION] == "1"           # an RGB camera's card: what every release reads
    assert model_card.META_SPOTS_BASELINE not in meta and model_card.META_WEIGHTS not in meta
    assert model_card.META_CAMERA_DEPTH not in meta
    card = model_card.read(meta)
    assert (card.version, card.kind, card.contract, card.outputs) == (1, "detector", contract, ["reconstruction", "pcc"])
    assert (card.model_id, card.source_size, card.weights, card.window, card.decision, card.camera_depth) == (
        "abc123", (160, 120), "float32", 40, "fused", 3)
    assert card.threshold == pytest.approx(0.61234567891, abs=1e-9) and card.calibration == cal
    assert card.static_baseline == "b64" and card.spots_baseline is None and card.decision_config == {"window": 40}


def test_a_0_1_0_card_reads_as_version_1():
    onnxruntime = pytest.importorskip("onnxruntime")
    session = onnxruntime.InferenceSession(str(V010_ONNX), providers=["CPUExecutionProvider"])
    card = model_card.read(session.get_modelmeta().custom_metadata_map)
    assert model_card.META_CARD_VERSION not in card.metadata
    assert (card.version, card.kind, card.window, card.decision, card.source_size) == (1, "detector", 100, "fused",
                                                                                      (40, 30))
    assert card.contract == FrameContract(16, 16) and 0 < card.threshold < 1 and "pcc" in card.calibration


@pytest.mark.parametrize("key, value, message", [
    (model_card.META_CARD_VERSION, "3", "newer donkey-latref (model card v3; this one reads up to v2); upgrade"),
    (model_card.META_CAMERA_DEPTH, "4", "latref.camera_depth = '4' is not 1 (a grayscale camera) or 3"),
    (model_card.META_CARD_VERSION, "two", "latref.card_version = 'two' is not a version"),
    (model_card.META_WINDOW, "wide", "latref.window = 'wide' is not a number"),
    (model_card.META_CALIBRATION, "{", "unreadable latref.calibration metadata"),
])
def test_a_card_the_car_cannot_read_stops_it_at_start_up_in_one_line(tmp_path, key, value, message):
    path = _with_metadata(V010_ONNX, tmp_path / "m.onnx", **{key: value})
    with pytest.raises(OnboardModelError, match=message.replace("(", r"\(").replace(")", r"\)")) as err:
        OnnxRunner(path, kind="detector")
    assert str(err.value).startswith(path) and "\n" not in str(err.value)


def test_a_card_without_latref_keys_is_no_latref_model(tmp_path):
    keys = [getattr(model_card, k) for k in dir(model_card) if k.startswith("META_")]
    path = _with_metadata(V010_ONNX, tmp_path / "bare.onnx", **dict((k, None) for k in keys))
    with pytest.raises(OnboardModelError, match="has no latref metadata"):
        OnnxRunner(path, kind="detector")
    with pytest.raises(OnboardModelError, match="carries no frame contract"):
        OnnxRunner(path)


def test_a_grey_cameras_card_is_version_2_and_says_so():
    """Version 2 only where it holds what version 1 cannot say: a package that knows no grey camera
    refuses the model rather than feed it RGB frames."""
    meta = model_card.to_metadata(model_card.KIND_DETECTOR, FrameContract(), ["reconstruction", "pcc"], "g1",
                                  camera_depth=1)
    assert meta[model_card.META_CARD_VERSION] == "2" and meta[model_card.META_CAMERA_DEPTH] == "1"
    card = model_card.read(meta)
    assert (card.version, card.camera_depth) == (2, 1)
    for bad in ("2", "rgb", "0"):
        with pytest.raises(model_card.ModelCardError, match="latref.camera_depth = .* is not 1"):
            model_card.read(dict(meta, **{model_card.META_CAMERA_DEPTH: bad}))
    with pytest.raises(model_card.ModelCardError, match="not 1"):
        model_card.to_metadata(model_card.KIND_PILOT, FrameContract(), ["angle"], "p", camera_depth=True)
