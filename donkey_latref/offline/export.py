"""Export what was trained, with its calibration: CAE + PCC -> one ONNX file for the car.

The exported graph is the scoring forward used offline (``CAE`` then
``batch_pcc``, its pixels weighed as the model's ``pcc_pixels`` says), so the
car computes the same PCC the tub scores were made with. Its frame contract,
offline threshold, filter window, calibration and model id travel as the model
card in the ONNX ``metadata_props`` (``donkey_latref.model_card``: every key,
its writer and its reader); the car's runner reads it and refuses a model that
does not fit the camera.

The file targets the oldest runtime a car has: onnxruntime 1.10 on a Jetson
Nano (JetPack 4.6, Python 3.6) reads ONNX opset <= 15 and IR <= 8; we write
opset 13 and IR 7.

``int8=True`` (what ``latref export`` writes unless ``--weights float32``)
stores the two fully connected layers' weights as int8 (onnxruntime's
dynamic quantization): they are 8 MB of the
model's 8.4 and the car reads them once per frame, so a memory-bound CPU
(a Pi, a Nano without CUDA) runs them faster. Still opset 13 / IR 7 with
standard operators (DynamicQuantizeLinear, MatMulInteger); the PCC moves by
up to about 1e-3 and the live tags not at all (docs/car.md measures both).
The library functions take ``int8`` as given (default False); the CLI passes
``defaults.EXPORT_WEIGHTS``.
"""
import contextlib
import io
import logging
import os
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from donkey_latref import __version__, model_card
from donkey_latref.contract import CONTRACT_VERSION, FrameContract, same_aspect
from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import atomic_write, temp_beside
from donkey_latref.offline.model import batch_pcc
from donkey_latref.offline.estimator import SPOTS_BASELINE_FILE, STATIC_BASELINE_FILE
from donkey_latref.onboard.image_signals import encode_map, uses_static_maps

logger = logging.getLogger(__name__)

OPSET = 13
IR_VERSION = 7
INPUT_NAME = "image"


class ScoringGraph(nn.Module):
    """x (N,3,H,W) in [0,1] -> (reconstruction, pcc): what the car runs. ``weights``: each pixel's
    weight in the PCC (``LatrefDetector.pixel_weights_``), a constant of the graph; None: every pixel
    the same (the paper's). The torch stand-ins for the car (parity, latency) run this too."""

    def __init__(self, cae, weights=None):
        super().__init__()
        self.cae = cae
        self.register_buffer("weights", None if weights is None else torch.as_tensor(np.asarray(weights, np.float32)))

    @classmethod
    def of(cls, detector):
        return cls(detector.model_, detector.pixel_weights_)

    def forward(self, x):
        rec, _ = self.cae(x)
        return rec, batch_pcc(x, rec, self.weights)


def export_module(module, contract: FrameContract, out, output_names, card, int8=False):
    """torch module -> ONNX at opset 13 / IR 7 with its model card (``card``: the keyword arguments of
    ``model_card.to_metadata`` beyond the contract and outputs; ``int8``: see ``quantize_int8``); returns
    the path. ``out`` is replaced in one rename once the whole model is written (``save_onnx``)."""
    import onnx
    module = module.eval()
    dummy = torch.zeros(1, 3, contract.height, contract.width)
    dynamic = {name: {0: "batch"} for name in [INPUT_NAME] + list(output_names)}
    graph = io.BytesIO()                  # in memory: nothing is written to ``out`` before the whole model
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation notice
        torch.onnx.export(module, (dummy,), graph, input_names=[INPUT_NAME], output_names=list(output_names),
                          opset_version=OPSET, dynamic_axes=dynamic, do_constant_folding=True, dynamo=False)
    model = onnx.load_model_from_string(graph.getvalue())
    model.producer_name = "donkey-latref"
    model.producer_version = __version__
    metadata = model_card.to_metadata(contract=contract, outputs=output_names, **card)
    if int8:
        return quantize_int8(out, model, metadata)
    return _save_for_the_car(model, metadata, out, "exporter")


