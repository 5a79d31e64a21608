"""Cheap image signals that complement the reconstruction PCC, computed the same way on the car and offline.

What the autoencoder's PCC misses (docs/research/ has the numbers):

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
  |Laplacian| is about 1 for static structure and small for moving structure;
  minus the track's usual map (``baseline``, learned by ``latref fit``: the
  horizon and the car's own bumper are always still), box-blurred 3x3, the
  frame's maximum is the signal. Raindrops that barely change the global PCC
  raise it (Gu et al., "Removing image artifacts due to dirty camera lenses
  and thin occluders", SIGGRAPH Asia 2009, use the same temporal-average idea).
* ``spots`` - how much of that excess comes in round spots. Its maximum also
  rises for still *lines* (tape edges on a straight, a door frame while the
  car turns slowly) and misses a shower of small drops none of which is the
  frame's brightest; a drop is a disc. The blob measure of the excess (minus
  the larger eigenvalue of its Hessian at sigma 2.5 pixels, scale-normalised:
  large only where the map peaks in every direction, about 0 along a line),
  averaged over the frame's top 2% of pixels, counts several drops at once.
  It lifts the static-structure z of faint or fast-sliding drops from 1.7-3.4
  to 8-14 on the detection grid (docs/research/). It is read off a map of its
  own over the last ``SPOTS_WINDOW`` (10) frames, with a baseline of that
  window: half the 20-frame map's time resolution, so the frames beside a
  shower are not flagged with it (the same ring of Laplacians, a second sum).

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
              "tint": "both", "spots": "high"}
IMAGE_SIGNALS = ("sharpness", "brightness", "static", "warmth", "tint", "spots")
#: the signals read off the static-structure map: they need its baseline and window
STATIC_SIGNALS = ("static", "spots")
#: the name of the lens signals' summed evidence: a term of the fused decision (``decided_by``) and a
#: key of the car's calibration (offline/thresholds.lens_term)
LENS = "lens"
#: the frame's mean levels: skipped (NaN) by a decision that judges none of them
LEVEL_SIGNALS = ("brightness", "warmth", "tint")
STATIC_WINDOW = 20   # frames (1 s at 20 Hz): long enough for the scene to move, short enough to react
SPOTS_WINDOW = 10    # frames in the map the spots are read off: drops are round in half a second too
STATIC_EPS = 2.0     # gray levels per pixel: keeps flat, textureless regions from reading as "still"
SPOT_SIGMA = 2.5     # pixels at model size: the scale of the blob measure (drops 1-6 px in radius at 64x64)
SPOT_SHARE = 0.02    # the share of the frame's pixels whose blob measure is averaged


def uses_static_maps(names):
    """Whether a decision on ``names`` needs the static-structure maps (and so a baseline)."""
    return any(n in STATIC_SIGNALS for n in names)


def _gray_and_laplacian(small_u8):
    """(uint8 gray frame, float32 Laplacian). The Laplacian of the float32 copy: the same integers
    (exact in float32), cv2's uint8 -> float32 path takes 2-3 times as long."""
    import cv2
    gray = cv2.cvtColor(np.asarray(small_u8), cv2.COLOR_RGB2GRAY)
    return gray, cv2.Laplacian(gray.astype(np.float32), cv2.CV_32F)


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
    """Running ratio map of static structure over the last ``window`` frames (see the module docstring).

    The Laplacian is linear, so the Laplacian of the mean frame is the mean of
    the frames' Laplacians: the ring keeps each frame's signed and absolute
    Laplacian and the map is |sum lap| / (sum |lap| + n * eps) - one running
    sum per term and no second filter per frame. The sums hold integers (a
    uint8 frame's Laplacian is an integer in [-1020, 1020]) far below 2**24,
    so float32 keeps them exact: they never drift however long the car drives.

    ``spots_window`` (default ``window``): the spots are read off the map of the last
    that many frames, against ``spots_baseline`` (that window's usual map; ``baseline``
    when the two windows are the same) - a second running sum over the same ring.
    """

    def __init__(self, window=STATIC_WINDOW, eps=STATIC_EPS, baseline=None, spots_window=None, spots_baseline=None):
        spots_window = window if spots_window is None else spots_window
        if int(window) < 2 or int(spots_window) < 2:
            raise ValueError("the static-structure maps need windows of >= 2 frames, got %r and %r"
                             % (window, spots_window))
        self.window = int(window)
        self.spots_window = int(spots_window)
        self.eps = float(eps)
        self.baseline = None if baseline is None else np.asarray(baseline, dtype=np.float32)
        if spots_baseline is None and self.spots_window == self.window:
            spots_baseline = self.baseline
        self.spots_baseline = None if spots_baseline is None else np.asarray(spots_baseline, dtype=np.float32)
        self.clear()

    def clear(self):
        self._ring = None          # (max window, 2, H, W): signed and absolute Laplacian of the last frames
        self._sums = None          # {window: (2, H, W)}
        self._count = 0
        self._next = 0
        self.spots_map = None      # the ratio map the spots are read off (the last push)

    def push(self, laplacian):
        """Add one frame's Laplacian (float32, of the uint8 gray frame); returns the current ratio map."""
        shape = np.shape(laplacian)
        size = max(self.window, self.spots_window)
        if self._ring is None or self._ring.shape[2:] != shape:
            self._ring = np.zeros((size, 2) + tuple(shape), np.float32)
            self._sums = {w: np.zeros((2,) + tuple(shape), np.float32) for w in {self.window, self.spots_window}}
            self._count = self._next = 0
        for w, sums in self._sums.items():
            if self._count >= w:
                sums -= self._ring[(self._next - w) % size]      # the frame leaving this window
        slot = self._ring[self._next]
        slot[0] = laplacian
        np.abs(laplacian, out=slot[1])
        for sums in self._sums.values():
            sums += slot
        self._next = (self._next + 1) % size
        self._count = min(self._count + 1, size)
        ratio = self._ratio(self.window)
        self.spots_map = ratio if self.spots_window == self.window else self._ratio(self.spots_window)
        return ratio

    def _ratio(self, window):
        sums = self._sums[window]
        ratio = np.abs(sums[0])
        ratio /= sums[1] + np.float32(self.eps * min(self._count, window))
        return ratio

    def score(self, ratio_map):
        """The frame's static signal: max of the 3x3-blurred excess over the baseline (NaN without one)."""
        return self.scores(ratio_map, spots=False)[0]

    def scores(self, ratio_map, spots=True):
        """(static, spots) of one ratio map (see the module docstring); NaN without a baseline.

        The spots are read off ``spots_map`` (the last push's map of ``spots_window``
        frames; ``ratio_map`` itself when the windows are the same). They are NaN until
        that window is full: over a few frames everything is still, and a map of round
        peaks everywhere would read as a shower of drops at every start."""
        import cv2
        static = spot = float("nan")
        excess = _excess(ratio_map, self.baseline)
        if excess is not None:
            static = float(cv2.minMaxLoc(cv2.blur(excess, (3, 3)))[1])
        if spots and self._count >= self.spots_window:
            if self.spots_window != self.window:          # the spots' own map (else the static excess serves)
                excess = None if self.spots_map is None else _excess(self.spots_map, self.spots_baseline)
            elif self.spots_baseline is not self.baseline:
                excess = _excess(ratio_map, self.spots_baseline)
            if excess is not None:
                spot = spot_measure(excess)
        return static, spot

    def __len__(self):
        return self._count


