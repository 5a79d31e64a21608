"""Held-out camera-fault family F: frames keep coming, the scene keeps moving, the frames are broken.

OUT-OF-SAMPLE MEASUREMENT ONLY. Nothing (thresholds, model choices, features, schedules of
another generator) may be tuned on this family; it exists to measure a detector on faults it was
not built around. It was written apart from the detector, from what the capture stacks of hobby
cars do, without reading the detector's code.

A stretch is ``length`` frames (at DonkeyCar's 20 Hz drive loop, 1-10 s is 20-200 frames) in which
the camera keeps delivering frames but they are broken. Steering and throttle are never touched.
Every size is a fraction of the frame's H or W, so a draw renders alike at 160x120, 224x224 or
320x240. Python 3.6-safe; numpy and OpenCV only.

Interface
---------
``HELDOUT_F_KINDS``, ``HELDOUT_F_MODES`` and ``random_fault_f(kind, seed, length)`` -> an event
(``HeldoutFaultF``) with ``kind``, ``mode``, ``broken`` (one bool per frame) and
``apply(frame, t)``: an HxWx3 uint8 BGR frame (H, W >= 16) and its position t (0..length-1,
increasing, gaps allowed, t=0 restarts) -> a new HxWx3 uint8 BGR frame. Clean frames
(``broken[t]`` False) are exact copies. Some modes keep state (earlier frames given since the last
restart); a change of frame shape mid-stretch also restarts that state. Draws: the mode, its
parameters and its schedule come from ``np.random.default_rng([seed, SALT, kind_index])``; per-frame
draws for frame t from ``np.random.default_rng([seed, SALT, kind_index, t])``. The mode is drawn
uniformly from the kind's modes.

Schedules (every stretch: at least half of its frames broken, never more than 3 clean in a row)
  continuous    every frame broken.
  intermittent  broken runs of B frames, clean runs of 1-3 frames, alternating, starting broken
                (binning_switch starts with a clean run: the switch happens inside the stretch).
  gop_loss      (wifi slice modes) IDR keyframe every G frames (phase drawn in 0..G-1). t=0 is
                intact (the decoder has a reference; lost only when length is 1); the
                interference starts at t=1: a loss there, then on each frame with probability q,
                forced when 3 clean frames have passed or when one more clean frame would make
                clean frames more than half. A loss starts damage that persists through the
                P-frames until the next keyframe that arrives intact. Damaged frames are broken.
  gop_pulse     (keyframe_pulse) intact IDR keyframes clean, every P-frame broken (an IDR is
                broken too where it would make clean frames more than half).
A cap applies to all: a frame may be clean only if clean frames so far stay <= length // 2.

Kinds and modes
---------------
wifi_h264_f - a camera streamed over WiFi as H.264 (RTSP camera, phone app), decoded on the car.
  Macroblock grid: MB columns M in {20, 30, 40} (a 320/480/640-wide stream), MB rows
  round(M*H/W); an MB spans W/M x H/rows pixels of the frame. Motion vectors per MB, as an
  encoder's search would pick them against the previous frame given: least SAD among the MB's mean
  Farneback flow, zero and the frame's median flow, each +-1 px; quarter-pel. A P-frame decodes as
  motion-compensated prediction from the previous *decoded* frame plus the encoder's residual
  (computed against the *true* previous frame), so a decoding error E propagates as E_t =
  MC(E_{t-1}) (error dragged along the motion vectors, edges replicated as H.264 pads its
  references); MBs the encoder intra-codes (mean |residual| of motion compensation from the true
  previous frame > thr_intra, in [30, 55] of 255) drop their error; an intact IDR clears it.
  Packet loss: 1-3 lost slices per loss frame, each a raster run of MBs starting anywhere, 4-30% of
  the MBs (x0.35 on an IDR, whose packets hold fewer MBs), at most 70% of the frame's MBs lost
  (never a whole frame). Losses on frames not given are applied at the next frame given.
  GOP G in [10, 40], loss probability q in [0.15, 0.5], schedule gop_loss.
    slice_copy     lost MBs concealed by copying the co-located MB of the previous decoded frame
                   (ffmpeg-style temporal concealment); grey when there is none.
    slice_fill     lost MBs shown in the decoder's fill colour: grey (Y=Cb=Cr=128) with p=0.6,
                   else green (Y=Cb=Cr=0, BGR (0,135,0)), as hardware decoders leave them.
    slice_spatial  lost MBs concealed spatially: each MB column's lost run interpolated between the
                   decoded rows above and below it (edge rows extended at the frame border).
    keyframe_pulse a starved stream (WiFi congestion, adaptive bitrate at its floor): decoded at
                   the stream size (16*M x 16*rows) in YCbCr 4:2:0, P-frames = MC prediction + 4x4
                   DCT residual with a dead-zone quantiser (rounding offset 1/6), Qstep = 0.625 *
                   2^(QP/6), QP = min(51, QP0 + ramp * (frames since IDR)/G), QP0 in [32, 44], ramp in
                   [0, 6], chroma QP - 2; all-zero residual = skipped MB (details stick and smear,
                   then snap back at each IDR). No in-loop deblocking (as a fast-decode encoder
                   tune sets). Before the stretch's first IDR, "frames since IDR" counts from G/2
                   frames before t=0. A broken IDR, or a P-frame with no reference (first frame
                   given), is intra-coded: 128 + quantised (source - 128), rounding offset 1/3.
                   G in [8, 40]; schedule gop_pulse. Output resized to H x W.
  A frame scheduled broken whose decode shows no damaged MB (no MB off by a mean |error| >= 6
  levels: the error washed out by intra MBs and sub-pel interpolation, or a flat or static region
  hiding the concealment) takes a fresh slice loss at t (the interference hits it too), concealed
  the mode's way, and if that is invisible too, in grey.

rolling_shutter_f - CMOS rolling-shutter readout while the motor and drivetrain shake the camera
  mount. Row r of frame t is read at tau = t/20 + (r/H)*Tr, readout Tr in [15, 33] ms; exposure
  e in [1, 10] ms integrated over up to 6 sub-samples (motion blur where the vibration is fast).
  Displacements are taken relative to the centre row (the global part of the shake would need
  scene content outside the frame); borders reflect. Per-frame amplitude jitter x[0.8, 1.2].
  Schedule continuous.
    jello_x      yaw vibration: dx = A*W*(sin(2 pi f tau + p) + a2 sin(4 pi f tau + p2)), A in
                 [0.008, 0.04], f in [60, 250] Hz, a2 in [0, 0.4].
    jello_y      pitch vibration, rows squeezed and stretched: dy = A*H*(...), A in [0.006, 0.03],
                 f in [60, 250] Hz, a2 in [0, 0.4].
    roll_wobble  roll vibration, each row rotated about the centre: angle = A sin(2 pi f tau + p),
                 A in [0.5, 2.5] deg, f in [30, 150] Hz.
    shake_skew   a loose mount rocking at f in [6, 18] Hz: dx = Ax*W sin(2 pi f tau + p), dy =
                 Ay*H sin(2 pi f tau + p + q), Ax in [0.02, 0.06], Ay in [0, 0.02] -> skew/squash.

pipeline_format_f - libcamera / picamera2 / GStreamer / nvargus pipeline misconfigured mid-run.
  Schedule continuous except binning_switch.
    stride_mismatch  row pitch disagreement of pad = max(1, 3*round(S*W/H) + c) bytes a row: a
                     total shear of S frame widths over the height, S log-uniform in [0.1, 4], c
                     in {0, 1, 2} (c > 0 rotates the channel order row by row, as a byte pitch
                     does). producer_padded (p=0.7): the producer's rows carry
                     pad zero bytes, the consumer reads packed rows -> shear with channel rotation
                     and a dark diagonal; consumer_padded: the consumer skips pad bytes a row and
                     runs past the buffer end into the next pool buffer (the previous frame given,
                     zeros if none).
    format_mixup     pixel-format confusion: rgb_bgr (R and B swapped), nv21_nv12 (Cb/Cr swapped,
                     4:2:0), i420_as_nv12 (planar U,V read as interleaved UV). Uniform choice.
    chroma_offset    NV12 UV-plane offset from a wrong (un)aligned height: chroma read k =
                     max(1, round(p*H/2)) chroma rows early (the top band's chroma taken from the
                     end of the Y plane) or late (the bottom band past the buffer end: zeros ->
                     green), p in [0.03, 0.25]; luma intact.
    crop_misconfig   ISP crop / ScalerCrop wrong after a mode switch, scaled to the output: zoom
                     z in [1.15, 1.7] at a random centre, or stretch_v / stretch_h (a crop of
                     [0.6, 0.85] of the height / width stretched to full size). With p=0.5 the
                     crop changes once to a second draw at t in [length/3, 2*length/3].
    binning_switch   sensor flips to a 2x2 binned half-size mode that the consumer did not
                     renegotiate: quarter_buffer (half-size image in the top-left quarter, the rest
                     of the buffer stale: the last clean frame given, zeros if none) or repacked
                     (half-size rows packed at the half stride, read at the full stride: two
                     squashed copies side by side in the top quarter, rest stale). Schedule
                     intermittent, B in [3, 20].

sensor_electrical_f - electrical faults in the sensor's analog chain, in the raw domain: linear =
  (v/255)^2.2, raw (10-bit) = linear*1023/(WB gain * ISP gain), WB gains R in [1.4, 2.2], B in
  [1.3, 2.0], G 1; back the same way, clipped.
    supply_ripple  motor/ESC current ripple on the sensor supply: raw black-level offset per row
                   along the readout, g*(A*env_t*(sin(2 pi f tau + p) + a2 sin(4 pi f tau + p2))
                   + row noise N(0, s)), c = f*Tr in [3, 25] cycles a readout (bands H/c rows tall,
                   rolling frame to frame), A in [2, 8] DN, ISP gain g in [1, 4], a2 in [0, 0.6],
                   s in [0.3, 2] DN, env_t a slow walk in [0.5, 1]; Bayer R rows weight 1, B rows
                   weight rho in [-0.6, 1.4], G their mean (tinted bands, strongest in the
                   darks). Schedule intermittent (throttle released), B in [3, 25].
    column_fpn     column-amplifier / column-ADC faults, ISP gain in [1, 3]: 3-10 column groups
                   (start anywhere, width [0.004, 0.02] W, >= 1 px) each an offset of +-[4, 24] DN
                   (p=0.45), a gain in [0.55, 0.85] or [1.2, 1.6] (p=0.35), or dead (stuck at
                   [0, 12] DN, p=0.2); plus a bank pattern
                   of period [0.01, 0.05] W (>= 2 px), amplitude [1, 4] DN, and per-frame column
                   noise N(0, [0.2, 1]) DN. Schedule continuous.
    address_fault  a row (p=0.5) or column decoder address line stuck: with segment s =
                   max(1, round(p*N)), p in [1/48, 1/6], index i reads (i // 2s)*2s + b*s + i % s
                   (b the stuck value 0/1, clipped to N-1); 1 or 2 such lines. Schedule
                   intermittent (a marginal contact), B in [3, 15].
    adc_bit_stuck  a stuck ADC output bit k in {5, 6, 7} (of 10) at 0 or 1, on all columns or
                   (p=0.4) on the odd-column ADC bank (half the sensor columns, averaged into the
                   output), ISP gain in [1, 3]: false contours and posterised colour. Schedule
                   continuous.

No mode repeats a whole image, delivers a uniform frame, or touches anything but the image.
Determinism holds on one numpy/OpenCV install; the wifi modes' motion search runs through
OpenCV's Farneback flow and remap, so another OpenCV build may differ in the last bits.
"""

