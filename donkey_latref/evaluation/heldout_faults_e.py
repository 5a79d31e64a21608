"""Held-out fault family E: live but broken camera frames from real capture faults.

What this family is for: out-of-sample measurement only.
Written apart from the detector and from the project's other generators,
without reading them, from what image sensors, MIPI CSI-2 ribbon links, USB
video (UVC MJPEG and YUYV), V4L2 / GStreamer / nvargus capture and ISPs do
when they misbehave; nothing may be tuned on it: no threshold, feature or model
of the detector may be chosen by looking at how it scores on these frames.

The camera keeps delivering frames and the scene keeps moving in them (at least
in part), but they are broken; steering and throttle are not touched. No mode
repeats a whole image or delivers a blank / uniform frame.

Sizes are fractions of the frame's height H or width W (or of the frame's bytes,
which is the same as a fraction of its rows), so one draw renders alike at
160x120, 224x224 and 320x240. Exceptions, both intrinsic: JPEG works in 8x8
pixel blocks, and noise / hot pixels are per pixel (hot pixels as a density).

Kinds, modes and ranges
-----------------------
A kind's mode is drawn uniformly; "intermittent" modes break some frames of the
stretch and leave others clean (see Schedules), "every frame" modes break all.

csi_link_e -- MIPI CSI-2 camera on a ribbon cable (Pi camera, Jetson CSI):
  line_glitch  (intermittent) loose / kinked ribbon, line packets failing CRC:
               1..bands_max (bands_max 1-6) horizontal bands per frame, each
               0.02..band_h_max (band_h_max 0.03-0.1) of H high, each one of:
               shifted sideways by 0.03..shift_max (shift_max 0.1-0.5) of W
               (a shift starting below H/4 carries on to the bottom of the
               frame with probability carry_p 0-0.4: line sync lost), smeared
               (last good line repeated), or colored snow (random Bayer data
               demosaiced); effect weights drawn per stretch (Dirichlet 1,1,1).
  vsync_roll   (every frame) frame-start short packet lost, frame boundary
               slips: the picture is rolled vertically by offset 0.1-0.9 of H,
               drifting drift -0.06..0.06 of H per frame (+-0.01 jitter; the
               offset bounces back at 0.05 and 0.95 of H), with a
               seam of blanking lines seam_h 0.01-0.05 of H, black or snow.
  bayer_phase  (every frame, or intermittent, 50/50) a pixel or line lost at
               frame start so the receiver's Bayer order is wrong: the frame is
               re-mosaiced with the sensor's pattern (RGGB/BGGR/GRBG/GBRG) and
               demosaiced with one of the three wrong ones (colour swap,
               zipper edges).
  stale_tail   (intermittent) buffer read before the DMA finished: rows
               below a tear at tear 0.2-0.8 of H (+-jitter 0-0.1 of H per frame,
               kept within 0.15-0.9) still hold the frame that buffer got nbuf
               (2-4) frames earlier (the DMA completes later, so a buffer ends
               up holding its whole frame; the event keeps its last nbuf input
               frames); buffers not yet written in the stretch are zero
               (black).

uvc_mjpeg_e -- USB webcam streaming MJPEG (real libjpeg encode/decode via cv2):
  starved_quality (every frame) encoder starved by a busy hub, rate control
               floors the quality: JPEG quality q_mid 3-14, +-q_jitter 0-4 per
               frame, kept within 2-20 (8x8 blocking, ringing, colour bleeding).
  truncated    (intermittent) last packets of the frame lost: the JPEG is cut at
               cut_lo..cut_hi of its scan data (cut_lo 0.3-0.6, cut_hi cut_lo +
               0.1-0.3, at most 0.92) and decoded; libjpeg fills the rest grey.
  packet_drop  (intermittent) isochronous packets lost mid-frame: 1..drops_max
               (1-4) chunks of 0.005..chunk_max (chunk_max 0.01-0.04) of the
               scan bytes, placed in 0.3-0.95 of the scan, removed before
               decoding (block shifts, DC colour shifts, grey tail).
  bit_errors   (intermittent) corrupted payload bytes (marginal cable / EMI):
               1..errors_max (1-8) bytes XORed with 1-255 in 0.25-0.98 of the
               scan (smears, colour shifts below the error).
  The camera's own quality for the corrupted modes: q_base 55-90. A corrupted
  frame that decodes visibly intact gets more corruption (up to 3 tries), then
  a grey tail from the first corrupted place; an undecodable one gets that tail.

yuyv_bus_e -- USB webcam streaming uncompressed YUYV 4:2:2 (BT.601, limited
range) on an overloaded hub; frames are converted to YUYV bytes, damaged as
bytes, and converted back with cv2.COLOR_YUV2BGR_YUY2:
  byte_slip    (intermittent) packets dropped, uvcvideo packs the rest: at
               1..losses_max (1-4) places (0.05-0.95 of the frame) a gap of
               0..gap_rows_max (0-0.1) of H rows plus 0.02-1.0 of W pixels,
               plus one odd byte with probability odd_p (0-0.6) (luma/chroma
               swap after it), is lost; everything after it shifts (diagonal
               shear, U/V swap after odd pixel counts); the end of the buffer
               keeps that buffer's earlier content (fill "stale", nbuf 2-5
               buffers) or zeros (fill "zero": dark green).
  short_frame  (intermittent, or every frame 30%) frame ends early
               (bytesused < size): only recv_lo..recv_hi of the frame arrives
               (recv_lo 0.3-0.7, recv_hi recv_lo + 0.05-0.25, at most 0.95); the
               rest is stale (nbuf 2-5) or zero (dark green).
  fid_slip     (every frame) frame-ID toggle missed, frames no longer start at
               a buffer start: each buffer holds the previous frame's last bytes
               then the current frame's first bytes; offset 0.1-0.9 of H plus
               col 0-1 of W, drifting -0.05..0.05 of H per frame (bouncing
               back at 0.05 and 0.95 of H), with one odd
               byte with probability 0.25 per stretch (false colours).

isp_e -- ISP / sensor control loops (applied in linear light, gamma 2.2):
  ae_hunt      (every frame) auto-exposure oscillating: gain of bias
               (-0.5..0.5) + amp (0.8-2.2) stops times a squarish wave of
               period 4-24 frames, +-0.15 stops jitter, never under 0.4 stops
               off (blown highlights, crushed shadows).
  flicker_bands (every frame) rolling shutter under 100/120 Hz lighting with
               the wrong anti-banding: horizontal sinusoidal bands, depth
               0.25-0.65, cycles 0.8-4 across H, rolling drift 0.02-0.3 cycles
               per frame either way.
  awb_fail     (every frame, or intermittent, 50/50) white balance jumps to a
               wrong illuminant: two wrong states (cool, warm, green, magenta),
               each of strength 0.5-1.1 (natural log of the linear gain), hunting
               between them (second state's share p_second 0-0.5), strength
               jittered +-10% per frame.
  sensor_hot   (every frame) sensor overheating: noise sigma 0.03-0.12 of full
               scale (plus shot noise), row noise 0.005-0.04, black level lifted
               by 0.02-0.1, hot pixels at density 0.0002-0.003 of the pixels
               (at most 512, fixed places drawn per stretch as fractions).
  isp_reset    (its own schedule) the ISP restarts every period 5-16 frames: a
               raw-looking frame (no gamma, no white balance: green gain
               1.5-2.0, desaturated 0.3-0.6, exposure -2..1.5 stops) that
               reconverges over period - clean_tail frames (clean_tail 0 up to
               min(3, period // 2)), never below floor 0.25-0.4 of the full
               deviation (+-5% jitter); the stretch starts with a restart.

Schedules
---------
Intermittent modes alternate broken runs (geometric, mean run_mean 1.5-8
frames) with clean runs of 1..clean_max (1-3) frames, then the first and last
frames are made broken and, if fewer than half are broken, clean frames are
made broken at random until at least ceil(length / 2) are. So: at least half
of a stretch's frames are broken and never more than 3 clean frames in a row.
A clean frame is returned as an exact copy of the input; `event.broken` is the
tuple of per-frame flags.

Seeds
-----
Per-stretch draws (mode, parameters, schedule, hot-pixel places) come from
np.random.default_rng([seed, SALT, HELDOUT_E_KINDS.index(kind)]) in that order,
so the mode and parameters do not depend on length; per-frame randomness from
np.random.default_rng([seed, SALT, kind index, t]). The output at t depends
only on the event and the frames given.

State kept between calls: t = 0 (re)starts the stretch and clears it; the event
keeps the frame size, the last t, for stale_tail its last nbuf input frames,
for byte_slip / short_frame the last nbuf YUYV buffers as they were delivered,
for fid_slip the previous input frame (as YUYV bytes).
Calls must have increasing t (gaps are allowed).

Python 3.6-safe; numpy and OpenCV only.
"""

