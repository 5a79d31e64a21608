"""Open a latref ONNX model on the car: providers, threads, contract, checks.

Modelled on donkeycar's ``TfLite`` interpreter part: the input name and shape
come from the model file, not from config, and the frame contract travels in
the file's model card (``donkey_latref.model_card``, written by ``latref export`` /
``latref train-pilot``).
Everything that can be wrong with a model is found here, once, when the car
starts - never in the drive loop.

numpy + onnxruntime only; Python 3.6-safe (onnxruntime 1.10 API).
"""
import logging
import os
import time

import numpy as np

from donkey_latref import model_card
from donkey_latref.contract import ContractError, as_rgb, frame_depth, same_aspect
from donkey_latref.errors import LatrefError

logger = logging.getLogger(__name__)

DEFAULT_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")
#: the providers that run a model on a GPU: an int8 file's quantized layers stay on the CPU beside them
GPU_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider")


class OnboardModelError(LatrefError):
    """A model file the car cannot use; the message says why in one line."""


def _is_pair(entry):
    """Whether ``entry`` is onnxruntime's (name, {options}) pair (a tuple, or a list as JSON writes it)."""
    return isinstance(entry, (tuple, list)) and len(entry) == 2 and isinstance(entry[0], str) \
        and isinstance(entry[1], dict)


def provider_name(entry):
    """The name of one provider entry: a name, or onnxruntime's (name, options) pair."""
    if isinstance(entry, str):
        return entry
    if _is_pair(entry):
        return entry[0]
    raise OnboardModelError("execution provider %r is neither a name nor a (name, {options}) pair "
                            "(LATREF_PROVIDERS)" % (entry,))


def provider_fallbacks(wanted):
    """The provider lists to try in turn: as asked, then without TensorRT (its engine build is what
    fails most on a Jetson: a read-only trt_cache, its 1 GB workspace), then the CPU alone."""
    chain = [list(wanted)]
    names = [provider_name(p) for p in wanted]
    without_trt = [p for p, n in zip(wanted, names) if n != "TensorrtExecutionProvider"]
    if without_trt and without_trt != chain[-1]:
        chain.append(without_trt)
    if "CPUExecutionProvider" in names and [provider_name(p) for p in chain[-1]] != ["CPUExecutionProvider"]:
        chain.append([wanted[names.index("CPUExecutionProvider")]])
    return chain


def choose_providers(requested=None, available=None):
    """The requested providers (default TensorRT, CUDA, CPU) that this onnxruntime has, in order.
    One name is a list of one (``LATREF_PROVIDERS = "CPUExecutionProvider"``); an entry may be
    onnxruntime's (name, {options}) pair. A name onnxruntime does not know at all (a typo) is
    warned of, where one it knows but lacks here is skipped quietly."""
    known = None
    if available is None:
        import onnxruntime
        available = onnxruntime.get_available_providers()
        known = getattr(onnxruntime, "get_all_providers", lambda: None)()
    if isinstance(requested, str):        # one name, or several written "A,B"
        requested = [p.strip() for p in requested.split(",") if p.strip()]
    elif _is_pair(requested):
        requested = [requested]           # one (name, options) pair: a dict is never an entry of its own
    elif isinstance(requested, dict):     # {name: options}, in its order
        requested = list(requested.items())
    elif requested is not None and not isinstance(requested, (tuple, list)):
        raise OnboardModelError("execution providers must be a list of names or (name, {options}) pairs, got %r "
                                "(LATREF_PROVIDERS)" % (requested,))
    requested = [tuple(p) if isinstance(p, list) else p for p in requested] if requested \
        else list(DEFAULT_PROVIDERS)
    for entry in requested:
        name = provider_name(entry)
        if known and name not in known:
            logger.warning("latref: %r is not an onnxruntime execution provider name (they are spelt like %s); "
                           "skipped", name, ", ".join(DEFAULT_PROVIDERS))
    chosen = [p for p in requested if provider_name(p) in available]
    if not chosen:
        raise OnboardModelError("none of the execution providers %s is available in this onnxruntime (it has %s)"
                                % ([provider_name(p) for p in requested], list(available)))
    return chosen


