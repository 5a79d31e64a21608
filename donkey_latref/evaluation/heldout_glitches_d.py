"""Held-out camera glitches, family D: partial frames, interference bands, sync loss.

What this family is for: out-of-sample measurement only. Written apart from the
detector (its author read none of the detector's code, notes, tests, benchmarks or
the other corruption generators; only ``LatrefError``), from what cheap DonkeyCar
cameras (a Raspberry Pi camera on a ribbon cable, a USB webcam) actually deliver
when they misbehave while the car drives on. Nothing may be tuned on it: no
threshold, feature, weight or model choice may be picked by looking at how the
detector scores these glitches; run it once, report the number.

Every glitch here keeps changing from frame to frame (never a wholly repeated
frame, never a wholly blank one: those belong elsewhere), and the recorded
steering and throttle are left alone (this module only ever sees frames).

Kinds and modes (one mode per draw; ranges are per stretch unless "per frame"):

``partial_d`` - incomplete frames (USB packet loss, dropped lines, a capture
driver handing back a buffer before it was filled). The frame is live down to a
cut row and broken below it. The cut is drawn per frame, uniformly in
``[cut_lo, cut_hi]`` of the height, ``cut_lo`` in 0.20-0.70, ``cut_hi`` =
``cut_lo`` + 0.05-0.30 (at most 0.92). A share of 0.50-1.00 of the stretch's
frames is broken; the others are clean copies of the input, never more than 2
clean frames in a row.

* ``stale`` - rows below the cut are those of the frame delivered ``lag`` (1 or 2)
  calls before (the reused buffer). With ``split`` the cut row itself is live up
  to a column (0-1 of the width) and stale after it. At t = 0 (no earlier frame)
  the frame is clean.
* ``fill`` - below the cut a flat fill, grey (128), green (BGR 0,135,0) or black,
  each level jittered by up to 6, plus Gaussian noise of sigma 0.5-2.5 levels;
  ``split`` as for stale.
* ``smear`` - the last live row repeated down to the bottom.
* ``blocks`` - a corrupt MJPEG stream: square macroblocks of 0.10 or 0.05 of the
  width (16 or 8 px at 160 px), on a grid from the top-left corner, missing in
  raster-order runs (mean run 0.05-2.0 block rows) over a share of 0.20-0.80 of
  the blocks (per frame jitter sd 0.05, kept in 0.15-0.85; that share exactly,
  never all blocks). Missing blocks are
  grey (128 +- noise sd 1), or the previous delivered frame's blocks (grey at
  t = 0), or either per block (``source`` grey / stale / mixed). Not cut-based.

``bands_d`` - electrical interference (loose or long ribbon, motor noise).
``n_bands`` 1-6 bands, horizontal (40 %) or tilted by up to 0.12 of the height
across the width, covering ``coverage`` 0.10-0.70 of the height together (equal
heights, never overlapping), rolling by ``speed`` -0.15..0.15 of the height per
frame, with a per-frame position jitter of sd 0-0.02 and a per-frame strength
(flicker) in ``[flicker_lo, 1]``, ``flicker_lo`` 0.40-1.00. ``opacity``
0.35-0.90: the scene stays visible between and through the bands. Grain sizes
scale with the width (1 px at 160 px).

* ``noise`` - additive noise of sigma 25-80 levels, luma-only or per colour,
  plus a per-band brightness offset of up to +-25.
* ``colour`` - wrong colours: a channel swap, an inversion or a tint of 60-140
  levels (colour drawn per stretch), blended at ``opacity``.
* ``lines`` - thin alternating bright and dark lines, period 0.015-0.05 of the
  height (at least 2 px), blended at ``opacity``.
* ``snow`` - white/black grains over a share 0.15-0.50 of the band's pixels
  (white share 0.5-1.0), opacity 0.6-1.0 per grain, and a faint noise (sd 5).

``shift_d`` - sync loss.

* ``wrap`` - the frame rolled (np.roll) vertically, horizontally or both by an
  offset of 0.08-0.92 of the height / width, held for a geometric number of
  frames (mean 3-40), then jumping to a new offset.
* ``interlace`` - every other row (parity 0 or 1) either from the previous
  input frame (``field``; ``double`` at t = 0) or the adjacent row duplicated
  (``double``).
* ``planes`` - the blue and red planes each rolled against green by 0.0125-0.05
  of the width horizontally (at least 1 px) and, half of the time, by up to 0.03
  of the height vertically.
* ``swap`` - colour planes swapped: BGR <-> RGB (60 %) or another non-identity
  channel order.

Seeds: the event's parameters come from
``np.random.default_rng([seed, SALT, HELDOUT_D_KINDS.index(kind)])`` (scalar
parameters first, then any per-stretch schedule, so the parameters do not depend
on ``length``), per-frame randomness from
``np.random.default_rng([seed, SALT, kind index, t])``.

State: ``apply(frame, t)`` expects t = 0, then increasing t (gaps allowed); t = 0
(re)starts the stretch and clears the kept frames. The event keeps copies of the
last input and the last two outputs (for stale rows, stale blocks, fields).
``event.last_info`` holds what the last call drew (diagnostics for tests).
Python 3.6-safe, numpy only.
"""