import numbers
import os

import cv2
import numpy as np

from donkey_latref.errors import LatrefError

SALT = 740311

HELDOUT_E_KINDS = ("csi_link_e", "uvc_mjpeg_e", "yuyv_bus_e", "isp_e")

HELDOUT_E_MODES = {
    "csi_link_e": ("line_glitch", "vsync_roll", "bayer_phase", "stale_tail"),
    "uvc_mjpeg_e": ("starved_quality", "truncated", "packet_drop", "bit_errors"),
    "yuyv_bus_e": ("byte_slip", "short_frame", "fid_slip"),
    "isp_e": ("ae_hunt", "flicker_bands", "awb_fail", "sensor_hot", "isp_reset"),
}

_MIN_SIDE = 16
_MAX_HOT = 512
_GAMMA = 2.2
_LIN = (np.arange(256, dtype=np.float64) / 255.0) ** _GAMMA
_LIN32 = _LIN.astype(np.float32)

# Bayer patterns as the BGR channel of each 2x2 site, and the OpenCV code that
# decodes each one correctly (OpenCV names patterns from the second row/column).
_BAYER = {
    "RGGB": ((2, 1), (1, 0)),
    "BGGR": ((0, 1), (1, 2)),
    "GRBG": ((1, 2), (0, 1)),
    "GBRG": ((1, 0), (2, 1)),
}
_BAYER_CODE = {
    "RGGB": cv2.COLOR_BayerBG2BGR,
    "BGGR": cv2.COLOR_BayerRG2BGR,
    "GRBG": cv2.COLOR_BayerGB2BGR,
    "GBRG": cv2.COLOR_BayerGR2BGR,
}
_BAYER_NAMES = ("RGGB", "BGGR", "GRBG", "GBRG")