import numpy as np
import cv2

from donkey_latref.errors import LatrefError

SALT = 460917
FPS = 20.0

HELDOUT_F_KINDS = ("wifi_h264_f", "rolling_shutter_f", "pipeline_format_f", "sensor_electrical_f")
HELDOUT_F_MODES = {
    "wifi_h264_f": ("slice_copy", "slice_fill", "slice_spatial", "keyframe_pulse"),
    "rolling_shutter_f": ("jello_x", "jello_y", "roll_wobble", "shake_skew"),
    "pipeline_format_f": ("stride_mismatch", "format_mixup", "chroma_offset", "crop_misconfig",
                          "binning_switch"),
    "sensor_electrical_f": ("supply_ripple", "column_fpn", "address_fault", "adc_bit_stuck"),
}

MAX_CLEAN_RUN = 3
VISIBLE_MB_ERR = 6.0  # a decode counts as damaged when some MB is off by this mean |error|
GREY_BGR = (128.0, 128.0, 128.0)
GREEN_BGR = (0.0, 135.0, 0.0)


def _is_int(v):
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def _i(rng, lo, hi):
    """An int in lo..hi inclusive."""
    return int(rng.integers(lo, hi + 1))


def _pick(rng, options, p=None):
    if p is None:
        return options[int(rng.integers(len(options)))]
    return options[int(rng.choice(len(options), p=p))]


# ----------------------------------------------------------------------------------- schedules

def _sched_continuous(length):
    return [True] * length