def _excess(ratio_map, baseline):
    """max(0, map - baseline), or None without a baseline of the map's shape."""
    if baseline is None or baseline.shape != ratio_map.shape:
        return None
    excess = np.subtract(ratio_map, baseline)
    np.maximum(excess, np.float32(0.0), out=excess)
    return excess


def _smoothed_derivatives(n, sigma):
    """(3, n, n) operators along one axis of the half-size map: Gaussian(sigma / 2), then Sobel's
    3-tap smoothing [1, 2, 1], first and second derivative - each column the response to one unit
    pixel, read off the same cv2 calls (reflect-101 borders), so ``A @ x`` is that chain applied to ``x``."""
    import cv2
    kernels = [np.array([[1.0], [2.0], [1.0]], np.float32)] + [
        cv2.getDerivKernels(d, 0, 3, ktype=cv2.CV_32F)[0] for d in (1, 2)]
    one = np.ones((1, 1), np.float32)
    out = np.zeros((3, n, n), np.float32)
    for j in range(n):
        impulse = np.zeros((8, n), np.float32)
        impulse[:, j] = 1.0                              # every row the unit pixel j: rows stay equal
        smooth = cv2.GaussianBlur(impulse, (0, 0), 0.5 * sigma)
        for d, k in enumerate(kernels):
            out[d, :, j] = cv2.sepFilter2D(smooth, cv2.CV_32F, k, one, borderType=cv2.BORDER_REFLECT_101)[0]
    return out


_HESSIAN_OPERATORS = {}


