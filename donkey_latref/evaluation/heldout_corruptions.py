"""Held-out camera-lens corruptions: a second family, used only to measure a detector out of sample.

These generators were written apart from the detector and from the project's own corruption
generators (modelled on the optics of a small wide-angle Pi / USB camera on a car driving an indoor
floor track, 160x120 RGB at 20 Hz). They exist to measure how the detector does on corruptions it
was never tuned on; they must never be used to choose a constant, a threshold or a model.

Each corruption sits on the lens: it does not move with the scene, and it may evolve smoothly with
``t``, the frame number since the stretch began. All sizes are fractions of the frame width, so any
frame size works; per-size masks and fields are built once and cached in the instance.

Kinds (``HELDOUT_KINDS``):

- ``fog``: condensation: veiling glare and lost contrast over most of the frame, glow around bright
  areas, mild blur; uneven (denser at the edges or in patches) and may build up over ~1 s.
- ``smudge``: a greasy fingerprint: one or two irregular blobs (15-40% of the frame) smeared along one
  direction, hazy, with bright lights streaking; the rest of the frame clean.
- ``droplets``: water drops: each an elliptical lens showing an inverted or magnified, warped bit of
  the scene, a dark rim and a specular highlight, in or out of focus; some slide, new ones land.
- ``cling``: cling film / a plastic bag over the lens: fixed wrinkles as bright streaks and dark folds,
  a crinkled warp, softening, uneven haze and a colour cast.
- ``finger``: an out-of-focus finger or dark object over one edge or corner (10-35% of the frame): a
  dark, very blurred lobe with a soft edge that trembles slightly; the rest clean.

Use ``random_heldout(kind, seed)`` for a corruption of one kind with drawn parameters, then
``corruption.apply(frame, t)`` on uint8 HxWx3 RGB frames; ``repr`` gives every parameter (for a
benchmark's metadata). ``SmudgeCorruption.mask``, ``FingerCorruption.coverage_mask`` and
``DropletsCorruption.landings`` say where and when the lens is affected. Python 3.6-safe; numpy +
OpenCV only.
"""
import math
import numbers

import cv2
import numpy as np

from donkey_latref.errors import LatrefError

HELDOUT_KINDS = ("fog", "smudge", "droplets", "cling", "finger")

_MIN_SIDE = 16
# Constants mixed into the seeds, so this family's draws share no stream with any other generator.
_DRAW_SALT = 7717
_GEOMETRY_SALT = {"fog": 101, "smudge": 202, "droplets": 303, "cling": 404, "finger": 505}


# --------------------------------------------------------------------------------------------------
# validation


def _number(name, value, lo, hi):
    """A finite real number in [lo, hi], as float; LatrefError otherwise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise LatrefError("%s must be a number, got %r" % (name, value))
    value = float(value)
    if not math.isfinite(value) or value < lo or value > hi:
        raise LatrefError("%s must be in [%g, %g], got %r" % (name, lo, hi, value))
    return value


def _integer(name, value, lo, hi):
    """An integer in [lo, hi], as int; LatrefError otherwise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise LatrefError("%s must be an integer, got %r" % (name, value))
    value = int(value)
    if value < lo or value > hi:
        raise LatrefError("%s must be in [%d, %d], got %r" % (name, lo, hi, value))
    return value


def _seed(value):
    return _integer("seed", value, 0, 2 ** 63 - 1)


def _rgb(name, value, lo, hi):
    """Three numbers in [lo, hi], as a tuple of floats."""
    try:
        items = tuple(value)
    except TypeError:
        raise LatrefError("%s must be three numbers (R, G, B), got %r" % (name, value))
    if len(items) != 3:
        raise LatrefError("%s must be three numbers (R, G, B), got %r" % (name, value))
    return tuple(_number(name, v, lo, hi) for v in items)


def _check_frame(frame):
    """The input contract: a uint8 HxWx3 RGB array, at least 16 pixels a side; float32 copy out."""
    if not isinstance(frame, np.ndarray):
        raise LatrefError("frame must be a numpy array, got %s" % type(frame).__name__)
    if frame.dtype != np.uint8:
        raise LatrefError("frame must be uint8, got %s" % frame.dtype)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise LatrefError("frame must be HxWx3 RGB, got shape %s" % (frame.shape,))
    if frame.shape[0] < _MIN_SIDE or frame.shape[1] < _MIN_SIDE:
        raise LatrefError("frame must be at least %dx%d, got %dx%d"
                          % (_MIN_SIDE, _MIN_SIDE, frame.shape[0], frame.shape[1]))
    return frame.astype(np.float32)


def _check_t(t):
    if isinstance(t, bool) or not isinstance(t, numbers.Real) or not math.isfinite(float(t)) \
            or t < 0:
        raise LatrefError("t must be a frame number >= 0, got %r" % (t,))
    return float(t)


# --------------------------------------------------------------------------------------------------
# image helpers (float32, 0..255)


def _to_uint8(img):
    """Round and saturate a float32 0..255 image to uint8."""
    np.maximum(img, 0.0, out=img)
    return cv2.convertScaleAbs(img)


def _mix_into(base, target, weight):
    """base + (target - base) * weight, written into `target` (few full-size temporaries)."""
    target -= base
    target *= weight
    target += base
    return target


def _rgb3(plane):
    """An HxW float32 plane as HxWx3 (numpy broadcasting over a last axis of 3 is slow)."""
    plane = np.ascontiguousarray(plane, dtype=np.float32)
    return cv2.merge([plane, plane, plane])


def _gauss(img, sigma):
    k = 2 * int(math.ceil(2.5 * sigma)) + 1
    return cv2.GaussianBlur(img, (k, k), sigma, borderType=cv2.BORDER_REFLECT)


