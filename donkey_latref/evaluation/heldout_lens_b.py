"""Held-out lens corruptions, family B: a film over the lens, sharp drops, soft drops.

What this family is for
-----------------------
Out-of-sample measurement only. It was written apart from the detector and from
the project's other corruption generators, from the optics of a small
wide-angle DonkeyCar camera (160x120 RGB, 20 Hz, indoor floor tracks) and from
what such a camera records when something sits on its lens. A benchmark may
report how the detector fares on it; nothing may be tuned on it - no threshold,
window, constant or range is to be chosen by looking at these results, or the
family stops being held out.

Kinds
-----
``film_b``
    Clear plastic film, tape or a thin bag over the lens. The film scatters
    light: the image loses sharpness (a blur of 0.5-2 % of the frame width)
    and gains a veil (contrast loss, lifted blacks) whose density is uneven.
    Creases and wrinkles catch the light as thin bright lines, folds shade as
    darker bands; a slight colour tint is possible. It covers the whole frame
    or most of it, with a visible film edge where it stops.
``drops_b``
    Sharp, in-focus water drops (after rain or a splash). Each drop is a tiny
    ball lens: it shows a minified image of the scene around it, inverted in
    both axes, framed by a dark meniscus rim (light leaving the drop's edge is
    bent out of the camera's view), with a small specular glint from the room
    light and a faint bright caustic on the far side. Some are elliptical;
    a few slide slowly down and stop.
``softdrops_b``
    Out-of-focus drops on a small wide-angle lens, which is how most drops on
    such a lens look: large soft discs or ellipses (8-25 % of the frame width)
    through which the scene is smeared over several pixels, slightly brighter
    or hazier inside, with at most a faint rim a few gray levels off, often
    missing on part of the circumference. Edges are soft; drops may overlap
    and may slide very slowly.

Every corruption sits on the lens: its masks and fields are fixed in frame
coordinates and change only slowly with ``t`` (the frame number since the
corruption's stretch began: a drop sliding, a film swaying a little), so over
a sequence of driving frames it stays put while the scene moves.

Positions are fractions of the frame's width and height, sizes fractions of
its width, so a draw renders the same at 160x120, 224x224 or 320x240.
Python 3.6-safe; numpy and OpenCV only.
"""
import math

import cv2
import numpy as np

from donkey_latref.errors import LatrefError

HELDOUT_B_KINDS = ("film_b", "drops_b", "softdrops_b")

# Mixed into every seed so this family's draws share nothing with any other generator's.
SALT = 0x1E5B2

MIN_SIDE = 16
_REF_WIDTH = 160.0  # the DonkeyCar frame width that pixel-sized details are scaled from


# ---------------------------------------------------------------- checks


def _check_frame(frame, who):
    """A uint8 HxWx3 frame of at least MIN_SIDE a side, or a one-line LatrefError."""
    if not isinstance(frame, np.ndarray):
        raise LatrefError("%s: frame must be a numpy array, got %s" % (who, type(frame).__name__))
    if frame.dtype != np.uint8:
        raise LatrefError("%s: frame must be uint8, got %s" % (who, frame.dtype))
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise LatrefError("%s: frame must be HxWx3 RGB, got shape %s" % (who, frame.shape))
    if frame.shape[0] < MIN_SIDE or frame.shape[1] < MIN_SIDE:
        raise LatrefError("%s: frame must be at least %d px a side, got %dx%d"
                          % (who, MIN_SIDE, frame.shape[1], frame.shape[0]))


def _shown(x):
    """``x`` for a one-line error message: its repr, or its type (and shape) when that is long."""
    text = repr(x)
    if "\n" not in text and len(text) <= 60:
        return text
    shape = getattr(x, "shape", None)
    return "a %s%s" % (type(x).__name__, "" if shape is None else " of shape %s" % (tuple(shape),))


def _check_t(t, who):
    """t counts frames since the stretch began: a non-negative int (not a bool or float)."""
    if isinstance(t, bool) or not isinstance(t, (int, np.integer)):
        raise LatrefError("%s: t must be an int frame count, got %s" % (who, _shown(t)))
    if t < 0:
        raise LatrefError("%s: t must be >= 0, got %d" % (who, t))
    return int(t)


