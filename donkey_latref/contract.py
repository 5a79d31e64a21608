"""The one frame pre-processing contract shared by training, export and the car.

A camera frame is uint8 HxWx3 RGB (what donkeycar's cameras put in
``cam/image_array``), or a grayscale camera's uint8 HxW (``IMAGE_DEPTH = 1``),
which every model sees as R = G = B (``as_rgb``, offline and on the car; a
model's card says which camera it was fitted on). The model sees float32 NCHW in [0, 1] at
``height x width``, resized with ``cv2.INTER_AREA``. Every model file carries
its contract; a part refuses a model whose contract it does not know, so a
camera and a model can never silently disagree.

Python 3.6-safe (no dataclasses, no f-strings with '=', no walrus).
"""
import json
import math

import numpy as np

from donkey_latref.errors import LatrefError

CONTRACT_VERSION = 1
CHANNEL_ORDER = "RGB"
SCALE = 1.0 / 255.0
INTERPOLATION = "INTER_AREA"
LAYOUT = "NCHW"


#: the camera depths a model is fitted on: RGB (3), or a grayscale camera's one channel (1)
CAMERA_DEPTHS = (1, 3)


class ContractError(LatrefError, ValueError):
    """A frame or model does not match the pre-processing contract."""


def frame_depth(frame):
    """The channels of a camera frame: 1 for HxW or HxWx1, else its third axis (None: not an image)."""
    shape = getattr(frame, "shape", ())
    if len(shape) == 2:
        return 1
    return shape[2] if len(shape) == 3 else None


def as_rgb(frame):
    """A grayscale camera's HxW (or HxWx1) frame as uint8 HxWx3 with R = G = B; an RGB frame as it is.
    One channel copied three times loses nothing and guesses nothing: what a model fitted on a
    grayscale camera's tubs sees, offline and on the car. An older donkeycar's ``rgb2gray`` hands on float
    grey levels in [0, 255]: they become the bytes its Tub records of them (``np.uint8``)."""
    if frame_depth(frame) != 1:
        return frame
    gray = frame.reshape(frame.shape[:2])
    if gray.dtype != np.uint8 and gray.dtype.kind == "f":
        gray = np.clip(np.nan_to_num(gray), 0, 255).astype(np.uint8)
    if gray.dtype != np.uint8 or gray.size == 0:
        return np.repeat(gray[:, :, None], 3, axis=2)           # refused as it is by check_frame
    import cv2  # lazy, as the resize's: 3 us a 160x120 frame where numpy's repeat takes 50
    return cv2.cvtColor(np.ascontiguousarray(gray), cv2.COLOR_GRAY2RGB)


def checked_version(value):
    """A frame-contract version as an int; ContractError when it is not a whole number >= 1, or
    is newer than this package knows (that model needs a newer donkey-latref)."""
    number = None
    if not isinstance(value, bool):                # JSON's true is no version
        try:
            number = float(value)
        except OverflowError:                      # an int beyond a float: a (far) newer one
            number = float("inf")
        except (TypeError, ValueError):
            pass
    if number is not None and number > CONTRACT_VERSION and (
            not math.isfinite(number) or number == int(number)):    # 2, 2.0, "2", 10**400, inf
        shown = "%d" % number if math.isfinite(number) else str(value)
        shown = shown if len(shown) <= 20 else shown[:17] + "..."
        raise ContractError("model uses frame contract v%s but this donkey-latref knows up to v%d; upgrade "
                            "donkey-latref" % (shown, CONTRACT_VERSION))
    if number is None or not number >= 1 or number != int(number):
        raise ContractError("frame contract version %r is not a whole number >= 1; re-export the model" % (value,))
    return int(number)


#: two camera sizes within 2% of one aspect ratio are one camera, resized (the car refuses others)
ASPECT_TOLERANCE = 0.02


def same_aspect(size, other):
    """Whether two (width, height) camera sizes share one aspect ratio within ``ASPECT_TOLERANCE``."""
    return abs(float(size[0]) / size[1] - float(other[0]) / other[1]) <= ASPECT_TOLERANCE * float(other[0]) / other[1]


