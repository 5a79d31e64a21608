"""Held-out event family C: crashes, frozen cameras and blank cameras, for measurement only.

What it is for
--------------
Out-of-sample measurement of a detector of corrupted frames. This family was written apart from the
detector and from the project's own corruption generators, without looking at either, so that a rate
measured on it says how the detector does on failures nobody tuned it for. Nothing may be tuned on it:
no threshold, no feature, no model choice, no generator of the project's own. A result on this family
is reported as it comes, once.

Each event covers a stretch of ``length`` frames of a real recording (a small DonkeyCar: 160x120 RGB
camera at 20 Hz on indoor floor tracks). ``random_event_c(kind, seed, length)`` draws one event; its
``apply(frame, t)`` takes the recording's *clean* frame at place ``t`` of the stretch (uint8 HxWx3 BGR,
as OpenCV reads it; never modified) and returns what the broken camera would have delivered there. The
recorded actions are never changed: the car pushes on, or drives on blind. Frames go in once each, in
increasing ``t``, ``t = 0`` first; an event keeps what it needs from earlier frames (the last clean
frame before the failure). The output depends only on the seed, ``t`` and the frames given: a fresh
event from the same seed run over the same frames gives the same bytes.

Kinds
-----
``crash_c``
    The car drives into an obstacle and stays pressed against it while the throttle still says forward.
    Over the first ``ramp`` frames (3-15) the view closes in on a point of the last clean frame, as a
    camera does that moves straight at it at constant speed (the magnification grows as 1/distance, to
    ``zoom`` 1.5-3.5 at contact); the obstacle, near and out of focus, grows from that point with the
    same magnification and fades in. Its shape is one of: a wall (the whole view, or all but a strip of
    floor at the bottom), a box (from the bottom, its top edge in view, sometimes a side edge too), a
    chair or table leg (an upright band 30-70 % of the width), a skirting board (board below, wall
    above, the join in view), or something met at an angle (from the left or right side). It covers
    30-100 % of the view, its edges soft (defocus) and a little tilted, sometimes with a lit or shaded
    rim. Its colour is a plausible indoor surface (white or beige plaster, cardboard, grey plastic,
    white or wooden board, black or chrome chair leg, dark furniture wood), dimmed a little by the car's
    own shadow and tinted by the room's colour cast (the mean colour of the last clean frame, 30-80 %),
    with soft shading across it and a faint low-frequency texture. As the bumper hits, the camera may
    yaw/tilt a little (up to 3 degrees, 3 % of the frame) and stay so. Afterwards the wheels spin: the
    camera vibrates, fresh each frame (a shift of sd 0.2-1 % of the frame, at most twice that:
    sub-pixel to a few pixels at 160x120; a rotation of sd up to half a degree), while auto-exposure
    drifts (time constant 2-8 frames) toward the surface's brightness, by a few to twenty percent. The scene behind is the last clean frame: the car stands, it
    does not move on. In about a third of the draws the driver backs off over the last 10-30 % of the
    stretch: the view pulls slowly back out (the magnification falls back part of the way), the
    vibration calms. Sensor noise of sigma 0.8-3 grey levels on every frame.

``frozen_c``
    The camera stops delivering new images while the car drives on blind. One failure mode per draw:
    ``same``: the driver hands back the last buffer (the frame at t = 0), byte-identical every time;
    ``jpeg``: the stale buffer re-encoded each time, JPEG quality drawn per frame in 70-95;
    ``alternate``: two stale buffers in turn, A, B, A, B, ... (A = the frame at t = 0, B = the first
    frame after it);
    ``torn``: the stale frame where, on some frames (probability 25-75 % each), one or two horizontal
    bands of 2-10 rows (at 120 rows; scaled with the height) come from the current real frame, a partial
    update, sometimes shifted sideways by up to 3 % of the width;
    ``drift``: the stale frame while auto-exposure and white balance still adjust (a slow gain drift of
    2-8 % overall and up to 3 % per channel, time constant 5-40 frames) with fresh sensor noise of sigma
    0.5-2.5 grey levels.

``blank_c``
    The camera delivers frames with no scene: a loose ribbon cable or a sensor fault. One per draw:
    ``black``: black level 1-14 with sensor noise (sigma 0.8-3.5) and a faint column pattern;
    ``green`` / ``magenta``: a uniform frame of one colour plane (a Pi camera colour-plane fault), a
    little vignetting, noise 1-5; ``grey``: a mid-grey frame (90-165, channels within 6 of each other),
    noise 1-4; ``bands``: the scene overwhelmed, over 60-100 % of the view's height, by heavy horizontal
    stripes (period 2-15 % of the height, random colours) that roll 2-25 % of the height each frame,
    with heavy noise (sigma 8-35) and at most 20 % of the scene showing through. Level and gain flicker
    a little from frame to frame; the noise is fresh each frame, so frames are (almost never)
    byte-identical.

Sizes
-----
Every position and size is a fraction of the frame's width or height (points, edges, softness, jitter,
band heights, stripe periods, roll speeds) and every texture is drawn at a fixed low resolution and
resized, so one draw renders the same at 160x120, 224x224 or 320x240. Noise is per pixel, in grey
levels. Per-size grids and textures are cached on the event.

Seeds: ``np.random.default_rng([seed, SALT, HELDOUT_C_KINDS.index(kind)])`` draws the parameters; the
per-frame randomness (noise, jitter, JPEG quality, tears, flicker) comes from a generator seeded with
``t`` as well, so it does not depend on how often ``apply`` was called. Sensor noise is Gaussian, per
pixel and channel: each frame sums two slices, at offsets drawn for that frame, of two banks of noise
made once per size from the seed (fresh normals every frame would cost more than the rest of a frame).
Python 3.6-safe; numpy and OpenCV only.
"""
import numbers