def _in_range(who, name, value, lo, hi):
    """A float within [lo, hi], or a LatrefError that names the parameter and its range."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise LatrefError("%s: %s must be a number, got %s" % (who, name, _shown(value)))
    if not (lo <= v <= hi):  # also refuses NaN
        raise LatrefError("%s: %s=%s is outside [%g, %g]" % (who, name, _shown(value), lo, hi))
    return v


def _int_in_range(who, name, value, lo, hi):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise LatrefError("%s: %s must be an int, got %s" % (who, name, _shown(value)))
    if not (lo <= value <= hi):
        raise LatrefError("%s: %s=%s is outside [%d, %d]" % (who, name, _shown(value), lo, hi))
    return int(value)


_LAYOUT = ("layout", 0, 2 ** 32 - 1)      # every kind's layout seed: which drops, which creases


def _set_checked(obj, values, specs):
    """Set each ``(name, lo, hi)`` of ``specs`` on ``obj`` from ``values`` (a constructor's locals()),
    range-checked: an int parameter where both bounds are ints, a float otherwise. One table per kind
    holds its ranges, so the checks are not written out parameter by parameter."""
    who = type(obj).__name__
    for name, lo, hi in specs:
        check = _int_in_range if isinstance(lo, int) and isinstance(hi, int) else _in_range
        setattr(obj, name, check(who, name, values[name], lo, hi))


def _repr(obj, names):
    """ClassName(a=1, b=0.25, ...) listing every parameter, for benchmark metadata."""
    parts = ["%s=%r" % (n, getattr(obj, n)) for n in names]
    return "%s(%s)" % (type(obj).__name__, ", ".join(parts))


# ---------------------------------------------------------------- small image tools


def _blur(img, sigma):
    """Gaussian blur of a float32 image; sigma in pixels (a no-op below a tenth of a pixel)."""
    if sigma < 0.1:
        return img
    return cv2.GaussianBlur(img, (0, 0), sigmaX=float(sigma), sigmaY=float(sigma),
                            borderType=cv2.BORDER_REFLECT101)


def _smoothstep(e0, e1, x):
    u = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _low_freq(grid, h, w):
    """A smooth field in [-1, 1] from a small random grid, the same pattern at every size."""
    f = cv2.resize(grid.astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(f, -1.0, 1.0)


def _ellipse_coords(half, a, b, angle):
    """Pixel offsets of a (2*half+1)^2 patch, and each offset's elliptical radius and angle.

    rho is 1 on an ellipse of semi-axes a (along `angle`) and b; phi is the angle around it.
    """
    yy, xx = np.mgrid[-half:half + 1, -half:half + 1].astype(np.float32)
    c, s = math.cos(angle), math.sin(angle)
    u = (xx * c + yy * s) / a
    v = (-xx * s + yy * c) / b
    rho = np.sqrt(u * u + v * v)
    phi = np.arctan2(v, u)
    return xx, yy, rho, phi


def _place(center_x, center_y, half, h, w):
    """Frame slices and patch slices where a patch of half-size `half` lands, or None if off-frame."""
    cx, cy = int(round(center_x)), int(round(center_y))
    x0, x1 = max(cx - half, 0), min(cx + half + 1, w)
    y0, y1 = max(cy - half, 0), min(cy + half + 1, h)
    if x0 >= x1 or y0 >= y1:
        return None
    frame_sl = (slice(y0, y1), slice(x0, x1))
    patch_sl = (slice(y0 - (cy - half), y1 - (cy - half)), slice(x0 - (cx - half), x1 - (cx - half)))
    return cx, cy, frame_sl, patch_sl


def _slide_offset(is_slider, speed, slide, t):
    """How far (in widths) a drop has slid by frame t: at `speed` per frame until it stops at `slide`."""
    if not is_slider:
        return 0.0
    return min(speed * t, slide)


def _seen_through(src, drop, patch, speed, slide, t, h, w):
    """Where a drop lands at frame t and what of ``src`` it shows: (frame slices, patch slices, the
    remapped patch), or None when the drop is off the frame. ``patch`` starts (half, off_x, off_y)."""
    half, off_x, off_y = patch[:3]
    cy = drop["y"] * h + _slide_offset(drop["slider"], speed, slide, t) * w
    placed = _place(drop["x"] * w, cy, half, h, w)
    if placed is None:
        return None
    cx, cy, fsl, psl = placed
    seen = cv2.remap(src, cx + off_x[psl], cy + off_y[psl], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT101)
    return fsl, psl, seen


class _OnLens(object):
    """What the family's kinds share: parameters checked against one table per kind (``_SPECS``), a
    repr listing them (``_PARAMS``), fields cached per frame size, and the checks of ``apply``."""

    _SPECS = ()

    def _set_params(self, values):
        _set_checked(self, values, self._SPECS)
        self._cache = {}

    def __repr__(self):
        return _repr(self, self._PARAMS)

    def _sized(self, h, w, build):
        """``build(h, w)`` once per frame size."""
        if (h, w) not in self._cache:
            self._cache[(h, w)] = build(h, w)
        return self._cache[(h, w)]

    def _patches(self, h, w):
        """The drop kinds' per-drop patches (``_build_patches``) at this frame size."""
        return self._sized(h, w, self._build_patches)

    def _input(self, frame, t):
        """(t, h, w, the frame as float32), after the one-line checks of frame and t."""
        who = type(self).__name__
        _check_frame(frame, who)
        t = _check_t(t, who)
        return t, frame.shape[0], frame.shape[1], frame.astype(np.float32)


# ---------------------------------------------------------------- film_b


class FilmB(_OnLens):
    """Plastic film or tape over the lens: blur, an uneven veil, light-catching creases, a tint.

    blur        Gaussian sigma, fraction of frame width (scatter in the film).
    haze        veil fraction mixed into the image (contrast loss, lifted blacks).
    veil        gray level of the scattered light the film adds.
    tint        per-channel (R, G, B) transmission of the film.
    unevenness  how much the veil's density varies across the film (relative).
    creases     number of light-catching crease lines.
    crease_gain gray levels a crease adds at its brightest, in a well-lit scene.
    folds       number of darker folds.
    fold_depth  fraction of light a fold takes away at its darkest.
    coverage    fraction of the frame (across `edge_angle`) the film covers; 1 = all.
    edge_angle  direction, in radians, from the covered side towards the film's edge.
    sway        how far the film shifts to and fro, fraction of width (0 = fixed).
    period      frames per sway cycle.
    layout      seed of the crease, density and edge geometry.
    """

    kind = "film_b"
    _PARAMS = ("blur", "haze", "veil", "tint", "unevenness", "creases", "crease_gain", "folds",
               "fold_depth", "coverage", "edge_angle", "sway", "period", "layout")
    _SPECS = (("blur", 0.0, 0.05), ("haze", 0.0, 0.8), ("veil", 0.0, 255.0), ("unevenness", 0.0, 1.0),
              ("creases", 0, 40), ("crease_gain", 0.0, 200.0), ("folds", 0, 20), ("fold_depth", 0.0, 0.9),
              ("coverage", 0.3, 1.0), ("edge_angle", -math.pi, math.pi), ("sway", 0.0, 0.05),
              ("period", 2.0, 10000.0), _LAYOUT)                   # tint: three numbers, checked apart

    def __init__(self, blur, haze, veil, tint, unevenness, creases, crease_gain, folds,
                 fold_depth, coverage, edge_angle, sway, period, layout):
        who = "FilmB"
        self._set_params(locals())
        try:
            tint = tuple(float(c) for c in tint)
        except (TypeError, ValueError):
            raise LatrefError("FilmB: tint must be three numbers (R, G, B), got %s" % (_shown(tint),))
        if len(tint) != 3:
            raise LatrefError("FilmB: tint must be three numbers (R, G, B), got %s" % (_shown(tint),))
        self.tint = tuple(_in_range(who, "tint", c, 0.7, 1.3) for c in tint)
        self._geometry = self._draw_geometry()

    def _draw_geometry(self):
        """Crease curves, density and edge-waviness grids in frame fractions, fixed by `layout`."""
        rng = np.random.default_rng([self.layout, SALT, 101])

        # a film pulled over a lens wrinkles along the pull: most creases share a direction
        flow = rng.uniform(0.0, math.pi)

        def curve(length_lo, length_hi):
            stray = rng.random() < 0.3
            return {
                "center": (rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0)),
                "angle": rng.uniform(0.0, math.pi) if stray else flow + rng.normal(0.0, 0.3),
                "length": rng.uniform(length_lo, length_hi),
                "bend": rng.uniform(-0.15, 0.15),
                "phase": rng.uniform(0.0, 2 * math.pi),
                "ripple": rng.uniform(1.0, 4.0),
            }

        creases = []
        for _ in range(self.creases):
            c = curve(0.15, 0.6)
            # wrinkles come in bunches: a few near-parallel lines beside the main crease
            c["companions"] = [rng.uniform(0.01, 0.035) * rng.choice([-1, 1])
                               for _ in range(int(rng.integers(0, 3)))]
            c["shadow"] = bool(rng.random() < 0.5)
            creases.append(c)
        folds = [curve(0.2, 0.8) for _ in range(self.folds)]
        return {
            "creases": creases,
            "folds": folds,
            "density": rng.uniform(-1.0, 1.0, size=(4, 5)),
            "edge_wave": rng.uniform(-1.0, 1.0, size=(3, 3)),
            "sway_dir": rng.uniform(0.0, 2 * math.pi),
        }

    @staticmethod
    def _curve_points(c, h, w, offset):
        """Points of a gently bent line (a quadratic curve), in pixels, shifted sideways by offset."""
        cx, cy = c["center"][0] * w, c["center"][1] * h
        half = 0.5 * c["length"] * w
        dx, dy = math.cos(c["angle"]), math.sin(c["angle"])
        nx, ny = -dy, dx
        taus = np.linspace(0.0, 1.0, 25)
        along = (taus - 0.5) * 2.0 * half
        side = 4.0 * taus * (1.0 - taus) * c["bend"] * 2.0 * half + offset * w
        xs = cx + along * dx + side * nx
        ys = cy + along * dy + side * ny
        return taus, xs, ys

    @staticmethod
    def _draw_curve(canvas, taus, xs, ys, c, thickness, varying):
        """Antialiased polyline into a uint8 canvas.

        With `varying`, brightness changes along the line, as a crease catches the light
        only where the film turns towards it.
        """
        shift = 4
        scale = float(1 << shift)
        for i in range(len(taus) - 1):
            level = 1.0
            if varying:
                level = 0.3 + 0.7 * abs(math.sin(c["phase"] + math.pi * c["ripple"] * taus[i]))
            p1 = (int(round(xs[i] * scale)), int(round(ys[i] * scale)))
            p2 = (int(round(xs[i + 1] * scale)), int(round(ys[i + 1] * scale)))
            cv2.line(canvas, p1, p2, int(round(255 * level)), thickness, cv2.LINE_AA, shift)

    def _fields(self, h, w):
        """Per-size fields, stacked: crease light, fold shade, veil density, film cover."""
        return self._sized(h, w, self._build_fields)

    def _build_fields(self, h, w):
        g = self._geometry
        s = w / _REF_WIDTH
        thin = max(1, int(round(s)))
        bright = np.zeros((h, w), np.float32)
        dark = np.zeros((h, w), np.float32)
        for c in g["creases"]:
            for off in [0.0] + list(c["companions"]):
                canvas = np.zeros((h, w), np.uint8)
                taus, xs, ys = self._curve_points(c, h, w, off)
                self._draw_curve(canvas, taus, xs, ys, c, thin, True)
                bright = np.maximum(bright, canvas.astype(np.float32) / 255.0 * (1.0 if off == 0.0 else 0.6))
            if c["shadow"]:  # the far side of a crease is in its own shade
                canvas = np.zeros((h, w), np.uint8)
                taus, xs, ys = self._curve_points(c, h, w, 1.8 * thin / w)
                self._draw_curve(canvas, taus, xs, ys, c, thin, False)
                dark = np.maximum(dark, canvas.astype(np.float32) / 255.0 * 0.4)
        for c in g["folds"]:
            canvas = np.zeros((h, w), np.uint8)
            taus, xs, ys = self._curve_points(c, h, w, 0.0)
            self._draw_curve(canvas, taus, xs, ys, c, max(3, int(round(5 * s))), True)
            dark = np.maximum(dark, canvas.astype(np.float32) / 255.0)
        bright = _blur(bright, 0.7 * s)
        dark = _blur(dark, 3.0 * s)

        density = 1.0 + self.unevenness * _low_freq(g["density"], h, w)

        # The film's edge: a wavy line across `edge_angle`; beyond it the lens is clear.
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        ca, sa = math.cos(self.edge_angle), math.sin(self.edge_angle)
        proj = (xx - w / 2.0) * ca + (yy - h / 2.0) * sa
        lo, hi = float(proj.min()), float(proj.max())
        if self.coverage >= 1.0:
            cover = np.ones((h, w), np.float32)
        else:
            edge = lo + self.coverage * (hi - lo) + 0.03 * w * _low_freq(g["edge_wave"], h, w)
            soft = max(1.0, self.blur * w * 1.5)
            cover = 1.0 - _smoothstep(-soft, soft, proj - edge)
            # a cut edge catches the light as a thin line
            rim = np.exp(-0.5 * ((proj - edge) / max(0.8, 0.6 * s)) ** 2)
            bright = np.maximum(bright, 0.8 * rim.astype(np.float32))
        return np.dstack([bright, dark, density, cover]).astype(np.float32)

    def _fields_at(self, h, w, t):
        """The fields shifted by the film's slow sway at frame t (unshifted at t = 0)."""
        fields = self._fields(h, w)
        if self.sway <= 0.0:
            return fields
        d = self.sway * w * math.sin(2.0 * math.pi * t / self.period)
        if abs(d) < 0.05:
            return fields
        ang = self._geometry["sway_dir"]
        m = np.float32([[1, 0, d * math.cos(ang)], [0, 1, d * math.sin(ang)]])
        return cv2.warpAffine(fields, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT101)

    def apply(self, frame, t=0):
        """The frame as seen through the film at frame t: a new uint8 array of the same shape."""
        t, h, w, img = self._input(frame, t)
        f = self._fields_at(h, w, t)
        bright, dark, density, cover = f[..., 0], f[..., 1], f[..., 2], f[..., 3]
        blurred = _blur(img, self.blur * w)
        # the veil is scattered room light: partly a fixed level, partly the nearby scene's own light
        glow = _blur(blurred.mean(axis=2), 0.08 * w)
        veil = 0.5 * self.veil + 0.5 * np.minimum(255.0, 1.25 * glow)
        hz = np.clip(self.haze * density, 0.0, 0.9)[..., None]
        film = blurred * (1.0 - hz) + veil[..., None] * hz
        film = film * np.float32(self.tint)
        light = 0.4 + 0.6 * glow / 255.0  # creases shine more where more light falls on them
        film = (film * (1.0 - self.fold_depth * dark)[..., None]
                + (self.crease_gain * bright * light)[..., None])
        out = film * cover[..., None] + img * (1.0 - cover)[..., None]
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------- drops_b