class FrameContract(object):
    """Resize + scale + layout of one frame, versioned.

    Args:
        width, height: model input size in pixels.
        channels: 3 (RGB): the model's input. A grayscale camera's frames reach it as R = G = B
            (``as_rgb``); the model card, not the contract, says which camera it was fitted on.
        version: contract version the model was trained with.
    """

    def __init__(self, width=64, height=64, channels=3, version=CONTRACT_VERSION):
        self.width = int(width)
        self.height = int(height)
        self.channels = int(channels)
        self.version = checked_version(version)
        if self.channels != 3:
            raise ContractError("latref models take 3-channel RGB frames, got channels=%d" % self.channels)
        if self.width < 8 or self.height < 8:
            raise ContractError("model input %dx%d is too small" % (self.width, self.height))
        self._resizers = {}   # (camera height, width) -> AreaResize

    # -- serialisation -------------------------------------------------
    def to_dict(self):
        return {"version": self.version, "width": self.width, "height": self.height,
                "channels": self.channels, "channel_order": CHANNEL_ORDER,
                "scale": SCALE, "interpolation": INTERPOLATION, "layout": LAYOUT}

    def to_json(self):
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d):
        """The contract a model was saved with. Its version is read first: a newer contract
        says "upgrade", whatever else it changed. Then every field this version fixes must be
        this package's (a model fed other pixels than it was trained on is refused, not guessed)."""
        version = checked_version(d.get("version", CONTRACT_VERSION))
        if d.get("channel_order", CHANNEL_ORDER) != CHANNEL_ORDER:
            raise ContractError("model expects channel order %r, cameras give RGB" % d.get("channel_order"))
        scale = d.get("scale", SCALE)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not abs(float(scale) - SCALE) <= 1e-12:
            raise ContractError("model expects pixels scaled by %r; this donkey-latref scales them by 1/255" % (scale,))
        for key, ours in (("interpolation", INTERPOLATION), ("layout", LAYOUT)):
            if d.get(key, ours) != ours:
                raise ContractError("model expects %s %r; this donkey-latref gives %s" % (key, d.get(key), ours))
        return cls(width=d["width"], height=d["height"], channels=d.get("channels", 3), version=version)

    @classmethod
    def from_json(cls, text):
        try:
            d = json.loads(text)
            if not isinstance(d, dict):
                raise TypeError("not a JSON object")
            return cls.from_dict(d)
        except ContractError:
            raise
        except (ValueError, KeyError, TypeError) as exc:
            raise ContractError("unreadable frame contract: %s" % exc)

    def __eq__(self, other):
        return isinstance(other, FrameContract) and self.to_dict() == other.to_dict()

    def __repr__(self):
        return "FrameContract(width=%d, height=%d, version=%d)" % (self.width, self.height, self.version)

    # -- the maths -------------------------------------------------------
    def check_frame(self, frame):
        """Raise ContractError unless ``frame`` is a uint8 HxWx3 array."""
        if frame is None:
            raise ContractError("no frame (camera not ready)")
        if not isinstance(frame, np.ndarray):
            raise ContractError("frame is %s, not a numpy array" % type(frame).__name__)
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise ContractError("frame has shape %s; latref needs HxWx3 RGB" % (frame.shape,))
        if frame.dtype != np.uint8:
            raise ContractError("frame dtype is %s, expected uint8" % frame.dtype)

    def resize(self, frame):
        """uint8 HxWx3 -> uint8 height x width x 3 (no-op when already that size)."""
        self.check_frame(frame)
        if frame.shape[0] == self.height and frame.shape[1] == self.width:
            return frame
        return self._resizer(frame)(frame)

    def prepare(self, frame):
        """One camera frame -> (uint8 frame at model size, float32 1x3xHxW model input), in one pass.

        The same values as ``resize`` then ``to_tensor``; the car needs both (the
        image signals read the small frame) and this skips a round trip through uint8."""
        self.check_frame(frame)
        resizer = None
        if frame.shape[0] != self.height or frame.shape[1] != self.width:
            resizer = self._resizer(frame)
        if resizer is None or not resizer.fast:
            small = resizer(frame) if resizer is not None else frame
            return small, self.to_tensor(small[None])
        rounded = resizer.rounded(frame)                       # integer values, float32 HxWx3
        x = np.empty((1, 3, self.height, self.width), np.float32)
        np.multiply(rounded.transpose(2, 0, 1), np.float32(SCALE), out=x[0])
        return rounded.astype(np.uint8), x

    def _resizer(self, frame):
        key = frame.shape[:2]
        resizer = self._resizers.get(key)
        if resizer is None:
            resizer = self._resizers[key] = AreaResize(frame.shape[0], frame.shape[1], self.height, self.width)
        return resizer

    def to_tensor(self, frames_u8):
        """uint8 NxHxWx3 (already at model size) -> float32 Nx3xHxW in [0, 1]."""
        arr = np.asarray(frames_u8)
        if arr.ndim == 3:
            arr = arr[None]
        if arr.shape[1:] != (self.height, self.width, 3):
            raise ContractError("batch has frame shape %s, contract says %dx%dx3"
                                % (arr.shape[1:], self.height, self.width))
        out = arr.astype(np.float32) * np.float32(SCALE)
        return np.ascontiguousarray(out.transpose(0, 3, 1, 2))

    def preprocess(self, frame):
        """One camera frame (any size) -> float32 1x3xHxW, the model's input."""
        return self.prepare(frame)[1]