import cv2
import numpy as np

from donkey_latref.errors import LatrefError

HELDOUT_C_KINDS = ("crash_c", "frozen_c", "blank_c")
SALT = 73519

_FROZEN_MODES = ("same", "jpeg", "alternate", "torn", "drift")
_BLANK_MODES = ("black", "green", "magenta", "grey", "bands")
_OBSTACLES = ("wall", "box", "leg", "skirting", "side")
_FAR = 10.0                                    # an edge this far out (in frame fractions) is never in view

# Indoor surfaces, BGR, as a close, shaded surface looks to the camera before auto-exposure.
_SURFACES = {
    "plaster": (208.0, 214.0, 220.0),
    "beige_wall": (165.0, 190.0, 212.0),
    "cardboard": (82.0, 128.0, 172.0),
    "grey_plastic": (112.0, 116.0, 121.0),
    "white_board": (222.0, 226.0, 229.0),
    "wood_board": (62.0, 104.0, 152.0),
    "black_leg": (34.0, 35.0, 38.0),
    "chrome_leg": (138.0, 140.0, 146.0),
    "dark_wood": (40.0, 58.0, 88.0),
}
_SURFACES_FOR = {
    "wall": ("plaster", "beige_wall"),
    "box": ("cardboard", "grey_plastic", "white_board"),
    "leg": ("black_leg", "chrome_leg", "wood_board", "dark_wood"),
    "skirting": ("white_board", "wood_board"),
    "side": ("plaster", "beige_wall", "cardboard", "grey_plastic", "dark_wood"),
}


def random_event_c(kind, seed, length):
    """A random draw of one kind for a stretch of `length` frames (length >= 1)."""
    if not isinstance(kind, str) or kind not in HELDOUT_C_KINDS:
        raise LatrefError("unknown held-out family C kind {!r}: expected one of {}".format(
            kind, ", ".join(HELDOUT_C_KINDS)))
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or int(seed) < 0:
        raise LatrefError("seed must be a non-negative integer, got {!r}".format(seed))
    if isinstance(length, bool) or not isinstance(length, numbers.Integral) or int(length) < 1:
        raise LatrefError("length must be an integer >= 1, got {!r}".format(length))
    cls = {"crash_c": CrashC, "frozen_c": FrozenC, "blank_c": BlankC}[kind]
    return cls(int(seed), int(length))


