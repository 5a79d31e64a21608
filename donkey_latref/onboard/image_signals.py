"""Cheap image signals that complement the reconstruction PCC, computed the same way on the car and offline.

What the autoencoder's PCC misses (docs/method.md has the numbers):

* ``sharpness`` - log variance of the Laplacian of the gray frame. Blur-like
  corruptions (plastic film, haze, a wall close-up) reconstruct as well as or
  better than clean frames; their loss of sharpness does not hide.
* ``brightness`` - mean gray level. A wall filling the view, a hand or a foot
  over the lens moves it far from what the track looks like, either way.
* ``warmth`` and ``tint`` - the frame's mean colour beside its gray level:
  mean red minus mean blue, and mean green minus the mean of red and blue
  (a photo editor's temperature and tint). A wooden, brick or painted wall
  close up can be as bright as the floor it hides, never the same colour
  mix as the track's view; with ``brightness`` they are the three axes of
  the frame's mean colour.
* ``static`` - structure that stays put while the scene moves. Drops and dirt
  sit on the lens: over the last ``window`` frames the scene's edges smear out
  but theirs do not. Per pixel, |Laplacian of the mean frame| / mean
  |Laplacian| is about 1 for still structure and small for moving structure;
  minus the track's usual map (``baseline``, learned by ``latref fit``: the
  horizon and the car's own bumper are always still), box-blurred 3x3, the
  frame's maximum is the signal. Raindrops that barely change the global PCC
  raise it (Gu et al., "Removing image artifacts due to dirty camera lenses
  and thin occluders", SIGGRAPH Asia 2009, use the same temporal-average idea).

All work on the frame at model size (the frame contract's resize), so they
cost tens of microseconds per frame. ``FrameSignals`` is stateful (the static
signal needs the last frames): one instance per camera stream; offline code
runs one per gap-free segment, frame by frame, so offline and live values are
the same numbers.

numpy + opencv only; Python 3.6-safe.
"""
import base64
import math

import numpy as np

#: which way each signal goes when a frame is corrupted: "low", "high" or "both" (either way)
DIRECTIONS = {"pcc": "low", "sharpness": "low", "brightness": "both", "static": "high", "warmth": "both",
              "tint": "both"}
IMAGE_SIGNALS = ("sharpness", "brightness", "static", "warmth", "tint")
STATIC_WINDOW = 20   # frames (1 s at 20 Hz): long enough for the scene to move, short enough to react
STATIC_EPS = 2.0     # gray levels per pixel: keeps flat, textureless regions from reading as "still"


def _gray_and_laplacian(small_u8):
    import cv2
    gray = cv2.cvtColor(np.asarray(small_u8), cv2.COLOR_RGB2GRAY)
    return gray, cv2.Laplacian(gray, cv2.CV_32F)


def sharpness_of(laplacian):
    import cv2
    sd = float(cv2.meanStdDev(laplacian)[1][0, 0])
    return math.log(sd * sd + 1e-3)


def frame_sharpness(small_u8):
    """log variance of the Laplacian of the gray frame, at model size."""
    return sharpness_of(_gray_and_laplacian(small_u8)[1])


def signed_z(value, median, sigma, direction):
    """Robust z oriented so that "more anomalous" is always more negative."""
    z = (value - median) / sigma
    if direction == "high":
        return -z
    if direction == "both":
        return -abs(z)
    return z


