"""Lens corruptions as they happen on a real car, applicable to any frames.

Two things end up on a DonkeyCar's lens and stay there for a while:

* :class:`PlasticFilm` - a transparent plastic wrap: milky haze (scattered
  light), patches of blur, refraction along wrinkles and bright specular
  streaks on the crease ridges. Fixed for the whole stretch.
* :class:`Raindrops` - water drops: each drop is a tiny ball lens that shows
  an inverted, wide-angle (squeezed towards its rim) view of the scene behind
  it, with a dark rim and a glint. Drops persist, a few slide slowly down, new
  ones land, old ones run off.
* :class:`SoftDrops` - the same water, out of focus: on a small wide-angle lens a drop is
  far nearer than the focus, so it shows as a large blurred disc with a faint rim, the scene
  behind it strongly blurred and a little brighter (hazed). Drops persist while the scene
  moves, a few slide.

All work on any uint8 HxWx3 frames of any size (parameters are relative to
the frame width) and are deterministic: the output depends only on the
frame, the parameters, ``seed`` and the frame's time index ``t`` within the
stretch. Wall hits are not a lens effect: they need a car driving into a
wall, see ``donkey_latref.evaluation.sim``.

    film = PlasticFilm(strength=0.7, seed=3)
    dirty = [film.apply(f, t) for t, f in enumerate(frames)]
    dirty = corrupt_frames(frames, "raindrop", seed=1, count=25)
"""
import math

import cv2
import numpy as np

from donkey_latref.errors import LatrefError

LENS_KINDS = ("plastic", "raindrop", "softdrop")
#: Parameter ranges that still look like the real thing (benchmarks draw from these).
PARAM_RANGES = {
    "plastic": {"strength": (0.25, 1.0)},
    "raindrop": {"count": (4, 30), "radius_min": (0.015, 0.04), "radius_max": (0.05, 0.14), "speed": (0.0, 3.0)},
    "softdrop": {"count": (1, 7), "radius_min": (0.08, 0.12), "radius_max": (0.12, 0.2), "blur": (0.03, 0.07),
                 "haze": (0.08, 0.3), "rim": (0.03, 0.1), "speed": (0.0, 2.0)},
}


def _check_frame(frame):
    if not isinstance(frame, np.ndarray) or frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise LatrefError("corruptions take uint8 HxWx3 frames, got %s"
                          % (getattr(frame, "shape", type(frame).__name__),))


def _smooth_noise(rng, h, w, cell):
    """Value noise in about [-1, 1] with features ``cell`` pixels across."""
    gh, gw = max(int(h / cell) + 2, 2), max(int(w / cell) + 2, 2)
    g = rng.standard_normal((gh, gw)).astype(np.float32)
    return cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC) / 1.2