def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def _fmt(value):
    if isinstance(value, float):
        return "{:.4g}".format(value)
    if isinstance(value, tuple):
        return "(" + ", ".join(_fmt(v) for v in value) + ")"
    return repr(value)


class _Event(object):
    """One drawn event: parameters drawn in __init__, frames rendered by apply(frame, t)."""

    kind = None

    def __init__(self, seed, length):
        self.seed = seed
        self.length = length
        self._kind_index = HELDOUT_C_KINDS.index(self.kind)
        self._params = []                       # names shown by repr, in draw order
        self._shape = None
        self._last_t = -1
        self._cache = {}
        self._draw(np.random.default_rng([seed, SALT, self._kind_index]))

    def _set(self, name, value):
        setattr(self, name, value)
        self._params.append(name)

    def _frame_rng(self, t):
        return np.random.default_rng([self.seed, SALT, self._kind_index, 1, t])

    def __repr__(self):
        parts = ["seed={}".format(self.seed), "length={}".format(self.length)]
        parts += ["{}={}".format(name, _fmt(getattr(self, name))) for name in self._params]
        return "{}({})".format(type(self).__name__, ", ".join(parts))

    def apply(self, frame, t):
        """The broken camera's frame at place `t` of the stretch, given the clean `frame` there."""
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 \
                or frame.shape[2] != 3:
            raise LatrefError("frame must be a uint8 HxWx3 array, got {}".format(_describe(frame)))
        if frame.shape[0] < 16 or frame.shape[1] < 16:
            raise LatrefError("frame must be at least 16x16, got {}x{}".format(
                frame.shape[1], frame.shape[0]))
        if isinstance(t, bool) or not isinstance(t, numbers.Integral) or not 0 <= int(t) < self.length:
            raise LatrefError("t must be an integer in 0..{}, got {!r}".format(self.length - 1, t))
        t = int(t)
        if t == 0:
            self._shape = frame.shape
            self._start(frame)
        elif self._shape is None:
            raise LatrefError("{}: apply t=0 first (it holds the last clean frame), got t={}".format(
                self.kind, t))
        elif frame.shape != self._shape:
            raise LatrefError("{}: frame is {}x{}, the stretch began at {}x{}".format(
                self.kind, frame.shape[1], frame.shape[0], self._shape[1], self._shape[0]))
        elif t <= self._last_t:
            raise LatrefError("{}: t must increase within a stretch (t={} after t={}); start again at t=0"
                              .format(self.kind, t, self._last_t))
        self._last_t = t
        return self._render(frame, t)

    def _start(self, frame):
        pass

    def _noise(self, rng, shape):
        """Unit Gaussian sensor noise for one frame: the sum of two slices, at offsets drawn from `rng`,
        of two banks of Gaussian noise made once per size (drawing fresh normals every frame would cost
        more than the rest of a frame)."""
        n = int(np.prod(shape))
        key = ("noise", n)
        if key not in self._cache:
            bank_rng = np.random.default_rng([self.seed, SALT, self._kind_index, 2, n])
            self._cache[key] = [bank_rng.standard_normal(5 * n, dtype=np.float32) * np.float32(0.5 ** 0.5)
                                for _ in range(2)]
        a, b = self._cache[key]
        i, j = (int(v) for v in rng.integers(0, 4 * n, 2))
        return (a[i:i + n] + b[j:j + n]).reshape(shape)

    def _grids(self, h, w):
        key = ("grid", h, w)
        if key not in self._cache:
            y, x = np.mgrid[0:h, 0:w].astype(np.float32)
            self._cache[key] = (x, y, (x + 0.5) / w, (y + 0.5) / h)
        return self._cache[key]