class DropsB(_OnLens):
    """Sharp water drops on the lens, each a ball lens with a dark rim and a glint.

    count     number of drops.
    radius    typical drop radius (semi-major axis), fraction of width; each drop is
              0.6-1.4 times it, kept within 2-10 % of the width.
    elliptic  fraction of drops that are ellipses (aspect 0.6-0.95, long axis near vertical).
    field     how much wider than the drop the scene it shows is (minification).
    rim       darkness of the meniscus rim at the drop's edge (0 none, 1 black).
    rim_width rim width, fraction of the drop radius.
    glint     strength of the specular glint (0-1, a mix towards white).
    light     image-plane direction of the room light, radians (0 right, pi/2 up).
    gain      transmission of the drop's interior.
    sliders   fraction of drops that slide down.
    speed     slide speed, fraction of width per frame.
    slide     how far a sliding drop goes before it stops, fraction of width.
    layout    seed of the drops' positions, sizes and shapes.
    """

    kind = "drops_b"
    R_MIN, R_MAX = 0.02, 0.10
    _SPECS = (("count", 1, 60), ("radius", R_MIN, R_MAX), ("elliptic", 0.0, 1.0), ("field", 1.2, 8.0),
              ("rim", 0.0, 1.0), ("rim_width", 0.02, 0.6), ("glint", 0.0, 1.0), ("light", -math.pi, math.pi),
              ("gain", 0.5, 1.3), ("sliders", 0.0, 1.0), ("speed", 0.0, 0.02), ("slide", 0.0, 1.0), _LAYOUT)
    _PARAMS = tuple(spec[0] for spec in _SPECS)

    def __init__(self, count, radius, elliptic, field, rim, rim_width, glint, light, gain,
                 sliders, speed, slide, layout):
        self._set_params(locals())
        self._drops = self._draw_drops()

    def _draw_drops(self):
        rng = np.random.default_rng([self.layout, SALT, 202])
        drops = []
        for _ in range(self.count):
            elliptic = rng.random() < self.elliptic
            drops.append({
                "x": rng.uniform(0.0, 1.0),
                "y": rng.uniform(0.0, 1.0),
                "r": float(np.clip(self.radius * rng.uniform(0.6, 1.4), self.R_MIN, self.R_MAX)),
                "aspect": rng.uniform(0.6, 0.95) if elliptic else 1.0,
                # gravity stretches drops along the vertical: the short axis lies near horizontal
                "angle": rng.normal(0.0, 0.4),
                "light": self.light + rng.normal(0.0, 0.2),
                "slider": bool(rng.random() < self.sliders),
            })
        return drops

    def _build_patches(self, h, w):
        """Per-drop patches at one frame size: source offsets, cover, shading and glint weight."""
        patches = []
        for d in self._drops:
            b = d["r"] * w            # semi-major, vertical
            a = max(0.6, b * d["aspect"])
            b = max(0.6, b)
            half = int(math.ceil(b)) + 2
            # at angle 0 the short `a` axis lies horizontal, the long `b` axis vertical
            xx, yy, rho, phi = _ellipse_coords(half, a, b, d["angle"])
            alpha = np.clip((1.0 - rho) * a + 0.5, 0.0, 1.0)  # ~1 px antialiased edge
            r_in = np.minimum(rho, 1.0)
            # a ball lens images a field `field` times wider than itself, inverted in both axes,
            # and squeezes it more towards its edge
            k = self.field * (1.0 + 0.35 * r_in * r_in)
            off_x, off_y = -k * xx, -k * yy
            shade = self.gain * (1.0 - self.rim * _smoothstep(1.0 - self.rim_width, 1.0, rho))
            lx, ly = math.cos(d["light"]), -math.sin(d["light"])  # image y points down
            gsig = max(0.6, 0.12 * a)
            gdist2 = (xx - 0.45 * a * lx) ** 2 + (yy - 0.45 * b * ly) ** 2
            glint = self.glint * np.exp(-0.5 * gdist2 / (gsig * gsig))
            # light gathered by the drop lands on its far side as a soft bright crescent
            far = np.clip(-(xx * lx + yy * ly) / np.maximum(np.hypot(xx, yy), 1e-3), 0.0, 1.0)
            crescent = 0.2 * self.glint * far * np.exp(-0.5 * ((rho - 0.72) / 0.1) ** 2)
            mix = np.clip(glint + crescent, 0.0, 1.0)
            patches.append((half, off_x.astype(np.float32), off_y.astype(np.float32),
                            alpha.astype(np.float32), shade.astype(np.float32),
                            mix.astype(np.float32)))
        return patches

    def apply(self, frame, t=0):
        """The frame with the drops on the lens at frame t: a new uint8 array of the same shape."""
        t, h, w, img = self._input(frame, t)
        # prefilter so the minified image inside a drop does not alias
        src = _blur(img, 0.35 * self.field)
        out = img.copy()
        for d, patch in zip(self._drops, self._patches(h, w)):
            through = _seen_through(src, d, patch, self.speed, self.slide, t, h, w)
            if through is None:
                continue
            fsl, psl, seen = through
            alpha, shade, mix = patch[3:]
            m = mix[psl][..., None]
            seen = (seen * shade[psl][..., None]) * (1.0 - m) + 255.0 * m
            al = alpha[psl][..., None]
            out[fsl] = out[fsl] * (1.0 - al) + seen * al
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------- softdrops_b


