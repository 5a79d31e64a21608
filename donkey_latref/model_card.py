"""The model card: what a latref .onnx file says about itself, in its ONNX metadata.

Every key is here, with its one writer (``to_metadata``: `latref export` and `latref train-pilot`)
and its one reader (``read``: the car's runner and parts, `latref export`'s report). Reading needs
no onnx package: the car gets the {key: value} map from onnxruntime
(``session.get_modelmeta().custom_metadata_map``). Every value is text.

Keys of every model: ``latref.card_version`` (``CARD_VERSION``), ``latref.kind`` ("detector" or
"pilot"), ``latref.contract`` (the frame contract as JSON) and ``latref.contract_version``,
``latref.outputs`` (output names, in order), ``latref.package_version``, ``latref.model_id``,
``latref.source_size`` ("WxH" of the training camera; optional), ``latref.weights`` ("int8" when
`latref export` quantized the fully connected layers, its default; absent: float32),
``latref.camera_depth`` ("1": fitted on a grayscale camera's tubs, which the car's frames must come
from too; absent: an RGB camera's).

A detector's: ``latref.threshold`` (the offline threshold on the smoothed PCC), ``latref.window``
(the offline median window, frames), ``latref.signal`` (the offline decision: "pcc" or "fused"),
``latref.calibration`` (JSON: the fused decision's medians, sigmas and z, its physical rules),
``latref.static_baseline`` / ``latref.spots_baseline`` (``image_signals.encode_map`` of the
static-structure maps), ``latref.thresholds`` (JSON of the whole decision config, for the record).
A pilot's: ``latref.pilot_config``, ``latref.pilot_model``, ``latref.history`` (JSON).

Versions: a card of 0.1.0 has no ``latref.card_version`` and reads as version 1; a newer version is
refused in one line. A card is written at the oldest version that says all it holds: 2 only for a
grayscale camera's model (so a package that reads card versions and knows no such camera refuses
it, rather than feeding it RGB frames; 0.1.0 reads none), 1 for every other, which every release reads. The frame contract keeps a version of its own (``contract.CONTRACT_VERSION``).

Python 3.6-safe, the standard library and the frame contract only.
"""
import json

from donkey_latref import __version__
from donkey_latref.contract import ContractError, FrameContract, checked_version
from donkey_latref.errors import LatrefError

#: the newest card version this module reads (and writes, for a grayscale camera's model)
CARD_VERSION = 2
#: the version of a card without a grayscale camera: every release reads it
RGB_CARD_VERSION = 1

META_CARD_VERSION = "latref.card_version"
META_KIND = "latref.kind"
META_CONTRACT = "latref.contract"
META_CONTRACT_VERSION = "latref.contract_version"
META_OUTPUTS = "latref.outputs"
META_PACKAGE_VERSION = "latref.package_version"
META_MODEL_ID = "latref.model_id"
META_SOURCE_SIZE = "latref.source_size"
META_WEIGHTS = "latref.weights"
META_CAMERA_DEPTH = "latref.camera_depth"
META_THRESHOLD = "latref.threshold"
META_WINDOW = "latref.window"
META_DECISION = "latref.signal"            # the key 0.1.0 wrote: "signal" then meant the decision
META_CALIBRATION = "latref.calibration"
META_STATIC_BASELINE = "latref.static_baseline"
META_SPOTS_BASELINE = "latref.spots_baseline"
META_DECISION_CONFIG = "latref.thresholds"   # the key 0.1.0 wrote for the decision's config
META_PILOT_CONFIG = "latref.pilot_config"
META_PILOT_MODEL = "latref.pilot_model"
META_HISTORY = "latref.history"

KIND_DETECTOR = "detector"
KIND_PILOT = "pilot"


class ModelCardError(LatrefError):
    """A card this package cannot read; the message says why in one line."""


def parse_size(text):
    """'160x120' -> (160, 120); None for an empty, unreadable or non-positive value."""
    try:
        w, h = str(text).lower().split("x")
        w, h = int(w), int(h)
    except (ValueError, AttributeError):
        return None
    return (w, h) if w > 0 and h > 0 else None


