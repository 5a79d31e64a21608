"""OUT-OF-SAMPLE MEASUREMENT ONLY. Nothing (thresholds, model choices, features) may be tuned on
this family; it exists to measure a detector on faults it was not built around. It was written
apart from the detector.

Held-out camera-fault family G: faults of a small robot car's camera that come from its power
supply, its mechanical mounting, its temperature and light, and the capture software on a
Raspberry Pi / Jetson Nano (a threaded camera part polled by a 20 Hz drive loop, a tub writer that
writes JPEGs). Each is rendered into clean recorded frames, frame by frame, by its own mechanism.

Kinds and modes (each mode's class docstring gives its mechanism and parameter ranges):

    power_sag_g      the 5 V rail sags when the motor draws current
        sensor_restart_g   the sensor browns out and restarts: exposure and white balance start
                           from their defaults (dark or blown out, green) and converge again
        readout_cut_g      the CSI link drops mid-readout: the rest of the buffer stays zero in YUV,
                           which shows as the Pi's saturated green
        rail_ripple_g      ESC switching noise on the sensor's analog supply: fine horizontal bands
                           that drift from frame to frame (rolling shutter)
    mount_loose_g    the camera's mount, screws or ribbon cable come loose
        mount_droop_g      a loose screw lets the camera roll and pitch on bumps; it stays moved
        mount_shake_g      the loose mount resonates: vibration blur (a double-edged smear) and
                           a view that jumps between frames
        rolling_wobble_g   vibration faster than the frame rate with a rolling shutter: rows
                           displaced sideways in a wave ("jello")
        ribbon_contact_g   a creased / loose CSI ribbon: bands of rows that lose line sync (shifted,
                           byte-slipped) and bit errors
    heat_light_g     temperature and light
        led_flicker_g      mains LED / fluorescent light at 100-120 Hz and a rolling shutter:
                           dark bands that roll through the frame
        sensor_heat_g      the sensor heats up next to the SoC: noise, a raised black level and
                           hot pixels that grow with temperature
        exposure_hunt_g    shade to sunlight (or back): auto-exposure overshoots and hunts
        awb_hunt_g         a different colour temperature (window light / warm LEDs): auto white
                           balance lags behind, a strong orange or blue cast
    capture_race_g   the capture software: camera thread, drive loop, tub writer
        torn_buffer_g      the camera thread writes the shared buffer while the loop copies it:
                           the frame's lower part comes from a frame 2-4 earlier
        queue_lag_g        frames pile up in the capture queue after a stall of the loop: each image
                           is several frames older than its steering / throttle
        jpeg_truncated_g   the tub writer's JPEG is cut short on the SD card: below the cut the
                           decoder fills grey
        stride_skew_g      the camera part reads the buffer with the wrong row stride: the image
                           shears diagonally and its colours rotate

A stretch is ``length`` frames at 20 Hz. Every mode breaks frames in episodes (or from an onset to
the end), at least half of the stretch; between them frames are exact copies. Sizes are fractions
of H or W. The mode, its parameters and its schedule come from
``np.random.default_rng([seed, _SALT, kind_index])``, the per-frame draws for frame t from
``np.random.default_rng([seed, _SALT, kind_index, t])``. Python 3.6-safe; numpy and OpenCV only.
"""
import math
import numbers
import os
import sys

import cv2
import numpy as np

from donkey_latref.errors import LatrefError

FPS = 20
_SALT = 52718093

HELDOUT_G_KINDS = ("power_sag_g", "mount_loose_g", "heat_light_g", "capture_race_g")

#: the sRGB-like transfer the ISP encodes with (gamma 2.2): exposure, flicker and colour gains act
#: on linear light
_LIN = (np.arange(256, dtype=np.float64) / 255.0) ** 2.2


def _encode(lin):
    return np.round(np.clip(lin, 0.0, 1.0) ** (1.0 / 2.2) * 255.0).astype(np.uint8)


def _gain_lut(gain):
    """A 256-entry LUT: scale linear light by ``gain``, clip at the sensor's full well."""
    return _encode(_LIN * gain)


def _apply_luts(frame, luts):
    """Per-channel LUTs (B, G, R) on a uint8 frame."""
    out = np.empty_like(frame)
    for c in range(3):
        out[..., c] = luts[c][frame[..., c]]
    return out


def _frames(seconds):
    return int(round(seconds * FPS))