class SoftDropsB(_OnLens):
    """Out-of-focus drops on a small wide-angle lens: soft discs that smear and veil the scene.

    count     number of drops.
    radius    typical drop radius (semi-major axis), fraction of width; each drop is
              0.7-1.3 times it, kept within 8-25 % of the width.
    aspect    smallest minor/major axis ratio; each drop's is drawn in [aspect, 1].
    blur      Gaussian sigma of the smear inside a drop, fraction of width.
    haze      veil fraction inside a drop (each drop 0.8-1.2 times it).
    veil      gray level of that veil.
    brighten  gain of the light through a drop (>= 1: the drop gathers light).
    rim       gray levels the faint rim adds (negative: a darker rim); 0 for none.
    rim_cover fraction of the circumference the rim shows on.
    edge      width of the soft edge, fraction of the radius.
    magnify   how much the drop enlarges what it shows (0 none).
    sliders   fraction of drops that slide down.
    speed     slide speed, fraction of width per frame.
    slide     how far a sliding drop goes before it stops, fraction of width.
    layout    seed of the drops' positions, sizes and shapes.
    """

    kind = "softdrops_b"
    R_MIN, R_MAX = 0.08, 0.25
    _SPECS = (("count", 1, 20), ("radius", R_MIN, R_MAX), ("aspect", 0.4, 1.0), ("blur", 0.003, 0.08),
              ("haze", 0.0, 0.6), ("veil", 0.0, 255.0), ("brighten", 0.8, 1.4), ("rim", -40.0, 40.0),
              ("rim_cover", 0.0, 1.0), ("edge", 0.05, 0.8), ("magnify", 0.0, 0.5), ("sliders", 0.0, 1.0),
              ("speed", 0.0, 0.01), ("slide", 0.0, 1.0), _LAYOUT)
    _PARAMS = tuple(spec[0] for spec in _SPECS)

    def __init__(self, count, radius, aspect, blur, haze, veil, brighten, rim, rim_cover, edge,
                 magnify, sliders, speed, slide, layout):
        self._set_params(locals())
        self._drops = self._draw_drops()

    def _draw_drops(self):
        rng = np.random.default_rng([self.layout, SALT, 303])
        drops = []
        for _ in range(self.count):
            drops.append({
                "x": rng.uniform(0.0, 1.0),
                "y": rng.uniform(0.0, 1.0),
                "r": float(np.clip(self.radius * rng.uniform(0.7, 1.3), self.R_MIN, self.R_MAX)),
                "aspect": rng.uniform(self.aspect, 1.0),
                "angle": rng.uniform(0.0, math.pi),
                "haze": self.haze * rng.uniform(0.8, 1.2),
                "rim_dir": rng.uniform(-math.pi, math.pi),
                "slider": bool(rng.random() < self.sliders),
            })
        return drops

    def _build_patches(self, h, w):
        """Per-drop patches at one frame size: source offsets, soft cover and the rim's added light."""
        patches = []
        e = 0.5 * self.edge
        # the part of the circumference with a rim: where cos(phi - rim_dir) > cos(pi * rim_cover)
        c0 = math.cos(math.pi * self.rim_cover)
        for d in self._drops:
            a = max(1.0, d["r"] * w)
            b = max(1.0, a * d["aspect"])
            half = int(math.ceil(a * (1.0 + e))) + 2
            xx, yy, rho, phi = _ellipse_coords(half, a, b, d["angle"])
            alpha = 1.0 - _smoothstep(1.0 - e, 1.0 + e, rho)
            shrink = 1.0 - self.magnify
            off_x, off_y = xx * shrink, yy * shrink
            ring_w = max(0.8, 0.05 * b)
            ring = np.exp(-0.5 * ((rho - 1.0) * b / ring_w) ** 2)
            where = np.clip((np.cos(phi - d["rim_dir"]) - c0) / 0.4 + 0.5, 0.0, 1.0)
            rim = self.rim * ring * where
            patches.append((half, off_x.astype(np.float32), off_y.astype(np.float32),
                            alpha.astype(np.float32), rim.astype(np.float32)))
        return patches

    def apply(self, frame, t=0):
        """The frame with soft drops on the lens at frame t: a new uint8 array of the same shape."""
        t, h, w, img = self._input(frame, t)
        smeared = _blur(img, self.blur * w)
        out = img.copy()
        rims = np.zeros((h, w), np.float32)
        for d, patch in zip(self._drops, self._patches(h, w)):
            through = _seen_through(smeared, d, patch, self.speed, self.slide, t, h, w)
            if through is None:
                continue
            fsl, psl, seen = through
            alpha, rim = patch[3:]
            seen = seen * self.brighten * (1.0 - d["haze"]) + self.veil * d["haze"]
            al = alpha[psl][..., None]
            out[fsl] = out[fsl] * (1.0 - al) + seen * al
            rims[fsl] += rim[psl]
        out += rims[..., None]
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------- draws