class PlasticFilm(object):
    """Transparent plastic over the lens.

    Args:
        strength: 0 (barely there) .. 1 (thick crumpled bag). Scales haze, blur,
            wrinkle count and highlight brightness together.
        seed: the wrinkle pattern; one seed = one piece of plastic.
    """

    def __init__(self, strength=0.6, seed=0):
        strength = float(strength)
        if not 0.0 <= strength <= 1.0:
            raise LatrefError("plastic film strength must be in [0, 1], got %g" % strength)
        self.strength = strength
        self.seed = int(seed)
        self._cache = {}

    def _fields(self, h, w):
        """The film itself for one frame size: refraction maps, haze, blur mix and highlights."""
        key = (h, w)
        if key in self._cache:
            return self._cache[key]
        rng = np.random.default_rng([self.seed, 2718])
        s = self.strength
        unit = w / 160.0
        # height of the film surface: gentle bulges plus sharp crease ridges
        height = 0.6 * _smooth_noise(rng, h, w, 40 * unit)
        creases = np.zeros((h, w), np.float32)
        n_creases = int(round(4 + 8 * s))
        for _ in range(n_creases):
            p = np.array([rng.uniform(-0.1, 1.1) * w, rng.uniform(-0.1, 1.1) * h])
            ang = rng.uniform(0, 2 * math.pi)
            pts = [p.copy()]
            for _ in range(int(rng.integers(3, 8))):
                ang += rng.normal(0, 0.35)
                p = p + rng.uniform(10, 30) * unit * np.array([math.cos(ang), math.sin(ang)])
                pts.append(p.copy())
            line = np.zeros((h, w), np.uint8)
            cv2.polylines(line, [np.round(np.array(pts) * 8).astype(np.int32)], False, 255,
                          max(1, int(2 * unit)), cv2.LINE_AA, 3)
            creases += rng.uniform(0.4, 1.0) * line.astype(np.float32) / 255.0
        creases = cv2.GaussianBlur(creases, (0, 0), 3.0 * unit)
        creases /= max(float(creases.max()), 1e-6)
        height += 3.0 * creases
        gy, gx = np.gradient(height)
        amp = (1.5 + 3.0 * s) * unit
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        norm = max(float(np.abs(gx).max()), float(np.abs(gy).max()), 1e-6)
        map_x = (xx + amp * gx / norm).astype(np.float32)
        map_y = (yy + amp * gy / norm).astype(np.float32)
        # haze: thicker where the film bunches up, and towards the frame edges where it wraps round
        r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
        haze = s * (0.30 + 0.12 * _smooth_noise(rng, h, w, 50 * unit) + 0.12 * r2 + 0.2 * creases)
        haze = np.clip(haze, 0.0, 0.8).astype(np.float32)
        blur_mix = np.clip(s * (0.75 + 0.5 * _smooth_noise(rng, h, w, 45 * unit)), 0.0, 1.0).astype(np.float32)
        # sheen: the crease flanks that face the light, plus broad soft glare patches
        light = rng.uniform(0, 2 * math.pi)
        cg_y, cg_x = np.gradient(creases)
        flank = cg_x * math.cos(light) + cg_y * math.sin(light)
        spec = np.clip(flank / (np.abs(flank).max() + 1e-6), 0, 1) ** 1.2
        spec = cv2.GaussianBlur(spec.astype(np.float32), (0, 0), 1.5 * unit)
        glare = np.clip(_smooth_noise(rng, h, w, 60 * unit) - 0.2, 0, 1)
        spec = (0.25 + 0.45 * s) * 255.0 * spec + 45.0 * s * glare
        tint = np.array([1.0, 1.0, 1.0], np.float32) + rng.uniform(-0.03, 0.03, 3).astype(np.float32)
        fields = (map_x, map_y, haze[..., None], blur_mix[..., None], spec.astype(np.float32)[..., None], tint,
                  max(1.0, (1.5 + 2.5 * s) * unit))
        self._cache[key] = fields
        return fields

    def apply(self, frame, t=0):
        """The frame as seen through this film (uint8 HxWx3). ``t`` only flickers the glints."""
        _check_frame(frame)
        h, w = frame.shape[:2]
        map_x, map_y, haze, blur_mix, spec, tint, sigma = self._fields(h, w)
        img = cv2.remap(frame, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        soft = cv2.GaussianBlur(img, (0, 0), sigma)
        x = img.astype(np.float32)
        x += blur_mix * (soft.astype(np.float32) - x)
        mean = float(frame.mean())
        veil = (70.0 + 0.9 * mean) * tint                       # scattered light follows the scene
        flicker = 0.85 + 0.15 * math.sin(0.21 * t + self.seed)
        x = x * (1.0 - haze) + veil * haze + spec * (flicker * (0.4 + mean / 255.0))
        return np.clip(x, 0, 255).astype(np.uint8)

    def __repr__(self):
        return "PlasticFilm(strength=%g, seed=%d)" % (self.strength, self.seed)


class Raindrops(object):
    """Water drops on the lens.

    Args:
        count: drops on the lens on average.
        radius_min, radius_max: drop radius as a fraction of the frame width
            (sizes follow a power law: many small, a few large). A DonkeyCar
            lens is a few millimetres across, so one drop covers a good part of it.
        speed: how fast the sliding drops run down (1 = about a frame height
            per 40 s; 0 = all drops still).
        seed: one seed = one shower.
    """

    EPOCH = 200        # frames; drops are drawn per epoch so any t can be rendered directly
    LIFE = (250, 700)  # frames a drop stays (12-35 s)

    def __init__(self, count=12, radius_min=0.025, radius_max=0.10, speed=1.0, seed=0):
        count = int(count)
        if count < 0:
            raise LatrefError("raindrop count must be >= 0, got %d" % count)
        if not 0.0 < float(radius_min) <= float(radius_max) <= 0.3:
            raise LatrefError("raindrop radii need 0 < radius_min <= radius_max <= 0.3, got %g, %g"
                              % (radius_min, radius_max))
        if float(speed) < 0:
            raise LatrefError("raindrop speed must be >= 0, got %g" % speed)
        self.count = count
        self.radius_min = float(radius_min)
        self.radius_max = float(radius_max)
        self.speed = float(speed)
        self.seed = int(seed)
        self._epochs = {}
        self._patches = {}
        self._grids = {}

    # -- the shower --------------------------------------------------------
    def _epoch(self, k):
        """Drops born in epoch k: (birth, life, x, y, r, aspect, vy, mag, wobble) rows, all relative."""
        if k in self._epochs:
            return self._epochs[k]
        rng = np.random.default_rng([self.seed, 31337, k + 1000])
        mean_life = sum(self.LIFE) / 2.0
        n = int(rng.poisson(self.count * self.EPOCH / mean_life)) if k >= 0 else self.count
        # epoch -1 holds the drops already on the lens at t = 0
        birth = rng.uniform(0, self.EPOCH, n) + k * self.EPOCH if k >= 0 else -rng.uniform(0, 100, n)
        life = rng.uniform(self.LIFE[0], self.LIFE[1], n)
        u = rng.uniform(0, 1, n)
        lo, hi = self.radius_min, self.radius_max
        r = lo * (hi / lo) ** (u ** 1.3)                             # many small, few big
        sliding = rng.uniform(0, 1, n) < 0.35
        vy = np.where(sliding, rng.uniform(0.2, 1.0, n), rng.uniform(0.0, 0.05, n)) * self.speed / 800.0
        rows = np.stack([birth, life, rng.uniform(-0.05, 1.05, n), rng.uniform(-0.05, 1.0, n), r,
                         rng.uniform(0.85, 1.25, n), vy, rng.uniform(2.5, 5.0, n), rng.uniform(0, 6.28, n)], 1)
        if len(self._epochs) > 8:
            self._epochs.clear()
        self._epochs[k] = rows
        return rows

    def drops_at(self, t):
        """Alive drops at frame t: array of (x, y, r, aspect, mag) rows, relative units, back to front."""
        k = int(math.floor(t / self.EPOCH))
        rows = [self._epoch(j) for j in range(max(k - 4, 0), k + 1)] + [self._epoch(-1)]
        d = np.vstack(rows) if rows else np.zeros((0, 9))
        age = t - d[:, 0]
        alive = (age >= 0) & (age < d[:, 1])
        d, age = d[alive], age[alive]
        x = d[:, 2] + 0.004 * np.sin(0.01 * age + d[:, 8])
        y = d[:, 3] + d[:, 6] * age
        keep = y - d[:, 4] < 1.05
        out = np.stack([x, y, d[:, 4], d[:, 5], d[:, 7]], 1)[keep]
        return out[np.argsort(out[:, 2])[::-1]]                      # big drops first, small on top

    # -- rendering ---------------------------------------------------------
    def _patch(self, rx, ry, mag):
        """One drop's look around its (whole-pixel) centre: source offsets, alpha, rim shade, glint.

        A ball lens: an inverted view of a region ``mag`` times the drop, squeezed at the rim.
        Cached: a drop keeps its size for life, only its centre moves.
        """
        key = (round(rx, 3), round(ry, 3), round(mag, 4))
        patch = self._patches.get(key)
        if patch is None:
            n, m = int(ry) + 2, int(rx) + 2
            dy, dx = np.mgrid[-n:n + 1, -m:m + 1].astype(np.float32)
            rho = np.sqrt((dx / rx) ** 2 + (dy / ry) ** 2)
            squeeze = mag * (1.0 + 0.9 * rho ** 2)
            a = np.clip((1.0 - rho) / max(0.3, 1.5 / rx), 0.0, 1.0).astype(np.float32)
            take = a > 0
            rim = np.where(take, 1.0 - 0.28 * np.exp(-((rho - 0.82) / 0.12) ** 2), 1.0).astype(np.float32)
            gx, gy = dx / rx + 0.35, dy / ry + 0.4
            glint = np.where(take, np.exp(-(gx * gx + gy * gy) / 0.02), 0.0).astype(np.float32)
            patch = (n, m, -dx * squeeze, -0.6 * ry - dy * squeeze, take, a, rim, glint)
            if len(self._patches) > 512:
                self._patches.clear()
            self._patches[key] = patch
        return patch

    def _drops_on(self, frame, t):
        """The drops on the lens at time ``t`` for a checked ``frame`` (shared by the sharp and soft drops)."""
        _check_frame(frame)
        return self.drops_at(int(t))

    def apply(self, frame, t=0):
        """The frame with the drops on the lens at time ``t`` (uint8 HxWx3)."""
        drops = self._drops_on(frame, t)
        if len(drops) == 0:
            return frame.copy()
        h, w = frame.shape[:2]
        pad = int(self.radius_max * w * 1.3 + 0.06 * max(w, h)) + 4     # drops may hang over the frame edge
        key = (h, w)
        if key not in self._grids:
            yy, xx = np.mgrid[-pad:h + pad, -pad:w + pad].astype(np.float32)
            self._grids[key] = (xx, yy)
        xx, yy = self._grids[key]
        map_x, map_y = xx.copy(), yy.copy()
        alpha = np.zeros_like(xx)
        shade = np.ones_like(xx)
        glint = np.zeros_like(xx)
        for x, y, r, aspect, mag in drops:
            rx = max(r * w, 1.0)
            n, m, sx, sy, take, a, rim, gl = self._patch(rx, rx * aspect, mag)
            ci, cj = int(round(y * h)) + pad, int(round(x * w)) + pad
            if ci - n < 0 or cj - m < 0 or ci + n + 1 > h + 2 * pad or cj + m + 1 > w + 2 * pad:
                continue
            win = (slice(ci - n, ci + n + 1), slice(cj - m, cj + m + 1))
            np.copyto(map_x[win], sx + (cj - pad), where=take)
            np.copyto(map_y[win], sy + (ci - pad), where=take)
            np.maximum(alpha[win], a, out=alpha[win])
            np.minimum(shade[win], rim, out=shade[win])
            glint[win] += gl
        crop = (slice(pad, pad + h), slice(pad, pad + w))
        refr = cv2.remap(frame, map_x[crop], map_y[crop], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        refr = cv2.GaussianBlur(refr, (0, 0), max(1.0, 1.3 * w / 160.0)).astype(np.float32)   # out of focus
        refr = refr * 1.04 + 6.0                                     # drops gather light: a bit brighter, flatter
        a = alpha[crop][..., None]
        out = frame.astype(np.float32) * (1.0 - a) + refr * shade[crop][..., None] * a + (70.0 * glint[crop])[..., None]
        return np.clip(out, 0, 255).astype(np.uint8)

    def __repr__(self):
        return "Raindrops(count=%d, radius_min=%g, radius_max=%g, speed=%g, seed=%d)" % (
            self.count, self.radius_min, self.radius_max, self.speed, self.seed)


class SoftDrops(Raindrops):
    """Out-of-focus water drops on a small wide-angle lens.

    Args:
        count: drops on the lens on average (few: each is large).
        radius_min, radius_max: disc radius as a fraction of the frame width.
        blur: the blur of the scene behind a drop (Gaussian sigma, fraction of the width).
        haze: 0..1, how much scattered light veils the scene inside a drop (brighter, flatter).
        rim: 0..0.5, how much darker the faint rim at the disc's edge is.
        speed: as for :class:`Raindrops` (a few drops slide, the rest stay).
        seed: one seed = one shower.

    The drops come and go as :class:`Raindrops`' do (same persistence and sliding); only the
    look differs: no inverted ball-lens image, but a soft-edged disc of blurred, hazed scene.
    """

    def __init__(self, count=3, radius_min=0.1, radius_max=0.16, blur=0.05, haze=0.15, rim=0.06, speed=1.0, seed=0):
        super(SoftDrops, self).__init__(count, radius_min, radius_max, speed, seed)
        if not float(blur) > 0:
            raise LatrefError("soft drop blur must be > 0, got %g" % blur)
        if not 0.0 <= float(haze) <= 1.0:
            raise LatrefError("soft drop haze must be in [0, 1], got %g" % haze)
        if not 0.0 <= float(rim) <= 0.5:
            raise LatrefError("soft drop rim must be in [0, 0.5], got %g" % rim)
        self.blur = float(blur)
        self.haze = float(haze)
        self.rim = float(rim)

    def apply(self, frame, t=0):
        """The frame with the out-of-focus drops on the lens at time ``t`` (uint8 HxWx3)."""
        drops = self._drops_on(frame, t)
        if len(drops) == 0:
            return frame.copy()
        h, w = frame.shape[:2]
        key = (h, w)
        if key not in self._grids:
            yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
            self._grids[key] = (xx, yy)
        xx, yy = self._grids[key]
        alpha = np.zeros((h, w), np.float32)
        ring = np.zeros((h, w), np.float32)
        for x, y, r, aspect, _ in drops:
            rx = max(r * w, 1.0)
            ry = rx * aspect
            rho = np.sqrt(((xx - x * w) / rx) ** 2 + ((yy - y * h) / ry) ** 2)
            a = np.clip((1.0 - rho) / 0.25, 0.0, 1.0)
            np.maximum(alpha, a * a * (3.0 - 2.0 * a), out=alpha)          # out of focus: a soft edge
            np.maximum(ring, np.exp(-((rho - 0.9) / 0.07) ** 2), out=ring)
        soft = cv2.GaussianBlur(frame, (0, 0), max(1.0, self.blur * w)).astype(np.float32)
        veil = 50.0 + 0.9 * float(frame.mean())                          # scattered light follows the scene
        inside = soft * (1.0 - self.haze) + veil * self.haze
        a = alpha[..., None]
        out = frame.astype(np.float32) * (1.0 - a) + inside * a
        out *= (1.0 - self.rim * ring)[..., None]
        return np.clip(out, 0, 255).astype(np.uint8)

    def __repr__(self):
        return ("SoftDrops(count=%d, radius_min=%g, radius_max=%g, blur=%g, haze=%g, rim=%g, speed=%g, seed=%d)"
                % (self.count, self.radius_min, self.radius_max, self.blur, self.haze, self.rim, self.speed,
                   self.seed))


class LaggedActions(object):
    """A late-reacting driver on recorded frames: over the stretch [start, start + length) each
    record's steering (and throttle) becomes the one recorded ``lag`` records earlier, as a laggy
    radio link or a slow human gives - the image is what the camera saw, the action is meant for an
    older one. The frames are not touched; ``apply`` rewrites the action arrays of a tub copy
    (``tub_subset.copy_subset(..., actions=LaggedActions(...).apply)``).
    """

    def __init__(self, start, length, lag):
        if int(lag) < 1 or int(length) < 1 or int(start) < int(lag):
            raise LatrefError("a lagged stretch needs lag >= 1, length >= 1 and start >= lag, got start=%d "
                              "length=%d lag=%d" % (int(start), int(length), int(lag)))
        self.start, self.length, self.lag = int(start), int(length), int(lag)

    def apply(self, angles, throttles):
        """New (angles, throttles) arrays with the stretch lagged; the inputs are left as they are."""
        angles, throttles = np.array(angles, np.float64), np.array(throttles, np.float64)
        a, b = self.start, min(self.start + self.length, len(angles))
        angles[a:b] = angles[a - self.lag:b - self.lag].copy()
        throttles[a:b] = throttles[a - self.lag:b - self.lag].copy()
        return angles, throttles

    def __repr__(self):
        return "LaggedActions(start=%d, length=%d, lag=%d)" % (self.start, self.length, self.lag)


def make_lens(kind, seed=0, **params):
    """A lens corruption by name (one of ``LENS_KINDS``) with its parameters."""
    if kind == "plastic":
        return PlasticFilm(seed=seed, **params)
    if kind == "raindrop":
        return Raindrops(seed=seed, **params)
    if kind == "softdrop":
        return SoftDrops(seed=seed, **params)
    if kind == "collision":
        raise LatrefError("'collision' is a crash, not a lens effect: record it with the simulator")
    raise LatrefError("unknown lens corruption %r; choose one of %s" % (kind, ", ".join(LENS_KINDS)))


def random_lens(kind, seed=0):
    """A lens corruption with parameters drawn from PARAM_RANGES (one look per seed)."""
    rng = np.random.default_rng([int(seed), 99])
    if kind == "plastic":
        return PlasticFilm(strength=rng.uniform(*PARAM_RANGES["plastic"]["strength"]), seed=seed)
    if kind == "raindrop":
        pr = PARAM_RANGES["raindrop"]
        lo = rng.uniform(*pr["radius_min"])
        return Raindrops(count=int(rng.integers(*pr["count"])), radius_min=lo,
                         radius_max=max(lo, rng.uniform(*pr["radius_max"])),
                         speed=rng.uniform(*pr["speed"]), seed=seed)
    if kind == "softdrop":
        pr = PARAM_RANGES["softdrop"]
        lo = rng.uniform(*pr["radius_min"])
        return SoftDrops(count=int(rng.integers(*pr["count"])), radius_min=lo,
                         radius_max=max(lo, rng.uniform(*pr["radius_max"])), blur=rng.uniform(*pr["blur"]),
                         haze=rng.uniform(*pr["haze"]), rim=rng.uniform(*pr["rim"]),
                         speed=rng.uniform(*pr["speed"]), seed=seed)
    return make_lens(kind, seed)


def corrupt_frames(frames, kind, seed=0, start_t=0, **params):
    """Corrupt a sequence of frames (one contiguous stretch): list/array in, uint8 (N, H, W, 3) out."""
    lens = make_lens(kind, seed, **params)
    out = [lens.apply(np.asarray(f), start_t + i) for i, f in enumerate(frames)]
    if not out:
        return np.zeros((0, 0, 0, 3), np.uint8)
    return np.stack(out)