def save_onnx(model, out):
    """Write an ONNX model over ``out`` atomically (``fsutil.atomic_write``): an export cut off by a kill,
    Ctrl-C or a full disk leaves the owner's previous model, never a stub or a model without latref's
    metadata. A link named ``out`` stays a link: the file it points to is replaced."""
    out = Path(out)
    if not out.parent.exists():
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise LatrefError("cannot write %s: %s" % (out, exc.strerror or exc))
    atomic_write(os.path.realpath(str(out)), model.SerializeToString())
    return out


def _save_for_the_car(model, metadata, out, writer):
    """Refuse opsets the car cannot read, clamp the IR version, set the metadata, check and save."""
    import onnx
    opsets = {o.domain or "ai.onnx": o.version for o in model.opset_import}
    if opsets.get("ai.onnx", 0) > OPSET or any(d != "ai.onnx" for d in opsets):
        raise LatrefError("%s wrote opsets %s; the car needs ai.onnx <= %d only" % (writer, opsets, OPSET))
    model.ir_version = min(int(model.ir_version), IR_VERSION)
    del model.metadata_props[:]
    for key in sorted(metadata):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, str(metadata[key])
    onnx.checker.check_model(model)
    return save_onnx(model, out)


def source_size_of(tub_paths, sample=25):
    """'WxH' of the camera frames of ``tub_paths``: the most common size of up to ``sample``
    readable jpgs of each tub, or None. For models fitted before the fit recorded it
    (``source_size`` in config.json); an odd or broken first frame does not decide it."""
    import cv2
    sizes = {}
    for tub in tub_paths or []:
        folder = Path(tub, "images")
        if not folder.is_dir():
            continue
        seen = 0
        for img in sorted(folder.glob("*.jpg"))[:4 * sample]:
            if not img.is_file():
                continue                   # a FIFO named like an image would block the read
            frame = cv2.imread(str(img), cv2.IMREAD_UNCHANGED)
            if frame is None or frame.ndim != 3:
                continue
            key = "%dx%d" % (frame.shape[1], frame.shape[0])
            sizes[key] = sizes.get(key, 0) + 1
            seen += 1
            if seen >= sample:
                break
    return max(sizes, key=sizes.get) if sizes else None


def live_signal(detector, threshold=None):
    """The decision the car makes: the model's offline signal, where its calibration allows it.

    An explicit threshold means "median PCC < threshold" (signal pcc). The fused signal
    (PCC or the image signals) needs the calibration that `latref fit` stores with the model.
    """
    wanted = detector.decision_config.signal
    if threshold is not None:
        return "pcc"
    if wanted == "fused" and not detector.calibration_:
        logger.warning("the model's offline decision is the fused signal but it has no calibration (fitted before "
                       "calibrations were stored?); the car will use the PCC threshold alone - refit to fix")
        return "pcc"
    return wanted


def quantize_int8(path, model=None, metadata=None):
    """The model with int8 fully connected weights, metadata kept, saved over ``path``: ``model`` (a
    float ModelProto with its ``metadata``) or else the model in ``path`` itself. The quantizer's
    files are temporary ones beside ``path``; ``path`` is replaced once, by the int8 model."""
    import onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic
    path = Path(path)
    if model is None:
        model = onnx.load(str(path))
        metadata = {p.key: p.value for p in model.metadata_props}
    folder = Path(os.path.realpath(str(path))).parent
    folder.mkdir(parents=True, exist_ok=True)
    src = Path(temp_beside(folder / (path.name + ".float.onnx")))
    tmp = Path(temp_beside(folder / (path.name + ".int8.onnx")))
    quiet = logging.getLogger()
    level = quiet.level
    quiet.setLevel(logging.ERROR)     # "consider pre-processing": not needed for two Gemms
    try:
        src.write_bytes(model.SerializeToString())
        quantize_dynamic(str(src), str(tmp), op_types_to_quantize=["Gemm", "MatMul"], weight_type=QuantType.QInt8)
        quantized = onnx.load(str(tmp))
    except OSError as exc:
        raise LatrefError("cannot write %s: %s" % (path, exc.strerror or exc))
    finally:
        quiet.setLevel(level)
        for leftover in (src, tmp):
            with contextlib.suppress(OSError):
                leftover.unlink()
    kept = {k: v for k, v in (metadata or {}).items() if k != "onnx.infer"}   # not the quantizer's own note
    kept[model_card.META_WEIGHTS] = "int8"
    return _save_for_the_car(quantized, kept, path, "int8 quantization")