def _rounded(x, places=4):
    """Round a drawn value so the repr is the exact constructor call."""
    return float(round(float(x), places))


def _count_radius(rng, count_lo, count_hi, cover_lo, cover_hi, r_lo, r_hi):
    """A count and a typical radius whose drops cover cover_lo..cover_hi of a 4:3 frame.

    Drawing the covered area first keeps a few drops large enough to see and many drops
    from swallowing the frame.
    """
    count = int(rng.integers(count_lo, count_hi + 1))
    cover = rng.uniform(cover_lo, cover_hi)
    radius = math.sqrt(cover * 0.75 / (count * math.pi))  # area fraction = n*pi*r^2 * W/H
    return count, _rounded(min(max(radius, r_lo), r_hi))


def _draw_film(rng):
    tinted = rng.random() < 0.5
    spread = 0.06 if tinted else 0.015
    tint = tuple(_rounded(1.0 + rng.uniform(-spread, spread)) for _ in range(3))
    whole = rng.random() < 0.4
    return FilmB(
        blur=_rounded(rng.uniform(0.005, 0.02)),
        haze=_rounded(rng.uniform(0.12, 0.45)),
        veil=_rounded(rng.uniform(140.0, 230.0), 1),
        tint=tint,
        unevenness=_rounded(rng.uniform(0.0, 0.6)),
        creases=int(rng.integers(2, 13)),
        crease_gain=_rounded(rng.uniform(25.0, 80.0), 1),
        folds=int(rng.integers(0, 5)),
        fold_depth=_rounded(rng.uniform(0.06, 0.22)),
        coverage=1.0 if whole else _rounded(rng.uniform(0.7, 0.97)),
        edge_angle=_rounded(rng.uniform(-math.pi, math.pi)),
        sway=_rounded(rng.uniform(0.0, 0.01)),
        period=_rounded(rng.uniform(60.0, 400.0), 1),
        layout=int(rng.integers(0, 2 ** 31)),
    )