def _describe(frame):
    if isinstance(frame, np.ndarray):
        return "{} array of shape {}".format(frame.dtype, frame.shape)
    return type(frame).__name__


def _finish(img, gain, noise, sigma):
    """uint8 of img * gain + noise * sigma, rounded and clipped to 0..255."""
    return cv2.addWeighted(img, float(gain), noise, float(sigma), 0.0, dtype=cv2.CV_8U)


def _lowres_field(rng, gh, gw):
    return rng.standard_normal((gh, gw)).astype(np.float32)


class CrashC(_Event):
    """crash_c: the car drives into an obstacle and stays pressed against it."""

    kind = "crash_c"

    def _draw(self, rng):
        ramp = int(rng.integers(3, 16))
        self._set("obstacle", _OBSTACLES[int(rng.integers(len(_OBSTACLES)))])
        rect = self._draw_rect(rng)
        self._set("rect", tuple(round(v, 4) for v in rect))             # left, right, top, bottom
        left, right, top, bottom = rect
        self._set("point", (round(_u(rng, max(left, 0.15), min(right, 0.85)), 4),
                            round(_u(rng, max(top, 0.2), min(bottom, 0.85)), 4)))
        self._set("tilt_deg", _u(rng, -8.0, 8.0))
        self._set("zoom", _u(rng, 1.5, 3.5))
        self._set("ramp", max(1, min(ramp, self.length - 1)))
        names = _SURFACES_FOR[self.obstacle]
        self._set("surface", names[int(rng.integers(len(names)))])
        shade = _u(rng, 0.62, 1.05)
        tint = rng.uniform(0.94, 1.06, 3)
        self._colour = np.asarray(_SURFACES[self.surface]) * shade * tint
        self._set("brightness", shade)
        self._set("ambient", _u(rng, 0.3, 0.8))             # how much of the scene's colour cast it takes
        if self.obstacle == "skirting":
            self._set("wall_above", ("plaster", "beige_wall")[int(rng.integers(2))])
            self._colour_above = np.asarray(_SURFACES[self.wall_above]) * _u(rng, 0.7, 1.05) * \
                rng.uniform(0.95, 1.05, 3)
            self._set("split", _u(rng, 0.25, 0.65) - self.point[1])      # the board's top, from the point
        self._set("softness", _u(rng, 0.01, 0.05))
        self._set("rim", _u(rng, -25.0, 25.0) if rng.random() < 0.6 else 0.0)
        angle = _u(rng, 0, 2 * np.pi)
        self._set("shading", (_u(rng, 0.05, 0.25), round(float(np.degrees(angle)), 1), _u(rng, 0.0, 0.3)))
        self._shade_dir = (np.cos(angle), np.sin(angle))
        self._tex_coarse = _lowres_field(rng, 5, 6)
        self._tex_fine = _lowres_field(rng, 24, 32)
        self._set("texture", (_u(rng, 0.02, 0.07), _u(rng, 0.01, 0.04)))
        hit = rng.random() < 0.7
        self._set("impact", (_u(rng, -3.0, 3.0) if hit else 0.0, _u(rng, -0.03, 0.03) if hit else 0.0,
                             _u(rng, -0.03, 0.02) if hit else 0.0))                 # deg, dx, dy
        self._set("jitter", (_u(rng, 0.002, 0.01), _u(rng, 0.0, 0.5)))           # shift sd (of W, H), deg
        mean = float(np.mean(self._colour))
        self._set("exposure", (float(np.clip((120.0 / mean) ** _u(rng, 0.1, 0.35), 0.82, 1.22)),
                               _u(rng, 2.0, 8.0)))                                  # final gain, tau
        self._set("noise", _u(rng, 0.8, 3.0))
        backs = rng.random() < 0.35
        frac, pull = _u(rng, 0.1, 0.3), _u(rng, 0.2, 0.6)
        n_back = int(round(frac * self.length))
        start = self.length - n_back
        ok = backs and n_back >= 2 and start >= self.ramp + 1
        self._set("backoff", (start, pull) if ok else None)        # first frame, share of the zoom kept

    def _draw_rect(self, rng):
        far = _FAR
        if self.obstacle == "wall":
            return (-far, far, -far, _u(rng, 0.75, 1.25))
        if self.obstacle == "box":
            left, right = -far, far
            side = int(rng.integers(3))
            if side == 1:
                left = _u(rng, 0.05, 0.3)
            elif side == 2:
                right = 1.0 - _u(rng, 0.05, 0.3)
            return (left, right, _u(rng, 0.0, 0.55), far)
        if self.obstacle == "leg":
            width = _u(rng, 0.3, 0.7)
            centre = _u(rng, width / 2, 1.0 - width / 2)
            return (centre - width / 2, centre + width / 2, -far, far)
        if self.obstacle == "skirting":
            return (-far, far, -far, far)
        if rng.random() < 0.5:                                            # side, from the left
            return (-far, _u(rng, 0.3, 1.0), -far, far)
        return (_u(rng, 0.0, 0.7), far, -far, far)

    def _surfaces(self, h, w):
        key = ("surface", h, w)
        if key not in self._cache:
            _, _, xf, yf = self._grids(h, w)
            grad, _, vignette = self.shading
            shade = 1.0 + grad * 2.0 * (self._shade_dir[0] * (xf - 0.5) + self._shade_dir[1] * (yf - 0.5)) \
                - vignette * 2.0 * ((xf - 0.5) ** 2 + (yf - 0.5) ** 2)
            coarse = cv2.resize(self._tex_coarse, (w, h), interpolation=cv2.INTER_CUBIC)
            fine = cv2.resize(self._tex_fine, (w, h), interpolation=cv2.INTER_LINEAR)
            fine = cv2.GaussianBlur(fine, (0, 0), max(0.5, 0.01 * w))
            light = (shade * (1.0 + self.texture[0] * coarse + self.texture[1] * fine)).astype(np.float32)
            below = light[:, :, None] * (self._colour * self._tint).astype(np.float32)
            above = None
            if self.obstacle == "skirting":
                above = light[:, :, None] * (self._colour_above * self._tint).astype(np.float32) - below
            self._cache[key] = (below, above)
        return self._cache[key]

    def _start(self, frame):
        self._stale = frame.copy()
        mean = frame.reshape(-1, 3).mean(0) + 1.0
        self._tint = np.clip((mean / mean.mean()) ** self.ambient, 0.8, 1.25)   # the room's light and white balance
        for key in [k for k in self._cache if k[0] == "surface"]:
            del self._cache[key]

    def _schedule(self, t):
        """(zoom, obstacle scale, obstacle opacity, vibration share, exposure weight) at place t."""
        ramp, zoom = self.ramp, self.zoom
        p = min(1.0, (t + 1.0) / ramp)
        z = 1.0 / (1.0 - (1.0 - 1.0 / zoom) * p)                # constant approach speed: 1 / distance
        q = min(1.0, max(0.0, (p - 0.25) / 0.6))
        opacity = q * q * (3 - 2 * q)                           # near and out of focus: it takes over late
        shake = 0.3 if t < ramp else 1.0
        if self.backoff is not None and t >= self.backoff[0]:
            start, pull = self.backoff
            q = (t - start + 1.0) / (self.length - start)
            q = q * q * (3 - 2 * q)
            z = zoom - (zoom - (1.0 + (zoom - 1.0) * pull)) * q
            shake = 0.3
        tau = self.exposure[1]
        exposure = 1.0 - np.exp(-max(0.0, t - 0.5 * ramp) / tau)
        return z, z / zoom, opacity, shake, exposure

    def _render(self, frame, t):
        h, w = frame.shape[:2]
        rng = self._frame_rng(t)
        z, scale, opacity, shake, exposure = self._schedule(t)
        hit = float(np.clip((t + 1.0 - (self.ramp - 1)) / 2.0, 0.0, 1.0))
        amp, rot = self.jitter
        dev = np.clip(rng.standard_normal(3), -2.0, 2.0)
        angle = self.impact[0] * hit + rot * shake * dev[0]
        dx = (self.impact[1] * hit + amp * shake * dev[1]) * w
        dy = (self.impact[2] * hit + amp * shake * dev[2]) * h
        px, py = self.point[0] * w - 0.5, self.point[1] * h - 0.5
        jit = cv2.getRotationMatrix2D((w / 2.0 - 0.5, h / 2.0 - 0.5), angle, 1.0)
        jit[:, 2] += (dx, dy)
        zm = np.array([[z, 0.0, (1.0 - z) * px], [0.0, z, (1.0 - z) * py], [0.0, 0.0, 1.0]])
        full = np.vstack([jit, [0.0, 0.0, 1.0]]).dot(zm)[:2]
        scene = cv2.warpAffine(self._stale, full, (w, h), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT101).astype(np.float32)
        # the obstacle in the displayed frame: stable coordinates through the inverse of the jitter
        inv = cv2.invertAffineTransform(jit)
        c, s = np.cos(np.radians(self.tilt_deg)), np.sin(np.radians(self.tilt_deg))
        ax = (inv[0, 0] / w, inv[0, 1] / w, (inv[0, 2] + 0.5) / w - self.point[0])
        ay = (inv[1, 0] / h, inv[1, 1] / h, (inv[1, 2] + 0.5) / h - self.point[1])
        x, y, _, _ = self._grids(h, w)
        left, right, top, bottom = self.rect
        soft = max(1e-4, self.softness * scale)
        dist = None
        for (lo, hi, sign) in ((left, right, 0), (top, bottom, 1)):
            if lo <= -_FAR + 1 and hi >= _FAR - 1:
                continue
            if sign == 0:
                k = (c * ax[0] + s * ay[0], c * ax[1] + s * ay[1], c * ax[2] + s * ay[2])
                base = self.point[0]
            else:
                k = (-s * ax[0] + c * ay[0], -s * ax[1] + c * ay[1], -s * ax[2] + c * ay[2])
                base = self.point[1]
            coord = np.float32(k[0]) * x + np.float32(k[1]) * y + np.float32(k[2])
            for edge, sgn in ((lo, 1.0), (hi, -1.0)):
                if abs(edge) >= _FAR - 1:
                    continue
                d = (coord - np.float32((edge - base) * scale)) * np.float32(sgn)
                dist = d if dist is None else np.minimum(dist, d)
        below, above = self._surfaces(h, w)
        if dist is None:
            mask = np.full((h, w), opacity, np.float32)
        else:
            mask = np.clip(dist * np.float32(1.0 / soft) + np.float32(0.5), 0.0, 1.0)
        surface = below
        if above is not None:
            v = np.float32(-s * ax[0] + c * ay[0]) * x + np.float32(-s * ax[1] + c * ay[1]) * y + \
                np.float32(-s * ax[2] + c * ay[2])
            board = np.clip((v - np.float32(self.split * scale)) * np.float32(1.0 / soft) + np.float32(0.5),
                            0.0, 1.0)
            surface = below + (1.0 - board)[:, :, None] * above
            if self.rim:
                surface = surface + (np.float32(4.0 * self.rim) * board * (1.0 - board))[:, :, None]
        if dist is not None:
            if self.rim:
                surface = surface + (np.float32(4.0 * self.rim) * mask * (1.0 - mask))[:, :, None]
            mask = mask * np.float32(opacity)
        out = cv2.blendLinear(surface, scene, mask, np.float32(1.0) - mask)
        gain = 1.0 + (self.exposure[0] - 1.0) * exposure
        return _finish(out, gain, self._noise(rng, out.shape), self.noise)