def _provider_entry(entry, model_path):
    """A provider name, or (name, options): the car's own options where onnxruntime's defaults would
    hurt it, under any the config gives."""
    name = provider_name(entry)
    options = {}
    if name == "TensorrtExecutionProvider":
        # Building a TensorRT engine takes minutes on a Nano: cache it beside the model.
        cache = os.path.join(os.path.dirname(os.path.abspath(model_path)), "trt_cache")
        options = {"trt_engine_cache_enable": True, "trt_engine_cache_path": cache}
    if not isinstance(entry, str):
        options.update(entry[1])
    return (name, options) if options else name


class OnnxRunner(object):
    """One ONNX session with its frame contract, checked against the camera.

    Args:
        model_path: the .onnx file.
        kind: "detector" or "pilot": the model's ``latref.kind`` must match.
        providers: execution providers to try, in order (default TensorRT,
            CUDA, CPU); those this onnxruntime lacks are skipped.
        threads: intra-op threads (1 keeps one core free for the camera and loop).
        camera_size: (width, height, depth) of the camera frames, when known,
            so a model that does not fit the camera is refused at start-up.
        warmup: run one inference now, so the first drive-loop frame is not slow.

    Raises OnboardModelError (a LatrefError) with a one-line reason.
    """

    def __init__(self, model_path, kind=None, providers=None, threads=1, camera_size=None, warmup=True):
        onnxruntime = _require("onnxruntime", "pip install 'donkey-latref[car]' (on a Jetson Nano the "
                                              "onnxruntime 1.10.0 wheel or the Jetson Zoo's onnxruntime-gpu)")
        _require("cv2", "pip install 'donkey-latref[opencv]', or the system's python3-opencv (Raspberry Pi OS, "
                        "JetPack)")
        self.model_path = os.path.expanduser(str(model_path or ""))
        if not self.model_path:
            raise OnboardModelError("no model file given")
        if os.path.isdir(self.model_path):
            raise OnboardModelError("%s is a folder; give the .onnx file `latref export` (detector) or `latref "
                                    "train-pilot` (pilot) wrote" % self.model_path)
        if not os.path.isfile(self.model_path):
            raise OnboardModelError("model file %s does not exist" % self.model_path)
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = max(1, int(threads))
        options.inter_op_num_threads = 1
        options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3
        self._options = options
        self._fallbacks = provider_fallbacks(choose_providers(providers))
        self.session = self._open_session()
        self.providers = list(self.session.get_providers())
        self.threads = options.intra_op_num_threads
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        try:
            self.card = model_card.read(self.metadata)
        except model_card.ModelCardError as exc:
            raise OnboardModelError("%s: %s" % (self.model_path, exc))
        self.kind = self.card.kind
        if kind is not None and self.kind != kind:
            if not self.kind:
                raise OnboardModelError("%s has no latref metadata (make it with `latref export` or "
                                        "`latref train-pilot`)" % self.model_path)
            raise OnboardModelError("%s is a latref %s model, not a %s model; check which path goes where in the "
                                    "config" % (self.model_path, self.kind, kind))
        self.contract = self.card.contract
        if self.contract is None:
            raise OnboardModelError("%s carries no frame contract; export it with `latref export`" % self.model_path)
        self._check_input()
        self.output_names = [o.name for o in self.session.get_outputs()]
        self.model_id = self.card.model_id
        self.source_size = self.card.source_size
        self.camera_depth = self.card.camera_depth      # 1: fitted on a grayscale camera's tubs
        self._frame_shapes = {}    # a frame's shape -> None (usable) or why not: checked once per shape
        if camera_size is not None:
            self.check_camera(*camera_size)
        self.warmup_ms = None
        while warmup:
            t0 = time.perf_counter()
            failure = None
            try:
                self.run(np.zeros(self.input_shape, dtype=np.float32))
            except Exception as exc:       # e.g. CUDA out of memory on a 4 GB Nano, a TensorRT engine build
                failure = _first_line(exc)
            if failure is None:
                self.warmup_ms = (time.perf_counter() - t0) * 1000.0
                self.providers = list(self.session.get_providers())   # onnxruntime may itself have fallen back
                break
            if not self._fallbacks:
                raise OnboardModelError("%s fails its warm-up inference on %s: %s"
                                        % (self.model_path, self.providers, failure))
            logger.warning("latref: %s failed its warm-up on %s (%s); trying %s", self.model_path,
                           self.providers, failure, self._fallbacks[0])
            # out of the except block, so no traceback holds the failed session: its GPU memory goes
            # before the next provider asks for some
            self.session = None
            self.session = self._open_session()
            self.providers = list(self.session.get_providers())
        self.weights = self.card.weights
        if self.weights == "int8" and self.providers[0] in GPU_PROVIDERS:
            logger.warning("latref: %s has int8 weights (`latref export`'s default, for a CPU): on %s onnxruntime "
                           "runs its quantized layers on the CPU; `latref export MODEL_DIR --out FILE --weights "
                           "float32` keeps the whole model on the GPU", self.model_path, self.providers[0])
        logger.info("latref: %s model %s (%s weights) on %s, %d thread(s), contract %s, warm-up %s ms",
                    self.kind, self.model_id or os.path.basename(self.model_path), self.weights, self.providers[0],
                    self.threads, self.contract, "%.1f" % self.warmup_ms if self.warmup_ms is not None else "skipped")

    # -- start-up checks -------------------------------------------------
    def _open_session(self):
        """The first provider list of ``self._fallbacks`` that onnxruntime opens the model on (the
        ones tried are used up: a later failure goes on down the list)."""
        import onnxruntime
        last = None
        while self._fallbacks:
            wanted = self._fallbacks.pop(0)
            try:
                # onnxruntime's own fallback would retry on its bare CUDA/CPU list, dropping the options
                # of this one: off where it can be (1.32: enable_fallback; 1.10 ignores it), noticed below
                session = onnxruntime.InferenceSession(
                    self.model_path, self._options, providers=[_provider_entry(p, self.model_path) for p in wanted],
                    enable_fallback=0)
            except Exception as exc:  # onnxruntime raises its own Fail/InvalidProtobuf types
                if not _looks_like_onnx(self.model_path):
                    raise OnboardModelError("%s is not an ONNX model (%s)" % (self.model_path, _first_line(exc)))
                last = exc
                if self._fallbacks:
                    logger.warning("latref: %s failed on %s (%s); retrying on %s", self.model_path, wanted,
                                   _first_line(exc), self._fallbacks[0])
                continue
            if hasattr(session, "enable_fallback"):
                # back on for run(): a provider failing mid-drive moves to onnxruntime's CPU list, which
                # keeps the detector alive (without the options; the car is running by then)
                session.enable_fallback()
            first = provider_name(wanted[0])
            got = list(session.get_providers())
            if first not in got and self._fallbacks:
                # onnxruntime 1.10 fell back inside InferenceSession: go on down our own list, which keeps
                # the configured options
                logger.warning("latref: %s did not open on %s (onnxruntime fell back to %s); retrying on %s",
                               self.model_path, first, got, self._fallbacks[0])
                last = RuntimeError("did not open on %s" % first)
                session = None
                continue
            return session
        raise OnboardModelError("onnxruntime cannot load %s: %s" % (self.model_path, _first_line(last)))

    def _check_input(self):
        inputs = self.session.get_inputs()
        if len(inputs) != 1:
            raise OnboardModelError("%s has %d inputs; a latref model has one (the frame)"
                                    % (self.model_path, len(inputs)))
        self.input_name = inputs[0].name
        if inputs[0].type != "tensor(float)":
            raise OnboardModelError("%s takes %s; the frame contract gives float32" % (self.model_path, inputs[0].type))
        shape = list(inputs[0].shape)
        c = self.contract
        want = [3, c.height, c.width]
        if len(shape) != 4 or [d if isinstance(d, int) else None for d in shape[1:]] != want:
            raise OnboardModelError("%s: its input is %s but its frame contract says Nx%dx%dx%d (channels x height x "
                                    "width); the model and its contract disagree, re-export it"
                                    % (self.model_path, shape, 3, c.height, c.width))
        self.input_shape = (1, 3, c.height, c.width)

    def check_camera(self, width, height, depth=3, in_loop=False):
        """Refuse a camera whose frames this model cannot take (at start-up; each frame: check_frame,
        ``in_loop``: a frame of the drive loop, whose IMAGE_DEPTH passed start-up, so a frame of the
        other kind is the camera's own doing)."""
        depth = int(depth)
        if depth != self.camera_depth:
            name = os.path.basename(self.model_path)
            kind = "a grayscale" if self.camera_depth == 1 else "an RGB"
            if depth not in (1, 3):
                why = "latref takes RGB (IMAGE_DEPTH = 3) or grey (1) frames"
            elif in_loop:
                why = ("%s was fitted on %s camera's tubs and IMAGE_DEPTH = %d says so, but the camera hands on "
                       "other frames (a camera type that ignores IMAGE_DEPTH, or a stray frame)"
                       % (name, kind, self.camera_depth))
            else:
                why = "%s was fitted on %s camera's tubs: set IMAGE_DEPTH = %d, or fit on this camera's" % (
                    name, kind, self.camera_depth)
            raise OnboardModelError("the camera gives %s frames; %s" % (
                {1: "grey (1-channel)", 3: "RGB (3-channel)"}.get(depth, "%d-channel" % depth), why))
        width, height = int(width), int(height)
        if width < self.contract.width or height < self.contract.height:
            raise OnboardModelError("the camera gives %dx%d frames, smaller than the model input %dx%d of %s; "
                                    "the contract only shrinks frames" % (width, height, self.contract.width,
                                                                           self.contract.height, self.model_path))
        if self.source_size is not None:
            sw, sh = self.source_size
            if not same_aspect((width, height), (sw, sh)):
                raise OnboardModelError("%s was trained on %dx%d camera frames but this camera gives %dx%d (another "
                                        "aspect ratio would distort every frame); set IMAGE_W/IMAGE_H to match"
                                        % (os.path.basename(self.model_path), sw, sh, width, height))
            if (width, height) != (sw, sh):
                logger.warning("latref: %s was trained on %dx%d frames, the camera gives %dx%d (same aspect; resized)",
                               os.path.basename(self.model_path), sw, sh, width, height)

    def check_frame(self, frame):
        """Per frame: the frame as the model takes it (a grayscale camera's as R = G = B, for a model
        fitted on one), or ContractError when this model cannot take it - another kind of camera,
        smaller than the model input, or another aspect ratio than the training camera's (resizing
        would distort it). The same test as ``check_camera``, made once per distinct frame shape: a
        camera that gives other frames than IMAGE_W x IMAGE_H x IMAGE_DEPTH said (a USB webcam's own
        size) is caught too."""
        if frame is None or not isinstance(frame, np.ndarray):
            self.contract.check_frame(frame)                  # its one-line reason
        key = frame.shape
        why = self._frame_shapes.get(key, False)
        if why is False:
            depth = frame_depth(frame)
            try:
                if depth is None:
                    raise OnboardModelError("frame has shape %s; latref needs HxWx3 (RGB) or HxW (grey)" % (key,))
                self.check_camera(key[1], key[0], depth, in_loop=True)
                why = None
            except OnboardModelError as exc:
                why = str(exc)
            if len(self._frame_shapes) < 16:       # a camera has one or two sizes; never grow without bound
                self._frame_shapes[key] = why
        if why is not None:
            raise ContractError(why)
        frame = as_rgb(frame) if self.camera_depth == 1 else frame
        self.contract.check_frame(frame)
        return frame

    # -- inference -------------------------------------------------------
    def run(self, x, outputs=None):
        """float32 Nx3xHxW -> list of output arrays (``outputs``, default all, in ``output_names`` order)."""
        return self.session.run(outputs, {self.input_name: x})


def _looks_like_onnx(path):
    """A cheap check of the file's first bytes: an ONNX file is a protobuf starting with field 1 (ir_version)."""
    try:
        with open(path, "rb") as f:
            head = f.read(2)
    except OSError:
        return False
    return len(head) == 2 and head[0] == 0x08


def _require(module, how):
    """Import ``module`` for the parts, or stop the car's start-up with one line saying how to get it."""
    import importlib
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise OnboardModelError("the latref parts need %s, which does not import in this Python (%s): %s"
                                % (module, _first_line(exc), how))


def _first_line(exc):
    text = str(exc).strip()
    return text.splitlines()[0][:200] if text else type(exc).__name__