def _draw_drops(rng):
    count, radius = _count_radius(rng, 3, 25, 0.05, 0.35, 0.025, 0.08)
    return DropsB(
        count=count,
        radius=radius,
        elliptic=_rounded(rng.uniform(0.0, 0.6)),
        field=_rounded(rng.uniform(2.0, 4.5)),
        rim=_rounded(rng.uniform(0.35, 0.8)),
        rim_width=_rounded(rng.uniform(0.12, 0.3)),
        glint=_rounded(rng.uniform(0.5, 1.0)),
        light=_rounded(math.pi / 2 + rng.uniform(-1.0, 1.0)),  # room lights are above
        gain=_rounded(rng.uniform(0.8, 1.05)),
        sliders=_rounded(rng.uniform(0.0, 0.3)),
        speed=_rounded(rng.uniform(0.0005, 0.003), 5),
        slide=_rounded(rng.uniform(0.05, 0.3)),
        layout=int(rng.integers(0, 2 ** 31)),
    )


def _draw_softdrops(rng):
    count, radius = _count_radius(rng, 2, 8, 0.1, 0.5, 0.09, 0.22)
    rim_mag = rng.uniform(2.0, 10.0) if rng.random() < 0.8 else 0.0
    return SoftDropsB(
        count=count,
        radius=radius,
        aspect=_rounded(rng.uniform(0.65, 1.0)),
        blur=_rounded(rng.uniform(0.015, 0.04)),
        haze=_rounded(rng.uniform(0.05, 0.2)),
        veil=_rounded(rng.uniform(160.0, 235.0), 1),
        brighten=_rounded(rng.uniform(1.0, 1.12)),
        rim=_rounded(rim_mag * rng.choice([-1.0, 1.0]), 2),
        rim_cover=_rounded(rng.uniform(0.3, 1.0)),
        edge=_rounded(rng.uniform(0.15, 0.45)),
        magnify=_rounded(rng.uniform(0.0, 0.25)),
        sliders=_rounded(rng.uniform(0.0, 0.5)),
        speed=_rounded(rng.uniform(0.0002, 0.001), 5),
        slide=_rounded(rng.uniform(0.02, 0.15)),
        layout=int(rng.integers(0, 2 ** 31)),
    )


_DRAWS = {"film_b": _draw_film, "drops_b": _draw_drops, "softdrops_b": _draw_softdrops}


def random_lens_b(kind, seed):
    """A corruption of `kind` with parameters drawn from the family's ranges; the same for a seed."""
    if not isinstance(kind, str) or kind not in HELDOUT_B_KINDS:
        raise LatrefError("unknown held-out lens kind %s; valid kinds: %s"
                          % (_shown(kind), ", ".join(HELDOUT_B_KINDS)))
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise LatrefError("random_lens_b: seed must be an int >= 0, got %s" % (_shown(seed),))
    rng = np.random.default_rng([int(seed), SALT, HELDOUT_B_KINDS.index(kind)])
    return _DRAWS[kind](rng)