class StaticStructure(object):
    """Running ratio map of still structure over the last ``window`` frames (see the module docstring).

    The Laplacian is linear, so the Laplacian of the mean frame is the mean of
    the frames' Laplacians: the ring keeps each frame's signed and absolute
    Laplacian and the map is |sum lap| / (sum |lap| + n * eps) - one running
    sum per term and no second filter per frame. The sums hold integers (a
    uint8 frame's Laplacian is an integer in [-1020, 1020]) far below 2**24,
    so float32 keeps them exact: they never drift however long the car drives.
    """

    def __init__(self, window=STATIC_WINDOW, eps=STATIC_EPS, baseline=None):
        if int(window) < 2:
            raise ValueError("the static signal needs a window of >= 2 frames, got %r" % (window,))
        self.window = int(window)
        self.eps = float(eps)
        self.baseline = None if baseline is None else np.asarray(baseline, dtype=np.float32)
        self.clear()

    def clear(self):
        self._ring = None          # (window, 2, H, W): signed and absolute Laplacian of the last frames
        self._sums = None          # (2, H, W)
        self._count = 0
        self._next = 0

    def push(self, laplacian):
        """Add one frame's Laplacian (float32, of the uint8 gray frame); returns the current ratio map."""
        shape = np.shape(laplacian)
        if self._ring is None or self._ring.shape[2:] != shape:
            self._ring = np.zeros((self.window, 2) + tuple(shape), np.float32)
            self._sums = np.zeros((2,) + tuple(shape), np.float32)
            self._count = self._next = 0
        slot = self._ring[self._next]
        self._sums -= slot                       # the frame leaving the window (zeros while filling)
        slot[0] = laplacian
        np.abs(laplacian, out=slot[1])
        self._sums += slot
        self._next = (self._next + 1) % self.window
        self._count = min(self._count + 1, self.window)
        ratio = np.abs(self._sums[0])
        ratio /= self._sums[1] + np.float32(self.eps * self._count)
        return ratio

    def score(self, ratio_map):
        """The frame's static signal: max of the 3x3-blurred excess over the baseline (NaN without one)."""
        import cv2
        if self.baseline is None or self.baseline.shape != ratio_map.shape:
            return float("nan")
        excess = np.subtract(ratio_map, self.baseline)
        np.maximum(excess, np.float32(0.0), out=excess)
        return float(cv2.minMaxLoc(cv2.blur(excess, (3, 3)))[1])

    def __len__(self):
        return self._count


class FrameSignals(object):
    """sharpness, brightness, static, warmth and tint of each frame of one camera stream, in order.

    Args:
        static_baseline: the track's usual still-structure map (from ``latref fit``);
            None leaves ``static`` NaN (unknown).
        static_window: frames in the static signal's running mean.
        static: False skips the still-structure maps (``static`` is then NaN), for a
            decision that does not use them - they are most of the per-frame cost.
    """

    def __init__(self, static_baseline=None, static_window=STATIC_WINDOW, static=True):
        self.static = StaticStructure(static_window, baseline=static_baseline) if static else None
        self.last_ratio_map = None

    def __call__(self, small_u8):
        """uint8 HxWx3 RGB at model size -> {"sharpness", "brightness", "static", "warmth", "tint"}."""
        import cv2
        gray, lap = _gray_and_laplacian(small_u8)
        static = float("nan")
        if self.static is not None:
            self.last_ratio_map = self.static.push(lap)
            static = self.static.score(self.last_ratio_map)
        red, green, blue = cv2.mean(np.asarray(small_u8))[:3]
        return {"sharpness": sharpness_of(lap), "brightness": float(cv2.mean(gray)[0]), "static": static,
                "warmth": float(red - blue), "tint": float(green - 0.5 * (red + blue))}

    def clear(self):
        if self.static is not None:
            self.static.clear()
        self.last_ratio_map = None


def encode_map(array):
    """float32 map -> "HxW:base64" (ONNX metadata is text)."""
    a = np.ascontiguousarray(array, dtype="<f4")
    return "%dx%d:%s" % (a.shape[0], a.shape[1], base64.b64encode(a.tobytes()).decode("ascii"))


def decode_map(text):
    """The inverse of encode_map; ValueError on anything else."""
    try:
        shape, data = str(text).split(":", 1)
        h, w = [int(v) for v in shape.split("x")]
        a = np.frombuffer(base64.b64decode(data.encode("ascii")), dtype="<f4")
        return a.reshape(h, w).astype(np.float32)
    except Exception:
        raise ValueError("not an encoded map")