class FrozenC(_Event):
    """frozen_c: the camera stops delivering new images; the car drives on blind."""

    kind = "frozen_c"

    def _draw(self, rng):
        self._set("mode", _FROZEN_MODES[int(rng.integers(len(_FROZEN_MODES)))])
        if self.mode == "jpeg":
            self._set("quality", (70, 95))
        elif self.mode == "torn":
            self._set("tear_rate", _u(rng, 0.25, 0.75))
            self._set("band_rows", (2.0 / 120, 10.0 / 120))           # a band's height, of H
            self._set("max_shift", 0.03)                               # of W
        elif self.mode == "drift":
            self._set("gain_drift", _u(rng, 0.02, 0.08) * (1 if rng.random() < 0.5 else -1))
            self._set("white_balance", tuple(round(v, 4) for v in rng.uniform(-0.03, 0.03, 3)))
            self._set("tau", _u(rng, 5.0, 40.0))
            self._set("noise", _u(rng, 0.5, 2.5))

    def _start(self, frame):
        self._stale = frame.copy()
        self._second = None

    def _render(self, frame, t):
        mode = self.mode
        if mode == "same":
            return self._stale.copy()
        if mode == "alternate":
            if self._second is None and t > 0:
                self._second = frame.copy()
            if t == 0 or (t % 2 == 0):
                return self._stale.copy()
            return self._second.copy()
        rng = self._frame_rng(t)
        if mode == "jpeg":
            quality = int(rng.integers(70, 96))
            ok, data = cv2.imencode(".jpg", self._stale, [int(cv2.IMWRITE_JPEG_QUALITY), quality])
            return cv2.imdecode(data, cv2.IMREAD_COLOR)
        if mode == "torn":
            out = self._stale.copy()
            if t > 0 and rng.random() < self.tear_rate:
                h, w = frame.shape[:2]
                for _ in range(int(rng.integers(1, 3))):
                    rows = max(1, int(round(_u(rng, self.band_rows[0], self.band_rows[1]) * h)))
                    y0 = int(rng.integers(0, h - rows + 1))
                    shift = int(round(_u(rng, -self.max_shift, self.max_shift) * w)) \
                        if rng.random() < 0.5 else 0
                    band = frame[y0:y0 + rows]
                    out[y0:y0 + rows] = np.roll(band, shift, axis=1) if shift else band
            return out
        h, w = frame.shape[:2]                                           # drift
        share = 1.0 - np.exp(-t / self.tau)
        gain = (1.0 + self.gain_drift * share) * (1.0 + np.asarray(self.white_balance) * share)
        out = self._stale.astype(np.float32) * gain.astype(np.float32)
        return _finish(out, 1.0, self._noise(rng, out.shape), self.noise)