def _shrink(img, f):
    h, w = img.shape[:2]
    return cv2.resize(img, (max(2, w // f), max(2, h // f)), interpolation=cv2.INTER_AREA)


def _grow(img, h, w):
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_LINEAR)


def _blur(img, sigma):
    """Gaussian blur; a wide one goes through a half- or quarter-size image (same look, less time)."""
    if sigma < 0.3:
        return img
    if sigma <= 2.5:
        return _gauss(img, sigma)
    f = 2 if sigma <= 8.0 else 4
    h, w = img.shape[:2]
    return _grow(_gauss(_shrink(img, f), sigma / f), h, w)


def _noise_field(grid, h, w):
    """A smooth field in [0, 1]: a small random grid, drawn once per instance, upsampled to h x w."""
    n = cv2.resize(grid.astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    lo, hi = float(n.min()), float(n.max())
    return (n - lo) / max(hi - lo, 1e-6)


def _smoothstep(e0, e1, x):
    s = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _luma(img):
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


def _highlights(img, knee, power=1):
    """The part of each pixel above a brightness knee (0 below), kept in its colour."""
    y = _luma(img)
    over = np.clip((y - knee) / max(255.0 - knee, 1.0), 0.0, 1.0)
    if power != 1:
        over = over ** power
    return cv2.multiply(img, _rgb3(over))


def _grids(h, w):
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    return xx, yy


def _level_set_mask(field, coverage, soft_px):
    """Pixels where `field` is among the lowest `coverage` share, then softened by a Gaussian."""
    thr = float(np.quantile(field, coverage))
    hard = (field <= thr).astype(np.float32)
    if soft_px >= 0.3:
        hard = cv2.GaussianBlur(hard, (0, 0), soft_px, borderType=cv2.BORDER_REPLICATE)
        # The Gaussian's far tail cut off, so the clean part of the frame is exactly clean.
        hard = np.clip((hard - 0.02) / 0.98, 0.0, 1.0).astype(np.float32)
    return hard


def _repr(obj, names):
    parts = ["%s=%r" % (n, getattr(obj, n)) for n in names]
    return "%s(%s)" % (type(obj).__name__, ", ".join(parts))


class _Corruption(object):
    """Shared plumbing: parameter names for __repr__, a per-frame-size cache."""

    _params = ()

    def _cached(self, h, w):
        cache = self.__dict__.setdefault("_cache", {})
        if (h, w) not in cache:
            cache[(h, w)] = self._build(h, w)
        return cache[(h, w)]

    def _build(self, h, w):
        raise NotImplementedError

    def __repr__(self):
        return _repr(self, self._params)


# --------------------------------------------------------------------------------------------------
# fog


class FogCorruption(_Corruption):
    """Condensation on the lens: a veil of scattered light, glow around bright areas, mild blur.

    Arguments (sizes are fractions of the frame width):
      density: veil opacity where the fog is thickest (0.1..0.95).
      edge: how much denser the fog is at the frame's edges than at its centre (0..1).
      patchiness: how uneven, in soft patches (0..1).
      blur: Gaussian blur sigma at full density (0..0.05).
      bloom: glow added around bright areas (0..2).
      lift: the veil's own brightness, light scattered in from the room (0..0.6 of white).
      warmth: the veil's tint, -1 cool .. +1 warm.
      build_frames: frames over which the fog builds up from `start_level` (0: none).
      start_level: the share of the full fog present at t=0 (0.2..1).
    """

    _params = ("density", "edge", "patchiness", "blur", "bloom", "lift", "warmth",
               "build_frames", "start_level", "seed")

    def __init__(self, density=0.6, edge=0.4, patchiness=0.3, blur=0.012, bloom=0.5, lift=0.25,
                 warmth=0.0, build_frames=0, start_level=1.0, seed=0):
        self.density = _number("density", density, 0.1, 0.95)
        self.edge = _number("edge", edge, 0.0, 1.0)
        self.patchiness = _number("patchiness", patchiness, 0.0, 1.0)
        self.blur = _number("blur", blur, 0.0, 0.05)
        self.bloom = _number("bloom", bloom, 0.0, 2.0)
        self.lift = _number("lift", lift, 0.0, 0.6)
        self.warmth = _number("warmth", warmth, -1.0, 1.0)
        self.build_frames = _integer("build_frames", build_frames, 0, 10000)
        self.start_level = _number("start_level", start_level, 0.2, 1.0)
        self.seed = _seed(seed)
        rng = np.random.default_rng([self.seed, _GEOMETRY_SALT["fog"]])
        self._grid = rng.random((4, 5))
        self._centre = (0.5 + 0.15 * (rng.random() - 0.5), 0.5 + 0.15 * (rng.random() - 0.5))

    def _build(self, h, w):
        xx, yy = _grids(h, w)
        cx, cy = self._centre
        r = np.sqrt(((xx - cx * w) / (0.5 * w)) ** 2 + ((yy - cy * h) / (0.5 * h)) ** 2) / math.sqrt(2)
        shape = 1.0 - 0.75 * self.edge * (1.0 - np.clip(r, 0.0, 1.0)) ** 1.5
        patches = _noise_field(self._grid, h, w)
        shape *= 1.0 - self.patchiness + self.patchiness * 1.6 * patches
        alpha = np.clip(self.density * shape, 0.0, 0.97).astype(np.float32)
        tint = np.array([1.0 + 0.08 * self.warmth, 1.0, 1.0 - 0.1 * self.warmth], np.float32)
        alpha3 = _rgb3(alpha)
        return {"alpha": alpha3, "soften": np.minimum(alpha3 * np.float32(1.5), np.float32(1.0)),
                "tint": tint}

    def _level(self, t):
        if self.build_frames == 0:
            return 1.0
        s = min(t / float(self.build_frames), 1.0)
        s = s * s * (3.0 - 2.0 * s)
        return self.start_level + (1.0 - self.start_level) * s

    def apply(self, frame, t=0):
        """The frame seen through a fogged lens at frame number `t`; uint8 HxWx3 RGB."""
        img = _check_frame(frame)
        t = _check_t(t)
        h, w = img.shape[:2]
        c = self._cached(h, w)
        level = self._level(t)
        a, soften = c["alpha"], c["soften"]
        if level < 1.0:
            a = a * np.float32(level)
            soften = np.minimum(a * np.float32(1.5), np.float32(1.0))
        soft = _mix_into(img, _blur(img, self.blur * w).copy(), soften)
        # Scattered light: what reaches a pixel is the scene averaged over a wide cone, plus room
        # light, and a glow around bright areas; all of it smooth, so made at quarter size.
        small = _shrink(img, 4)
        veil = _gauss(small, 0.12 * w / 4) * np.float32(0.85) + np.float32(255.0 * self.lift)
        veil *= c["tint"]
        if self.bloom > 0:
            veil += _gauss(_highlights(small, 150.0), 0.05 * w / 4) * np.float32(1.5 * self.bloom)
        return _to_uint8(_mix_into(soft, _grow(veil, h, w), a))


# --------------------------------------------------------------------------------------------------
# smudge


class SmudgeCorruption(_Corruption):
    """A greasy fingerprint: a region smeared along one direction, hazy, with bright lights streaking.

    Arguments (sizes are fractions of the frame width):
      coverage: share of the frame the smudge covers (0.05..0.6).
      blobs: how many blobs (1 or 2).
      angle: smear direction in degrees (0 horizontal, 90 vertical).
      smear: smear length along that direction (0.01..0.25).
      haze: contrast lost inside the smudge (0..0.9).
      streak: how strongly bright light streaks (0..4).
      softness: width of the smudge's soft edge, as a Gaussian sigma (0..0.1).
    """

    _params = ("coverage", "blobs", "angle", "smear", "haze", "streak", "softness", "seed")

    def __init__(self, coverage=0.25, blobs=1, angle=30.0, smear=0.07, haze=0.4, streak=1.5,
                 softness=0.03, seed=0):
        self.coverage = _number("coverage", coverage, 0.05, 0.6)
        self.blobs = _integer("blobs", blobs, 1, 2)
        self.angle = _number("angle", angle, -360.0, 360.0)
        self.smear = _number("smear", smear, 0.01, 0.25)
        self.haze = _number("haze", haze, 0.0, 0.9)
        self.streak = _number("streak", streak, 0.0, 4.0)
        self.softness = _number("softness", softness, 0.0, 0.1)
        self.seed = _seed(seed)
        rng = np.random.default_rng([self.seed, _GEOMETRY_SALT["smudge"]])
        self._centres = [(rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8)) for _ in range(2)]
        self._axes = [(rng.uniform(0.7, 1.4), rng.uniform(0.5, 1.0)) for _ in range(2)]
        self._tilts = [rng.uniform(0, math.pi) for _ in range(2)]
        self._weights = (1.0, rng.uniform(0.9, 1.5))
        self._grid = rng.random((5, 6))

    def _build(self, h, w):
        xx, yy = _grids(h, w)
        field = np.full((h, w), np.inf, np.float32)
        for i in range(self.blobs):
            cx, cy = self._centres[i]
            ax, ay = self._axes[i]
            c, s = math.cos(self._tilts[i]), math.sin(self._tilts[i])
            dx, dy = (xx - cx * w) / w, (yy - cy * h) / w
            u, v = dx * c + dy * s, -dx * s + dy * c
            d = np.sqrt((u / ax) ** 2 + (v / ay) ** 2) * self._weights[i]
            field = np.minimum(field, d)
        # The ragged outline of a finger's print: the level set of a distance plus smooth noise.
        field = field + 0.12 * _noise_field(self._grid, h, w)
        mask = _level_set_mask(field, self.coverage, self.softness * w)
        # Only the mask's bounding box (plus the smear's reach) is filtered, at half size (the smear
        # is smooth), turned so the smear runs along x: then every smear is a 1-D filter.
        ys, xs = np.nonzero(mask > 1e-3)
        pad = int(math.ceil(1.6 * self.smear * w)) + 2
        box = (max(0, ys.min() - pad), min(h, ys.max() + pad + 1),
               max(0, xs.min() - pad), min(w, xs.max() + pad + 1))
        y0, y1, x0, x1 = box
        hs, ws = max(2, (y1 - y0) // 2), max(2, (x1 - x0) // 2)
        side = int(math.ceil(math.hypot(hs, ws))) + 2
        turn = cv2.getRotationMatrix2D(((ws - 1) / 2.0, (hs - 1) / 2.0), self.angle, 1.0)
        turn[:, 2] += (side - ws) / 2.0, (side - hs) / 2.0
        smear = self.smear * w / 2.0
        return {"mask": mask, "m": _rgb3(mask[y0:y1, x0:x1]), "box": box, "small": (hs, ws),
                "side": side, "turn": turn, "back": cv2.invertAffineTransform(turn),
                "k_smear": 2 * int(math.ceil(smear)) + 1, "s_smear": max(smear / 3.0, 0.5),
                "k_streak": max(3, int(round(1.5 * smear * 2.0)) | 1)}

    def mask(self, shape):
        """The smudge's coverage (0..1) for a frame of shape (H, W[, 3]); float32 HxW."""
        return self._cached(int(shape[0]), int(shape[1]))["mask"].copy()

    def apply(self, frame, t=0):
        """The frame seen through a greasy smudge; `t` is accepted (the smudge is static)."""
        img = _check_frame(frame)
        _check_t(t)
        h, w = img.shape[:2]
        c = self._cached(h, w)
        y0, y1, x0, x1 = c["box"]
        roi = img[y0:y1, x0:x1]
        hs, ws = c["small"]
        side = c["side"]
        small = cv2.resize(roi, (ws, hs), interpolation=cv2.INTER_AREA)
        turned = cv2.warpAffine(small, c["turn"], (side, side), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REFLECT)
        smeared = cv2.GaussianBlur(turned, (c["k_smear"], 1), c["s_smear"])
        # Grease scatters light along its smear: a directional glare plus a milky lift.
        glare = cv2.blur(turned, (c["k_streak"], 1))
        hz = self.haze
        j = cv2.addWeighted(smeared, 1.0 - hz, glare, 0.6 * hz, 30.0 * hz)
        j = cv2.scaleAdd(_blur(turned, 0.025 * w), 0.5 * hz, j)
        if self.streak > 0:
            # Light sources (not merely bright floor) smeared into streaks along the grease.
            hl = cv2.blur(_highlights(turned, 175.0, power=2), (c["k_streak"], 1),
                          borderType=cv2.BORDER_CONSTANT)
            j = cv2.scaleAdd(hl, 2.0 * self.streak, j)
        j = cv2.warpAffine(j, c["back"], (ws, hs), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
        img[y0:y1, x0:x1] = _mix_into(roi, _grow(j, y1 - y0, x1 - x0), c["m"])
        return _to_uint8(img)


# --------------------------------------------------------------------------------------------------
# droplets


class DropletsCorruption(_Corruption):
    """Water drops on the lens, each a small thick lens with a dark rim and a specular highlight.

    Arguments (sizes are fractions of the frame width):
      drops: drops on the lens at t=0 (1..40).
      new_drops: drops that land later, within the first `land_frames` frames (0..40).
      land_frames: the window in which new drops land (1..10000).
      r_min, r_max: drop radius range (0.01..0.25); radii are drawn log-uniformly.
      inverted: share of drops showing an inverted, shrunk view; the rest magnify (0..1).
      defocused: share of drops out of focus: blurred content and a soft outline (0..1).
      sliding: share of drops that slide down and come to rest (0..1).
      rim: how dark the drop's rim is (0..1).
      highlight: specular highlight strength (0..1.5).
    """

    _params = ("drops", "new_drops", "land_frames", "r_min", "r_max", "inverted", "defocused",
               "sliding", "rim", "highlight", "seed")

    def __init__(self, drops=8, new_drops=0, land_frames=200, r_min=0.03, r_max=0.1, inverted=0.7,
                 defocused=0.4, sliding=0.0, rim=0.5, highlight=0.8, seed=0):
        self.drops = _integer("drops", drops, 1, 40)
        self.new_drops = _integer("new_drops", new_drops, 0, 40)
        self.land_frames = _integer("land_frames", land_frames, 1, 10000)
        self.r_min = _number("r_min", r_min, 0.01, 0.25)
        self.r_max = _number("r_max", r_max, 0.01, 0.25)
        if self.r_max < self.r_min:
            raise LatrefError("r_max must be >= r_min, got r_min=%r r_max=%r" % (r_min, r_max))
        self.inverted = _number("inverted", inverted, 0.0, 1.0)
        self.defocused = _number("defocused", defocused, 0.0, 1.0)
        self.sliding = _number("sliding", sliding, 0.0, 1.0)
        self.rim = _number("rim", rim, 0.0, 1.0)
        self.highlight = _number("highlight", highlight, 0.0, 1.5)
        self.seed = _seed(seed)
        rng = np.random.default_rng([self.seed, _GEOMETRY_SALT["droplets"]])
        self._specs = []
        for i in range(self.drops + self.new_drops):
            born = 0.0 if i < self.drops else float(rng.uniform(1, self.land_frames))
            r = math.exp(rng.uniform(math.log(self.r_min), math.log(self.r_max)))
            slides = rng.random() < self.sliding
            spec = {
                "born": born, "cx": rng.uniform(0.03, 0.97), "cy": rng.uniform(0.03, 0.9), "r": r,
                "aspect": rng.uniform(0.8, 1.25), "tilt": rng.uniform(-0.5, 0.5),
                "inverted": rng.random() < self.inverted,
                "scale": rng.uniform(1.4, 2.8), "mag": rng.uniform(0.35, 0.65),
                "barrel": rng.uniform(0.2, 0.8),
                "shift": (rng.uniform(-0.4, 0.4), rng.uniform(-0.8, 0.1)),
                "defocus": rng.uniform(0.6, 1.0) if rng.random() < self.defocused
                else rng.uniform(0.0, 0.15),
                "hl_pos": (rng.uniform(-0.5, -0.15), rng.uniform(-0.6, -0.25)),
                "hl_gain": rng.uniform(0.6, 1.0),
                "slide": rng.uniform(0.08, 0.25) if slides else 0.0,
                "slide_tau": rng.uniform(30.0, 90.0), "slide_delay": rng.uniform(0.0, 30.0),
            }
            self._specs.append(spec)

    @property
    def landings(self):
        """Frame numbers at which new drops land (the lens changes there), in order."""
        return tuple(sorted(s["born"] for s in self._specs if s["born"] > 0))

    def _patch(self, spec, w):
        """One drop's fields around its centre: coverage, source offset, rim shading, highlight."""
        rx = spec["r"] * w
        ry = rx * spec["aspect"]
        d = spec["defocus"]
        half = int(math.ceil(max(rx, ry) * (1.0 + 0.6 * d))) + 2
        yy, xx = np.mgrid[-half:half + 1, -half:half + 1].astype(np.float32)
        c, s = math.cos(spec["tilt"]), math.sin(spec["tilt"])
        u = (xx * c + yy * s) / rx
        v = (-xx * s + yy * c) / ry
        rho = np.sqrt(u * u + v * v)
        # The refracted view ends at the drop's edge; out of focus, the edge is blurred instead
        # (its shading and the blur itself reach past the edge).
        alpha = np.clip((1.0 - rho) / 0.06 + 0.5, 0.0, 1.0)
        soft = np.clip((1.0 - rho) / (0.06 + 0.55 * d) + 0.5, 0.0, 1.0)
        # Refraction: an inverted, shrunk wide view (a thick drop) or a magnified one (a flat drop),
        # with barrel distortion towards the rim and the view shifted, mostly upwards.
        k = 1.0 + spec["barrel"] * np.minimum(rho, 1.2) ** 2
        gain = -spec["scale"] if spec["inverted"] else spec["mag"]
        offx = xx * gain * k + spec["shift"][0] * rx
        offy = yy * gain * k + spec["shift"][1] * ry
        dark = 1.0 - self.rim * (1.0 - 0.4 * d) * _smoothstep(0.6, 1.0, rho) * (rho < 1.15)
        hx, hy = spec["hl_pos"]
        hs = 0.14 + 0.25 * d
        spot = np.exp(-0.5 * (((u - hx) / hs) ** 2 + ((v - hy) / (0.7 * hs)) ** 2))
        spot *= self.highlight * spec["hl_gain"] * (1.0 - 0.5 * d) * 255.0
        f32 = np.float32
        return {"half": half, "alpha": alpha.astype(f32), "soft": soft.astype(f32),
                "offx": offx.astype(f32),
                "offy": offy.astype(f32), "dark": dark.astype(f32), "spot": spot.astype(f32),
                "defocus": f32(d)}

    def _build(self, h, w):
        xx, yy = _grids(h, w)
        return {"xx": xx, "yy": yy, "patches": [self._patch(s, w) for s in self._specs],
                "key": None, "fields": None}

    def _state(self, spec, t, h, w):
        """(x, y, fade) of a drop at frame t, or None before it lands."""
        if t < spec["born"]:
            return None
        fade = 1.0 if spec["born"] == 0 else min((t - spec["born"]) / 3.0 + 1.0 / 3.0, 1.0)
        y = spec["cy"] * h
        if spec["slide"] > 0:
            run = max(t - spec["born"] - spec["slide_delay"], 0.0)
            y += spec["slide"] * h * (1.0 - math.exp(-run / spec["slide_tau"]))
        return int(round(spec["cx"] * w)), int(round(y)), round(fade, 3)

    def _fields(self, c, t, h, w):
        states = tuple(self._state(s, t, h, w) for s in self._specs)
        if c["key"] == states:
            return c["fields"]
        mapx, mapy = c["xx"].copy(), c["yy"].copy()
        mult = np.ones((h, w), np.float32)
        spot = np.zeros((h, w), np.float32)
        defocus = np.zeros((h, w), np.float32)
        for st, p in zip(states, c["patches"]):
            if st is None:
                continue
            x, y, fade = st
            n = p["half"]
            y0, y1, x0, x1 = max(0, y - n), min(h, y + n + 1), max(0, x - n), min(w, x + n + 1)
            if y0 >= y1 or x0 >= x1:
                continue
            sl = (slice(y0 - (y - n), y1 - (y - n)), slice(x0 - (x - n), x1 - (x - n)))
            a = p["alpha"][sl] * np.float32(fade)
            soft = p["soft"][sl] * np.float32(fade)
            reg = (slice(y0, y1), slice(x0, x1))
            mapx[reg] += a * (x + p["offx"][sl] - mapx[reg])
            mapy[reg] += a * (y + p["offy"][sl] - mapy[reg])
            mult[reg] *= 1.0 - soft * (1.0 - p["dark"][sl])
            spot[reg] += soft * p["spot"][sl]
            np.maximum(defocus[reg], soft * p["defocus"], out=defocus[reg])
        fields = (mapx, mapy, _rgb3(mult), _rgb3(spot), _rgb3(defocus), bool(defocus.max() > 0.05))
        c["key"], c["fields"] = states, fields
        return fields

    def apply(self, frame, t=0):
        """The frame seen through the drops present at frame number `t`; uint8 HxWx3 RGB."""
        img = _check_frame(frame)
        t = _check_t(t)
        h, w = img.shape[:2]
        c = self._cached(h, w)
        mapx, mapy, mult, spot, defocus, any_defocus = self._fields(c, t, h, w)
        out = cv2.remap(img, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        if any_defocus:
            out = _mix_into(out, _blur(out, 0.025 * w).copy(), defocus)
        out *= mult
        out += spot
        return _to_uint8(out)


# --------------------------------------------------------------------------------------------------
# cling film


class ClingCorruption(_Corruption):
    """Cling film or a plastic bag over the lens: wrinkles, a crinkled warp, haze and a colour cast.

    Arguments (sizes are fractions of the frame width):
      haze: milky veil opacity, on average (0..0.9).
      unevenness: how much the haze varies across the film (0..1).
      blur: softening, a Gaussian sigma (0..0.05).
      cast: the film's colour, R, G, B gains (each 0.5..1.5).
      folds: long wrinkles across the film (0..20).
      crinkle: strength of the fine crinkle texture (0..1).
      sheen: brightness of the specular streaks on the wrinkles (0..1.5).
      warp: displacement by the film's uneven thickness (0..0.05).
    """

    _params = ("haze", "unevenness", "blur", "cast", "folds", "crinkle", "sheen", "warp", "seed")

    def __init__(self, haze=0.35, unevenness=0.5, blur=0.012, cast=(1.0, 1.0, 0.9), folds=5,
                 crinkle=0.5, sheen=0.7, warp=0.012, seed=0):
        self.haze = _number("haze", haze, 0.0, 0.9)
        self.unevenness = _number("unevenness", unevenness, 0.0, 1.0)
        self.blur = _number("blur", blur, 0.0, 0.05)
        self.cast = _rgb("cast", cast, 0.5, 1.5)
        self.folds = _integer("folds", folds, 0, 20)
        self.crinkle = _number("crinkle", crinkle, 0.0, 1.0)
        self.sheen = _number("sheen", sheen, 0.0, 1.5)
        self.warp = _number("warp", warp, 0.0, 0.05)
        self.seed = _seed(seed)
        rng = np.random.default_rng([self.seed, _GEOMETRY_SALT["cling"]])
        self._haze_grid = rng.random((3, 4))
        self._crinkle_grid = rng.random((7, 9))
        self._warp_grids = (rng.random((6, 8)), rng.random((6, 8)))
        self._sheen_grid = rng.random((4, 5))
        self._fold_specs = []
        for _ in range(self.folds):
            pts = [(rng.uniform(-0.1, 1.1), rng.uniform(-0.1, 0.85))]
            heading = rng.uniform(0, 2 * math.pi)
            steps = int(rng.integers(6, 14))
            for _ in range(steps):
                heading += rng.normal(0, 0.12)
                pts.append((pts[-1][0] + 0.07 * math.cos(heading),
                            pts[-1][1] + 0.07 * math.sin(heading)))
            self._fold_specs.append((pts, rng.uniform(0.5, 1.0), rng.choice([-1.0, 1.0])))

    def _build(self, h, w):
        xx, yy = _grids(h, w)
        hz = _noise_field(self._haze_grid, h, w)
        haze = np.clip(self.haze * (1.0 - self.unevenness + 2.0 * self.unevenness * hz), 0.0, 0.95)
        # Fine crinkles: soft ridges along the mid-level lines of a smooth noise, fading in and out.
        ridge = (1.0 - np.abs(2.0 * _noise_field(self._crinkle_grid, h, w) - 1.0)) ** 5
        ridge *= _noise_field(self._sheen_grid[::-1], h, w)
        shine = np.zeros((h, w), np.float32)
        shadow = np.zeros((h, w), np.float32)
        for pts, gain, side in self._fold_specs:
            p = np.array([(x * w, y * w) for x, y in pts], np.float32)
            normal = np.zeros_like(p)
            seg = np.diff(p, axis=0)
            seg /= np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-6)
            normal[:-1] += np.stack([-seg[:, 1], seg[:, 0]], 1)
            normal[1:] += np.stack([-seg[:, 1], seg[:, 0]], 1)
            normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-6)
            shift = 16  # fixed-point bits for sub-pixel polylines
            scale = float(1 << shift)
            bright = np.round(p * scale).astype(np.int32)
            dim = np.round((p + normal * side * max(0.02 * w, 2.0)) * scale).astype(np.int32)
            cv2.polylines(shine, [bright], False, float(gain), 1, cv2.LINE_AA, shift)
            cv2.polylines(shadow, [dim], False, float(gain), max(1, int(round(0.015 * w))),
                          cv2.LINE_AA, shift)
        shine = cv2.GaussianBlur(shine, (0, 0), max(0.007 * w, 0.8))
        shadow = cv2.GaussianBlur(shadow, (0, 0), max(0.014 * w, 1.0))
        shine /= max(float(shine.max()), 1e-6)
        shadow /= max(float(shadow.max()), 1e-6)
        # A wrinkle catches the light only where its slope faces a lamp: it brightens and fades.
        catch = _noise_field(self._sheen_grid, h, w)
        shine *= np.clip(2.0 * catch ** 1.5 - 0.1, 0.0, 1.2)
        gloss = catch ** 3
        shine = 0.75 * shine + 0.25 * gloss + self.crinkle * 0.35 * ridge
        gx, gy = self._warp_grids
        amp = self.warp * w
        mapx = xx + amp * (2.0 * _noise_field(gx, h, w) - 1.0) + amp * 0.6 * (shine - shadow)
        mapy = yy + amp * (2.0 * _noise_field(gy, h, w) - 1.0)
        f32 = np.float32
        return {"mapx": mapx.astype(f32), "mapy": mapy.astype(f32),
                "haze": _rgb3(haze),
                "shine": _rgb3(shine * (self.sheen * 255.0)),
                # The folds' shade and the film's colour, as one gain per pixel and channel.
                "gain": _rgb3(1.0 - 0.3 * shadow - 0.12 * self.crinkle * ridge)
                * np.array(self.cast, f32)}

    def apply(self, frame, t=0):
        """The frame seen through the film; `t` is accepted (the film is fixed on the lens)."""
        img = _check_frame(frame)
        _check_t(t)
        h, w = img.shape[:2]
        c = self._cached(h, w)
        out = cv2.remap(img, c["mapx"], c["mapy"], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        out = _blur(out, self.blur * w)
        veil = _blur(out, 0.1 * w)
        veil *= np.float32(0.7)
        veil += np.float32(70.0)
        out = _mix_into(out, veil, c["haze"])
        out *= c["gain"]
        out += c["shine"]
        return _to_uint8(out)


# --------------------------------------------------------------------------------------------------
# finger


class FingerCorruption(_Corruption):
    """An out-of-focus finger or dark object over one edge or corner of the lens, trembling slightly.

    Arguments (sizes are fractions of the frame width):
      coverage: share of the frame it covers (0.05..0.5).
      side: where it enters: "left", "right", "top", "bottom", "top-left", "top-right",
        "bottom-left" or "bottom-right".
      reach: how far into the frame the lobe's axis goes (0.1..0.8).
      softness: half-width of its blurred edge (0.01..0.2), at most 0.8 of the lobe's half-width.
      opacity: how opaque its core is (0.5..1).
      color: its RGB colour at mid brightness (each 0..255): skin, or a dark object.
      glow: reddish light through its thin edge, like backlit skin (0..1).
      tremble: amplitude of the hand's sway (0..0.05).
      tremble_hz: sway frequency in Hz at 20 frames a second (0.05..4).
    """

    _params = ("coverage", "side", "reach", "softness", "opacity", "color", "glow", "tremble",
               "tremble_hz", "seed")
    SIDES = ("left", "right", "top", "bottom", "top-left", "top-right", "bottom-left",
             "bottom-right")
    _FPS = 20.0

    def __init__(self, coverage=0.2, side="bottom-left", reach=0.4, softness=0.06, opacity=0.97,
                 color=(120.0, 80.0, 65.0), glow=0.4, tremble=0.012, tremble_hz=0.8, seed=0):
        self.coverage = _number("coverage", coverage, 0.05, 0.5)
        if side not in self.SIDES:
            raise LatrefError("side must be one of %s, got %r" % (", ".join(self.SIDES), side))
        self.side = side
        self.reach = _number("reach", reach, 0.1, 0.8)
        self.softness = _number("softness", softness, 0.01, 0.2)
        self.opacity = _number("opacity", opacity, 0.5, 1.0)
        self.color = _rgb("color", color, 0.0, 255.0)
        self.glow = _number("glow", glow, 0.0, 1.0)
        self.tremble = _number("tremble", tremble, 0.0, 0.05)
        self.tremble_hz = _number("tremble_hz", tremble_hz, 0.05, 4.0)
        self.seed = _seed(seed)
        rng = np.random.default_rng([self.seed, _GEOMETRY_SALT["finger"]])
        self._along = rng.uniform(0.2, 0.8)        # where along the edge it enters
        self._tilt = rng.uniform(-0.45, 0.45)      # radians off the inward normal
        self._grid = rng.random((3, 4))
        self._phases = rng.uniform(0, 2 * math.pi, 4)
        self._ratios = rng.uniform(0.55, 0.85, 2)  # second, slower sway component
        self._glow_rgb = (180.0 * self.glow, 40.0 * self.glow, 0.0, 0.0)   # a cv2 scalar, per channel

    def _anchor(self, h, w):
        """Entry point (x, y) on or beyond the frame's border, and the inward direction."""
        s = self.side
        if "-" in s:
            vert, horiz = s.split("-")
            x = -0.05 * w if horiz == "left" else 1.05 * w
            y = -0.05 * h if vert == "top" else 1.05 * h
            ang = math.atan2((h / 2.0 - y), (w / 2.0 - x))
        else:
            x = {"left": -0.05 * w, "right": 1.05 * w}.get(s, self._along * w)
            y = {"top": -0.05 * h, "bottom": 1.05 * h}.get(s, self._along * h)
            ang = {"left": 0.0, "right": math.pi, "top": math.pi / 2, "bottom": -math.pi / 2}[s]
        return x, y, ang + self._tilt

    def _build(self, h, w):
        xx, yy = _grids(h, w)
        x0, y0, ang = self._anchor(h, w)
        dx, dy = math.cos(ang), math.sin(ang)
        length = self.reach * w
        # Distance to the lobe's axis (a segment from the entry point inwards).
        along = np.clip((xx - x0) * dx + (yy - y0) * dy, 0.0, length)
        dist = np.hypot(xx - (x0 + along * dx), yy - (y0 + along * dy)) / w
        field = dist + 0.05 * _noise_field(self._grid, h, w)
        # A defocused edge: opacity ramps across +-softness around the level set that covers
        # `coverage` of the frame (no wider than the lobe, so a thin lobe keeps its opaque core).
        thr = float(np.quantile(field, self.coverage))
        band = min(self.softness, 0.8 * max(thr - float(field.min()), 1e-3))
        mask = _smoothstep(0.0, 1.0, (thr + band - field) / (2.0 * band)).astype(np.float32)
        # Shading: the tip catches the room's light, the base near the edge is in its own shadow.
        tip = np.clip(((xx - x0) * dx + (yy - y0) * dy) / max(length, 1.0), 0.0, 1.2)
        shade = (0.55 + 0.45 * tip + 0.15 * (_noise_field(self._grid.T, h, w) - 0.5))
        colour = shade[..., None] * np.array(self.color, np.float32)[None, None, :]
        pad = int(math.ceil(3.0 * self.tremble * w)) + 2
        mask_p = cv2.copyMakeBorder(mask, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
        colour_p = cv2.copyMakeBorder(colour.astype(np.float32), pad, pad, pad, pad,
                                      cv2.BORDER_REPLICATE)
        return {"mask_p": mask_p, "colour_p": colour_p, "pad": pad}

    def _offset(self, t, w):
        if self.tremble == 0:
            return 0.0, 0.0
        f = 2 * math.pi * self.tremble_hz / self._FPS
        a = self.tremble * w
        p = self._phases
        r1, r2 = self._ratios
        ox = a * (0.7 * math.sin(f * t + p[0]) + 0.3 * math.sin(f * r1 * t + p[1]))
        oy = a * (0.7 * math.sin(f * 1.13 * t + p[2]) + 0.3 * math.sin(f * r2 * t + p[3]))
        return ox, oy

    def coverage_mask(self, shape, t=0):
        """The lobe's opacity (0..1) at frame `t` for a frame of shape (H, W[, 3]); float32 HxW."""
        t = _check_t(t)
        return self._placed(int(shape[0]), int(shape[1]), t)[0][..., 0].copy()

    def _placed(self, h, w, t):
        c = self._cached(h, w)
        ox, oy = self._offset(t, w)
        pad = c["pad"]
        m = np.float32([[1, 0, ox - pad], [0, 1, oy - pad]])
        mask = cv2.warpAffine(c["mask_p"], m, (w, h), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)
        colour = cv2.warpAffine(c["colour_p"], m, (w, h), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)
        return _rgb3(mask * np.float32(self.opacity)), colour

    def apply(self, frame, t=0):
        """The frame with the finger over the lens at frame number `t`; uint8 HxWx3 RGB."""
        img = _check_frame(frame)
        t = _check_t(t)
        h, w = img.shape[:2]
        a, colour = self._placed(h, w, t)
        out = _mix_into(img, colour, a)
        if self.glow > 0:
            # Light through the lobe's thin edge, reddened by the skin.
            rim = cv2.multiply(a, 1.0 - a)
            out += cv2.multiply(rim, self._glow_rgb)
        return _to_uint8(out)


# --------------------------------------------------------------------------------------------------
# drawing


def _r(x, nd=3):
    return round(float(x), nd)


def _draw_fog(rng, seed):
    builds = rng.random() < 0.5
    return FogCorruption(
        density=_r(rng.uniform(0.5, 0.88)), edge=_r(rng.uniform(0.0, 1.0)),
        patchiness=_r(rng.uniform(0.0, 0.7)), blur=_r(rng.uniform(0.006, 0.02), 4),
        bloom=_r(rng.uniform(0.2, 1.2)), lift=_r(rng.uniform(0.2, 0.4)),
        warmth=_r(rng.uniform(-1.0, 1.0)),
        build_frames=int(rng.integers(10, 41)) if builds else 0,
        start_level=_r(rng.uniform(0.6, 0.85)) if builds else 1.0, seed=seed)


def _draw_smudge(rng, seed):
    return SmudgeCorruption(
        coverage=_r(rng.uniform(0.15, 0.4)), blobs=int(rng.integers(1, 3)),
        angle=_r(rng.uniform(0.0, 180.0), 1), smear=_r(rng.uniform(0.04, 0.12)),
        haze=_r(rng.uniform(0.25, 0.65)), streak=_r(rng.uniform(0.8, 2.5)),
        softness=_r(rng.uniform(0.015, 0.05)), seed=seed)


def _draw_droplets(rng, seed):
    r_min = _r(rng.uniform(0.025, 0.045))
    r_max = _r(rng.uniform(0.07, 0.15))
    # Enough drops to wet 8-25% of a 4:3 frame (0.75 W^2) at t=0, given the radii's mean square
    # (log-uniform radii: E[r^2] = (b^2 - a^2) / (2 ln(b / a))).
    wet = rng.uniform(0.08, 0.25)
    mean_sq = (r_max ** 2 - r_min ** 2) / (2.0 * math.log(r_max / r_min))
    drops = int(min(max(round(wet * 0.75 / (math.pi * mean_sq)), 4), 30))
    return DropletsCorruption(
        drops=drops, new_drops=int(rng.integers(0, 7)),
        land_frames=int(rng.integers(40, 301)), r_min=r_min,
        r_max=r_max, inverted=_r(rng.uniform(0.4, 1.0)),
        defocused=_r(rng.uniform(0.0, 0.8)), sliding=_r(rng.uniform(0.0, 0.5)),
        rim=_r(rng.uniform(0.3, 0.8)), highlight=_r(rng.uniform(0.4, 1.1)), seed=seed)


_CASTS = ((0.93, 0.98, 1.06), (1.06, 1.0, 0.82), (0.92, 1.04, 0.92), (1.0, 1.0, 1.0),
          (1.05, 0.94, 0.98))


def _draw_cling(rng, seed):
    base = _CASTS[int(rng.integers(0, len(_CASTS)))]
    cast = tuple(_r(c * rng.uniform(0.96, 1.04)) for c in base)
    return ClingCorruption(
        haze=_r(rng.uniform(0.2, 0.55)), unevenness=_r(rng.uniform(0.2, 0.8)),
        blur=_r(rng.uniform(0.008, 0.022), 4), cast=cast, folds=int(rng.integers(3, 10)),
        crinkle=_r(rng.uniform(0.2, 0.9)), sheen=_r(rng.uniform(0.4, 1.0)),
        warp=_r(rng.uniform(0.005, 0.02), 4), seed=seed)


def _draw_finger(rng, seed):
    side = FingerCorruption.SIDES[int(rng.integers(0, len(FingerCorruption.SIDES)))]
    if rng.random() < 0.65:   # skin in indoor light, from dim to lit
        b = rng.uniform(0.45, 1.1)
        color = (_r(150 * b, 1), _r(98 * b, 1), _r(78 * b, 1))
        glow = _r(rng.uniform(0.2, 0.8))
    else:                     # a dark object: a sleeve, a glove, a phone's edge
        g = rng.uniform(12, 45)
        color = (_r(g, 1), _r(g * rng.uniform(0.95, 1.05), 1), _r(g * rng.uniform(0.95, 1.15), 1))
        glow = 0.0
    coverage = rng.uniform(0.1, 0.35)
    # A lobe about as wide as it is long: area ~ reach^2 (2k + pi k^2 / 2), k its half-width / reach,
    # out of a 4:3 frame's 0.75 W^2.
    k = rng.uniform(0.4, 0.8)
    reach = math.sqrt(0.75 * coverage / (2.0 * k + 0.5 * math.pi * k * k))
    return FingerCorruption(
        coverage=_r(coverage), side=side, reach=_r(min(max(reach, 0.1), 0.8)),
        softness=_r(rng.uniform(0.07, 0.15)), opacity=_r(rng.uniform(0.88, 1.0)), color=color,
        glow=glow, tremble=_r(rng.uniform(0.004, 0.02), 4),
        tremble_hz=_r(rng.uniform(0.3, 1.5)), seed=seed)


_DRAWS = {"fog": _draw_fog, "smudge": _draw_smudge, "droplets": _draw_droplets,
          "cling": _draw_cling, "finger": _draw_finger}


def random_heldout(kind, seed):
    """A held-out corruption of `kind` with parameters drawn from this family's ranges for `seed`."""
    if kind not in _DRAWS:
        raise LatrefError("unknown held-out corruption %r; valid kinds: %s"
                          % (kind, ", ".join(HELDOUT_KINDS)))
    seed = _seed(seed)
    rng = np.random.default_rng([seed, _DRAW_SALT])
    return _DRAWS[kind](rng, seed)
