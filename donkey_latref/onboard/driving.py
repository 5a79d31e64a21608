"""What a moving car with a clear lens cannot record: the physical rules of the default decision.

Rarity is a poor judge of a frame: a bright wall the car faces once per lap is rare and
normal. These rules judge a frame by what the tub itself says the car was doing:

* ``frozen`` - the camera repeats its images: ``frozen_frames - 1`` or more consecutive frames
  each differ by less than ``FROZEN_DIFF`` gray levels from one of the ``RING`` frames before it
  (a stalled driver hands back its last buffer, or its last few in turn), or repeat most of it
  (a stalled driver that updates a few rows of its buffer: a torn frame); they and the frame
  before them are flagged. A running camera never does that, even on a car that stands still in
  a dim room (sensor noise alone moves it by more than a gray level at model size), and it exposes
  every row of every frame: no part of its frame repeats while another part changes.
* ``unwritten`` - part of the frame was never written: ``UNWRITTEN_SHARE`` of its rows at model
  size, one after the other, spread by less than ``UNWRITTEN_STD`` gray levels and are not clipped
  (a USB webcam's truncated MJPEG frame filled grey by libjpeg, a short YUYV frame's zeros, a
  decoder's grey macroblocks). A live sensor's noise spreads every row it exposes, whatever the
  scene; a black floor or a blown-out window is flat on a live camera too and counts neither way.
  The rule holds for ``UNWRITTEN_HOLD`` frames after each such frame (a failing link delivers some
  whole frames between broken ones), offline and on the car alike.
* ``hunting`` - the frame's light hunts: its mean gray level (as ``light_level``, a log) turns back
  by ``HUNT_STEP`` or more from its last extreme ``HUNT_TURNS`` times within ``hunt_frames`` (an
  exposure or gain loop overshooting back and forth, an image processor restarting over and over).
  A scene's light changes with the view, as the car turns to a bright wall or passes a dark chair:
  once a second at most, by that much. The rule holds from the first of those turns (offline; on the
  car from the last) to ``hunt_hold`` frames after the last (``LightTurns``).
* ``stuck`` - the car is driven forward but its view does not move: a crash, a car held
  against a wall or lifted with the wheels spinning. The view's progress (``view_progress``:
  how much the blurred, contrast-normalised view changed over ``PROGRESS_LAG`` frames, so
  sensor noise, exposure flicker and a pixel of shake are no travel) stays below
  ``stuck_share`` of the tub's own progress while driving for ``stuck_frames`` frames (1 s: a car setting off from rest takes
  up to that long; a person walking past for half of it does not end the run). A view that shakes
  (a car pushing against a wall: vibration, gain flicker, sensor noise) changes every frame but does
  not travel: shake does not add up over frames, travel does. Where the view changed over
  ``PROGRESS_LAG`` frames by less than ``SHAKE_RATIO`` times its frame-to-frame change (``jitter``,
  the median over the same frames) and by less than ``SHAKE_SHARE`` of the tub's driving progress,
  its progress counts as none (``travel``). Offline, a stuck run
  also takes the ``PROGRESS_LAG`` frames before it: the first still progress means the view stood
  since then. And a crash begins with an impact and ends when the car gets away: offline, a stuck
  run reaches back to the largest jump of the view (frame to frame) in the ``stuck_frames // 2``
  frames before it and on to the frame before the largest in as many after it (that frame is back
  on the track), where that jump is more than ``IMPACT_RATIO`` times the tub's frame-to-frame change
  while driving (``to_impacts``). A run needs ``stuck_frames`` because a car setting off from rest
  takes that long to move; a view that *stops dead* needs no such allowance. A car driven on
  cannot stop within one frame without an impact, so a view whose change from one frame to the
  next falls below ``stuck_share`` of the tub's while driving, for ``frozen_frames`` frames, entered
  straight from a view that was not still while the throttle never let up, is a frozen camera
  whose sensor noise hides the repeat (or a crash): ``stuck`` from the frame it repeats
  (``stopped_dead``), reaching for an impact as any stuck run does (a crash's dead stop follows one).
  Nor does a car that sets off from rest reverse: offline, a still view driven forward for a quarter
  of a second or more that the car is backed out of within half a second is stuck too (``pushes``).
* ``reversing`` - the throttle points against the tub's own driving direction (backing out
  of a crash): no forward pilot should learn it.
* ``not_driving`` - the throttle is about zero (below ``stop_share`` of the tub's driving
  throttle) for ``stop_frames`` frames: the car stands, is carried or sits on a desk.

The static-structure signals (drops, dirt on the lens) need a scene that moves: they are
judged only where the view moves (``moving_share`` of the driving progress, over ``judged_share``
of their window), on no frame a rule names, and not within ``settle_frames`` after the run of a
rule that stops the car or its view (``SETTLES``: a car setting off creeps).

Each tub teaches its own sign and scale of throttle (``ThrottleProfile``): one car drives
at -0.8, another at +0.35. A tub recorded without a throttle keeps ``frozen``, ``unwritten``, ``hunting`` and a
throttle-free ``stuck`` (the view not moving at all) and leaves ``reversing`` and ``not_driving`` off.

The car runs the same rules live (``LiveRules``, trailing) with the constants and the throttle
profile of the training tubs. numpy + OpenCV; Python 3.6-safe (no sliding_window_view: numpy
1.19 on a Jetson Nano).
"""
import math

import numpy as np

from donkey_latref.defaults import WINDOW
from donkey_latref.runs import runs