# -- the writer -----------------------------------------------------------------------
def to_metadata(kind, contract, outputs, model_id, source_size=None, weights=None, threshold=None, window=None,
                decision=None, calibration=None, static_baseline=None, spots_baseline=None, decision_config=None,
                pilot_config=None, pilot_model=None, history=None, camera_depth=3):
    """The card of a model as {key: text}: what `latref export` and `latref train-pilot` write into
    the file's metadata. Arguments left None are left out; ``camera_depth`` 1 (a grayscale camera's
    tubs) is written, at card version 2, and 3 is not."""
    camera_depth = _depth(camera_depth)
    grey = camera_depth == 1
    out = {META_CARD_VERSION: str(CARD_VERSION if grey else RGB_CARD_VERSION), META_KIND: kind,
           META_CONTRACT: contract.to_json(), META_CONTRACT_VERSION: str(contract.version),
           META_OUTPUTS: ",".join(outputs), META_PACKAGE_VERSION: __version__, META_MODEL_ID: model_id}
    given = ((META_SOURCE_SIZE, source_size), (META_WEIGHTS, weights), (META_CAMERA_DEPTH, "1" if grey else None),
             (META_THRESHOLD, None if threshold is None else "%.9g" % float(threshold)),
             (META_WINDOW, None if window is None else str(int(window))), (META_DECISION, decision),
             (META_CALIBRATION, _json(calibration)), (META_STATIC_BASELINE, static_baseline),
             (META_SPOTS_BASELINE, spots_baseline), (META_DECISION_CONFIG, _json(decision_config)),
             (META_PILOT_CONFIG, _json(pilot_config)), (META_PILOT_MODEL, pilot_model),
             (META_HISTORY, _json(history)))
    out.update((key, str(value)) for key, value in given if value is not None)
    return out


def _depth(value):
    """A camera depth as 1 or 3; ModelCardError for anything else."""
    if value in (1, 3, "1", "3") and not isinstance(value, bool):
        return int(value)
    raise ModelCardError("%s = %r is not 1 (a grayscale camera) or 3 (RGB); re-export the model"
                         % (META_CAMERA_DEPTH, value))


def _json(value):
    return None if value is None else json.dumps(value, sort_keys=True)


# -- the reader -----------------------------------------------------------------------
class ModelCard(object):
    """A model's card, read and checked (``read``); ``metadata`` keeps every key as written.

    ``contract`` is None where the file has none; ``threshold``, ``window``, ``decision``,
    ``calibration`` and the others are None where absent (a pilot, or an older detector)."""

    def __init__(self, metadata):
        self.metadata = dict(metadata)
        self.version = _version(self.metadata.get(META_CARD_VERSION))
        get = self.metadata.get
        self.kind = get(META_KIND) or None
        self.contract = _contract(get(META_CONTRACT), get(META_CONTRACT_VERSION))
        self.outputs = [n for n in (get(META_OUTPUTS) or "").split(",") if n]
        self.package_version = get(META_PACKAGE_VERSION, "")
        self.model_id = get(META_MODEL_ID, "")
        self.source_size = parse_size(get(META_SOURCE_SIZE, ""))
        self.weights = get(META_WEIGHTS) or "float32"
        self.camera_depth = _depth(get(META_CAMERA_DEPTH) or 3)   # 1: a grayscale camera's tubs
        self.threshold = _number(self.metadata, META_THRESHOLD)
        window = _number(self.metadata, META_WINDOW)
        self.window = None if window is None else int(window)
        self.decision = get(META_DECISION) or None
        self.calibration = _parsed(self.metadata, META_CALIBRATION)
        self.static_baseline = get(META_STATIC_BASELINE) or None
        self.spots_baseline = get(META_SPOTS_BASELINE) or None
        # for the record only (the car decides without them): a damaged one reads as None
        self.decision_config = _parsed(self.metadata, META_DECISION_CONFIG, strict=False)
        self.pilot_config = _parsed(self.metadata, META_PILOT_CONFIG, strict=False)
        self.pilot_model = get(META_PILOT_MODEL) or None
        self.history = _parsed(self.metadata, META_HISTORY, strict=False)


def read(metadata):
    """The card of a model's {key: text} metadata; ModelCardError (one line) when it cannot be read:
    a newer card, a newer or unreadable frame contract, a value that is not what its key holds."""
    return ModelCard(metadata)


def _version(text):
    if text in (None, ""):
        return 1                              # 0.1.0 wrote no card version
    try:
        number = int(text)
    except ValueError:
        raise ModelCardError("%s = %r is not a version; re-export the model" % (META_CARD_VERSION, text))
    if number > CARD_VERSION:
        raise ModelCardError("the model was exported by a newer donkey-latref (model card v%d; this one reads up to "
                             "v%d); upgrade donkey-latref" % (number, CARD_VERSION))
    if number < 1:
        raise ModelCardError("%s = %r is not a version; re-export the model" % (META_CARD_VERSION, text))
    return number


def _contract(text, declared):
    if not text:
        return None
    try:
        if declared is not None:
            checked_version(declared)          # a newer one says "upgrade" before anything else
        return FrameContract.from_json(text)
    except ContractError as exc:
        raise ModelCardError(str(exc))


def _number(metadata, key):
    text = metadata.get(key, "")
    if text in ("", "None", "null"):
        return None
    try:
        return float(text)
    except ValueError:
        raise ModelCardError("metadata %s = %r is not a number; re-export the model" % (key, text))


def _parsed(metadata, key, strict=True):
    text = metadata.get(key)
    if not text:
        return None
    try:
        return json.loads(text)
    except ValueError:
        if not strict:
            return None
        raise ModelCardError("unreadable %s metadata; re-export the model" % key)