def export_detector(detector, out, threshold=None, source_size=None, int8=False):
    """A fitted LatrefDetector -> detector .onnx (reconstruction + pcc); ``int8``: see the module docstring."""
    detector._check_fitted()
    if threshold is not None and not -1.0 <= float(threshold) <= 1.0:       # NaN too
        raise LatrefError("threshold %g is not a PCC: a Pearson correlation lies in [-1, 1]" % float(threshold))
    thr = threshold if threshold is not None else detector.threshold_
    if thr is None or not np.isfinite(thr):
        raise LatrefError("the model has no offline threshold (fit it with `latref fit`, which sets one) - or pass "
                          "--threshold")
    signal = live_signal(detector, threshold)
    contract = detector.contract
    if contract.version != CONTRACT_VERSION:
        raise LatrefError("model uses contract v%d; this donkey-latref exports v%d" % (contract.version,
                                                                                     CONTRACT_VERSION))
    if source_size is not None:
        parsed = model_card.parse_size(source_size)
        if parsed is None:
            raise LatrefError("source size must be WIDTHxHEIGHT in pixels, e.g. 160x120; got %r" % (source_size,))
        if parsed[0] < detector.contract.width or parsed[1] < detector.contract.height:
            raise LatrefError("source size %s is smaller than the model input %dx%d: frames are only ever shrunk "
                              "(the car would refuse this model)" % (source_size, detector.contract.width,
                                                                     detector.contract.height))
        trained = model_card.parse_size(detector.source_size_ or "")
        if trained is not None and not same_aspect(parsed, trained):
            raise LatrefError("source size %s is another aspect ratio than the %dx%d frames the model was fitted on: "
                              "the car would squeeze every frame of that camera; give a size of the same aspect, or "
                              "fit on that camera's tubs" % (source_size, trained[0], trained[1]))
    size = source_size or detector.source_size_ or source_size_of(detector.trained_on_)
    card = {"kind": model_card.KIND_DETECTOR, "threshold": thr, "window": detector.decision_config.window,
            "model_id": detector.model_id, "decision": signal, "decision_config": detector.decision_config.to_dict(),
            "source_size": size or None, "camera_depth": getattr(detector, "source_depth_", 3)}
    if signal == "fused":
        card["calibration"] = detector.calibration_
        if uses_static_maps(detector.calibration_):
            baseline = detector.static_baseline_
            if baseline is None:
                raise LatrefError("the model's calibration uses the static-structure signal but the model folder has "
                                  "no %s; refit it" % STATIC_BASELINE_FILE)
            card["static_baseline"] = encode_map(baseline)
            if "spots" in detector.calibration_ and detector.decision_config.spots_own_window is not None:
                spots_baseline = detector.spots_baseline_
                if spots_baseline is None:
                    raise LatrefError("the model's calibration reads the spots off a static window of their own but "
                                      "the model folder has no %s; refit it" % SPOTS_BASELINE_FILE)
                card["spots_baseline"] = encode_map(spots_baseline)
    graph = ScoringGraph.of(detector).eval()
    return export_module(graph, contract, out, ["reconstruction", "pcc"], card, int8=int8)


def export_model_dir(model_dir, out, threshold=None, source_size=None, int8=False):
    """`latref export MODEL_DIR --out detector.onnx [--weights int8|float32]` (the CLI passes ``int8``)."""
    from donkey_latref.offline.estimator import LatrefDetector
    det = LatrefDetector.load(model_dir)
    return det, export_detector(det, out, threshold=threshold, source_size=source_size, int8=int8)


def read_metadata(path):
    """{key: value} of an ONNX file's metadata_props (for tests and `latref export`'s report)."""
    import onnx
    model = onnx.load(str(path), load_external_data=False)
    return {p.key: p.value for p in model.metadata_props}