#: gray levels (0-255, mean absolute difference at model size): below it two frames are one image
FROZEN_DIFF = 0.25
#: the frames a repeat is looked for among: a stalled capture driver may cycle through the buffers of
#: its ring (OpenCV's V4L2 capture queues four by default), handing back A, B, A, B, ...
RING = 4
#: bumped when the rules' inputs or runs are computed otherwise with the same constants (a cached input
#: or a benchmark cell of an older version is computed again): 2 = torn frames counted, two image bands;
#: 3 = the ``unwritten`` rule and its input; 4 = the ``hunting`` rule and its input
RULES_VERSION = 4
#: a frame's rows are judged in this many bands for a part that repeats (``repeat_motion``)
BANDS = 8
#: a band whose gray levels spread less than this (standard deviation) shows no image: a blown-out
#: or black part of a live frame repeats exactly, so it never counts for or against a repeat
FLAT_STD = 2.0
#: the smallest |throttle| that counts as a command (joystick dead band)
DEAD_BAND = 0.02
#: a tub whose throttle is a command on fewer of its frames than this has no throttle profile
MIN_ACTIVE_SHARE = 0.1
#: a row of the frame at model size whose gray levels spread (standard deviation) by less than this has
#: no sensor's noise in it: a part of the buffer the camera never wrote (libjpeg's grey after a truncated
#: scan, a YUYV buffer's zeros shown as green) ...
UNWRITTEN_STD = 0.5
#: ... unless its mean is within this of 0 or 255: a black floor or a blown-out window is flat on a live camera
UNWRITTEN_CLIP = 6.0
#: a frame is unwritten when one run of such rows is this share of its rows (4 of the model's 64)
UNWRITTEN_SHARE = 1.0 / 16
#: the rule holds for this many frames after an unwritten one: a failing link delivers some whole frames
#: between broken ones, and the car's guard acts on tags in a row (one whole frame would reset it)
UNWRITTEN_HOLD = 3
#: the frame's light (``light_level``, natural log) turning back by this much from its last extreme is a
#: turn (x1.65 or /1.65): twice the most that any of the four shared tubs' frames turns by three times
#: within a second (0.26 on cups, 0.25 on yuki: a lamp and a chair, a white wall; office 0.07, tlz 0.04)
HUNT_STEP = 0.5
#: ... this many turns within ``hunt_frames`` (DEFAULTS: 1 s) are the rule: a scene's light turns once as
#: it goes by; it holds ``hunt_hold`` frames after the last turn (0.5 s: a hunting loop settles slowly)
HUNT_TURNS = 3
#: the rules, in the order they name a frame (the first that holds names it)
RULES = ("frozen", "unwritten", "hunting", "stuck", "reversing", "not_driving")
#: the rules that read the camera alone: their frames show no view of the road as it is (a frozen camera's
#: repeat, a frame part of which was never written, a light that hunts), so no signal's median takes them, offline or on the
#: car, and on the car they tag ``latref/anomaly`` (the others read the throttle the guard changes)
CAMERA_RULES = ("frozen", "unwritten", "hunting")
#: the rules after whose runs the static structure waits ``settle_frames`` (a car setting off again
#: creeps): a broken frame does not stop the car
SETTLES = ("frozen", "stuck", "reversing", "not_driving")
DEFAULTS = {"frozen_frames": 5, "stuck_share": 0.2, "stuck_frames": 20, "reverse_frames": 5,
            "stop_share": 0.1, "stop_frames": 10, "moving_share": 0.25,
            "settle_frames": 50, "judged_share": 0.75, "hunt_frames": 20, "hunt_hold": 10}


def check_params(params):
    """ValueError naming the first of ``params`` (DEFAULTS' keys; those absent are not checked) out of
    its bounds. One home for the offline ``DecisionConfig`` and the car's ``LiveRules``: a model card
    edited by hand to ``frozen_frames: 0`` would flag every frame, a NaN share none."""
    for name in ("frozen_frames", "stuck_frames", "reverse_frames", "stop_frames", "settle_frames", "hunt_frames",
                 "hunt_hold"):
        value = params.get(name, 3)
        least = {"settle_frames": 0, "hunt_hold": 0, "hunt_frames": HUNT_TURNS}.get(name, 2)
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ValueError("%s must be a whole number >= %d, got %r" % (name, least, value))
    for name in ("stuck_share", "stop_share", "moving_share"):
        if not 0 < params.get(name, 0.5) < 1:
            raise ValueError("%s must be between 0 and 1, got %r" % (name, params[name]))
    if not 0.5 < params.get("judged_share", 1.0) <= 1:   # at or under half, standing frames could carry the median
        raise ValueError("judged_share must be above 0.5 and at most 1, got %r" % params["judged_share"])

#: the rate every count here (and the decision's windows) is set at: donkeycar's default DRIVE_LOOP_HZ.
#: From FAST_FROM Hz a tub offline and a drive loop on the car are judged on every m-th frame
#: (``judge_every``); below SLOW_BELOW Hz a tub has the decision's durations scaled
#: (``offline.frame_rate``) and the car names its loop (``loop_rate_warning``).
NATIVE_HZ = 20.0
FAST_FROM, SLOW_BELOW = 30.0, 15.0

#: frames between the two views whose difference is the view's progress (0.25 s at 20 Hz)
PROGRESS_LAG = 5
#: pixels at model size: the blur before comparing views (a pixel or two of shake is no travel)
PROGRESS_BLUR = 1.5
#: gray levels added to a view's contrast before normalising (a flat view's noise stays small)
PROGRESS_EPS = 2.0
#: a view whose change over PROGRESS_LAG frames is less than this many times its change from one
#: frame to the next shakes rather than travels (driving: 2-4 times; shake and noise: about 1)
SHAKE_RATIO = 1.5
#: ... tested only below this share of the driving progress: in a dark, noisy tub sensor noise
#: brings driving's ratio near 1 too, but its view still changes as much as driving's
SHAKE_SHARE = 0.5
#: a jump of the view from one frame to the next larger than this many times the tub's typical one
#: while driving is an impact (a crash's start, or its end: the car pulled back or out)
IMPACT_RATIO = 3.0