_EOI = b"\xff\xd9"


def _brief(value):
    text = " ".join(repr(value).split())
    if len(text) > 60:
        text = text[:57] + "..."
    return text


def _count(name, value, minimum):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise LatrefError("%s must be an integer, got %s" % (name, _brief(value)))
    value = int(value)
    if value < minimum:
        raise LatrefError("%s must be >= %d, got %d" % (name, minimum, value))
    return value


def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def _i(rng, lo, hi):
    """An int in lo..hi, both included."""
    return int(rng.integers(lo, hi + 1))


def _pick(rng, options):
    return options[int(rng.integers(len(options)))]


# ----------------------------------------------------------------- schedules

def _schedule(rng, length, persistent):
    if persistent:
        return np.ones(length, dtype=bool)
    run_mean = float(rng.uniform(1.5, 8.0))
    clean_max = int(rng.integers(1, 4))
    flags = np.zeros(length, dtype=bool)
    t = 0
    broken = True
    while t < length:
        if broken:
            n = int(rng.geometric(1.0 / run_mean))
            flags[t:t + n] = True
        else:
            n = int(rng.integers(1, clean_max + 1))
        t += n
        broken = not broken
    flags[0] = True
    flags[-1] = True
    need = (length + 1) // 2
    have = int(flags.sum())
    if have < need:
        clean = np.flatnonzero(~flags)
        flip = rng.choice(clean, size=need - have, replace=False)
        flags[flip] = True
    return flags


def _reset_schedule(p, length):
    k = np.arange(length) % p["period"]
    flags = k < p["period"] - p["clean_tail"]
    flags[-1] = True
    return flags


# ------------------------------------------------------------ colour helpers

def _luts_apply(frame, luts):
    out = np.empty_like(frame)
    for c in range(3):
        out[..., c] = luts[c][frame[..., c]]
    return out


def _gain_lut(gain):
    v = np.clip(_LIN * gain, 0.0, 1.0) ** (1.0 / _GAMMA)
    return np.clip(v * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _to_uint8(x):
    return np.clip(x + 0.5, 0, 255).astype(np.uint8)


def _mosaic(frame, pattern):
    sites = _BAYER[pattern]
    raw = np.empty(frame.shape[:2], dtype=np.uint8)
    for dy in (0, 1):
        for dx in (0, 1):
            raw[dy::2, dx::2] = frame[dy::2, dx::2, sites[dy][dx]]
    return raw


def _snow(rng, rows, width):
    """Colored garbage: random Bayer data through a demosaic."""
    raw = rng.integers(0, 256, size=(rows + 2, width), dtype=np.uint8)
    return cv2.cvtColor(raw, cv2.COLOR_BayerBG2BGR)[1:rows + 1]


# -------------------------------------------------------------- JPEG helpers

def _quiet_imdecode(data):
    """cv2.imdecode with libjpeg's 'Corrupt JPEG data' warnings kept off stderr."""
    arr = np.frombuffer(data, dtype=np.uint8)
    saved = None
    devnull = None
    try:
        try:
            saved = os.dup(2)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 2)
        except OSError:
            pass
        try:
            return cv2.imdecode(arr, cv2.IMREAD_COLOR)
        except cv2.error:
            return None
    finally:
        if saved is not None:
            try:
                os.dup2(saved, 2)
            finally:
                os.close(saved)
        if devnull is not None:
            os.close(devnull)