def _sched_intermittent(rng, length, bmin, bmax, start_clean=False):
    out = []
    clean_total = 0
    cap = length // 2
    first = True
    while len(out) < length:
        if not (first and start_clean):
            out.extend([True] * _i(rng, bmin, bmax))
        first = False
        nclean = _i(rng, 1, MAX_CLEAN_RUN)
        for _ in range(nclean):
            if len(out) >= length:
                break
            if clean_total < cap:
                out.append(False)
                clean_total += 1
            else:
                out.append(True)
    return out[:length]


def _keyframes(length, gop, phase):
    return [((t - phase) % gop) == 0 for t in range(length)]


def _sched_gop_loss(rng, length, keys, q):
    losses, broken = [], []
    dirty = False
    run = 0
    clean_total = 0
    cap = length // 2
    for t in range(length):
        u = float(rng.random())
        if keys[t]:
            dirty = False
        lost = t == 1 or u < q or (not dirty and (run >= MAX_CLEAN_RUN or clean_total >= cap))
        if t == 0:
            lost = cap == 0
        if lost:
            dirty = True
        losses.append(lost)
        broken.append(dirty)
        if dirty:
            run = 0
        else:
            run += 1
            clean_total += 1
    return losses, broken


def _sched_gop_pulse(length, keys):
    broken = []
    clean_total = 0
    cap = length // 2
    for t in range(length):
        if keys[t] and clean_total < cap:
            broken.append(False)
            clean_total += 1
        else:
            broken.append(True)
    return broken


# ------------------------------------------------------------------------------- shared helpers

_LIN_LUT = ((np.arange(256, dtype=np.float64) / 255.0) ** 2.2).astype(np.float64)


def _to_lin(frame):
    return _LIN_LUT[frame]


def _from_lin(lin):
    return _round_u8(255.0 * np.clip(lin, 0.0, 1.0) ** (1.0 / 2.2))


def _round_u8(a):
    return np.clip(np.round(a), 0, 255).astype(np.uint8)


def _bgr_to_ycc(img):
    f = img.astype(np.float32)
    b, g, r = f[:, :, 0], f[:, :, 1], f[:, :, 2]
    y = 0.299 * r + 0.587 * g + 0.114 * b
    cb = 128.0 - 0.168736 * r - 0.331264 * g + 0.5 * b
    cr = 128.0 + 0.5 * r - 0.418688 * g - 0.081312 * b
    return y, cb, cr


def _ycc_to_bgr(y, cb, cr):
    cbs = cb - 128.0
    crs = cr - 128.0
    r = y + 1.402 * crs
    g = y - 0.344136 * cbs - 0.714136 * crs
    b = y + 1.772 * cbs
    return np.dstack([b, g, r])


def _resize(img, w, h):
    sh, sw = img.shape[:2]
    interp = cv2.INTER_AREA if (w < sw and h < sh) else cv2.INTER_LINEAR
    return cv2.resize(img, (int(w), int(h)), interpolation=interp)


def _yuv420_bytes(frame):
    """Y (H, W) and subsampled U, V (ceil(H/2), ceil(W/2)) as uint8 planes."""
    h, w = frame.shape[:2]
    y, cb, cr = _bgr_to_ycc(frame)
    h2, w2 = (h + 1) // 2, (w + 1) // 2
    u = _resize(cb, w2, h2)
    v = _resize(cr, w2, h2)
    return _round_u8(y), _round_u8(u), _round_u8(v)