class BlankC(_Event):
    """blank_c: frames with no scene (a loose ribbon cable or a sensor fault)."""

    kind = "blank_c"

    def _draw(self, rng):
        self._set("mode", _BLANK_MODES[int(rng.integers(len(_BLANK_MODES)))])
        mode = self.mode
        if mode == "black":
            self._set("level", _u(rng, 1.0, 14.0))
            self._set("noise", _u(rng, 0.8, 3.5))
            self._set("columns", _u(rng, 0.0, 2.5))                  # fixed-pattern column offsets
            self._set("flicker", _u(rng, 0.3, 1.5))                  # grey levels
            self._columns = rng.standard_normal(64).astype(np.float32)
        elif mode in ("green", "magenta"):
            lo, hi = (0.0, 30.0), (110.0, 220.0)
            if mode == "green":
                colour = (_u(rng, *lo), _u(rng, *hi), _u(rng, *lo))
            else:
                colour = (_u(rng, *hi), _u(rng, 0.0, 35.0), _u(rng, *hi))
            self._set("colour", colour)
            self._set("vignette", _u(rng, 0.0, 0.25))
            self._set("noise", _u(rng, 1.0, 5.0))
            self._set("flicker", _u(rng, 0.005, 0.03))               # relative gain
        elif mode == "grey":
            level = _u(rng, 90.0, 165.0)
            self._set("colour", tuple(level + _u(rng, -6.0, 6.0) for _ in range(3)))
            self._set("vignette", _u(rng, 0.0, 0.25))
            self._set("noise", _u(rng, 1.0, 4.0))
            self._set("flicker", _u(rng, 0.005, 0.03))
        else:
            cover = _u(rng, 0.6, 1.0)
            top = _u(rng, 0.0, 1.0 - cover)
            self._set("band_rows", (round(top, 4), round(top + cover, 4)))      # of H
            self._set("period", _u(rng, 0.02, 0.15))                           # a stripe, of H
            self._set("roll", _u(rng, 0.02, 0.25) * (1 if rng.random() < 0.5 else -1))   # of H per frame
            self._set("scene_weight", _u(rng, 0.0, 0.2))
            self._set("noise", _u(rng, 8.0, 35.0))
            self._set("flicker", _u(rng, 0.005, 0.03))
            self._stripes = self._draw_stripes(rng, 29)

    @staticmethod
    def _draw_stripes(rng, n):
        palette = np.array([[235, 240, 238], [12, 10, 14], [30, 200, 40], [200, 30, 210], [128, 128, 128]],
                           np.float32)
        colours = np.empty((n, 3), np.float32)
        for i in range(n):
            if rng.random() < 0.6:
                colours[i] = palette[int(rng.integers(len(palette)))] * rng.uniform(0.7, 1.05)
            else:
                colours[i] = rng.uniform(0, 255, 3)
        return colours

    def _base(self, h, w):
        key = ("base", h, w)
        if key not in self._cache:
            _, _, xf, yf = self._grids(h, w)
            if self.mode == "black":
                cols = cv2.resize(self._columns[None, :], (w, 1), interpolation=cv2.INTER_NEAREST)[0]
                base = np.repeat((self.level + self.columns * cols)[None, :, None], h, 0)
                base = np.repeat(base, 3, 2).astype(np.float32)
            else:
                light = 1.0 - self.vignette * 2.0 * ((xf - 0.5) ** 2 + (yf - 0.5) ** 2)
                base = (light[:, :, None] * np.asarray(self.colour, np.float32)).astype(np.float32)
            self._cache[key] = base
        return self._cache[key]

    def _render(self, frame, t):
        h, w = frame.shape[:2]
        rng = self._frame_rng(t)
        if self.mode == "black":
            out = self._base(h, w) + np.float32(self.flicker * rng.standard_normal())
        elif self.mode != "bands":
            out = self._base(h, w) * np.float32(1.0 + self.flicker * rng.standard_normal())
        else:
            _, _, _, yf = self._grids(h, w)
            offset = self.roll * t + 0.02 * rng.standard_normal()
            row = (yf[:, 0] + offset) / self.period
            index = np.floor(row).astype(np.int64) % len(self._stripes)
            stripes = self._stripes[index] * np.float32(1.0 + self.flicker * rng.standard_normal())
            top, bottom = (int(round(v * h)) for v in self.band_rows)
            out = frame.astype(np.float32)
            out[top:bottom] *= np.float32(self.scene_weight)
            out[top:bottom] += stripes[top:bottom, None, :] * np.float32(1.0 - self.scene_weight)
            noise = self._noise(rng, out.shape)
            out[top:bottom] += noise[top:bottom] * np.float32(self.noise - 1.5)
            return _finish(out, 1.0, noise, 1.5)
        return _finish(out, 1.0, self._noise(rng, out.shape), self.noise)