def _episodes(rng, length, frac, dur, lead=0):
    """Non-overlapping ``(start, frames)`` episodes covering exactly B broken frames, with B drawn in
    ``frac`` of the stretch and never under half of it; episode lengths near ``dur`` seconds (their
    mean drawn log-uniformly in it; shorter when the stretch is short, merged when the clean frames
    do not leave room for gaps). ``lead``: clean frames before the first episode where room allows."""
    half = (length + 1) // 2
    b = int(round(rng.uniform(frac[0], frac[1]) * length))
    b = max(half, min(length, b))
    dlo = max(1, _frames(dur[0]))
    dhi = max(dlo, _frames(dur[1]))
    mean = math.exp(rng.uniform(math.log(dlo), math.log(dhi)))
    n_min = max(1, -(-b // dhi))
    n_max = max(n_min, b // dlo)
    n = int(min(n_max, max(n_min, int(round(b / mean)))))
    clean = length - b
    lead = max(0, min(int(lead), clean))
    n = max(1, min(n, clean - lead + 1))
    w = rng.uniform(0.6, 1.4, size=n)
    durs = np.maximum(1, np.floor(b * w / w.sum()).astype(np.int64))
    while durs.sum() < b:
        durs[int(np.argmin(durs))] += 1
    while durs.sum() > b:
        durs[int(np.argmax(durs))] -= 1
    free = clean - lead - (n - 1)
    gaps = rng.multinomial(free, rng.dirichlet(np.ones(n + 1)))
    gaps[0] += lead
    gaps[1:n] += 1
    out = []
    pos = 0
    for k in range(n):
        pos += int(gaps[k])
        out.append((pos, int(durs[k])))
        pos += int(durs[k])
    return out


def _onset(rng, length, frac_hi):
    """One episode from an onset in the first ``frac_hi`` of the stretch (never after its middle)
    to its end."""
    half = (length + 1) // 2
    onset = int(round(rng.uniform(0.0, frac_hi) * length))
    onset = max(0, min(onset, length - half))
    return [(onset, length - onset)]


def _u(i, ep):
    """Position 0..1 inside an episode."""
    return i / float(ep["frames"] - 1) if ep["frames"] > 1 else 0.0


def _ease(u, rate):
    """Exponential convergence 0 -> 1 over u in 0..1."""
    return (1.0 - math.exp(-rate * u)) / (1.0 - math.exp(-rate))


def _r(x, nd=4):
    return float(round(float(x), nd))


# --------------------------------------------------------------------------------------- power_sag_g


class _SensorRestart(object):
    """A throttle burst sags the camera's supply below the sensor's brown-out level; the sensor
    resets and the camera stack starts it again. The first frames after a restart carry the default
    exposure and unconverged white balance: linear exposure x0.05-0.2 (70 %, dark) or x4-10 (blown
    out), blue and red gains x0.3-0.55 / x0.3-0.6 of linear light (raw Bayer output is green: two
    green photosites per cell). Both converge exponentially (in log) over the episode, to x2.0-2.6
    off and gains x0.6-0.72, then lock (exact copies again). Episodes 0.4-1.5 s, one per throttle
    burst, 55-85 % of the stretch."""
    name = "sensor_restart_g"
    history = 0

    @staticmethod
    def build(rng, length):
        eps = []
        for s, d in _episodes(rng, length, (0.55, 0.85), (0.4, 1.5)):
            dark = bool(rng.random() < 0.7)
            if dark:
                e0, e1 = rng.uniform(0.05, 0.2), 1.0 / rng.uniform(2.0, 2.6)
            else:
                e0, e1 = rng.uniform(4.0, 10.0), rng.uniform(2.0, 2.6)
            eps.append({"start": s, "frames": d, "dark": dark, "exposure_start": _r(e0),
                        "exposure_end": _r(e1), "blue_start": _r(rng.uniform(0.3, 0.55)),
                        "red_start": _r(rng.uniform(0.3, 0.6)), "blue_end": _r(rng.uniform(0.6, 0.72)),
                        "red_end": _r(rng.uniform(0.6, 0.72))})
        return {"episodes": eps}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        w = _ease(_u(i, ep), 3.0)

        def interp(a, b):
            return math.exp(math.log(a) + (math.log(b) - math.log(a)) * w)
        e = interp(ep["exposure_start"], ep["exposure_end"])
        gb = interp(ep["blue_start"], ep["blue_end"])
        gr = interp(ep["red_start"], ep["red_end"])
        return _apply_luts(frame, (_gain_lut(e * gb), _gain_lut(e), _gain_lut(e * gr)))


class _ReadoutCut(object):
    """The supply sags during readout and the CSI receiver loses the frame part-way: the ISP hands
    over the buffer with everything after the cut still zero in YUV, which converts to the Pi's
    saturated green, BGR (0, 135, 0). The cut falls at a row in 20-85 % of H, part-way along it
    (drawn per frame). Episodes 0.05-0.4 s (brief sags while the motor is loaded), 50-80 % of the
    stretch."""
    name = "readout_cut_g"
    history = 0
    FILL = (0, 135, 0)

    @staticmethod
    def build(rng, length):
        eps = [{"start": s, "frames": d} for s, d in _episodes(rng, length, (0.5, 0.8), (0.05, 0.4))]
        return {"episodes": eps, "fill_bgr": list(_ReadoutCut.FILL), "cut_rows": [0.2, 0.85]}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        h, w = frame.shape[:2]
        row = int(round(frng.uniform(0.2, 0.85) * h))
        row = max(1, min(h - 1, row))
        start = row * w + int(frng.uniform(0.0, 1.0) * w)
        out = frame.copy()
        out.reshape(-1, 3)[start:] = _ReadoutCut.FILL
        return out


class _RailRipple(object):
    """The ESC's PWM switching current couples onto the sensor's analog supply. With a rolling
    shutter each row is read at a different phase of the ripple, so the frame carries fine
    horizontal bands: an offset per row of amplitude 18-40 levels (x0.75-1 per frame with the
    motor's current), period 2.5-8 % of H, a second harmonic 0-0.4 of it, per-channel weights
    0.5-1.5; the PWM is not locked to the line rate, so the bands drift 0.1-0.45 period per frame.
    Episodes 0.5-3 s (throttle held), 55-90 % of the stretch."""
    name = "rail_ripple_g"
    history = 0

    @staticmethod
    def build(rng, length):
        eps = []
        for s, d in _episodes(rng, length, (0.55, 0.9), (0.5, 3.0)):
            eps.append({"start": s, "frames": d, "amplitude": _r(rng.uniform(18.0, 40.0), 2),
                        "period_h": _r(rng.uniform(0.025, 0.08)),
                        "harmonic": _r(rng.uniform(0.0, 0.4)),
                        "drift": _r(rng.uniform(0.1, 0.45) * rng.choice((-1.0, 1.0))),
                        "phase": _r(rng.uniform(0.0, 1.0)),
                        "weights_bgr": [_r(x) for x in rng.uniform(0.5, 1.5, size=3)]})
        return {"episodes": eps}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        h = frame.shape[0]
        a = ep["amplitude"] * frng.uniform(0.75, 1.0)
        x = np.arange(h) / (ep["period_h"] * h) + ep["phase"] + ep["drift"] * i + frng.normal(0.0, 0.03)
        off = a * (np.sin(2 * np.pi * x) + ep["harmonic"] * np.sin(4 * np.pi * x + 1.0))
        wts = np.asarray(ep["weights_bgr"], dtype=np.float64)
        out = frame.astype(np.float64) + off[:, None, None] * wts[None, None, :]
        return np.clip(np.round(out), 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------------ mount_loose_g


def _cover_scale(w, h, roll_deg, dy):
    """The zoom that keeps a view rolled by up to ``roll_deg`` and shifted by up to ``dy`` pixels
    inside the recorded frame (the real camera sees past the frame's edge; the recording does not,
    so the moved view is enlarged: a slightly narrower field of view)."""
    hx, hy = (w - 1) / 2.0, (h - 1) / 2.0
    s = 1.0
    for sign in (-1.0, 1.0):
        a = math.radians(roll_deg) * sign
        ca, sa = math.cos(a), math.sin(a)
        for qx in (-hx, hx):
            for qy in (-hy, hy):
                for d in (-dy, dy):
                    vx, vy = qx, qy - d
                    rx, ry = ca * vx + sa * vy, -sa * vx + ca * vy
                    s = max(s, abs(rx) / hx, abs(ry) / hy)
    return s * 1.002


class _MountDroop(object):
    """A loose mounting screw lets the camera pivot under the chassis' bumps; it drops in 1-3 steps
    and stays where it fell. First step: roll 2.5-6 deg (either side) and pitch shifting the view
    3.5-8 % of H (nose down, scene up, 80 %); later steps 0.2-1.2 s apart add 1-3 deg and 1-4 % of H.
    The loose camera rattles: per-frame roll jitter sd 0.35 deg (clipped +-1 deg), shift sd 0.4 % of
    H (+-1 %). The edge the moved view lacks is covered by enlarging it. Onset in the first 45 % of
    the stretch, broken from there to its end."""
    name = "mount_droop_g"
    history = 0

    @staticmethod
    def build(rng, length):
        (s, d), = _onset(rng, length, 0.45)
        rs = float(rng.choice((-1.0, 1.0)))
        ps = -1.0 if rng.random() < 0.8 else 1.0
        roll, shift = rng.uniform(2.5, 6.0), rng.uniform(0.035, 0.08)
        steps = [[0, _r(rs * roll, 3), _r(ps * shift)]]
        at = 0
        for _ in range(int(rng.integers(0, 3))):
            at += max(1, _frames(rng.uniform(0.2, 1.2)))
            roll += rng.uniform(1.0, 3.0)
            shift += rng.uniform(0.01, 0.04)
            if at < d:
                steps.append([at, _r(rs * roll, 3), _r(ps * shift)])
        ep = {"start": s, "frames": d, "steps": steps}
        return {"episodes": [ep], "max_roll_deg": abs(steps[-1][1]), "max_shift_h": abs(steps[-1][2])}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        h, w = frame.shape[:2]
        step = [st for st in ep["steps"] if st[0] <= i][-1]
        roll = step[1] + float(np.clip(frng.normal(0.0, 0.35), -1.0, 1.0))
        dy = (step[2] + float(np.clip(frng.normal(0.0, 0.004), -0.01, 0.01))) * h
        last = ep["steps"][-1]
        scale = _cover_scale(w, h, abs(last[1]) + 1.0, (abs(last[2]) + 0.01) * h)
        m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), roll, scale)
        m[1, 2] += dy
        return cv2.warpAffine(frame, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _vibration_kernel(length_px, angle_deg):
    """The path of a point during one exposure on a mount vibrating along one axis: a sinusoid, so
    the point dwells at both ends (arcsine-distributed) - a double-edged smear, not a box."""
    half = max(0.5, length_px / 2.0)
    k = 2 * int(math.ceil(half)) + 3
    c = k // 2
    n = max(24, int(length_px * 8))
    p = half * np.cos(np.pi * (np.arange(n) + 0.5) / n)
    a = math.radians(angle_deg)
    xs, ys = c + p * math.cos(a), c + p * math.sin(a)
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    ker = np.zeros((k, k), dtype=np.float64)
    np.add.at(ker, (y0, x0), (1 - fx) * (1 - fy))
    np.add.at(ker, (y0, x0 + 1), fx * (1 - fy))
    np.add.at(ker, (y0 + 1, x0), (1 - fx) * fy)
    np.add.at(ker, (y0 + 1, x0 + 1), fx * fy)
    return ker / ker.sum()


class _MountShake(object):
    """The loose mount resonates with the motor and the floor: during each exposure the camera
    swings along a resonance axis (0-180 deg, +-15 deg per frame), smearing the image over 4.5-10 %
    of W (x0.75-1 per frame) with the double edge of a sinusoidal swing; between frames the view
    jumps by a shift of sd 0.6-1.2 % of W / H (clipped +-2.5 %). Episodes 0.5-3 s (rough floor,
    high throttle), 55-90 % of the stretch."""
    name = "mount_shake_g"
    history = 0

    @staticmethod
    def build(rng, length):
        eps = []
        for s, d in _episodes(rng, length, (0.55, 0.9), (0.5, 3.0)):
            eps.append({"start": s, "frames": d, "axis_deg": _r(rng.uniform(0.0, 180.0), 2),
                        "blur_w": _r(rng.uniform(0.045, 0.1)), "jump_sd": _r(rng.uniform(0.006, 0.012))})
        return {"episodes": eps}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        h, w = frame.shape[:2]
        ker = _vibration_kernel(ep["blur_w"] * w * frng.uniform(0.75, 1.0),
                                ep["axis_deg"] + frng.normal(0.0, 15.0))
        out = cv2.filter2D(frame, -1, ker, borderType=cv2.BORDER_REFLECT_101)
        dx, dy = np.clip(frng.normal(0.0, ep["jump_sd"], size=2), -0.025, 0.025)
        m = np.float64([[1, 0, dx * w], [0, 1, dy * h]])
        return cv2.warpAffine(out, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


class _RollingWobble(object):
    """The loose camera vibrates in yaw faster than the frame rate; the rolling shutter reads each
    row at a different instant, so rows are displaced sideways in a wave: amplitude 2.5-6 % of W
    (x0.85-1 per frame), 0.8-3.5 cycles down the frame (vibration frequency x readout time), a phase
    of its own each frame (the vibration is not locked to the frame clock). Episodes 0.5-3 s,
    55-90 % of the stretch."""
    name = "rolling_wobble_g"
    history = 0

    @staticmethod
    def build(rng, length):
        eps = []
        for s, d in _episodes(rng, length, (0.55, 0.9), (0.5, 3.0)):
            eps.append({"start": s, "frames": d, "amplitude_w": _r(rng.uniform(0.025, 0.06)),
                        "cycles": _r(rng.uniform(0.8, 3.5))})
        return {"episodes": eps}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        h, w = frame.shape[:2]
        a = ep["amplitude_w"] * w * frng.uniform(0.85, 1.0)
        ph = frng.uniform(0.0, 2 * np.pi)
        dx = a * np.sin(2 * np.pi * ep["cycles"] * np.arange(h) / float(h) + ph)
        mx = (np.arange(w, dtype=np.float32)[None, :] + dx[:, None].astype(np.float32))
        my = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, axis=1)
        return cv2.remap(frame, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


class _RibbonContact(object):
    """A creased or half-seated CSI ribbon flexes with the chassis and its data lanes drop bits.
    The receiver loses line sync for a band of rows: 1-3 bands per frame (a band that would overlap
    an earlier one is dropped), starting at 5-90 % of H, 5-35 % of H tall, each row's byte stream rotated by 8-45 % of W (either way) plus a slip of 0-2
    bytes (which rotates the colour channels), and bit flips in 0.3-2 % of the band's bytes.
    Episodes 0.05-0.5 s (bumps), 50-80 % of the stretch."""
    name = "ribbon_contact_g"
    history = 0

    @staticmethod
    def build(rng, length):
        eps = [{"start": s, "frames": d} for s, d in _episodes(rng, length, (0.5, 0.8), (0.05, 0.5))]
        return {"episodes": eps}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        h, w = frame.shape[:2]
        out = frame.copy()
        rows = out.reshape(h, w * 3)
        taken = np.zeros(h, dtype=bool)
        for _ in range(int(frng.integers(1, 4))):
            r0 = int(frng.uniform(0.05, 0.9) * h)
            r1 = min(h, r0 + max(1, int(round(frng.uniform(0.05, 0.35) * h))))
            if taken[r0:r1].any():
                continue                                  # bands of one frame do not overlap
            taken[r0:r1] = True
            off = frng.uniform(0.08, 0.45) * frng.choice((-1.0, 1.0))
            m = 3 * int(round(off * w)) + int(frng.integers(0, 3))
            band = np.roll(rows[r0:r1], m, axis=1)
            nb = band.size
            k = int(round(frng.uniform(0.003, 0.02) * nb))
            if k:
                idx = frng.integers(0, nb, size=k)
                bits = (1 << frng.integers(0, 8, size=k)).astype(np.uint8)
                flat = band.reshape(-1)
                flat[idx] ^= bits
            rows[r0:r1] = band
        return out


# ------------------------------------------------------------------------------------- heat_light_g


class _LedFlicker(object):
    """Indoor mains lighting (LED drivers, fluorescent tubes) flickers at 100 / 120 Hz; with a
    rolling shutter and an exposure shorter than a flicker period, rows read at the light's trough
    come out dark: bands with a period of 22-60 % of H (readout time x flicker rate), a trough of
    50-85 % of the light (linear; per channel x0.88-1.12, phosphors differ), shape sharpness 1-2;
    the frame rate is not locked to the mains, so the bands roll 0.08-0.45 period per frame.
    Episodes 1-4 s (the car under such lights), 55-90 % of the stretch."""
    name = "led_flicker_g"
    history = 0

    @staticmethod
    def build(rng, length):
        eps = []
        for s, d in _episodes(rng, length, (0.55, 0.9), (1.0, 4.0)):
            depth = rng.uniform(0.5, 0.85)
            eps.append({"start": s, "frames": d, "period_h": _r(rng.uniform(0.22, 0.6)),
                        "depth_bgr": [_r(min(0.92, depth * f)) for f in rng.uniform(0.88, 1.12, size=3)],
                        "sharpness": _r(rng.uniform(1.0, 2.0)),
                        "roll": _r(rng.uniform(0.08, 0.45) * rng.choice((-1.0, 1.0))),
                        "phase": _r(rng.uniform(0.0, 1.0))})
        return {"episodes": eps}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        h = frame.shape[0]
        x = np.arange(h) / (ep["period_h"] * h) + ep["phase"] + ep["roll"] * i
        trough = ((1.0 - np.cos(2 * np.pi * x)) / 2.0) ** ep["sharpness"]
        gain = 1.0 - trough[:, None] * np.asarray(ep["depth_bgr"])[None, :]
        return _encode(_LIN[frame] * gain[:, None, :])


class _SensorHeat(object):
    """The sensor sits next to a Pi / Nano running hot in a closed shell; its dark current rises with
    temperature. Over a ramp of 1-4 s from an onset in the first 40 % of the stretch, severity goes
    from 0.5-0.65 to 1 (x0.97-1.03 per frame) and stays: per-pixel noise sd 16-30 levels at full
    (green x0.8: two green photosites), a raised black level 8-22 levels (green x0.5-0.8: a magenta
    tint), and hot pixels at fixed places (0.15-0.6 % of pixels at full, up to 600; each lights at
    its own temperature, +90-200 levels in one channel (70 %) or all). Broken from the onset to the
    end."""
    name = "sensor_heat_g"
    history = 0
    HOT_MAX = 600

    @staticmethod
    def build(rng, length):
        (s, d), = _onset(rng, length, 0.4)
        ep = {"start": s, "frames": d, "ramp_frames": max(1, _frames(rng.uniform(1.0, 4.0))),
              "severity_start": _r(rng.uniform(0.5, 0.65)), "noise_sd": _r(rng.uniform(16.0, 30.0), 2),
              "black_lift": _r(rng.uniform(8.0, 22.0), 2), "green_lift": _r(rng.uniform(0.5, 0.8)),
              "hot_fraction": _r(rng.uniform(0.0015, 0.006), 5)}
        n = _SensorHeat.HOT_MAX
        one = rng.random(n) < 0.7
        chan = rng.integers(0, 3, size=n)
        mask = np.where(one[:, None], np.eye(3)[chan], 1.0)
        extra = {"hot_xy": rng.uniform(0.0, 1.0, size=(n, 2)), "hot_at": rng.uniform(0.0, 1.0, size=n),
                 "hot_boost": mask * rng.uniform(90.0, 200.0, size=(n, 1))}
        return {"episodes": [ep]}, extra

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        h, w = frame.shape[:2]
        s0 = ep["severity_start"]
        sev = (s0 + (1.0 - s0) * min(1.0, i / float(ep["ramp_frames"]))) * frng.uniform(0.97, 1.03)
        sev = max(s0, sev)
        chan = np.array([1.0, 0.8, 1.0])
        noise = frng.normal(0.0, 1.0, size=frame.shape) * (ep["noise_sd"] * sev * chan)
        lift = ep["black_lift"] * sev * np.array([1.0, ep["green_lift"], 1.0])
        out = frame.astype(np.float64) + lift + noise
        x = ev._extra
        n = min(_SensorHeat.HOT_MAX, int(round(ep["hot_fraction"] * h * w)))
        on = x["hot_at"][:n] <= sev
        px = np.minimum(w - 1, (x["hot_xy"][:n, 0] * w).astype(int))[on]
        py = np.minimum(h - 1, (x["hot_xy"][:n, 1] * h).astype(int))[on]
        out[py, px] += x["hot_boost"][:n][on] * min(1.0, sev)
        return np.clip(np.round(out), 0, 255).astype(np.uint8)


class _ExposureHunt(object):
    """The car drives from shade into sunlight (window, open door) or back; the auto-exposure loop,
    tuned slow and coarse on these cameras, overshoots and hunts. The exposure error (linear light,
    log) starts at ln 3 - ln 8, over- or under-exposed first, and flips side every half-cycle of
    0.15-0.4 s, shrinking geometrically so the last half-cycle is still over x2.1 off; the episode
    ends when the loop settles (exact copies again). Episodes 1-3.5 s, 55-90 % of the stretch."""
    name = "exposure_hunt_g"
    history = 0
    LOCK = math.log(2.0)

    @staticmethod
    def build(rng, length):
        eps = []
        for s, d in _episodes(rng, length, (0.55, 0.9), (1.0, 3.5)):
            a0 = rng.uniform(math.log(3.0), math.log(8.0))
            half = max(2, _frames(rng.uniform(0.15, 0.4)))
            k = -(-d // half)
            a_last = _ExposureHunt.LOCK / 0.8 * 1.05
            decay = (a_last / a0) ** (1.0 / (k - 1)) if (k > 1 and a0 > a_last) else 1.0
            eps.append({"start": s, "frames": d, "first_sign": int(rng.choice((-1, 1))),
                        "log_error": _r(a0), "half_cycle_frames": half, "decay": _r(decay)})
        return {"episodes": eps}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        h = ep["half_cycle_frames"]
        k, u = i // h, (i % h + 0.5) / h
        mag = ep["log_error"] * ep["decay"] ** k * (0.8 + 0.2 * math.sin(math.pi * u))
        lut = _gain_lut(math.exp(ep["first_sign"] * (-1) ** k * mag))
        return lut[frame]


class _AwbHunt(object):
    """The car passes from one colour temperature to another (window daylight to warm LEDs, or
    back); auto white balance converges over seconds and meanwhile keeps the old gains: a warm
    (orange: red up, blue down) or cool (blue) cast of red/blue ratio ln 2.4 - ln 3.6 in linear
    light, converging exponentially to ln 1.7 - ln 2.0 at the episode's end (then exact copies), with
    a green-magenta tint of green gain x exp(-0.15..0.15). Episodes 1-4 s, 55-90 % of the stretch."""
    name = "awb_hunt_g"
    history = 0

    @staticmethod
    def build(rng, length):
        eps = []
        for s, d in _episodes(rng, length, (0.55, 0.9), (1.0, 4.0)):
            eps.append({"start": s, "frames": d, "warm": bool(rng.random() < 0.5),
                        "cast_start": _r(rng.uniform(math.log(2.4), math.log(3.6))),
                        "cast_end": _r(rng.uniform(math.log(1.7), math.log(2.0))),
                        "tint": _r(rng.uniform(-0.15, 0.15))})
        return {"episodes": eps}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        c = ep["cast_start"] + (ep["cast_end"] - ep["cast_start"]) * _ease(_u(i, ep), 2.5)
        sg = 1.0 if ep["warm"] else -1.0
        return _apply_luts(frame, (_gain_lut(math.exp(-sg * c / 2.0)), _gain_lut(math.exp(ep["tint"])),
                                   _gain_lut(math.exp(sg * c / 2.0))))


# ----------------------------------------------------------------------------------- capture_race_g


class _TornBuffer(object):
    """The drive loop copies a slot of the capture ring (V4L2 / GStreamer / picamera2 buffers, no
    lock held by the camera part) that the driver has already begun refilling: the copy holds the new
    frame down to a tear and, after it, what the slot held before - the frame one ring length earlier,
    2, 3 or 4 frames (25 / 35 / 40 %, per episode). The tear falls at a row in 20-80 % of H, part-way
    along it (per frame). When no earlier frame was seen in this stretch the slot is freshly
    allocated: zeros after the tear. Episodes 0.1-1 s (CPU contention), 50-85 % of the stretch, after
    4 clean frames where room allows."""
    name = "torn_buffer_g"
    history = 4

    @staticmethod
    def build(rng, length):
        eps = []
        for s, d in _episodes(rng, length, (0.5, 0.85), (0.1, 1.0), lead=4):
            eps.append({"start": s, "frames": d, "stale": int(rng.choice((2, 3, 4), p=(0.25, 0.35, 0.4)))})
        return {"episodes": eps}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        h, w = frame.shape[:2]
        row = max(1, min(h - 1, int(round(frng.uniform(0.2, 0.8) * h))))
        start = row * w + int(frng.uniform(0.0, 1.0) * w)
        prev = ev._earlier(t, ep["stale"])
        out = frame.copy()
        flat = out.reshape(-1, 3)
        if prev is None:
            flat[start:] = 0
        else:
            flat[start:] = prev.reshape(-1, 3)[start:]
        return out


class _QueueLag(object):
    """The drive loop stalls (the tub writer's flush, a garbage collection, a busy CPU) while the
    camera keeps capturing into a queue that never drops (a GStreamer appsink without drop=true,
    a polled thread with a FIFO); once the loop runs again at the camera's own rate the queue never
    drains, so every image is the one captured 4-12 frames (0.2-0.6 s) earlier than its steering and
    throttle, until the camera part is restarted and the queue flushed. Here image t is the stretch's
    frame t - delay (at the episode's start the images step back, where the real stall left no
    records). Without that frame the nearest earlier one is used; without any, the current frame
    shifted by 1 % of W per frame of delay (an approximation). Episodes 1-5 s, 50-85 % of the
    stretch, after 12 clean frames where room allows."""
    name = "queue_lag_g"
    history = 12

    @staticmethod
    def build(rng, length):
        eps = []
        for s, d in _episodes(rng, length, (0.5, 0.85), (1.0, 5.0), lead=12):
            eps.append({"start": s, "frames": d, "delay": int(rng.integers(4, 13))})
        return {"episodes": eps}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        prev = ev._earlier(t, ep["delay"])
        if prev is not None:
            return prev.copy()
        w = frame.shape[1]
        dx = max(1, int(round(0.01 * w * ep["delay"])))
        m = np.float64([[1, 0, dx], [0, 1, 0]])
        return cv2.warpAffine(frame, m, (w, frame.shape[0]), borderMode=cv2.BORDER_REPLICATE)


def _imdecode_quiet(data):
    """cv2.imdecode with libjpeg's 'Corrupt JPEG data' warnings kept off stderr (fd 2 is pointed at
    the null device for the call: a truncated file is what this mode means to decode)."""
    try:
        saved = os.dup(2)
        null = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        return cv2.imdecode(data, cv2.IMREAD_COLOR)
    try:
        try:
            sys.stderr.flush()
        except Exception:
            pass
        os.dup2(null, 2)
        return cv2.imdecode(data, cv2.IMREAD_COLOR)
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


class _JpegTruncated(object):
    """The tub writer's JPEG (quality 70-95, per stretch) is cut short on the SD card: a card that
    stalls and errors under low voltage or wear, a write interrupted. The file keeps 15-80 % of its
    entropy-coded scan (per frame) and the decoder (libjpeg) fills the rest grey (128); the block
    row at the cut is partly decoded. If this OpenCV refuses the file, the grey is put at the same
    fraction of the rows instead. Episodes 0.05-1 s, 50-80 % of the stretch."""
    name = "jpeg_truncated_g"
    history = 0

    @staticmethod
    def build(rng, length):
        eps = [{"start": s, "frames": d} for s, d in _episodes(rng, length, (0.5, 0.8), (0.05, 1.0))]
        return {"episodes": eps, "quality": int(rng.integers(70, 96))}, None

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        keep = frng.uniform(0.15, 0.8)
        ok, buf = cv2.imencode(".jpg", frame, [int(cv2.IMWRITE_JPEG_QUALITY), ev.params["quality"]])
        data = buf.tobytes()
        sos = data.find(b"\xff\xda")
        out = None
        if ok and sos > 0:
            scan = sos + 2 + (data[sos + 2] << 8 | data[sos + 3])
            end = data.rfind(b"\xff\xd9")
            end = end if end > scan else len(data)
            cut = scan + int(keep * (end - scan))
            out = _imdecode_quiet(np.frombuffer(data[:cut] + b"\xff\xd9", np.uint8))
        if out is None or out.shape != frame.shape:
            out = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else frame.copy()
            out[int(keep * frame.shape[0]):] = 128
        return out


class _StrideSkew(object):
    """After the camera part re-opens the sensor (a new mode, a restart after an error) it reads the
    buffer with the wrong row stride: the driver pads each row (Jetson pitch alignment, picamera's
    32-pixel width rounding) and the part reads the bytes tightly packed, or the reverse. Each row
    then starts further off in the byte stream: the image shears diagonally, wraps, and a pad that is
    not a whole number of pixels rotates the colour channels. Pad 1-7 % of W in pixels plus 0-2
    bytes; 'padded' (padding bytes zero: dark diagonal lines) or 'tight' (reading past the buffer's
    end: zeros at the bottom), 50 / 50. Episodes 1-5 s (until the part restarts again), 55-90 % of
    the stretch."""
    name = "stride_skew_g"
    history = 0

    @staticmethod
    def build(rng, length):
        eps = []
        for s, d in _episodes(rng, length, (0.55, 0.9), (1.0, 5.0)):
            eps.append({"start": s, "frames": d, "pad_w": _r(rng.uniform(0.01, 0.07)),
                        "pad_bytes": int(rng.integers(0, 3)),
                        "layout": "padded" if rng.random() < 0.5 else "tight"})
        return {"episodes": eps}, None

    @staticmethod
    def pad_bytes(ep, w):
        return 3 * max(1, int(round(ep["pad_w"] * w))) + ep["pad_bytes"]

    @staticmethod
    def render(ev, frame, t, ep, i, frng):
        h, w = frame.shape[:2]
        rowb = 3 * w
        stride = rowb + _StrideSkew.pad_bytes(ep, w)
        if ep["layout"] == "padded":
            buf = np.zeros((h, stride), dtype=np.uint8)
            buf[:, :rowb] = frame.reshape(h, rowb)
            flat = buf.reshape(-1)[:h * rowb]
        else:
            src = np.concatenate([frame.reshape(-1), np.zeros(h * stride, dtype=np.uint8)])
            idx = np.arange(h)[:, None] * stride + np.arange(rowb)[None, :]
            flat = src[idx.reshape(-1)]
        return flat.reshape(h, w, 3).copy()


# ------------------------------------------------------------------------------------------- the API

_KIND_MODES = (
    (_SensorRestart, _ReadoutCut, _RailRipple),
    (_MountDroop, _MountShake, _RollingWobble, _RibbonContact),
    (_LedFlicker, _SensorHeat, _ExposureHunt, _AwbHunt),
    (_TornBuffer, _QueueLag, _JpegTruncated, _StrideSkew),
)

HELDOUT_G_MODES = dict((kind, tuple(m.name for m in modes))
                       for kind, modes in zip(HELDOUT_G_KINDS, _KIND_MODES))

_MODE_CLASS = dict((m.name, m) for modes in _KIND_MODES for m in modes)


def _is_int(x):
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


class HeldoutFaultG(object):
    """One drawn fault of family G over a stretch of ``length`` frames (see the module docstring).

    ``broken[t]`` says which frames ``apply`` breaks; the others come back as exact copies. Modes
    that return earlier frames keep the frames they were given (t=0 starts afresh; a t not after the
    last one forgets the frames from t on)."""

    def __init__(self, kind, mode, seed, length, params, broken, extra=None):
        self.kind = kind
        self.mode = mode
        self.seed = seed
        self.length = length
        self.params = params
        self.broken = tuple(bool(b) for b in broken)
        self._cls = _MODE_CLASS[mode]
        self._extra = extra
        self._ep_of = [None] * length
        for ep in params["episodes"]:
            for t in range(ep["start"], ep["start"] + ep["frames"]):
                self._ep_of[t] = ep
        self._kind_index = HELDOUT_G_KINDS.index(kind)
        self._history = {}
        self._last_t = None

    def __repr__(self):
        return "HeldoutFaultG(kind=%r, mode=%r, seed=%d, length=%d, broken=%d/%d)" % (
            self.kind, self.mode, self.seed, self.length, sum(self.broken), self.length)

    def _earlier(self, t, back):
        """The frame seen at t - back, else the nearest one before it, else the oldest one before t,
        else None."""
        keys = [k for k in self._history if k < t]
        if not keys:
            return None
        before = [k for k in keys if k <= t - back]
        return self._history[max(before) if before else min(keys)]

    def apply(self, frame, t):
        if not _is_int(t) or not 0 <= t < self.length:
            raise LatrefError("t must be an int in 0..%d, got %r" % (self.length - 1, t))
        t = int(t)
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 \
                or frame.shape[2] != 3 or frame.shape[0] < 16 or frame.shape[1] < 16:
            desc = ("%s %s" % (frame.dtype, frame.shape)) if isinstance(frame, np.ndarray) \
                else type(frame).__name__
            raise LatrefError("frame must be an HxWx3 uint8 array with H, W >= 16, got %s" % desc)
        if t == 0:
            self._history = {}
        elif self._last_t is not None and t <= self._last_t:
            self._history = dict((k, v) for k, v in self._history.items() if k < t)
        if self._history and next(iter(self._history.values())).shape != frame.shape:
            self._history = {}
        frame = np.ascontiguousarray(frame)
        if self.broken[t]:
            ep = self._ep_of[t]
            frng = np.random.default_rng([self.seed, _SALT, self._kind_index, t])
            out = self._cls.render(self, frame, t, ep, t - ep["start"], frng)
            out = np.ascontiguousarray(out, dtype=np.uint8)
        else:
            out = frame.copy()
        if self._cls.history:
            self._history[t] = frame.copy()
            keep = t - self._cls.history - 1
            for k in [k for k in self._history if k < keep]:
                if len(self._history) > 1:
                    del self._history[k]
        self._last_t = t
        return out


def random_fault_g(kind, seed, length):
    """Draw a family-G fault of ``kind`` for a stretch of ``length`` frames from ``seed``."""
    if not isinstance(kind, str) or kind not in HELDOUT_G_KINDS:
        raise LatrefError("kind must be one of %s, got %r" % (", ".join(HELDOUT_G_KINDS), kind))
    if not _is_int(seed) or seed < 0:
        raise LatrefError("seed must be an int >= 0, got %r" % (seed,))
    if not _is_int(length) or length < 1:
        raise LatrefError("length must be an int >= 1, got %r" % (length,))
    seed, length = int(seed), int(length)
    ki = HELDOUT_G_KINDS.index(kind)
    rng = np.random.default_rng([seed, _SALT, ki])
    modes = _KIND_MODES[ki]
    cls = modes[int(rng.integers(len(modes)))]
    params, extra = cls.build(rng, length)
    broken = [False] * length
    for ep in params["episodes"]:
        for t in range(ep["start"], ep["start"] + ep["frames"]):
            broken[t] = True
    return HeldoutFaultG(kind, cls.name, seed, length, params, broken, extra)