def _area_weights(n_in, n_out):
    """Row j: the share of input pixel k in output pixel j under area averaging (n_in >= n_out)."""
    scale = float(n_in) / n_out
    weights = np.zeros((n_out, n_in))
    for j in range(n_out):
        lo, hi = j * scale, (j + 1) * scale
        for k in range(int(math.floor(lo)), min(n_in, int(math.ceil(hi)))):
            weights[j, k] = (min(hi, k + 1) - max(lo, k)) / scale
    return weights


class AreaResize(object):
    """``cv2.resize(..., INTER_AREA)`` of uint8 HxWx3 frames to one size, about twice as fast on the car.

    Area averaging is linear and separable, and its weights repeat every
    in/gcd(in, out) input pixels: 160 -> 64 is 32 copies of a 5 -> 2 block,
    120 -> 64 is 8 copies of 15 -> 8. Two small float32 matrix products do
    the work cv2's general fractional path does pixel by pixel (70-100 us for
    a 160x120 frame on the bench machine; 40-55 us here - docs/research/2026-12-19-clean-speed.md).
    Same weights and round-half-even as cv2, in another summation order: a
    value that sits on a rounding tie can come out one level apart. None did
    in 700 frames of the shared tubs or in uniform noise at 160x120 -> 64x64,
    224x224 or 320x240 -> 64x64; 0.08% of noise values at 160x120 -> 48x32.
    Offline and the car both resize here, so they always agree with each
    other. cv2 itself takes the rest: an axis that shrinks by a whole factor
    (cv2 has a fast path there, with its own rounding of halves), blocks
    longer than MAX_BLOCK, and frames that would grow.
    """

    MAX_BLOCK = 64   # input pixels per repeating block; beyond it cv2's own path is as fast

    def __init__(self, in_h, in_w, out_h, out_w):
        self.in_h, self.in_w, self.out_h, self.out_w = int(in_h), int(in_w), int(out_h), int(out_w)
        gy, gx = math.gcd(self.in_h, self.out_h), math.gcd(self.in_w, self.out_w)
        self._gy, self._gx = gy, gx
        self.fast = (self.in_h > self.out_h and self.in_w > self.out_w
                     and self.in_h % self.out_h != 0 and self.in_w % self.out_w != 0
                     and self.in_h // gy <= self.MAX_BLOCK and self.in_w // gx <= self.MAX_BLOCK)
        if self.fast:
            wx = _area_weights(self.in_w // gx, self.out_w // gx)            # (out block, in block)
            self._kx = np.kron(wx.T, np.eye(3)).astype(np.float32)           # RGB interleaved: (3 in, 3 out)
            self._wy = _area_weights(self.in_h // gy, self.out_h // gy).astype(np.float32)

    def __call__(self, frame):
        """uint8 in_h x in_w x 3 -> uint8 out_h x out_w x 3."""
        if not self.fast:
            import cv2  # lazy: keeps `import contract` cheap
            return cv2.resize(frame, (self.out_w, self.out_h), interpolation=cv2.INTER_AREA)
        return self.rounded(frame).astype(np.uint8)

    def rounded(self, frame):
        """The fast path before the cast: float32 out_h x out_w x 3 holding the uint8 values."""
        x = np.ascontiguousarray(frame).reshape(self.in_h * self._gx, -1).astype(np.float32)
        x = np.dot(x, self._kx).reshape(self._gy, self.in_h // self._gy, self.out_w * 3)
        x = np.matmul(self._wy, x).reshape(self.out_h, self.out_w, 3)
        return np.rint(x, out=x)