import numpy as np

from donkey_latref.errors import LatrefError

HELDOUT_D_KINDS = ("partial_d", "bands_d", "shift_d")
SALT = 604913

HELDOUT_D_MODES = {
    "partial_d": ("stale", "fill", "smear", "blocks"),
    "bands_d": ("noise", "colour", "lines", "snow"),
    "shift_d": ("wrap", "interlace", "planes", "swap"),
}

_MIN_SIDE = 16
_FILLS = {"grey": (128, 128, 128), "green": (0, 135, 0), "black": (0, 0, 0)}
_PERMS_OTHER = ((1, 0, 2), (0, 2, 1), (1, 2, 0), (2, 0, 1))


def _check_count(name, value, minimum):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise LatrefError("glitch %s must be an int, got %r" % (name, value))
    if value < minimum:
        raise LatrefError("glitch %s must be >= %d, got %d" % (name, minimum, value))
    return int(value)


def _fmt(value):
    if isinstance(value, float):
        return "%.4g" % value
    if isinstance(value, tuple):
        return "(" + ", ".join(_fmt(v) for v in value) + ("," if len(value) == 1 else "") + ")"
    return repr(value)


def _grain_noise(rng, h, w, channels, grain):
    """Standard normal noise of shape (h, w, channels) with square grains of `grain` px."""
    gh = -(-h // grain)
    gw = -(-w // grain)
    noise = rng.standard_normal((gh, gw, channels), dtype=np.float32)
    if grain > 1:
        noise = np.repeat(np.repeat(noise, grain, axis=0), grain, axis=1)[:h, :w]
    return noise


def _grain_uniform(rng, h, w, grain):
    gh = -(-h // grain)
    gw = -(-w // grain)
    u = rng.random((gh, gw), dtype=np.float32)
    if grain > 1:
        u = np.repeat(np.repeat(u, grain, axis=0), grain, axis=1)[:h, :w]
    return u


def _to_u8(img):
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


class HeldoutGlitchD(object):
    """One drawn glitch for a stretch of `length` frames; see the module docstring."""

    def __init__(self, kind, seed, length):
        if kind not in HELDOUT_D_KINDS:
            raise LatrefError("unknown glitch kind %r (known: %s)" % (kind, ", ".join(HELDOUT_D_KINDS)))
        self.kind = kind
        self.seed = _check_count("seed", seed, 0)
        self.length = _check_count("length", length, 1)
        self._kind_index = HELDOUT_D_KINDS.index(kind)
        rng = np.random.default_rng([self.seed, SALT, self._kind_index])
        modes = HELDOUT_D_MODES[kind]
        self.mode = modes[int(rng.integers(len(modes)))]
        self.params = {}
        getattr(self, "_draw_" + kind[:-2])(rng)
        self._reset()
        self.last_info = {}

    # ------------------------------------------------------------------ draws
    def _draw_partial(self, rng):
        p = self.params
        p["broken_share"] = float(rng.uniform(0.5, 1.0))
        if self.mode in ("stale", "fill", "smear"):
            p["cut_lo"] = float(rng.uniform(0.20, 0.70))
            p["cut_hi"] = float(min(0.92, p["cut_lo"] + rng.uniform(0.05, 0.30)))
        if self.mode == "stale":
            p["lag"] = int(rng.integers(1, 3))
            p["split"] = bool(rng.random() < 0.5)
        elif self.mode == "fill":
            name = ("grey", "green", "black")[int(rng.integers(3))]
            base = np.array(_FILLS[name], dtype=np.float64)
            colour = np.clip(base + rng.uniform(-6, 6, 3), 0, 255)
            p["fill"] = name
            p["colour_bgr"] = tuple(int(round(c)) for c in colour)
            p["noise_sd"] = float(rng.uniform(0.5, 2.5))
            p["split"] = bool(rng.random() < 0.5)
        elif self.mode == "blocks":
            p["block_frac"] = (0.10, 0.05)[int(rng.integers(2))]
            p["coverage"] = float(rng.uniform(0.20, 0.80))
            p["run_rows"] = float(rng.uniform(0.05, 2.0))
            p["source"] = ("grey", "stale", "mixed")[int(rng.integers(3))]
        # per-stretch schedule of broken frames: never more than 2 clean in a row
        u = rng.random(self.length)
        broken = u < p["broken_share"]
        if self.mode == "stale":
            broken[0] = False  # nothing delivered before t = 0
        clean_run = 0
        for i in range(self.length):
            if broken[i]:
                clean_run = 0
            elif clean_run >= 2:
                broken[i] = True
                clean_run = 0
            else:
                clean_run += 1
        self._broken = broken

    def _draw_bands(self, rng):
        p = self.params
        n = int(rng.integers(1, 7))
        p["n_bands"] = n
        p["coverage"] = float(rng.uniform(0.10, 0.70))
        p["tilt"] = 0.0 if rng.random() < 0.4 else float(rng.uniform(-0.12, 0.12))
        p["speed"] = float(rng.uniform(-0.15, 0.15))
        p["jitter_sd"] = float(rng.uniform(0.0, 0.02))
        p["flicker_lo"] = float(rng.uniform(0.40, 1.00))
        p["opacity"] = float(rng.uniform(0.35, 0.90))
        p["phase"] = float(rng.random())
        h = p["coverage"] / n
        slack = 1.0 / n - h
        p["starts"] = tuple(float(i / float(n) + rng.uniform(0.0, slack)) for i in range(n))
        if self.mode == "noise":
            p["noise_sd"] = float(rng.uniform(25, 80))
            p["colour_noise"] = bool(rng.random() < 0.5)
            p["offsets"] = tuple(float(v) for v in rng.uniform(-25, 25, n))
        elif self.mode == "colour":
            how = ("swap", "invert", "tint")[int(rng.integers(3))]
            p["transform"] = how
            if how == "swap":
                perms = ((2, 1, 0),) + _PERMS_OTHER
                p["perm"] = perms[int(rng.integers(len(perms)))]
            elif how == "tint":
                direction = rng.standard_normal(3)
                direction /= max(np.linalg.norm(direction), 1e-6)
                tint = direction * rng.uniform(60, 140)
                p["tint_bgr"] = tuple(float(v) for v in tint)
        elif self.mode == "lines":
            p["period"] = float(rng.uniform(0.015, 0.05))
            p["bright_first"] = bool(rng.random() < 0.5)
        elif self.mode == "snow":
            p["density"] = float(rng.uniform(0.15, 0.50))
            p["white_share"] = float(rng.uniform(0.5, 1.0))
            p["grain_opacity_lo"] = float(rng.uniform(0.6, 1.0))

    def _draw_shift(self, rng):
        p = self.params
        if self.mode == "wrap":
            p["axes"] = ("v", "h", "both")[int(rng.integers(3))]
            p["hold_mean"] = float(rng.uniform(3, 40))
            # schedule of (vertical, horizontal) offsets as fractions, piecewise constant
            fy = np.zeros(self.length)
            fx = np.zeros(self.length)
            t = 0
            while t < self.length:
                dur = int(rng.geometric(1.0 / p["hold_mean"]))
                vy = float(rng.uniform(0.08, 0.92))
                vx = float(rng.uniform(0.08, 0.92))
                fy[t:t + dur] = vy if p["axes"] in ("v", "both") else 0.0
                fx[t:t + dur] = vx if p["axes"] in ("h", "both") else 0.0
                t += dur
            self._wrap = (fy, fx)
            p["jumps"] = int(np.count_nonzero((np.diff(fy) != 0) | (np.diff(fx) != 0)))
        elif self.mode == "interlace":
            p["variant"] = ("field", "double")[int(rng.integers(2))]
            p["parity"] = int(rng.integers(2))
        elif self.mode == "planes":
            shifts = []
            for _ in range(2):
                dx = float(rng.uniform(0.0125, 0.05)) * (1 if rng.random() < 0.5 else -1)
                dy = 0.0
                if rng.random() < 0.5:
                    dy = float(rng.uniform(-0.03, 0.03))
                shifts.append((dy, dx))
            p["blue_shift"] = shifts[0]
            p["red_shift"] = shifts[1]
        elif self.mode == "swap":
            if rng.random() < 0.6:
                p["perm"] = (2, 1, 0)
            else:
                p["perm"] = _PERMS_OTHER[int(rng.integers(len(_PERMS_OTHER)))]

    # ------------------------------------------------------------------ state
    def _reset(self):
        self._shape = None
        self._last_t = None
        self._prev_in = None
        self._outs = []  # last outputs, newest last (at most 2)

    def __repr__(self):
        items = ", ".join("%s=%s" % (k, _fmt(self.params[k])) for k in sorted(self.params))
        return "HeldoutGlitchD(kind=%r, mode=%r, seed=%d, length=%d, %s)" % (
            self.kind, self.mode, self.seed, self.length, items)

    def _check(self, frame, t):
        if isinstance(t, (bool, np.bool_)) or not isinstance(t, (int, np.integer)):
            raise LatrefError("glitch t must be an int, got %r" % (t,))
        t = int(t)
        if t < 0 or t >= self.length:
            raise LatrefError("glitch t=%d out of range 0..%d" % (t, self.length - 1))
        if t > 0 and self._last_t is None:
            raise LatrefError("glitch t=%d before t=0 started the stretch" % t)
        if t > 0 and t <= self._last_t:
            raise LatrefError("glitch t=%d not after the previous t=%d" % (t, self._last_t))
        if not isinstance(frame, np.ndarray):
            raise LatrefError("glitch frame must be a numpy array, got %s" % type(frame).__name__)
        if frame.dtype != np.uint8:
            raise LatrefError("glitch frame must be uint8, got %s" % frame.dtype)
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise LatrefError("glitch frame must be HxWx3, got shape %s" % (frame.shape,))
        if frame.shape[0] < _MIN_SIDE or frame.shape[1] < _MIN_SIDE:
            raise LatrefError("glitch frame %dx%d is smaller than %dx%d" % (
                frame.shape[1], frame.shape[0], _MIN_SIDE, _MIN_SIDE))
        if t > 0 and frame.shape != self._shape:
            raise LatrefError("glitch frame shape %s differs from t=0's %s" % (frame.shape, self._shape))
        return t

    def apply(self, frame, t):
        """The glitched copy of the clean BGR `frame` at place `t` of the stretch."""
        t = self._check(frame, t)
        if t == 0:
            self._reset()
            self._shape = frame.shape
        rng = np.random.default_rng([self.seed, SALT, self._kind_index, t])
        self.last_info = {"t": t}
        out = getattr(self, "_apply_" + self.kind[:-2])(frame, t, rng)
        self._last_t = t
        self._prev_in = frame.copy()
        self._outs.append(out.copy())
        if len(self._outs) > 2:
            del self._outs[0]
        return out

    # ------------------------------------------------------------------ partial
    def _cut(self, rng, h, w):
        p = self.params
        f = rng.uniform(p["cut_lo"], p["cut_hi"])
        cut = int(min(h - 1, max(1, int(round(f * h)))))
        col = 0
        if p.get("split"):
            col = int(min(w - 1, int(rng.random() * w)))
        return cut, col

    def _apply_partial(self, frame, t, rng):
        p = self.params
        h, w = frame.shape[:2]
        broken = bool(self._broken[t])
        self.last_info["broken"] = broken
        out = frame.copy()
        if not broken:
            return out
        mode = self.mode
        if mode == "blocks":
            return self._apply_blocks(frame, out, rng)
        cut, col = self._cut(rng, h, w)
        self.last_info["cut"] = cut
        self.last_info["col"] = col
        if mode == "stale":
            lag = p["lag"]
            src = self._outs[-lag] if len(self._outs) >= lag else self._outs[0]
            out[cut + 1:] = src[cut + 1:]
            out[cut, col:] = src[cut, col:]
        elif mode == "fill":
            colour = np.array(p["colour_bgr"], dtype=np.float32)
            fill = colour + rng.normal(0.0, p["noise_sd"], (h - cut, w, 3)).astype(np.float32)
            fill = _to_u8(fill)
            out[cut + 1:] = fill[1:]
            out[cut, col:] = fill[0, col:]
        else:  # smear
            out[cut:] = frame[cut - 1]
        return out

    def _apply_blocks(self, frame, out, rng):
        p = self.params
        h, w = frame.shape[:2]
        bs = max(2, int(round(p["block_frac"] * w)))
        rows = -(-h // bs)
        cols = -(-w // bs)
        nb = rows * cols
        cov = float(np.clip(p["coverage"] + rng.normal(0.0, 0.05), 0.15, 0.85))
        mean_run = max(1.0, p["run_rows"] * cols)
        # exactly k missing blocks in m raster-order runs, live gaps between them
        k = int(min(nb - 1, max(1, int(round(cov * nb)))))
        m = int(min(k, nb - k + 1, max(1, int(round(k / mean_run)))))
        cuts = np.sort(rng.choice(np.arange(1, k), m - 1, replace=False)) if m > 1 else np.zeros(0, int)
        runs = np.diff(np.concatenate(([0], cuts, [k])))
        gaps = rng.multinomial(nb - k - (m - 1), np.full(m + 1, 1.0 / (m + 1)))
        gaps[1:-1] += 1
        lengths = np.empty(2 * m + 1, dtype=np.int64)
        lengths[0::2] = gaps
        lengths[1::2] = runs
        states = np.zeros(2 * m + 1, dtype=bool)
        states[1::2] = True
        bad = np.repeat(states, lengths)
        grid = bad.reshape(rows, cols)
        source = p["source"]
        if source == "mixed":
            stale_blk = rng.random((rows, cols)) < 0.5
        else:
            stale_blk = np.full((rows, cols), source == "stale")
        if not self._outs:
            stale_blk[:] = False
        grey_blk = grid & ~stale_blk
        stale_blk = grid & stale_blk

        def expand(g):
            return np.repeat(np.repeat(g, bs, axis=0), bs, axis=1)[:h, :w]

        grey_px = expand(grey_blk)
        stale_px = expand(stale_blk)
        if grey_px.any():
            grey = _to_u8(128.0 + rng.normal(0.0, 1.0, (h, w, 3)).astype(np.float32))
            out[grey_px] = grey[grey_px]
        if stale_px.any():
            out[stale_px] = self._outs[-1][stale_px]
        self.last_info.update({"block": bs, "bad_blocks": grid, "stale_blocks": stale_blk,
                               "grey_blocks": grey_blk, "bad_share": float(grid.mean())})
        return out

    # ------------------------------------------------------------------ bands
    def _band_mask(self, h, w, t, rng):
        p = self.params
        offset = p["phase"] + p["speed"] * t + rng.normal(0.0, 1.0) * p["jitter_sd"]
        yy = ((np.arange(h, dtype=np.float32) + 0.5) / h)[:, None]
        xx = ((np.arange(w, dtype=np.float32) + 0.5) / w - 0.5)[None, :]
        pos = np.mod(yy - p["tilt"] * xx - offset, 1.0)
        hb = p["coverage"] / p["n_bands"]
        mask = np.zeros((h, w), dtype=bool)
        local = np.zeros((h, w), dtype=np.float32)
        index = np.full((h, w), -1, dtype=np.int16)
        for i, s in enumerate(p["starts"]):
            d = np.mod(pos - s, 1.0)
            inb = d < hb
            mask |= inb
            local = np.where(inb, d, local)
            index[inb] = i
        return mask, local, index

    def _apply_bands(self, frame, t, rng):
        p = self.params
        h, w = frame.shape[:2]
        mask, local, index = self._band_mask(h, w, t, rng)
        k = float(rng.uniform(p["flicker_lo"], 1.0))
        grain = max(1, int(round(w / 160.0)))
        img = frame.astype(np.float32)
        m3 = mask[:, :, None]
        a = p["opacity"] * k
        mode = self.mode
        if mode == "noise":
            ch = 3 if p["colour_noise"] else 1
            noise = _grain_noise(rng, h, w, ch, grain) * (p["noise_sd"] * k)
            offs = np.array(p["offsets"] + (0.0,), dtype=np.float32)[index]  # -1 -> 0
            res = img + noise + (offs * k)[:, :, None]
        elif mode == "colour":
            how = p["transform"]
            if how == "swap":
                target = img[:, :, list(p["perm"])]
            elif how == "invert":
                target = 255.0 - img
            else:
                jitter = 1.0 + 0.15 * rng.standard_normal()
                target = img + np.array(p["tint_bgr"], dtype=np.float32) * jitter
            target = np.clip(target, 0, 255)
            res = img + a * (target - img)
        elif mode == "lines":
            period = max(p["period"], 2.0 / h)
            stripe = np.floor(local / (period / 2.0)).astype(np.int32) % 2
            bright = (stripe == 0) if p["bright_first"] else (stripe == 1)
            level = np.where(bright, 255.0, 0.0).astype(np.float32)[:, :, None]
            res = img + a * (level - img)
        else:  # snow
            faint = _grain_noise(rng, h, w, 1, grain) * 5.0
            u = _grain_uniform(rng, h, w, grain)
            v = _grain_uniform(rng, h, w, grain)
            grains = u < p["density"]
            white = v < p["white_share"]
            level = np.where(white, 255.0, 0.0).astype(np.float32)[:, :, None]
            ga = (p["grain_opacity_lo"] + (1.0 - p["grain_opacity_lo"]) * (u / max(p["density"], 1e-6)))
            ga = (np.clip(ga, 0.0, 1.0) * k)[:, :, None]
            res = np.where(grains[:, :, None], img + ga * (level - img), img + faint)
        out = np.where(m3, _to_u8(res), frame)
        self.last_info.update({"mask": mask, "strength": k,
                               "row_share": float(mask.mean())})
        return out

    # ------------------------------------------------------------------ shift
    def _apply_shift(self, frame, t, rng):
        p = self.params
        h, w = frame.shape[:2]
        mode = self.mode
        if mode == "wrap":
            fy, fx = self._wrap
            dy = int(round(fy[t] * h)) % h
            dx = int(round(fx[t] * w)) % w
            if fy[t] > 0 and dy == 0:
                dy = 1
            if fx[t] > 0 and dx == 0:
                dx = 1
            self.last_info.update({"dy": dy, "dx": dx})
            return np.roll(frame, (dy, dx), axis=(0, 1))
        if mode == "interlace":
            par = p["parity"]
            variant = p["variant"]
            if variant == "field" and self._prev_in is None:
                variant = "double"
            out = frame.copy()
            if variant == "field":
                out[par::2] = self._prev_in[par::2]
            else:
                idx = np.arange(h)
                idx[par::2] += -1 if par else 1
                idx[idx >= h] = h - 2
                out = frame[idx]
            self.last_info.update({"variant": variant, "parity": par})
            return out
        if mode == "planes":
            out = frame.copy()
            shifts = {}
            for c, key in ((0, "blue_shift"), (2, "red_shift")):
                fdy, fdx = p[key]
                dx = int(np.sign(fdx)) * max(1, int(round(abs(fdx) * w)))
                dy = int(round(fdy * h))
                out[:, :, c] = np.roll(frame[:, :, c], (dy, dx), axis=(0, 1))
                shifts[c] = (dy, dx)
            self.last_info["shifts"] = shifts
            return out
        # swap
        return np.ascontiguousarray(frame[:, :, list(p["perm"])])


def random_glitch_d(kind, seed, length):
    """A drawn family-D glitch event for a stretch of `length` frames (see module docstring)."""
    return HeldoutGlitchD(kind, seed, length)