def judge_every(hz):
    """m: a drive loop at ``hz`` is judged on every m-th frame, m = round(hz / 20) from ``FAST_FROM``
    Hz (1 below it, or when the rate is unknown), so the rules see frames 1/20 s apart."""
    try:
        hz = float(hz)
    except (TypeError, ValueError):
        return 1
    if not (hz >= FAST_FROM and math.isfinite(hz)):
        return 1
    return max(1, int(hz / NATIVE_HZ + 0.5))


def loop_rate_warning(hz, measured=False):
    """The line a car whose drive loop runs slower than ``SLOW_BELOW`` Hz should log, or None: the
    live rules count 20 Hz frames (a faster loop is judged on every m-th frame: ``judge_every``).
    ``measured``: ``hz`` is the rate the loop keeps, not its ``DRIVE_LOOP_HZ``."""
    try:
        hz = float(hz)
    except (TypeError, ValueError):
        return None
    if not SLOW_BELOW > hz > 0:
        return None
    return ("latref: %s: the live rules count frames at %g Hz (a 1-s stuck view is %d frames, here %.1f s), so "
            "live tags come late and miss short events; `latref clean` reads the tub's own rate, and `donkey train` "
            "prefers its scores" % ("the drive loop runs at %.0f Hz" % hz if measured else "DRIVE_LOOP_HZ = %g" % hz,
                                    NATIVE_HZ, DEFAULTS["stuck_frames"], DEFAULTS["stuck_frames"] / hz))


def gray_motion(prev_gray, gray):
    """Mean absolute difference of two uint8 gray frames, in gray levels (the frozen rule's test of a
    whole frame; ``repeat_motion`` keeps the difference image for its bands too)."""
    import cv2
    return cv2.mean(cv2.absdiff(np.asarray(prev_gray, np.uint8), np.asarray(gray, np.uint8)))[0]