def _jpeg(frame, quality):
    ok, buf = cv2.imencode(".jpg", frame, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:
        raise LatrefError("JPEG encoding failed")
    return buf.tobytes()


def _scan(data):
    sos = data.find(b"\xff\xda")
    if sos < 0:
        return None
    start = sos + 2 + ((data[sos + 2] << 8) | data[sos + 3])
    end = data.rfind(_EOI)
    if end <= start + 16:
        return None
    return start, end


def _decoded(data, shape):
    out = _quiet_imdecode(data)
    if out is None or out.shape != shape:
        return None
    return out


def _visible(out, ref):
    diff = np.abs(out.astype(np.int16) - ref.astype(np.int16)).max(axis=2)
    return float(np.mean(diff > 24)) >= 0.01


def _grey_tail(ref, frac):
    out = ref.copy()
    out[int(frac * ref.shape[0]):] = 128
    return out


# -------------------------------------------------------------- YUYV helpers

def _yuyv(frame):
    """BGR (even width) -> YUYV bytes as an HxWx2 uint8 array (BT.601 limited)."""
    f = frame.astype(np.float32)
    b, g, r = f[..., 0], f[..., 1], f[..., 2]
    y = 16.0 + (65.738 * r + 129.057 * g + 25.064 * b) / 256.0
    u = 128.0 + (-37.945 * r - 74.494 * g + 112.439 * b) / 256.0
    v = 128.0 + (112.439 * r - 94.154 * g - 18.285 * b) / 256.0
    out = np.empty(frame.shape[:2] + (2,), dtype=np.float32)
    out[..., 0] = y
    out[:, 0::2, 1] = 0.5 * (u[:, 0::2] + u[:, 1::2])
    out[:, 1::2, 1] = 0.5 * (v[:, 0::2] + v[:, 1::2])
    return _to_uint8(out)


def _from_yuyv(raw):
    return cv2.cvtColor(np.ascontiguousarray(raw), cv2.COLOR_YUV2BGR_YUY2)


def _even(frame):
    if frame.shape[1] % 2:
        return np.concatenate([frame, frame[:, -1:]], axis=1)
    return frame


def _bounce(x, lo=0.05, hi=0.95):
    """x folded into lo..hi by reflection (a drifting offset that never nears 0 or 1)."""
    span = hi - lo
    y = (x - lo) % (2.0 * span)
    return lo + (y if y <= span else 2.0 * span - y)


def _byte_place(shape, row_frac, col_frac):
    """Byte offset of a place given as fractions of rows and of a row."""
    h, w = shape[0], shape[1]
    rows = int(np.floor(row_frac * h))
    cols = int(np.floor(col_frac * w))
    return 2 * (rows * w + cols)


# ---------------------------------------------------------- parameter draws

def _draw_line_glitch(rng):
    w = rng.dirichlet([1.0, 1.0, 1.0])
    return {"persistent": False, "bands_max": _i(rng, 1, 6),
            "band_h_max": _u(rng, 0.03, 0.1), "shift_max": _u(rng, 0.1, 0.5),
            "carry_p": _u(rng, 0.0, 0.4),
            "w_shift": float(w[0]), "w_smear": float(w[1]), "w_snow": float(w[2])}


def _draw_vsync_roll(rng):
    return {"persistent": True, "offset": _u(rng, 0.1, 0.9),
            "drift": _u(rng, -0.06, 0.06), "seam_h": _u(rng, 0.01, 0.05),
            "seam": _pick(rng, ("black", "snow"))}


def _draw_bayer_phase(rng):
    pattern = _pick(rng, _BAYER_NAMES)
    wrong = _pick(rng, tuple(n for n in _BAYER_NAMES if n != pattern))
    return {"persistent": bool(rng.random() < 0.5), "pattern": pattern,
            "decoded_as": wrong}


def _draw_stale_tail(rng):
    return {"persistent": False, "nbuf": _i(rng, 2, 4), "tear": _u(rng, 0.2, 0.8),
            "jitter": _u(rng, 0.0, 0.1)}


def _draw_starved(rng):
    return {"persistent": True, "q_mid": _u(rng, 3.0, 14.0), "q_jitter": _u(rng, 0.0, 4.0)}


def _draw_truncated(rng):
    lo = _u(rng, 0.3, 0.6)
    return {"persistent": False, "q_base": _i(rng, 55, 90), "cut_lo": lo,
            "cut_hi": min(0.92, lo + _u(rng, 0.1, 0.3))}


def _draw_packet_drop(rng):
    return {"persistent": False, "q_base": _i(rng, 55, 90), "drops_max": _i(rng, 1, 4),
            "chunk_max": _u(rng, 0.01, 0.04)}


def _draw_bit_errors(rng):
    return {"persistent": False, "q_base": _i(rng, 55, 90), "errors_max": _i(rng, 1, 8)}


def _draw_byte_slip(rng):
    return {"persistent": False, "losses_max": _i(rng, 1, 4),
            "gap_rows_max": _u(rng, 0.0, 0.1), "odd_p": _u(rng, 0.0, 0.6),
            "fill": _pick(rng, ("stale", "zero")), "nbuf": _i(rng, 2, 5)}


def _draw_short_frame(rng):
    lo = _u(rng, 0.3, 0.7)
    return {"persistent": bool(rng.random() < 0.3), "recv_lo": lo,
            "recv_hi": min(0.95, lo + _u(rng, 0.05, 0.25)),
            "fill": _pick(rng, ("stale", "zero")), "nbuf": _i(rng, 2, 5)}


def _draw_fid_slip(rng):
    return {"persistent": True, "offset": _u(rng, 0.1, 0.9), "col": _u(rng, 0.0, 1.0),
            "drift": _u(rng, -0.05, 0.05), "odd": bool(rng.random() < 0.25)}


def _draw_ae_hunt(rng):
    return {"persistent": True, "amp": _u(rng, 0.8, 2.2), "bias": _u(rng, -0.5, 0.5),
            "period": _u(rng, 4.0, 24.0), "phase": _u(rng, 0.0, 1.0)}


def _draw_flicker(rng):
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return {"persistent": True, "depth": _u(rng, 0.25, 0.65), "cycles": _u(rng, 0.8, 4.0),
            "drift": sign * _u(rng, 0.02, 0.3), "phase": _u(rng, 0.0, 1.0)}


_CASTS = ("cool", "warm", "green", "magenta")


def _cast_gains(cast, strength):
    """Per-channel (B, G, R) natural-log gains of a wrong white balance."""
    if cast == "cool":
        lg = (strength, 0.0, -strength)
    elif cast == "warm":
        lg = (-strength, 0.0, strength)
    elif cast == "green":
        lg = (-0.3 * strength, strength, -0.3 * strength)
    else:
        lg = (0.5 * strength, -strength, 0.5 * strength)
    return tuple(float(np.exp(x)) for x in lg)


def _draw_awb_fail(rng):
    first = _pick(rng, _CASTS)
    second = _pick(rng, tuple(c for c in _CASTS if c != first))
    return {"persistent": bool(rng.random() < 0.5), "cast_1": first,
            "strength_1": _u(rng, 0.5, 1.1), "cast_2": second,
            "strength_2": _u(rng, 0.5, 1.1), "p_second": _u(rng, 0.0, 0.5)}


def _draw_sensor_hot(rng):
    return {"persistent": True, "sigma": _u(rng, 0.03, 0.12), "row_noise": _u(rng, 0.005, 0.04),
            "black_lift": _u(rng, 0.02, 0.1), "hot_density": _u(rng, 0.0002, 0.003)}


def _draw_isp_reset(rng):
    period = _i(rng, 5, 16)
    return {"period": period,
            "clean_tail": _i(rng, 0, min(3, period // 2)),
            "floor": _u(rng, 0.25, 0.4), "green": _u(rng, 1.5, 2.0),
            "desat": _u(rng, 0.3, 0.6), "exposure": _u(rng, -2.0, 1.5)}


_DRAWS = {
    "line_glitch": _draw_line_glitch, "vsync_roll": _draw_vsync_roll,
    "bayer_phase": _draw_bayer_phase, "stale_tail": _draw_stale_tail,
    "starved_quality": _draw_starved, "truncated": _draw_truncated,
    "packet_drop": _draw_packet_drop, "bit_errors": _draw_bit_errors,
    "byte_slip": _draw_byte_slip, "short_frame": _draw_short_frame,
    "fid_slip": _draw_fid_slip, "ae_hunt": _draw_ae_hunt,
    "flicker_bands": _draw_flicker, "awb_fail": _draw_awb_fail,
    "sensor_hot": _draw_sensor_hot, "isp_reset": _draw_isp_reset,
}

_RING_MODES = ("stale_tail", "byte_slip", "short_frame")


# -------------------------------------------------------------------- event

class HeldoutFaultE(object):
    """One stretch of broken frames; see the module docstring."""

    def __init__(self, kind, seed, length):
        self.kind = kind
        self.seed = seed
        self.length = length
        self._kidx = HELDOUT_E_KINDS.index(kind)
        rng = np.random.default_rng([seed, SALT, self._kidx])
        modes = HELDOUT_E_MODES[kind]
        self.mode = modes[int(rng.integers(len(modes)))]
        self.params = _DRAWS[self.mode](rng)
        if self.mode == "isp_reset":
            flags = _reset_schedule(self.params, length)
        else:
            flags = _schedule(rng, length, self.params["persistent"])
        self._flags = flags
        self.broken = tuple(bool(x) for x in flags)
        self._hot = None
        if self.mode == "sensor_hot":
            self._hot = (rng.random(_MAX_HOT), rng.random(_MAX_HOT),
                         rng.integers(0, 3, _MAX_HOT), rng.uniform(0.7, 1.0, _MAX_HOT))
        self._shape = None
        self._last_t = None
        self._ring = {}
        self._prev = None
        self._cur_raw = None
        self._last_raw = None

    def __repr__(self):
        shown = []
        for key in sorted(self.params):
            value = self.params[key]
            if isinstance(value, float):
                shown.append("%s=%.4g" % (key, value))
            else:
                shown.append("%s=%r" % (key, value))
        return "HeldoutFaultE(kind=%r, mode=%r, seed=%d, length=%d, broken=%d/%d, %s)" % (
            self.kind, self.mode, self.seed, self.length, int(self._flags.sum()),
            self.length, ", ".join(shown))

    # ---------------------------------------------------------------- checks

    def _check_t(self, t):
        if isinstance(t, (bool, np.bool_)) or not isinstance(t, numbers.Integral):
            raise LatrefError("t must be an integer, got %s" % _brief(t))
        t = int(t)
        if t < 0 or t >= self.length:
            raise LatrefError("t=%d is outside the stretch 0..%d" % (t, self.length - 1))
        if t > 0:
            if self._last_t is None:
                raise LatrefError("t=%d before the stretch was started with t=0" % t)
            if t <= self._last_t:
                raise LatrefError("t must increase: t=%d after t=%d" % (t, self._last_t))
        return t

    def _check_frame(self, frame, t):
        if not isinstance(frame, np.ndarray):
            raise LatrefError("frame must be a numpy array, got %s" % type(frame).__name__)
        if frame.dtype != np.uint8:
            raise LatrefError("frame must be uint8, got %s" % frame.dtype)
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise LatrefError("frame must be HxWx3 (BGR), got shape %s" % (frame.shape,))
        if frame.shape[0] < _MIN_SIDE or frame.shape[1] < _MIN_SIDE:
            raise LatrefError("frame must be at least %dx%d, got %dx%d" % (
                _MIN_SIDE, _MIN_SIDE, frame.shape[1], frame.shape[0]))
        if t > 0 and frame.shape != self._shape:
            raise LatrefError("frame is %dx%d but the stretch started at %dx%d" % (
                frame.shape[1], frame.shape[0], self._shape[1], self._shape[0]))

    # ----------------------------------------------------------------- apply

    def is_broken(self, t):
        return self.broken[self._check_index(t)]

    def _check_index(self, t):
        if isinstance(t, (bool, np.bool_)) or not isinstance(t, numbers.Integral):
            raise LatrefError("t must be an integer, got %s" % _brief(t))
        if not 0 <= int(t) < self.length:
            raise LatrefError("t=%d is outside the stretch 0..%d" % (int(t), self.length - 1))
        return int(t)

    def apply(self, frame, t):
        """The broken (or, on a clean frame of the schedule, copied) frame at t."""
        t = self._check_t(t)
        self._check_frame(frame, t)
        if t == 0:
            self._shape = frame.shape
            self._ring = {}
            self._prev = None
        frame = np.ascontiguousarray(frame)
        if self._flags[t]:
            rng = np.random.default_rng([self.seed, SALT, self._kidx, t])
            out = getattr(self, "_" + self.mode)(frame, t, rng)
            out = np.ascontiguousarray(out, dtype=np.uint8)
        else:
            out = frame.copy()
        if self.mode in ("byte_slip", "short_frame"):
            if self._flags[t]:
                self._ring[t % self.params["nbuf"]] = self._last_raw
            else:
                self._ring[t % self.params["nbuf"]] = _yuyv(_even(frame))
        elif self.mode == "stale_tail":
            self._ring[t % self.params["nbuf"]] = frame.copy()
        elif self.mode == "fid_slip":
            self._prev = self._cur_raw
        self._last_t = t
        return out

    # ------------------------------------------------------------ csi_link_e

    def _line_glitch(self, frame, t, rng):
        p = self.params
        h, w = frame.shape[:2]
        weights = np.array([p["w_shift"], p["w_smear"], p["w_snow"]])
        weights = weights / weights.sum()
        out = frame.copy()
        for _ in range(int(rng.integers(1, p["bands_max"] + 1))):
            rows = max(1, int(round(rng.uniform(0.02, p["band_h_max"]) * h)))
            y0 = int(rng.integers(0, h - rows + 1))
            y1 = y0 + rows
            effect = int(rng.choice(3, p=weights))
            if effect == 0:
                dx = int(round(rng.uniform(0.03, p["shift_max"]) * w))
                dx = max(1, dx) * (1 if rng.random() < 0.5 else -1)
                if y0 >= h // 4 and rng.random() < p["carry_p"]:
                    y1 = h
                out[y0:y1] = np.roll(out[y0:y1], dx, axis=1)
            elif effect == 1:
                src = out[y0 - 1] if y0 > 0 else out[y1]
                out[y0:y1] = src[None, :, :]
            else:
                out[y0:y1] = _snow(rng, rows, w)
        return out

    def _vsync_roll(self, frame, t, rng):
        p = self.params
        h, w = frame.shape[:2]
        off = _bounce(p["offset"] + p["drift"] * t + rng.uniform(-0.01, 0.01))
        o = min(h - 1, max(1, int(round(off * h))))
        out = np.roll(frame, -o, axis=0)
        seam = max(1, int(round(p["seam_h"] * h)))
        s0 = h - o
        s1 = min(h, s0 + seam)
        if p["seam"] == "black":
            out[s0:s1] = 0
        else:
            out[s0:s1] = _snow(rng, s1 - s0, w)
        return out

    def _bayer_phase(self, frame, t, rng):
        raw = _mosaic(frame, self.params["pattern"])
        return cv2.cvtColor(raw, _BAYER_CODE[self.params["decoded_as"]])

    def _stale_tail(self, frame, t, rng):
        p = self.params
        h = frame.shape[0]
        tear = min(0.9, max(0.15, p["tear"] + rng.uniform(-p["jitter"], p["jitter"])))
        y = int(round(tear * h))
        old = self._ring.get(t % p["nbuf"])
        out = frame.copy()
        if old is None:
            out[y:] = 0
        else:
            out[y:] = old[y:]
        return out

    # ----------------------------------------------------------- uvc_mjpeg_e

    def _starved_quality(self, frame, t, rng):
        p = self.params
        q = p["q_mid"] + rng.uniform(-p["q_jitter"], p["q_jitter"])
        q = int(round(min(20.0, max(2.0, q))))
        out = _decoded(_jpeg(frame, q), frame.shape)
        if out is None:
            out = _grey_tail(frame, 0.5)
        return out

    def _corrupted(self, frame, rng, corrupt):
        """Encode, corrupt the scan with corrupt(data, start, end, rng, tries), decode."""
        data = _jpeg(frame, self.params["q_base"])
        ref = _decoded(data, frame.shape)
        bounds = _scan(data)
        if ref is None or bounds is None:
            return _grey_tail(frame, 0.5)
        start, end = bounds
        first = None
        for tries in range(3):
            bad, place = corrupt(data, start, end, rng, tries)
            if first is None:
                first = place
            out = _decoded(bad, frame.shape)
            if out is not None and _visible(out, ref):
                return out
        return _grey_tail(ref, max(0.3, min(0.95, first)))

    def _truncated(self, frame, t, rng):
        p = self.params

        def corrupt(data, start, end, rng, tries):
            frac = rng.uniform(p["cut_lo"], p["cut_hi"]) * (1.0 - 0.15 * tries)
            cut = start + int(frac * (end - start))
            return data[:cut] + _EOI, frac

        return self._corrupted(frame, rng, corrupt)

    def _packet_drop(self, frame, t, rng):
        p = self.params

        def corrupt(data, start, end, rng, tries):
            n = min(4, int(rng.integers(1, p["drops_max"] + 1)) + tries)
            size = end - start
            places = np.sort(rng.uniform(0.3, 0.95, n))
            pieces = [data[:start]]
            at = start
            for frac in places:
                a = max(at, start + int(frac * size))
                b = min(end, a + max(2, int(rng.uniform(0.005, p["chunk_max"]) * size)))
                pieces.append(data[at:a])
                at = b
            pieces.append(data[at:end])
            pieces.append(_EOI)
            return b"".join(pieces), float(places[0])

        return self._corrupted(frame, rng, corrupt)

    def _bit_errors(self, frame, t, rng):
        p = self.params

        def corrupt(data, start, end, rng, tries):
            n = int(rng.integers(1, p["errors_max"] + 1)) + 2 * tries
            size = end - start
            places = rng.uniform(0.25, 0.98, n)
            bad = bytearray(data)
            for frac, xor in zip(places, rng.integers(1, 256, n)):
                i = start + int(frac * size)
                bad[i] ^= int(xor)
            return bytes(bad), float(places.min())

        return self._corrupted(frame, rng, corrupt)

    # ------------------------------------------------------------ yuyv_bus_e

    def _stale_buffer(self, t, shape):
        p = self.params
        old = self._ring.get(t % p["nbuf"]) if p["fill"] == "stale" else None
        if old is None:
            return np.zeros(shape, dtype=np.uint8)
        return old.copy()

    def _yuyv_out(self, frame, raw):
        self._last_raw = raw
        return _from_yuyv(raw)[:, :frame.shape[1]]

    def _byte_slip(self, frame, t, rng):
        p = self.params
        raw = _yuyv(_even(frame))
        shape = raw.shape
        flat = raw.reshape(-1)
        n_bytes = flat.size
        keep = np.ones(n_bytes, dtype=bool)
        n = int(rng.integers(1, p["losses_max"] + 1))
        for _ in range(n):
            at = _byte_place(shape, rng.uniform(0.05, 0.95), rng.random())
            gap = _byte_place(shape, rng.uniform(0.0, p["gap_rows_max"]), 0.0)
            gap += 2 * max(1, int(rng.uniform(0.02, 1.0) * shape[1]))
            if rng.random() < p["odd_p"]:
                gap += 1
            keep[at:at + gap] = False
        data = flat[keep]
        buf = self._stale_buffer(t, shape).reshape(-1)
        buf[:data.size] = data
        return self._yuyv_out(frame, buf.reshape(shape))

    def _short_frame(self, frame, t, rng):
        p = self.params
        raw = _yuyv(_even(frame))
        shape = raw.shape
        rows = rng.uniform(p["recv_lo"], p["recv_hi"]) * shape[0]
        got = 2 * (int(rows) * shape[1] + int((rows - int(rows)) * shape[1]))
        buf = self._stale_buffer(t, shape).reshape(-1)
        buf[:got] = raw.reshape(-1)[:got]
        return self._yuyv_out(frame, buf.reshape(shape))

    def _fid_slip(self, frame, t, rng):
        p = self.params
        cur = _yuyv(_even(frame)).reshape(-1)
        prev = cur if self._prev is None else self._prev
        self._cur_raw = cur
        shape = (frame.shape[0], frame.shape[1] + frame.shape[1] % 2, 2)
        off = _bounce(p["offset"] + p["drift"] * t)
        s = _byte_place(shape, off, p["col"]) + (1 if p["odd"] else 0)
        s = min(cur.size - 2, max(2, s))
        buf = np.concatenate([prev[cur.size - s:], cur[:cur.size - s]])
        return _from_yuyv(buf.reshape(shape))[:, :frame.shape[1]]

    # ----------------------------------------------------------------- isp_e

    def _ae_hunt(self, frame, t, rng):
        p = self.params
        s = np.sin(2.0 * np.pi * (t / p["period"] + p["phase"]))
        wave = np.sign(s) * (0.5 + 0.5 * abs(s)) if s != 0 else 1.0
        stops = p["bias"] + p["amp"] * wave + rng.uniform(-0.15, 0.15)
        if abs(stops) < 0.4:
            stops = 0.4 if stops >= 0 else -0.4
        lut = _gain_lut(2.0 ** stops)
        return lut[frame]

    def _flicker_bands(self, frame, t, rng):
        p = self.params
        h = frame.shape[0]
        y = np.arange(h, dtype=np.float32) / h
        wave = np.sin(2.0 * np.pi * (p["cycles"] * y + p["phase"] + p["drift"] * t))
        gain = (1.0 - p["depth"] * (0.5 + 0.5 * wave)).astype(np.float32)
        lin = _LIN32[frame] * gain[:, None, None]
        return _to_uint8(255.0 * lin ** np.float32(1.0 / _GAMMA))

    def _awb_fail(self, frame, t, rng):
        p = self.params
        second = rng.random() < p["p_second"]
        cast = p["cast_2"] if second else p["cast_1"]
        strength = p["strength_2"] if second else p["strength_1"]
        strength *= rng.uniform(0.9, 1.1)
        gains = _cast_gains(cast, strength)
        return _luts_apply(frame, [_gain_lut(g) for g in gains])

    def _sensor_hot(self, frame, t, rng):
        p = self.params
        h, w = frame.shape[:2]
        f = frame.astype(np.float32)
        lift = 255.0 * p["black_lift"]
        f = lift + f * (1.0 - p["black_lift"])
        sigma = 255.0 * p["sigma"] * (0.6 + 0.4 * f / 255.0)
        f += sigma * rng.standard_normal(f.shape, dtype=np.float32)
        f += (255.0 * p["row_noise"] * rng.standard_normal((h, 1, 1))).astype(np.float32)
        n_hot = min(_MAX_HOT, int(round(p["hot_density"] * h * w)))
        if n_hot:
            ys = (self._hot[0][:n_hot] * h).astype(np.intp)
            xs = (self._hot[1][:n_hot] * w).astype(np.intp)
            cs = self._hot[2][:n_hot]
            f[ys, xs, cs] = np.maximum(f[ys, xs, cs], 255.0 * self._hot[3][:n_hot])
        return _to_uint8(f)

    def _isp_reset(self, frame, t, rng):
        p = self.params
        k = t % p["period"]
        settle = max(1, p["period"] - p["clean_tail"])
        s = p["floor"] + (1.0 - p["floor"]) * max(0.0, 1.0 - float(k) / settle) ** 2
        s *= rng.uniform(0.95, 1.05)
        lin = _LIN32[frame]
        gains = np.array([1.0, p["green"], 1.0], dtype=np.float32) ** np.float32(s)
        lin = lin * (gains * np.float32(2.0 ** (p["exposure"] * s)))
        lin = np.clip(lin, 0.0, 1.0)
        lum = lin.mean(axis=2, keepdims=True)
        lin = lum + (lin - lum) * np.float32(1.0 - p["desat"] * s)
        gamma = 1.0 / (_GAMMA * (1.0 - s) + 1.0 * s)
        return _to_uint8(255.0 * np.clip(lin, 0.0, 1.0) ** np.float32(gamma))


def random_fault_e(kind, seed, length):
    """The event for a stretch of `length` frames of fault `kind` drawn from `seed`."""
    if not isinstance(kind, str) or kind not in HELDOUT_E_KINDS:
        raise LatrefError("unknown fault kind %s; known: %s" % (
            _brief(kind), ", ".join(HELDOUT_E_KINDS)))
    seed = _count("seed", seed, 0)
    length = _count("length", length, 1)
    return HeldoutFaultE(kind, seed, length)