def _yuv420_to_bgr(y, u, v):
    h, w = y.shape
    cb = cv2.resize(u.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    cr = cv2.resize(v.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    return _round_u8(_ycc_to_bgr(y.astype(np.float32), cb, cr))


def _gray(frame):
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)


class _MBGrid(object):
    """A macroblock grid of cols x rows over an h x w frame (fractional MB sizes)."""

    def __init__(self, h, w, mb_cols):
        cols = max(1, min(int(mb_cols), w // 2))
        rows = max(1, min(int(round(mb_cols * h / float(w))), h // 2))
        self.h, self.w, self.rows, self.cols = h, w, rows, cols
        self.n = rows * cols
        self.ci = (np.arange(w) * cols) // w
        self.ri = (np.arange(h) * rows) // h
        self.bid = self.ri[:, None] * cols + self.ci[None, :]
        self.counts = np.bincount(self.bid.ravel(), minlength=self.n).astype(np.float64)
        self.xb = np.searchsorted(self.ci, np.arange(cols + 1))
        self.yb = np.searchsorted(self.ri, np.arange(rows + 1))

    def block_mean(self, a2d):
        s = np.bincount(self.bid.ravel(), weights=a2d.ravel().astype(np.float64), minlength=self.n)
        return (s / np.maximum(self.counts, 1.0)).reshape(self.rows, self.cols)

    def pix(self, mb_values):
        return mb_values[self.ri[:, None], self.ci[None, :]]


def _block_mvs(prev_gray, cur_gray, rows, cols):
    """Per-MB motion vectors (rows, cols, 2) in frame pixels: cur(y, x) ~ prev(y + dy, x + dx).

    An encoder-style estimate: candidates per MB are its mean Farneback flow, zero and the frame's
    median flow, each with +-1 px steps; the candidate of least SAD wins; quarter-pel.
    """
    h, w = cur_gray.shape
    s = min(1.0, 160.0 / w)
    if s < 1.0:
        ws, hs = max(8, int(round(w * s))), max(8, int(round(h * s)))
        a = cv2.resize(cur_gray, (ws, hs), interpolation=cv2.INTER_AREA)
        b = cv2.resize(prev_gray, (ws, hs), interpolation=cv2.INTER_AREA)
    else:
        ws, hs = w, h
        a, b = cur_gray, prev_gray
    flow = cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 4, 21, 4, 5, 1.1, 0)
    interp = cv2.INTER_AREA if (cols < ws and rows < hs) else cv2.INTER_LINEAR
    own = cv2.resize(flow, (cols, rows), interpolation=interp).reshape(rows, cols, 2)
    med = np.median(flow.reshape(-1, 2), axis=0)
    ri = (np.arange(hs) * rows) // hs
    ci = (np.arange(ws) * cols) // ws
    bid = (ri[:, None] * cols + ci[None, :]).ravel()
    cnt = np.maximum(np.bincount(bid, minlength=rows * cols), 1).astype(np.float64)
    cur = a.astype(np.float32)
    ref = b.astype(np.float32)
    xs = np.arange(ws, dtype=np.float32)[None, :]
    ys = np.arange(hs, dtype=np.float32)[:, None]
    step = (ws / float(w), hs / float(h))  # one frame pixel in the search image
    bases = (own, np.zeros_like(own), np.broadcast_to(med, own.shape))
    best = None
    best_sad = None
    for base in bases:
        for ddx, ddy in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)):
            cand = base + np.array([ddx * step[0], ddy * step[1]], dtype=np.float64)
            mapx = (xs + cand[ri[:, None], ci[None, :], 0]).astype(np.float32)
            mapy = (ys + cand[ri[:, None], ci[None, :], 1]).astype(np.float32)
            err = np.abs(cur - _remap(ref, mapx, mapy)).ravel()
            sad = (np.bincount(bid, weights=err, minlength=rows * cols) / cnt).reshape(rows, cols)
            if best is None:
                best, best_sad = cand.copy(), sad
            else:
                take = sad < best_sad
                best[take] = cand[take]
                best_sad = np.where(take, sad, best_sad)
    best[:, :, 0] *= w / float(ws)
    best[:, :, 1] *= h / float(hs)
    return np.round(best * 4.0) / 4.0


def _remap(img, mapx, mapy, border=cv2.BORDER_REPLICATE):
    return cv2.remap(img, mapx, mapy, cv2.INTER_LINEAR, borderMode=border)


# ---------------------------------------------------------------------------------- wifi H.264

def _draw_slices(rng, n_mb, key):
    out = []
    for _ in range(_i(rng, 1, 3)):
        start = int(rng.integers(0, n_mb))
        frac = _u(rng, 0.04, 0.30) * (0.35 if key else 1.0)
        out.append((start, max(1, int(round(frac * n_mb)))))
    return out


def _add_slices(lost, slices):
    n = lost.size
    cap = max(1, int(0.7 * n))
    for start, run in slices:
        idx = np.arange(start, min(start + run, n))
        idx = idx[~lost[idx]]
        room = cap - int(lost.sum())
        if room <= 0:
            break
        lost[idx[:room]] = True


class _WifiLoss(object):
    def __init__(self, ev, conceal, mb_cols, keys, losses, thr_intra, fill):
        self.ev, self.conceal, self.mb_cols = ev, conceal, mb_cols
        self.keys, self.losses, self.thr_intra, self.fill = keys, losses, thr_intra, fill
        self.reset()

    def reset(self):
        self.grid = None
        self.prev_x = None
        self.prev_d = None
        self.err = None
        self.t_prev = -1

    def _last_key(self, t):
        for k in range(t, -1, -1):
            if self.keys[k]:
                return k
        return -1

    def _lost_pix(self, lost):
        return self.grid.pix(lost.reshape(self.grid.rows, self.grid.cols))

    def _conceal_into(self, d, lost, how):
        g = self.grid
        lp = self._lost_pix(lost)
        if how == "copy" and self.prev_d is not None:
            d[lp] = self.prev_d[lp]
        elif how == "spatial":
            lm = lost.reshape(g.rows, g.cols)
            for c in range(g.cols):
                col = lm[:, c]
                if not col.any():
                    continue
                x0, x1 = g.xb[c], g.xb[c + 1]
                r = 0
                while r < g.rows:
                    if not col[r]:
                        r += 1
                        continue
                    r1 = r
                    while r1 + 1 < g.rows and col[r1 + 1]:
                        r1 += 1
                    ya, yb = g.yb[r], g.yb[r1 + 1]
                    top = d[ya - 1, x0:x1].copy() if ya > 0 else None
                    bot = d[yb, x0:x1].copy() if yb < g.h else None
                    if top is None and bot is None:
                        d[ya:yb, x0:x1] = GREY_BGR
                    else:
                        if top is None:
                            top = bot
                        if bot is None:
                            bot = top
                        wgt = (np.arange(ya, yb, dtype=np.float32) - ya + 1.0) / (yb - ya + 1.0)
                        wgt = wgt[:, None, None]
                        d[ya:yb, x0:x1] = top[None] * (1.0 - wgt) + bot[None] * wgt
                    r = r1 + 1
        else:
            colour = self.fill if how == "fill" else GREY_BGR
            d[lp] = colour
        return d

    def _visible(self, out, frame):
        diff = np.abs(out.astype(np.float32) - frame.astype(np.float32)).mean(axis=2)
        return float(self.grid.block_mean(diff).max()) >= VISIBLE_MB_ERR

    def step(self, frame, t, broken):
        h, w = frame.shape[:2]
        if self.grid is None or (self.grid.h, self.grid.w) != (h, w):
            self.reset()
            self.grid = _MBGrid(h, w, self.mb_cols)
        x = frame.astype(np.float32)
        have = self.prev_x is not None
        k = self._last_key(t)
        propagate = have and k <= self.t_prev
        if not broken:
            out = frame.copy()
            self.prev_x, self.prev_d, self.err = x, x.copy(), np.zeros_like(x)
            self.t_prev = t
            return out
        start = (self.t_prev + 1) if propagate else max(k, 0)
        err = np.zeros_like(x)
        if propagate:
            g = self.grid
            mv = _block_mvs(_gray(_round_u8(self.prev_x)), _gray(frame), g.rows, g.cols)
            mapx = (np.arange(w, dtype=np.float32)[None, :] + g.pix(mv[:, :, 0])).astype(np.float32)
            mapy = (np.arange(h, dtype=np.float32)[:, None] + g.pix(mv[:, :, 1])).astype(np.float32)
            err = _remap(self.err, mapx, mapy)
            pred = _remap(self.prev_x, mapx, mapy)
            sad = g.block_mean(np.abs(x - pred).mean(axis=2))
            intra = g.pix(sad > self.thr_intra)
            err[intra] = 0.0
        lost = np.zeros(self.grid.n, dtype=bool)
        ev = self.ev
        for l in range(start, t + 1):
            if self.losses[l]:
                _add_slices(lost, _draw_slices(ev._frame_rng(l), self.grid.n, self.keys[l]))
        d = x + err
        if lost.any():
            d = self._conceal_into(d, lost, self.conceal)
        out = _round_u8(d)
        if not self._visible(out, frame):
            rng = ev._frame_rng(t)
            if self.losses[t]:
                _draw_slices(rng, self.grid.n, self.keys[t])
            extra = np.zeros(self.grid.n, dtype=bool)
            _add_slices(extra, _draw_slices(rng, self.grid.n, self.keys[t]))
            out = _round_u8(self._conceal_into(out.astype(np.float32), extra, self.conceal))
            if not self._visible(out, frame):
                out = _round_u8(self._conceal_into(out.astype(np.float32), extra, "grey"))
        self.prev_x = x
        self.prev_d = out.astype(np.float32)
        self.err = self.prev_d - x
        self.t_prev = t
        return out


_C4 = np.array([[np.sqrt((1.0 if i == 0 else 2.0) / 4.0) * np.cos((2 * j + 1) * i * np.pi / 8.0)
                 for j in range(4)] for i in range(4)], dtype=np.float64)


def _quant4(plane, q, f):
    hh, ww = plane.shape
    blk = plane.astype(np.float64).reshape(hh // 4, 4, ww // 4, 4).transpose(0, 2, 1, 3)
    c = np.matmul(np.matmul(_C4, blk), _C4.T)
    lev = np.sign(c) * np.floor(np.abs(c) / q + f)
    r = np.matmul(np.matmul(_C4.T, lev * q), _C4)
    return r.transpose(0, 2, 1, 3).reshape(hh, ww)


def _qstep(qp):
    return 0.625 * 2.0 ** (qp / 6.0)


class _WifiPulse(object):
    def __init__(self, ev, mb_cols, keys, gop, qp0, ramp):
        self.ev, self.mb_cols, self.keys, self.gop, self.qp0, self.ramp = ev, mb_cols, keys, gop, qp0, ramp
        self.reset()

    def reset(self):
        self.planes = None
        self.prev_gray = None
        self.shape = None
        self.t_prev = -1

    def _since_key(self, t):
        for k in range(t, -1, -1):
            if self.keys[k]:
                return t - k
        return t + self.gop // 2

    def step(self, frame, t, broken):
        h, w = frame.shape[:2]
        if self.shape != (h, w):
            self.reset()
            self.shape = (h, w)
        cols = self.mb_cols
        rows = max(1, int(round(cols * h / float(w))))
        ws, hs = 16 * cols, 16 * rows
        src = _resize(frame, ws, hs)
        y, cb, cr = _bgr_to_ycc(src)
        cb = _resize(cb, ws // 2, hs // 2)
        cr = _resize(cr, ws // 2, hs // 2)
        srcp = [np.round(p).astype(np.float64) for p in (y, cb, cr)]
        gray = _gray(frame)
        if not broken:
            self.planes, self.prev_gray, self.t_prev = srcp, gray, t
            return frame.copy()
        qp = min(51.0, self.qp0 + self.ramp * self._since_key(t) / float(self.gop))
        qs = (_qstep(qp), _qstep(qp - 2.0), _qstep(qp - 2.0))
        if self.keys[t] or self.planes is None:
            planes = [np.clip(np.round(128.0 + _quant4(p - 128.0, q, 1.0 / 3.0)), 0, 255)
                      for p, q in zip(srcp, qs)]
        else:
            mv = _block_mvs(self.prev_gray, gray, rows, cols)
            mvx = mv[:, :, 0] * (ws / float(w))
            mvy = mv[:, :, 1] * (hs / float(h))
            planes = []
            for i, (p, ref, q) in enumerate(zip(srcp, self.planes, qs)):
                ph, pw = p.shape
                bs = 16 if i == 0 else 8
                sc = 1.0 if i == 0 else 0.5
                bi = np.arange(ph) // bs
                bj = np.arange(pw) // bs
                mapx = (np.arange(pw)[None, :] + sc * mvx[bi[:, None], bj[None, :]]).astype(np.float32)
                mapy = (np.arange(ph)[:, None] + sc * mvy[bi[:, None], bj[None, :]]).astype(np.float32)
                pred = _remap(ref.astype(np.float32), mapx, mapy).astype(np.float64)
                rec = pred + _quant4(p - pred, q, 1.0 / 6.0)
                planes.append(np.clip(np.round(rec), 0, 255))
        self.planes, self.prev_gray, self.t_prev = planes, gray, t
        cbu = cv2.resize(planes[1].astype(np.float32), (ws, hs), interpolation=cv2.INTER_LINEAR)
        cru = cv2.resize(planes[2].astype(np.float32), (ws, hs), interpolation=cv2.INTER_LINEAR)
        bgr = np.clip(_ycc_to_bgr(planes[0].astype(np.float32), cbu, cru), 0, 255).astype(np.float32)
        return _round_u8(_resize(bgr, w, h))


# ------------------------------------------------------------------------------ rolling shutter

class _Rolling(object):
    def __init__(self, ev, mode, p):
        self.ev, self.mode, self.p = ev, mode, p

    def reset(self):
        pass

    def _disp(self, tau, amp):
        p = self.p
        wf = 2.0 * np.pi * p["f"]
        if self.mode in ("jello_x", "jello_y"):
            v = np.sin(wf * tau + p["ph"]) + p["a2"] * np.sin(2.0 * wf * tau + p["ph2"])
            return amp * p["A"] * v, None
        if self.mode == "roll_wobble":
            return amp * np.deg2rad(p["A"]) * np.sin(wf * tau + p["ph"]), None
        dx = amp * p["Ax"] * np.sin(wf * tau + p["ph"])
        dy = amp * p["Ay"] * np.sin(wf * tau + p["ph"] + p["q"])
        return dx, dy

    def step(self, frame, t, broken):
        if not broken:
            return frame.copy()
        p = self.p
        h, w = frame.shape[:2]
        rng = self.ev._frame_rng(t)
        amp = _u(rng, 0.8, 1.2)
        r = np.arange(h, dtype=np.float64)
        tau0 = t / FPS + (r / h) * p["Tr"]
        tauc = t / FPS + 0.5 * p["Tr"]
        if self.mode == "roll_wobble":
            speed = np.deg2rad(p["A"]) * 0.5 * np.hypot(w, h)
        elif self.mode == "shake_skew":
            speed = np.hypot(p["Ax"] * w, p["Ay"] * h)
        else:
            speed = p["A"] * (w if self.mode == "jello_x" else h) * (1.0 + 2.0 * p["a2"])
        speed *= 2.0 * np.pi * p["f"] * amp
        n = int(np.clip(np.ceil(speed * p["e"] / 0.75), 1, 6))
        offs = [0.0] if n == 1 else list(np.linspace(-0.5, 0.5, n) * p["e"])
        xs = np.arange(w, dtype=np.float64)[None, :]
        ys = r[:, None]
        acc = np.zeros(frame.shape, dtype=np.float32)
        for o in offs:
            a, b = self._disp(tau0 + o, amp)
            ac, bc = self._disp(np.array([tauc + o]), amp)
            if self.mode == "roll_wobble":
                th = (a - ac[0])[:, None]
                cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
                mapx = cx + np.cos(th) * (xs - cx) - np.sin(th) * (ys - cy)
                mapy = cy + np.sin(th) * (xs - cx) + np.cos(th) * (ys - cy)
            elif self.mode == "jello_x":
                mapx = xs + (a - ac[0])[:, None] * w
                mapy = ys
            elif self.mode == "jello_y":
                mapx = xs
                mapy = ys + (a - ac[0])[:, None] * h
            else:
                mapx = xs + (a - ac[0])[:, None] * w
                mapy = ys + (b - bc[0])[:, None] * h
            mapx = np.ascontiguousarray(np.broadcast_to(mapx, (h, w)), dtype=np.float32)
            mapy = np.ascontiguousarray(np.broadcast_to(mapy, (h, w)), dtype=np.float32)
            acc += _remap(frame, mapx, mapy, cv2.BORDER_REFLECT_101).astype(np.float32)
        return _round_u8(acc / float(len(offs)))


# ------------------------------------------------------------------------------------- pipeline

class _Pipeline(object):
    def __init__(self, ev, mode, p):
        self.ev, self.mode, self.p = ev, mode, p
        self.reset()

    def reset(self):
        self.prev = None
        self.stale = None

    def step(self, frame, t, broken):
        h, w = frame.shape[:2]
        if self.prev is not None and self.prev.shape != frame.shape:
            self.reset()
        if not broken:
            out = frame.copy()
        else:
            out = getattr(self, "_" + self.mode)(frame, t)
        self.prev = frame.copy()
        if not broken:
            self.stale = frame.copy()
        return out

    def _stride_mismatch(self, frame, t):
        h, w = frame.shape[:2]
        rowb = w * 3
        pad = max(1, 3 * int(round(self.p["S"] * w / float(h))) + self.p["c"])
        n = h * rowb
        if self.p["dir"] == "producer_padded":
            buf = np.zeros((h, rowb + pad), dtype=np.uint8)
            buf[:, :rowb] = frame.reshape(h, rowb)
            flat = buf.ravel()[:n]
        else:
            nxt = self.prev if self.prev is not None else np.zeros_like(frame)
            mem = np.concatenate([frame.ravel(), nxt.ravel(), np.zeros(h * pad + rowb, np.uint8)])
            starts = np.arange(h) * (rowb + pad)
            flat = mem[starts[:, None] + np.arange(rowb)[None, :]].ravel()
        return flat.reshape(h, w, 3).copy()

    def _format_mixup(self, frame, t):
        v = self.p["variant"]
        if v == "rgb_bgr":
            return frame[:, :, ::-1].copy()
        y, u, vv = _yuv420_bytes(frame)
        if v == "nv21_nv12":
            return _yuv420_to_bgr(y, vv, u)
        h2, w2 = u.shape
        planar = np.concatenate([u.ravel(), vv.ravel()])
        return _yuv420_to_bgr(y, planar[0::2].reshape(h2, w2), planar[1::2].reshape(h2, w2))

    def _chroma_offset(self, frame, t):
        y, u, v = _yuv420_bytes(frame)
        h2, w2 = u.shape
        uv = np.empty((h2, 2 * w2), dtype=np.uint8)
        uv[:, 0::2] = u
        uv[:, 1::2] = v
        k = max(1, int(round(self.p["frac"] * h2)))
        nbytes = h2 * 2 * w2
        shift = k * 2 * w2
        mem = np.concatenate([y.ravel(), uv.ravel(), np.zeros(shift, np.uint8)])
        base = y.size + (-shift if self.p["dir"] == "early" else shift)
        base = max(0, base)
        seg = mem[base:base + nbytes].reshape(h2, 2 * w2)
        return _yuv420_to_bgr(y, seg[:, 0::2].copy(), seg[:, 1::2].copy())

    def _crop_misconfig(self, frame, t):
        h, w = frame.shape[:2]
        crop = self.p["crop"]
        if self.p.get("t2") is not None and t >= self.p["t2"]:
            crop = self.p["crop2"]
        fx0, fy0, fx1, fy1 = crop
        x0 = int(round(fx0 * w))
        y0 = int(round(fy0 * h))
        x1 = max(x0 + 2, int(round(fx1 * w)))
        y1 = max(y0 + 2, int(round(fy1 * h)))
        return cv2.resize(frame[y0:y1, x0:x1], (w, h), interpolation=cv2.INTER_LINEAR)

    def _binning_switch(self, frame, t):
        h, w = frame.shape[:2]
        hh, hw = h // 2, w // 2
        half = cv2.resize(frame, (hw, hh), interpolation=cv2.INTER_AREA)
        stale = self.stale if self.stale is not None else np.zeros_like(frame)
        out = stale.copy()
        if self.p["variant"] == "quarter_buffer":
            out[:hh, :hw] = half
            return out
        flat = out.ravel()
        flat[:half.size] = half.ravel()
        return flat.reshape(h, w, 3)


# ------------------------------------------------------------------------------ sensor electrical

class _Sensor(object):
    def __init__(self, ev, mode, p):
        self.ev, self.mode, self.p = ev, mode, p

    def reset(self):
        pass

    def step(self, frame, t, broken):
        if not broken:
            return frame.copy()
        return getattr(self, "_" + self.mode)(frame, t)

    def _gains(self):
        return np.array([self.p["gB"], 1.0, self.p["gR"]], dtype=np.float64)

    def _supply_ripple(self, frame, t):
        p = self.p
        h = frame.shape[0]
        rng = self.ev._frame_rng(t)
        r = np.arange(h, dtype=np.float64)
        tau = t / FPS + (r / h) * p["Tr"]
        f = p["c"] / p["Tr"]
        wave = np.sin(2 * np.pi * f * tau + p["ph"]) + p["a2"] * np.sin(4 * np.pi * f * tau + p["ph2"])
        env = p["env"][min(t, len(p["env"]) - 1)]
        off = p["A"] * p["isp"] * env * wave + rng.normal(0.0, p["s"], size=h) * p["isp"]
        wts = np.array([p["rho"], (1.0 + p["rho"]) / 2.0, 1.0])
        lin = _to_lin(frame) + (off[:, None, None] * wts[None, None, :] * self._gains()) / 1023.0
        return _from_lin(lin)

    def _column_fpn(self, frame, t):
        p = self.p
        w = frame.shape[1]
        rng = self.ev._frame_rng(t)
        g = self._gains() * p["isp"]
        raw = _to_lin(frame) * 1023.0 / g
        gain = np.ones(w)
        per = max(2, int(round(p["period"] * w)))
        u = np.asarray(p["bank_u"], dtype=np.float64)
        bank = u[(np.arange(per) * len(u)) // per] * p["bank_amp"]
        off = np.tile(bank, w // per + 1)[:w].copy()
        off += rng.normal(0.0, p["cn"], size=w)
        dead = np.zeros(w, dtype=bool)
        deadv = np.zeros(w)
        for (fx, fw, typ, val) in p["groups"]:
            x0 = min(w - 1, int(fx * w))
            x1 = min(w, x0 + max(1, int(round(fw * w))))
            if typ == "offset":
                off[x0:x1] += val
            elif typ == "gain":
                gain[x0:x1] *= val
            else:
                dead[x0:x1] = True
                deadv[x0:x1] = val
        raw = raw * gain[None, :, None] + off[None, :, None]
        raw[:, dead, :] = deadv[dead][None, :, None]
        return _from_lin(np.clip(raw, 0.0, 1023.0) * g / 1023.0)

    def _address_fault(self, frame, t):
        p = self.p
        axis = 0 if p["axis"] == "row" else 1
        n = frame.shape[axis]
        idx = np.arange(n)
        for frac, b in p["lines"]:
            s = max(1, int(round(frac * n)))
            idx = (idx // (2 * s)) * 2 * s + b * s + idx % s
            idx = np.minimum(idx, n - 1)
        return np.take(frame, idx, axis=axis).copy()

    def _adc_bit_stuck(self, frame, t):
        p = self.p
        g = self._gains() * p["isp"]
        lin = _to_lin(frame)
        raw = np.clip(np.round(lin * 1023.0 / g), 0, 1023).astype(np.int64)
        bit = 1 << p["bit"]
        bad = (raw | bit) if p["stuck"] else (raw & ~bit)
        bad = np.minimum(bad, 1023)
        badlin = bad.astype(np.float64) * g / 1023.0
        if p["scope"] == "odd_columns":
            goodlin = raw.astype(np.float64) * g / 1023.0
            badlin = 0.5 * (badlin + goodlin)
        return _from_lin(badlin)


# ----------------------------------------------------------------------------------- the drawing

def _draw_wifi(ev, rng, mode, length):
    mb_cols = _pick(rng, (20, 30, 40))
    if mode == "keyframe_pulse":
        gop = _i(rng, 8, 40)
        phase = _i(rng, 0, gop - 1)
        qp0 = _u(rng, 32.0, 44.0)
        ramp = _u(rng, 0.0, 6.0)
        keys = _keyframes(length, gop, phase)
        broken = _sched_gop_pulse(length, keys)
        params = {"mb_cols": mb_cols, "gop": gop, "phase": phase, "qp0": qp0, "ramp": ramp}
        return params, broken, _WifiPulse(ev, mb_cols, keys, gop, qp0, ramp), \
            ("mb_cols", "gop", "phase", "qp0", "ramp")
    gop = _i(rng, 10, 40)
    phase = _i(rng, 0, gop - 1)
    q = _u(rng, 0.15, 0.5)
    thr = _u(rng, 30.0, 55.0)
    fill = GREY_BGR
    fill_name = "grey"
    if mode == "slice_fill" and float(rng.random()) >= 0.6:
        fill, fill_name = GREEN_BGR, "green"
    keys = _keyframes(length, gop, phase)
    losses, broken = _sched_gop_loss(rng, length, keys, q)
    conceal = {"slice_copy": "copy", "slice_fill": "fill", "slice_spatial": "spatial"}[mode]
    params = {"mb_cols": mb_cols, "gop": gop, "phase": phase, "q": q, "thr_intra": thr}
    keys_r = ("mb_cols", "gop", "phase", "q", "thr_intra")
    if mode == "slice_fill":
        params["fill"] = fill_name
        keys_r = keys_r + ("fill",)
    return params, broken, _WifiLoss(ev, conceal, mb_cols, keys, losses, thr, fill), keys_r


def _draw_rolling(ev, rng, mode, length):
    p = {"Tr": _u(rng, 0.015, 0.033), "e": _u(rng, 0.001, 0.010), "ph": _u(rng, 0, 2 * np.pi)}
    if mode in ("jello_x", "jello_y"):
        p["f"] = _u(rng, 60.0, 250.0)
        p["A"] = _u(rng, 0.008, 0.04) if mode == "jello_x" else _u(rng, 0.006, 0.03)
        p["a2"] = _u(rng, 0.0, 0.4)
        p["ph2"] = _u(rng, 0, 2 * np.pi)
        keys_r = ("f", "A", "a2", "Tr", "e")
    elif mode == "roll_wobble":
        p["f"] = _u(rng, 30.0, 150.0)
        p["A"] = _u(rng, 0.5, 2.5)
        keys_r = ("f", "A", "Tr", "e")
    else:
        p["f"] = _u(rng, 6.0, 18.0)
        p["Ax"] = _u(rng, 0.02, 0.06)
        p["Ay"] = _u(rng, 0.0, 0.02)
        p["q"] = _u(rng, 0, 2 * np.pi)
        keys_r = ("f", "Ax", "Ay", "Tr", "e")
    return p, _sched_continuous(length), _Rolling(ev, mode, p), keys_r


def _draw_crop(rng, variant):
    if variant == "zoom":
        z = _u(rng, 1.15, 1.7)
        sw = sh = 1.0 / z
    elif variant == "stretch_v":
        sw, sh = 1.0, _u(rng, 0.6, 0.85)
    else:
        sw, sh = _u(rng, 0.6, 0.85), 1.0
    x0 = _u(rng, 0.0, 1.0 - sw)
    y0 = _u(rng, 0.0, 1.0 - sh)
    return (x0, y0, x0 + sw, y0 + sh)


def _draw_pipeline(ev, rng, mode, length):
    p = {}
    sched = _sched_continuous(length)
    if mode == "stride_mismatch":
        p["dir"] = _pick(rng, ("producer_padded", "consumer_padded"), (0.7, 0.3))
        p["S"] = float(np.exp(rng.uniform(np.log(0.1), np.log(4.0))))
        p["c"] = _i(rng, 0, 2)
        keys_r = ("dir", "S", "c")
    elif mode == "format_mixup":
        p["variant"] = _pick(rng, ("rgb_bgr", "nv21_nv12", "i420_as_nv12"))
        keys_r = ("variant",)
    elif mode == "chroma_offset":
        p["dir"] = _pick(rng, ("early", "late"))
        p["frac"] = _u(rng, 0.03, 0.25)
        keys_r = ("dir", "frac")
    elif mode == "crop_misconfig":
        p["variant"] = _pick(rng, ("zoom", "stretch_v", "stretch_h"))
        p["crop"] = _draw_crop(rng, p["variant"])
        p["t2"] = None
        if float(rng.random()) < 0.5 and length >= 3:
            p["t2"] = _i(rng, length // 3, (2 * length) // 3)
            p["crop2"] = _draw_crop(rng, _pick(rng, ("zoom", "stretch_v", "stretch_h")))
        keys_r = ("variant", "crop", "t2")
    else:
        p["variant"] = _pick(rng, ("quarter_buffer", "repacked"))
        sched = _sched_intermittent(rng, length, 3, 20, start_clean=True)
        keys_r = ("variant",)
    return p, sched, _Pipeline(ev, mode, p), keys_r


def _draw_sensor(ev, rng, mode, length):
    p = {"gR": _u(rng, 1.4, 2.2), "gB": _u(rng, 1.3, 2.0)}
    sched = _sched_continuous(length)
    if mode == "supply_ripple":
        p.update({"Tr": _u(rng, 0.015, 0.033), "c": _u(rng, 3.0, 25.0), "A": _u(rng, 2.0, 8.0),
                  "isp": _u(rng, 1.0, 4.0), "a2": _u(rng, 0.0, 0.6), "s": _u(rng, 0.3, 2.0),
                  "rho": _u(rng, -0.6, 1.4), "ph": _u(rng, 0, 2 * np.pi),
                  "ph2": _u(rng, 0, 2 * np.pi)})
        env = [_u(rng, 0.5, 1.0)]
        for _ in range(length - 1):
            env.append(float(np.clip(env[-1] + rng.normal(0.0, 0.06), 0.5, 1.0)))
        p["env"] = env
        sched = _sched_intermittent(rng, length, 3, 25)
        keys_r = ("c", "A", "isp", "rho", "Tr")
    elif mode == "column_fpn":
        p["isp"] = _u(rng, 1.0, 3.0)
        groups = []
        for _ in range(_i(rng, 3, 10)):
            fx = _u(rng, 0.0, 1.0)
            fw = _u(rng, 0.004, 0.02)
            typ = _pick(rng, ("offset", "gain", "dead"), (0.45, 0.35, 0.2))
            if typ == "offset":
                val = _u(rng, 4.0, 24.0) * (1.0 if float(rng.random()) < 0.5 else -1.0)
            elif typ == "gain":
                val = _u(rng, 0.55, 0.85) if float(rng.random()) < 0.5 else _u(rng, 1.2, 1.6)
            else:
                val = _u(rng, 0.0, 12.0)
            groups.append((fx, fw, typ, val))
        p["groups"] = groups
        p["period"] = _u(rng, 0.01, 0.05)
        p["bank_amp"] = _u(rng, 1.0, 4.0)
        p["cn"] = _u(rng, 0.2, 1.0)
        # the bank pattern: 64 draws re-sampled to one period of round(period*W) columns
        p["bank_u"] = [float(v) for v in rng.uniform(-1.0, 1.0, size=64)]
        p["ngroups"] = len(groups)
        keys_r = ("ngroups", "isp", "period", "bank_amp")
    elif mode == "address_fault":
        p["axis"] = _pick(rng, ("row", "col"))
        lines = []
        for _ in range(_i(rng, 1, 2)):
            lines.append((_u(rng, 1.0 / 48.0, 1.0 / 6.0), _i(rng, 0, 1)))
        p["lines"] = lines
        sched = _sched_intermittent(rng, length, 3, 15)
        keys_r = ("axis", "lines")
    else:
        p["bit"] = _pick(rng, (5, 6, 7))
        p["stuck"] = _i(rng, 0, 1)
        p["scope"] = _pick(rng, ("all", "odd_columns"), (0.6, 0.4))
        p["isp"] = _u(rng, 1.0, 3.0)
        keys_r = ("bit", "stuck", "scope", "isp")
    return p, sched, _Sensor(ev, mode, p), keys_r


_DRAW = {
    "wifi_h264_f": _draw_wifi,
    "rolling_shutter_f": _draw_rolling,
    "pipeline_format_f": _draw_pipeline,
    "sensor_electrical_f": _draw_sensor,
}


def _fmt(v):
    if isinstance(v, float):
        return "%.3g" % v
    if isinstance(v, (tuple, list)):
        return "(" + ",".join(_fmt(x) for x in v) + ")"
    return str(v)


class HeldoutFaultF(object):
    """One family-F fault over a stretch of ``length`` frames; see the module docstring."""

    def __init__(self, kind, seed, length):
        self.kind = kind
        self.kind_index = HELDOUT_F_KINDS.index(kind)
        self.seed = int(seed)
        self.length = int(length)
        rng = np.random.default_rng([self.seed, SALT, self.kind_index])
        modes = HELDOUT_F_MODES[kind]
        self.mode = modes[int(rng.integers(len(modes)))]
        params, broken, impl, keys_r = _DRAW[kind](self, rng, self.mode, self.length)
        self.params = params
        self.broken = tuple(bool(b) for b in broken)
        self._impl = impl
        self._repr_keys = keys_r
        self._t_last = None

    def _frame_rng(self, t):
        return np.random.default_rng([self.seed, SALT, self.kind_index, int(t)])

    def __repr__(self):
        parts = ["kind=%s" % self.kind, "mode=%s" % self.mode, "seed=%d" % self.seed,
                 "length=%d" % self.length]
        for k in self._repr_keys:
            parts.append("%s=%s" % (k, _fmt(self.params.get(k))))
        s = "HeldoutFaultF(" + ", ".join(parts) + ")"
        if len(s) > 196:
            s = s[:192] + "...)"
        return s

    def apply(self, frame, t):
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 \
                or frame.shape[2] != 3 or frame.shape[0] < 16 or frame.shape[1] < 16:
            desc = ("shape %s dtype %s" % (tuple(frame.shape), frame.dtype)) \
                if isinstance(frame, np.ndarray) else type(frame).__name__
            raise LatrefError("family-F apply needs an HxWx3 uint8 BGR frame with H, W >= 16; "
                              "got %s" % desc)
        if not _is_int(t) or t < 0 or t >= self.length:
            raise LatrefError("family-F apply: t must be an int in 0..%d; got %r"
                              % (self.length - 1, t))
        t = int(t)
        if t == 0 or self._t_last is None:
            if t == 0:
                self._impl.reset()
        elif t <= self._t_last:
            raise LatrefError("family-F apply: t must increase within a stretch (last %d, got %d);"
                              " pass t=0 to restart" % (self._t_last, t))
        self._t_last = t
        frame = np.ascontiguousarray(frame)
        out = self._impl.step(frame, t, self.broken[t])
        if not self.broken[t]:
            out = frame.copy()
        return out


def random_fault_f(kind, seed, length):
    """A family-F fault event of ``kind`` over ``length`` frames, drawn from ``seed``."""
    if not isinstance(kind, str) or kind not in HELDOUT_F_KINDS:
        raise LatrefError("unknown family-F kind %r; expected one of %s"
                          % (kind, ", ".join(HELDOUT_F_KINDS)))
    if not _is_int(seed) or seed < 0:
        raise LatrefError("family-F seed must be an int >= 0; got %r" % (seed,))
    if not _is_int(length) or length < 1:
        raise LatrefError("family-F length must be an int >= 1; got %r" % (length,))
    return HeldoutFaultF(kind, seed, length)