def repeat_motion(earlier, gray):
    """The frozen test's change of ``gray``: its ``gray_motion`` to the newest of ``earlier`` (the last
    ``RING`` readable frames, oldest first) that it repeats (below ``FROZEN_DIFF``); else, where at
    least half (and two or more) of its ``BANDS`` bands of rows that show an image (``FLAT_STD``) each
    repeat one of them, the median of those bands' changes (a torn frame: a stalled buffer with a few
    live rows); else the smallest change to any of them; NaN when there are none. Newest first and
    stopping there, a frozen camera's frame costs one difference, a running camera's ``RING`` and their
    band sums."""
    import cv2
    best = float("nan")
    diffs = []
    gray = np.asarray(gray, np.uint8)
    for prev in reversed(earlier):
        diff = cv2.absdiff(np.asarray(prev, np.uint8), gray)
        d = cv2.mean(diff)[0]
        if d < best or best != best:
            best = d
        if best < FROZEN_DIFF:
            return best
        diffs.append(diff)
    if len(diffs) == 0:
        return best
    change = _band_means(np.stack(diffs)).min(axis=0)
    if (change < FROZEN_DIFF).sum() < 2:          # a running camera: no part repeats
        return best
    change = change[_band_spread(gray) >= FLAT_STD]   # the bands that show an image, and only those
    repeats = int((change < FROZEN_DIFF).sum())
    if repeats < 2 or 2 * repeats < len(change):
        return best
    return float(np.sort(change)[(len(change) - 1) // 2])


def _band_means(images):
    """The mean of each of ``images`` (..., rows, columns) over each of its ``BANDS`` bands of rows (as
    equal as whole rows allow): shape (..., BANDS)."""
    images = np.asarray(images)
    h, w = images.shape[-2:]
    if h % BANDS == 0:                              # the model's 64 rows: 8 of 8, one numpy sum
        total = np.float64 if images.dtype.kind == "f" else np.uint32
        sums = images.reshape(images.shape[:-2] + (BANDS, -1)).sum(-1, dtype=total)
        return sums / float(h // BANDS * w)
    edges = [(k * h) // BANDS for k in range(BANDS + 1)]
    rows = images.sum(-1, dtype=np.float64)
    return np.add.reduceat(rows, edges[:-1], axis=-1) / (np.diff(edges) * float(w))


def _band_spread(gray):
    """The standard deviation of the gray levels in each of ``gray``'s ``BANDS`` bands of rows."""
    g = np.asarray(gray, np.float32)
    mean = _band_means(g)
    return np.sqrt(np.maximum(_band_means(g * g) - mean * mean, 0.0))


def unwritten_share(gray):
    """The longest run of ``gray``'s rows (uint8, model size) that no sensor delivers - flat to within
    ``UNWRITTEN_STD`` and not clipped (``UNWRITTEN_CLIP``) - as a share of its rows; 0.0 when none is.
    A live camera's noise spreads every row it exposes, whatever the scene."""
    gray = np.asarray(gray, np.uint8)
    if gray.ndim != 2:
        raise ValueError("unwritten_share needs a gray HxW frame, got shape %s" % (gray.shape,))
    # a row that spreads by less than UNWRITTEN_STD has no pixel UNWRITTEN_STD * sqrt(width) off its mean,
    # so it spans at most twice that: a live frame's rows are ruled out by their range alone (about 15 us
    # a frame at 64 x 64, against 80 us for the spread of every row)
    maybe = (gray.max(axis=1).astype(np.int16) - gray.min(axis=1)) <= 2.0 * UNWRITTEN_STD * np.sqrt(gray.shape[1])
    if not maybe.any():
        return 0.0
    g = gray[maybe].astype(np.float32)
    mean = g.mean(axis=1)
    flat = np.zeros(len(gray), dtype=bool)
    flat[maybe] = (g.std(axis=1) < UNWRITTEN_STD) & (mean > UNWRITTEN_CLIP) & (mean < 255.0 - UNWRITTEN_CLIP)
    if not flat.any():
        return 0.0
    edges = np.diff(np.concatenate(([0], flat.astype(np.int8), [0])))
    return float((np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)).max()) / len(flat)


def light_level(gray):
    """A uint8 gray frame's light: the natural log of its mean gray level + 4 (a black frame's noise
    is no swing), so a change reads as a ratio whatever the room's brightness."""
    import cv2
    return math.log(cv2.mean(np.asarray(gray, dtype=np.uint8))[0] + 4.0)


class LightTurns(object):
    """The ``hunting`` rule, frame by frame; one home for the offline mask and the car (``LiveRules``).

    The light's first move by ``HUNT_STEP`` from the lowest or highest level since ``clear`` sets the
    way (it is no turn); a turn is each move back by ``HUNT_STEP`` from the last extreme after it. ``push`` returns whether the rule holds on this
    frame: ``HUNT_TURNS`` turns within ``frames`` frames, the last at most ``hold`` frames ago
    (``hunt_frames``, ``hunt_hold``). ``began`` is then the frame number (counted from ``clear``) of the
    first of those turns."""

    def __init__(self, frames=None, hold=None):
        self.frames = int(DEFAULTS["hunt_frames"] if frames is None else frames)
        self.hold = int(DEFAULTS["hunt_hold"] if hold is None else hold)
        self.clear()

    def clear(self):
        self._n = 0
        self._way = 0                       # +1 rising, -1 falling, 0 not yet known
        self._low = self._high = self._extreme = None
        self._turns = []                    # frame numbers of the last HUNT_TURNS turns
        self._until = -1
        self.began = None

    def push(self, level):
        i = self._n
        self._n += 1
        turned = False
        if self._way == 0:
            if self._low is None:
                self._low = self._high = level
            self._low, self._high = min(self._low, level), max(self._high, level)
            if level - self._low >= HUNT_STEP:
                self._way, self._extreme = 1, level
            elif self._high - level >= HUNT_STEP:
                self._way, self._extreme = -1, level
        elif self._way * (level - self._extreme) > 0:
            self._extreme = level           # still going the same way
        elif abs(level - self._extreme) >= HUNT_STEP:
            self._way, self._extreme, turned = -self._way, level, True
        if turned:
            self._turns = (self._turns + [i])[-HUNT_TURNS:]
            if len(self._turns) == HUNT_TURNS and i - self._turns[0] < self.frames:
                self._until, self.began = i + self.hold, self._turns[0]
        return i <= self._until


def hunting_mask(light, segments, frames=None, hold=None):
    """The ``hunting`` rule over one tub's records: ``light_level`` per record (NaN: unreadable, passed
    over as the car never sees it), run through ``LightTurns`` per gap-free segment; offline the rule
    also holds back to the first of the turns that make it."""
    light = np.asarray(light, dtype=np.float64)
    out = np.zeros(len(light), dtype=bool)
    for seg in segments:
        turns = LightTurns(frames, hold)
        rows = np.arange(seg.start, seg.stop)[np.isfinite(light[seg])]
        for k, row in enumerate(rows):
            if turns.push(float(light[row])):
                out[rows[turns.began:k + 1]] = True
    return out


def remember(earlier, gray):
    """``earlier`` with ``gray`` added: the last ``RING`` frames the next frame's repeat is looked for among."""
    return (list(earlier) + [gray])[-RING:]


def rule_constants():
    """The module's constants the rules' inputs and runs are computed with: a benchmark cell or a cache
    of those inputs is current only under the same values (``RULES_VERSION`` counts the changes of how
    they are computed that no constant shows)."""
    return {"version": RULES_VERSION, "frozen_diff": FROZEN_DIFF, "ring": RING, "bands": BANDS, "flat_std": FLAT_STD,
            "unwritten": [UNWRITTEN_STD, UNWRITTEN_CLIP, UNWRITTEN_SHARE, UNWRITTEN_HOLD],
            "hunting": [HUNT_STEP, HUNT_TURNS],
            "rules": list(RULES), "camera_rules": list(CAMERA_RULES), "settles": list(SETTLES),
            "progress_lag": PROGRESS_LAG, "progress_blur": PROGRESS_BLUR, "progress_eps": PROGRESS_EPS,
            "shake_ratio": SHAKE_RATIO, "shake_share": SHAKE_SHARE, "impact_ratio": IMPACT_RATIO}


def normalised_view(gray):
    """A uint8 gray frame blurred and scaled to zero mean and unit contrast: what ``view_progress``
    compares (auto-exposure moving the whole frame's level or gain is not the car moving)."""
    import cv2
    b = cv2.GaussianBlur(np.asarray(gray, dtype=np.float32), (0, 0), PROGRESS_BLUR)
    mean, std = cv2.meanStdDev(b)
    return cv2.multiply(cv2.subtract(b, float(mean[0, 0])), 1.0 / (float(std[0, 0]) + PROGRESS_EPS))


def view_progress(earlier, later):
    """Mean absolute difference of two ``normalised_view`` s (``PROGRESS_LAG`` frames apart: the
    progress; consecutive: the jitter)."""
    import cv2
    return cv2.mean(cv2.absdiff(earlier, later))[0]


def shaking(progress, jitter, typical):
    """Whether a view changed over ``PROGRESS_LAG`` frames by less than ``SHAKE_RATIO`` times its
    median change from frame to frame over those frames (``jitter``) and by less than ``SHAKE_SHARE``
    of the driving progress ``typical``: False where any is unknown."""
    p = np.asarray(progress, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return (p < SHAKE_RATIO * np.asarray(jitter, dtype=np.float64)) & (p < SHAKE_SHARE * typical)


def shake_level(jitter, segments):
    """Per record the median of the last ``PROGRESS_LAG`` readable frame-to-frame changes of its
    segment (``jitter``: ``view_progress`` to the previous record, NaN for the first and for an
    unreadable record, which is no step: the car never sees it) - the steps its progress spans."""
    import warnings
    level = np.full(len(jitter), np.nan)
    for seg in segments:
        j = np.asarray(jitter[seg], dtype=np.float64)
        known = np.flatnonzero(np.isfinite(j))
        if known.size == 0:
            continue
        padded = np.concatenate([np.full(PROGRESS_LAG - 1, np.nan), j[known]])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)     # all-NaN windows stay NaN
            level[seg.start + known] = np.nanmedian(
                np.stack([padded[k:k + known.size] for k in range(PROGRESS_LAG)]), axis=0)
    return level


def travel(progress, jitter, segments, typical):
    """``progress`` with the frames whose view shakes rather than travels set to 0 (``shaking``
    against ``shake_level``); ``typical``: the tub's driving progress."""
    out = np.asarray(progress, dtype=np.float64).copy()
    out[shaking(out, shake_level(jitter, segments), typical)] = 0.0
    return out


class ThrottleProfile(object):
    """The tub's own driving throttle: its sign (+1 or -1) and its typical magnitude. ``forward``,
    ``reverse`` and ``stopped`` take one throttle or an array of them."""

    def __init__(self, sign, typical):
        self.sign = 1.0 if float(sign) >= 0 else -1.0
        self.typical = float(typical)
        if not (math.isfinite(self.typical) and self.typical > 0):
            raise ValueError("a throttle profile needs a typical throttle > 0, got %r" % typical)

    @classmethod
    def learn(cls, throttles):
        """The profile of a tub's recorded throttles, or None when it has too few commands to tell."""
        t = np.asarray(throttles, dtype=np.float64)
        t = t[np.isfinite(t)]
        active = t[np.abs(t) > DEAD_BAND]
        if t.size == 0 or active.size < MIN_ACTIVE_SHARE * t.size:
            return None
        return cls(np.sign(np.median(active)) or 1.0, np.median(np.abs(active)))

    def forward(self, throttle, stop_share):
        return throttle * self.sign > stop_share * self.typical

    def reverse(self, throttle, stop_share):
        return throttle * self.sign < -stop_share * self.typical

    def stopped(self, throttle, stop_share):
        return abs(throttle) <= stop_share * self.typical

    def to_dict(self):
        return {"sign": self.sign, "typical": self.typical}

    @classmethod
    def from_dict(cls, d):
        return None if not d else cls(d["sign"], d["typical"])


def _held(mask, frames, segments):
    """``mask`` held on for ``frames`` frames after each True, per segment (as a trailing count does)."""
    out = np.asarray(mask, dtype=bool).copy()
    for seg in segments:
        part = np.asarray(mask[seg], dtype=bool)
        for k in range(1, min(frames, len(part) - 1) + 1):
            out[seg.start + k:seg.stop] |= part[:-k]
    return out


def _long_runs(mask, min_len, segments):
    """``mask`` with the runs shorter than ``min_len`` frames cleared, per segment."""
    out = np.zeros(len(mask), dtype=bool)
    for seg in segments:
        part = np.asarray(mask[seg], dtype=bool)
        for a, b in runs(part):
            if b - a >= min_len:
                out[seg.start + a:seg.start + b] = True
    return out


def _back_dated(mask, frames, segments):
    """``mask`` with each run also taking the ``frames`` frames before it, within its segment."""
    out = np.asarray(mask, dtype=bool).copy()
    for seg in segments:
        part = out[seg]
        for a, _ in runs(part.copy()):
            part[max(0, a - frames):a] = True
    return out


def to_impacts(mask, jitter, segments, reach, typical_jitter, blocked):
    """``mask`` with each run reaching back to the largest view jump (``jitter``) of the ``reach``
    frames before it and on to the frame before the largest of the ``reach`` frames after it, where
    that jump is more than ``IMPACT_RATIO`` x ``typical_jitter`` and no ``blocked`` frame lies between
    (another rule names those). An impact also out-jumps the ``reach`` frames before it: it ends the
    approach, while a jumpy video's ordinary jump before a view that stood without one (a camera
    frozen with sensor noise, a car that slowed to a stop) has a larger one in the drive before it.
    A reach stops at the neighbouring run: a jump inside another stuck run is neither its impact nor
    its getaway; an approach begins after the last run's getaway and after another rule's frames.
    ``typical_jitter``: the tub's frame-to-frame change while driven forward (over all frames in a
    tub without throttle). Offline only: the car cannot flag frames it has already passed."""
    out = np.asarray(mask, dtype=bool).copy()
    if not (np.isfinite(typical_jitter) and typical_jitter > 0):
        return out
    with np.errstate(invalid="ignore"):
        jump = np.nan_to_num(np.asarray(jitter, dtype=np.float64) / typical_jitter, nan=0.0)
    for seg in segments:
        part, j, bl = out[seg], jump[seg], np.asarray(blocked[seg], dtype=bool)
        spans = runs(np.asarray(mask[seg], dtype=bool))
        way_out = 0                                           # the frame after the last run's getaway jump
        for i, (a, b) in enumerate(spans):
            lo = max(0, a - reach, spans[i - 1][1] if i else 0)
            if a > lo and j[lo:a].max() > IMPACT_RATIO:
                k = lo + int(np.argmax(j[lo:a]))              # the impact itself is the crash's first frame
                start = max(0, k - reach, way_out)            # the approach: driving since the last way out
                named = np.flatnonzero(bl[start:k])           # ... or since the jump out of another rule's
                start += int(named[-1]) + 2 if named.size else 0   # last frame (a frozen camera's catch-up)
                if not bl[k:a].any() and not (j[start:k] >= j[k]).any():
                    part[k:a] = True
            way_out = b
            hi = min(len(part), b + reach, spans[i + 1][0] if i + 1 < len(spans) else len(part))
            if hi > b and j[b:hi].max() > IMPACT_RATIO:
                k = b + int(np.argmax(j[b:hi]))               # the jump out: its frame is the first after
                if not bl[b:k].any():
                    part[b:k] = True
                    way_out = k + 1
    return out


def pushes(still_fwd, reversing, segments, reach, min_len):
    """The runs of ``still_fwd`` (driven forward, the view still) of at least ``min_len`` frames that the
    car is backed out of: a ``reversing`` run (its command's flickers through zero closed) starts within
    ``reach`` frames after the run ends. A car setting off from rest moves within a second; one whose
    driver reverses instead was blocked. Offline only: the reverse comes after."""
    out = np.zeros(len(still_fwd), dtype=bool)
    rev = np.asarray(reversing, dtype=bool)
    for seg in segments:
        part, r = np.asarray(still_fwd[seg], dtype=bool), rev[seg]
        for a, b in runs(part):
            if b - a >= min_len and r[b:b + reach].any():
                out[seg.start + a:seg.start + b] = True
    return out


def stopped_dead(jitter, progress, forward, segments, calm, still, frames):
    """Where the view stops dead while the car is driven on: runs of at least ``frames`` frames whose
    ``jitter`` (change from the previous frame) is below ``calm`` while ``forward``, entered from a
    view that moved (``progress`` at the frame before >= ``still``) under ``PROGRESS_LAG`` forward
    frames, each with the frame before it (the one they repeat). A set-off from rest, or after a
    recording pause, does not qualify: its throttle rises from zero."""
    out = np.zeros(len(jitter), dtype=bool)
    if not (np.isfinite(calm) and np.isfinite(still)):
        return out
    fwd = np.asarray(forward, dtype=bool)
    with np.errstate(invalid="ignore"):
        quiet = (np.asarray(jitter, dtype=np.float64) < calm) & fwd
        moved = np.asarray(progress, dtype=np.float64) >= still
    for seg in segments:
        for a, b in runs(quiet[seg]):
            start, stop = seg.start + a, seg.start + b
            if (stop - start >= frames and start - PROGRESS_LAG >= seg.start
                    and fwd[start - PROGRESS_LAG:start].all() and moved[start - 1]):
                out[start - 1:stop] = True
    return out


def close_gaps(mask, gap, segments):
    """``mask`` with its False gaps of fewer than ``gap`` frames between two True runs filled, per
    segment (a person walking past a stuck car moves its view for a moment)."""
    out = np.asarray(mask, dtype=bool).copy()
    for seg in segments:
        part = out[seg]
        spans = runs(~part)
        for a, b in spans:
            if a > 0 and b < len(part) and b - a < gap:
                part[a:b] = True
    return out


def running_median(values, window, segments):
    """Centred median of ``window`` frames per segment, NaNs ignored (a camera's single repeated
    frame is not a view that stopped). Shifted copies, not sliding_window_view: numpy 1.19 on a Nano."""
    import warnings
    out = np.full(len(values), np.nan)
    before = window // 2
    for seg in segments:
        v = np.asarray(values[seg], dtype=np.float64)
        if v.size == 0:
            continue
        padded = np.concatenate([np.full(before, np.nan), v, np.full(window - before - 1, np.nan)])
        stack = np.stack([padded[k:k + v.size] for k in range(window)])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)     # all-NaN windows stay NaN
            out[seg] = np.nanmedian(stack, axis=0)
    return out


def steady(moving, window, segments, share=1.0):
    """The ``moving`` frames whose centred window of ``window`` frames moved for at least ``share`` of
    its frames, per segment. A map over frames that stood still reads the world as still; a median over
    the window is a moving frame's value while most of it moved (``share`` 1: the whole window, an
    erosion). Where a segment's edge cuts the window, the share is of the frames inside it - the
    frames the median sees - and a window cut to under half is never steady (a segment too short)."""
    out = np.zeros(len(moving), dtype=bool)
    before = window // 2
    for seg in segments:
        v = np.asarray(moving[seg], dtype=bool)
        n = v.size
        if n == 0:
            continue
        count = np.concatenate([[0], np.cumsum(v)])
        k = np.arange(n)
        hi, lo = np.minimum(k + window - before, n), np.maximum(k - before, 0)
        inside = hi - lo
        out[seg] = v & (count[hi] - count[lo] >= share * inside - 1e-9) & (2 * inside >= window)
    return out


def driving_progress(progress, throttles, profile, stop_share):
    """The tub's typical view progress while it is driven forward (all frames without a profile)."""
    m = np.asarray(progress, dtype=np.float64)
    keep = np.isfinite(m)
    if profile is not None:
        with np.errstate(invalid="ignore"):
            keep &= profile.forward(np.asarray(throttles, dtype=np.float64), stop_share)
    return float(np.median(m[keep])) if keep.any() else float("nan")


def rule_masks(progress, repeat, throttles, segments, params=None, profile=None, typical=None, active=RULES,
               jitter=None, unwritten=None, light=None):
    """{rule: boolean mask over the records} for one tub, and the mask of records whose view moves
    while driven (where lens-attached structure can be told from the scene).

    ``progress``: ``view_progress`` to the record ``PROGRESS_LAG`` readable records earlier within
    its segment (NaN before that, or for an unreadable frame); ``repeat``: ``repeat_motion`` to the
    ``RING`` previous readable records whatever the gap (a camera that froze across the owner's
    deletions is still frozen);
    ``throttles``: the command that drove the car (NaN when not recorded); ``segments``: gap-free
    slices; ``jitter``: ``view_progress`` to the previous record within its segment (None: no shake
    test, the progress counts as it is); ``unwritten``: ``unwritten_share`` per record (None: not known, the
    rule flags nothing); ``light``: ``light_level`` per record (None: not known, ``hunting`` flags nothing).
    ``profile`` / ``typical`` default to the tub's own (``ThrottleProfile.learn``,
    ``driving_progress``). ``active``: the rules that run (a model's own list: ``unwritten`` and ``hunting``, when absent, name
    no frame and so shape no other rule's run) and whose frames are not moving (and, of ``SETTLES``, settle).
    """
    p = dict(DEFAULTS, **(params or {}))
    n = len(progress)
    thr = np.asarray(throttles, dtype=np.float64)
    if profile is None:
        profile = ThrottleProfile.learn(thr)
    if typical is None:
        typical = driving_progress(progress, thr, profile, p["stop_share"])
    whole = [slice(0, n)]
    with np.errstate(invalid="ignore"):
        same = np.asarray(repeat, dtype=np.float64) < FROZEN_DIFF
    # frame i repeats an earlier frame: the run of repeats plus the frame before it (an image it repeats)
    frozen = _long_runs(same, p["frozen_frames"] - 1, whole)
    frozen[:-1] |= frozen[1:] & ~frozen[:-1] & same[1:]
    with np.errstate(invalid="ignore"):
        broken = (np.asarray(unwritten, dtype=np.float64) >= UNWRITTEN_SHARE
                  if unwritten is not None and "unwritten" in active else np.zeros(n, bool))
    broken = _held(broken, UNWRITTEN_HOLD, segments)          # the whole frames a failing link delivers
    moved = progress if jitter is None else travel(progress, jitter, segments, typical)
    smooth = running_median(moved, 5, segments)
    with np.errstate(invalid="ignore"):
        still = smooth < p["stuck_share"] * typical if np.isfinite(typical) else np.zeros(n, bool)
        if profile is not None:
            fwd = profile.forward(thr, p["stop_share"])        # the same tests LiveRules makes per frame
            rev = profile.reverse(thr, p["stop_share"])
            stop = profile.stopped(thr, p["stop_share"])
        else:
            fwd = np.ones(n, bool)
            rev = stop = np.zeros(n, bool)
    pushing = close_gaps(still & fwd & ~frozen, p["stuck_frames"] // 2, segments)
    hunting = (hunting_mask(light, segments, p["hunt_frames"], p["hunt_hold"]) if light is not None and "hunting" in active
               else np.zeros(n, bool))
    masks = {"frozen": frozen, "unwritten": broken, "hunting": hunting,
             "reversing": _long_runs(rev, p["reverse_frames"], segments),
             "not_driving": _long_runs(stop, p["stop_frames"], segments)}
    stuck = _long_runs(pushing, p["stuck_frames"], segments)
    # a push shorter than a set-off's second that the car is backed out of (offline: the reverse follows)
    backing = _long_runs(close_gaps(rev, p["reverse_frames"], segments), p["reverse_frames"], segments)
    stuck |= pushes(pushing, backing, segments, p["stuck_frames"] // 2, max(2, p["stuck_frames"] // 4))
    # the frames before a stuck run's first still progress stood too, unless another rule names them
    others = frozen | broken | hunting | masks["reversing"] | masks["not_driving"]
    stuck |= _back_dated(stuck, PROGRESS_LAG, segments) & ~others
    if jitter is not None:
        step = driving_progress(jitter, thr, profile, p["stop_share"])     # driving's change per frame
        dead = stopped_dead(jitter, progress, fwd, segments, p["stuck_share"] * step, p["stuck_share"] * typical,
                            p["frozen_frames"]) & ~others
        # the crash's impact and getaway, judged against how much driving changes the view per frame
        stuck = to_impacts(stuck | dead, jitter, segments, p["stuck_frames"] // 2, step, others)
    masks["stuck"] = stuck
    with np.errstate(invalid="ignore"):
        moving = fwd & (smooth >= p["moving_share"] * typical)
    for rule in active:
        moving &= ~masks[rule]
        if rule not in SETTLES:
            continue
        # a car setting off again creeps for a while: its static map reads the slow world as still
        for seg in segments:
            for a, b in runs(masks[rule][seg]):
                moving[seg.start + b:min(seg.start + b + p["settle_frames"], seg.stop)] = False
    return masks, moving, profile, typical


def name_frames(masks, n):
    """Per record the first rule of ``RULES`` that holds ("" where none)."""
    names = np.full(n, "", dtype=object)
    for rule in reversed(RULES):
        if rule in masks:
            names[masks[rule]] = rule
    return names


class LiveRules(object):
    """The physical rules on the car, frame by frame, with the constants and the tub profile the
    offline decision used (``calibration["driving"]``, what ``latref fit`` stores).

    Trailing: a rule flags once its condition has held for its frames (the offline decision,
    which sees the whole run, also flags its first frames). ``push`` returns the rule that
    holds ("" for none) and whether the static-structure signals may be judged on this frame
    (no rule names it, the view moved on this frame and on ``judged_share`` of the last smoothing
    window, and no rule of ``SETTLES`` held in the last ``settle_frames``).
    """

    def __init__(self, calibration, window=WINDOW):
        cal = dict(calibration or {})
        self.rules = tuple(r for r in cal.get("rules", RULES) if r in RULES)
        self.params = dict(DEFAULTS, **(cal.get("params") or {}))
        if "judged_share" not in (cal.get("params") or {}):
            self.params["judged_share"] = 1.0   # a model fitted before the share: its whole window
        for key, value in self.params.items():     # a damaged value fails here, at start-up, not per frame
            self.params[key] = float(value) if key.endswith("share") else int(value)
        check_params(self.params)
        self.profile = ThrottleProfile.from_dict(cal.get("profile"))
        self.typical = float(cal.get("progress") or "nan")
        self.step = float(cal.get("jitter") or "nan")      # driving's change per frame (None: no dead stops)
        self.window = int(window)
        self.clear()

    def clear(self):
        self._grays = []                       # the last RING frames, the frozen test's
        self._views = []
        self._jitter = []
        self._progress = []
        self._count = dict((r, 0) for r in RULES)
        self._gap = 0
        self._moved = []                       # whether the view moved, the last ``window`` frames
        self._moved_count = 0
        self._since_rule = None
        self._quiet = 0                        # frames the view has stood dead-still while driven forward
        self._dead_entry = False               # ... entered from a moving view under a steady throttle
        self._forward_for = 0
        self._last_progress = float("nan")
        self._since_broken = None              # frames since the last unwritten one (None: none yet)
        self._turns = LightTurns(self.params["hunt_frames"], self.params["hunt_hold"])

    def push(self, gray, throttle=None):
        """One frame: its uint8 gray image at model size and the throttle that drove the car (None:
        not known) -> (rule or "", static structure judged)."""
        p = self.params
        gray = np.asarray(gray, dtype=np.uint8)
        same = repeat_motion(self._grays, gray) < FROZEN_DIFF     # False with no frame before it
        c = self._count
        if "unwritten" in self.rules and unwritten_share(gray) >= UNWRITTEN_SHARE:
            self._since_broken = 0
        elif self._since_broken is not None:
            self._since_broken += 1
        c["unwritten"] = int(self._since_broken is not None and self._since_broken <= UNWRITTEN_HOLD)
        c["hunting"] = int("hunting" in self.rules and self._turns.push(light_level(gray)))
        self._grays = remember(self._grays, gray)
        self._views.append(normalised_view(gray))
        if len(self._views) > PROGRESS_LAG + 1:
            self._views.pop(0)
        step = float("nan")
        if len(self._views) >= 2:
            step = view_progress(self._views[-2], self._views[-1])
            self._jitter.append(step)
            if len(self._jitter) > PROGRESS_LAG:
                self._jitter.pop(0)
        progress = float("nan")
        if len(self._views) == PROGRESS_LAG + 1:
            progress = view_progress(self._views[0], self._views[-1])
            shake = sorted(self._jitter)[PROGRESS_LAG // 2]      # the median of the 5 steps it spans
            # ``shaking`` in plain floats: its numpy form costs 30 us a frame, the test itself 1
            shakes = progress < SHAKE_RATIO * shake and progress < SHAKE_SHARE * self.typical
            self._progress.append(0.0 if shakes else progress)
            if len(self._progress) > 5:
                self._progress.pop(0)
        ordered = sorted(self._progress)
        k = len(ordered)
        smooth = (ordered[k // 2] if k % 2 else 0.5 * (ordered[k // 2 - 1] + ordered[k // 2])) if k else float("nan")
        t = float(throttle) if throttle is not None else float("nan")
        known = self.profile is not None and math.isfinite(t)
        fwd = self.profile.forward(t, p["stop_share"]) if known else True   # unknown: judged as a tub without
        rev = known and self.profile.reverse(t, p["stop_share"])
        stop = known and self.profile.stopped(t, p["stop_share"])
        still = math.isfinite(smooth) and math.isfinite(self.typical) and smooth < p["stuck_share"] * self.typical
        c["frozen"] = c["frozen"] + 1 if same else 0
        frozen = c["frozen"] >= p["frozen_frames"] - 1
        # the view stopped dead (``stopped_dead``): the offline test, trailing
        if fwd and step < p["stuck_share"] * self.step:     # False while either is NaN
            if self._quiet == 0:
                self._dead_entry = (self._forward_for >= PROGRESS_LAG
                                    and self._last_progress >= p["stuck_share"] * self.typical)
            self._quiet += 1
        else:
            self._quiet, self._dead_entry = 0, False
        self._forward_for = self._forward_for + 1 if fwd else 0
        self._last_progress = progress
        dead = self._dead_entry and self._quiet >= p["frozen_frames"] and not frozen
        if still and fwd and not frozen:
            c["stuck"] += 1 + self._gap
            self._gap = 0
        elif c["stuck"] and self._gap + 1 < p["stuck_frames"] // 2:
            self._gap += 1                     # a person walking past: the run goes on if it comes back
        else:
            c["stuck"], self._gap = 0, 0
        c["reversing"] = c["reversing"] + 1 if rev else 0
        c["not_driving"] = c["not_driving"] + 1 if stop else 0
        need = {"frozen": p["frozen_frames"] - 1, "unwritten": 1, "hunting": 1, "stuck": p["stuck_frames"],
                "reversing": p["reverse_frames"], "not_driving": p["stop_frames"]}
        holds = [name for name in RULES
                 if name in self.rules and ((c[name] >= need[name] and not (name == "stuck" and self._gap))
                                            or (name == "stuck" and dead))]
        rule = holds[0] if holds else ""
        settles = any(name in SETTLES for name in holds)
        self._since_rule = 0 if settles else (None if self._since_rule is None else self._since_rule + 1)
        settled = self._since_rule is None or self._since_rule > p["settle_frames"]
        moving = (not rule and fwd and settled and math.isfinite(smooth) and math.isfinite(self.typical)
                  and smooth >= p["moving_share"] * self.typical)
        self._moved.append(moving)             # ``steady``, trailing: a blip costs its share only
        self._moved_count += int(moving)
        if len(self._moved) > self.window:
            self._moved_count -= int(self._moved.pop(0))
        seen = len(self._moved)                # the drive's first frames: the share of those there are
        return rule, moving and 2 * seen >= self.window and self._moved_count >= p["judged_share"] * seen - 1e-9