def _hessian_operators(shape, sigma):
    """(rows, cols) for a map of ``shape``: hxx, hyy, 2 hxy of its smoothed half-size map (pyrDown
    rounds up) = cols[i] applied to rows[i] @ half."""
    key = (tuple(shape), float(sigma))
    if key not in _HESSIAN_OPERATORS:
        y, x = _smoothed_derivatives((shape[0] + 1) // 2, sigma), _smoothed_derivatives((shape[1] + 1) // 2, sigma)
        rows = np.ascontiguousarray(np.concatenate([y[0], y[2], y[1]]))          # y: smooth, d2, d1
        cols = np.stack([x[2].T, x[0].T, 2.0 * x[1].T]).astype(np.float32)       # x: d2, smooth, 2 d1
        rows.setflags(write=False)
        cols.setflags(write=False)
        _HESSIAN_OPERATORS[key] = (rows, cols)
    return _HESSIAN_OPERATORS[key]


def spot_measure(excess, sigma=SPOT_SIGMA, share=SPOT_SHARE):
    """Mean over the top ``share`` of pixels of max(0, -larger Hessian eigenvalue) x scale^2 of the
    smoothed ``excess`` map: large where the map has round peaks, about 0 along lines.

    The Hessian is that of the half-size map (pyrDown, then a Gaussian of sigma / 2: the same
    scale at a quarter of the pixels) by 3x3 Sobel derivatives. After cv2's pyrDown the rest is
    linear and separable: two matrix products with operators built once from those cv2 calls
    (equal to them within 1e-6), at half size. Few calls, because on the car each runs with the
    caches the inference has just flushed. Twice minus the larger eigenvalue is
    -(hxx + hyy) - |(hxx - hyy, 2 hxy)|."""
    import cv2
    e = np.asarray(excess, np.float32)
    rows, cols = _hessian_operators(e.shape, sigma)
    half = cv2.pyrDown(e)
    h = np.matmul((rows @ half).reshape(3, half.shape[0], half.shape[1]), cols)
    spread = cv2.magnitude(h[0] - h[1], h[2])
    blob = h[0] + h[1]
    blob += spread                               # 2 x the larger eigenvalue: < 0 at round peaks only
    np.minimum(blob, np.float32(0.0), out=blob)
    flat = blob.ravel()
    k = max(1, int(round(share * flat.size)))
    lowest = np.partition(flat, k - 1)[:k]       # the most negative: the roundest peaks
    mean = lowest.sum() / np.float32(k)          # = lowest.mean(), without its 5 us of overhead
    scale = 0.5 * sigma
    return -0.5 * float(mean) * scale * scale


class FrameSignals(object):
    """sharpness, brightness, static, warmth, tint and spots of each frame of one camera stream, in order.

    Args:
        static_baseline: the track's usual static-structure map (from ``latref fit``);
            None leaves ``static`` NaN (unknown), and ``spots`` too when they share a window.
        static_window: frames in the static signal's running mean.
        static: False skips the static-structure maps (``static`` and ``spots`` are then
            NaN), for a decision that does not use them - they are most of the per-frame cost.
        spots: False skips the blob measure alone (``spots`` NaN), for a model calibrated
            before it existed.
        spots_window, spots_baseline: the map the spots are read off and its usual map
            (default: the static signal's own; models fitted before the spots had a window
            of their own).
        levels: False skips the frame's mean levels (``brightness``, ``warmth`` and ``tint``
            NaN), for a decision that does not use them: on the car every call costs.

    ``last_gray`` is the last frame's uint8 gray image, for the physical rules to share.
    """

    def __init__(self, static_baseline=None, static_window=STATIC_WINDOW, static=True, spots=True,
                 spots_window=None, spots_baseline=None, levels=True):
        self.static = StaticStructure(static_window, baseline=static_baseline, spots_window=spots_window,
                                      spots_baseline=spots_baseline) if static else None
        self.spots = bool(spots)
        self.levels = bool(levels)
        self.last_ratio_map = None
        self.last_gray = None
        if self.static is not None and self.spots and self.static.spots_baseline is not None:
            _hessian_operators(self.static.spots_baseline.shape, SPOT_SIGMA)   # at start-up, not mid-drive

    @property
    def last_spots_map(self):
        """The last frame's map of the spots window (the static map itself when the windows are the same)."""
        return None if self.static is None or self.last_ratio_map is None else self.static.spots_map

    def __call__(self, small_u8):
        """uint8 HxWx3 RGB at model size -> {"sharpness", "brightness", "static", "warmth", "tint", "spots"}."""
        import cv2
        gray, lap = _gray_and_laplacian(small_u8)
        self.last_gray = gray
        static = spots = float("nan")
        if self.static is not None:
            self.last_ratio_map = self.static.push(lap)
            static, spots = self.static.scores(self.last_ratio_map, self.spots)
        values = dict({"sharpness": sharpness_of(lap), "static": static, "spots": spots},
                      **dict.fromkeys(LEVEL_SIGNALS, float("nan")))
        if self.levels:
            red, green, blue = cv2.mean(np.asarray(small_u8))[:3]
            values.update(brightness=float(cv2.mean(gray)[0]), warmth=float(red - blue),
                          tint=float(green - 0.5 * (red + blue)))
        return values

    def clear(self):
        if self.static is not None:
            self.static.clear()
        self.last_ratio_map = None
        self.last_gray = None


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
