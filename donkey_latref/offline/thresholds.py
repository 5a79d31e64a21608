"""Smoothing and label-free thresholds over a tub's per-frame PCC curve.

The paper smooths PCC with a median filter of window 100 (5 s at 20 Hz; ``defaults.WINDOW``) and
flags frames whose smoothed PCC is below median(smoothed) - 0.05. The filter
here is centred (offsets -W/2 .. W/2-1) and shrinks at the edges of a segment
(the median of the frames that exist), so the first and last seconds of a tub
are judged on real frames, not on padding - except for the signals in
``DecisionConfig.hold_edges`` (the static structure), whose edge frames take
the median of the nearest full window. Segments never mix: two tubs, or two
sides of a gap in ``_index``, are smoothed apart.
"""
import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from donkey_latref import defaults
from donkey_latref.onboard import driving
from donkey_latref.runs import runs
from donkey_latref.onboard.image_signals import DIRECTIONS, LENS, SPOTS_WINDOW, STATIC_WINDOW, STATIC_SIGNALS

MAD_TO_SIGMA = 1.4826
#: the fused decision's signals by default, and all it can take: brightness and the mean colour judge
#: a frame by how rare its look is in its tub (a bright wall once per lap flags), so they are opt-in
FUSED_SIGNALS, ALL_SIGNALS = defaults.FUSED_SIGNALS, defaults.ALL_SIGNALS
#: the mean-colour signals: judged at their own z (DecisionConfig.colour_z)
COLOUR_SIGNALS = ("warmth", "tint")
#: the signals the short (1-second) scale judges: "static" is already a 1-second running mean
SHORT_SIGNALS = ("pcc", "sharpness", "brightness", "warmth", "tint")
#: the signals whose flagged runs also shrink to where their term is half its level (``extend_runs``):
#: the static-structure maps, read over a centred window, ramp up half a window before a lens stretch
SHRINKING_RUNS = STATIC_SIGNALS + (LENS,)
#: the signals a dirty lens moves together (film blurs the view and leaves static creases; drops leave
#: static discs): their summed evidence is judged as one more term, "lens" (DecisionConfig.lens_z)
LENS_SIGNALS = ("sharpness", "static", "spots")
#: the smallest sigma of that sum, in z: one signal's own unit (a sum of unit-z signals spreads wider)
LENS_FLOOR = 1.0


@dataclass
class DecisionConfig:
    window: int = defaults.WINDOW
    rule: str = "robust"       # "robust": median - max(margin_floor, z * sigma) (default, see docs); "margin": median - margin (paper)
    margin: float = defaults.MARGIN
    z: float = defaults.Z
    margin_floor: float = 0.01
    signal: str = "fused"      # "fused": PCC or any image signal, each as a robust z (default); "pcc": PCC alone (paper)
    signals: tuple = FUSED_SIGNALS   # fused: which signals (onboard.image_signals.DIRECTIONS)
    sharpness_floor: float = 0.1   # fused: smallest drop of log Laplacian variance that can flag (x1.1 blur)
    brightness_floor: float = 2.0  # fused: smallest change of mean gray level (0-255) that can flag
    static_floor: float = 0.02     # fused: smallest rise of the static-structure signal that can flag
    colour_floor: float = 2.0      # fused: smallest change of warmth or tint (0-255 levels) that can flag
    colour_z: float = defaults.COLOUR_Z          # fused: the z warmth and tint must cross (a track's colours drift with light)
    static_window: int = STATIC_WINDOW  # fused: frames in the static-structure running mean
    static_centred: bool = True    # fused, offline: a window's static-structure value belongs to its centre frame
    static_z: float = 3.5          # fused: the z static structure must cross (one-sided and calm on clean tubs)
    spots_z: float = defaults.SPOTS_Z           # fused: the z the round static spots (drops on the lens) must cross
    spots_floor: float = 0.04      # fused: smallest rise of the spots signal that can flag (clean tubs: <= 0.04)
    spots_window: int = SPOTS_WINDOW  # fused: frames in the static map the spots are read off (its own baseline)
    hold_edges: tuple = ("static",)   # fused, offline: these signals' median holds its nearest full window at a
                                      # segment's edges (docs/method.md: a cut window weighs a bump there double)
    pcc_pixels: str = defaults.PCC_PIXELS     # "changing": the PCC weighs each pixel by how much it changes
    #                                           over the training frames (still ones weigh nothing); "all": paper;
    #                                           learnt by fit with the weights, fixed from then on
    pcc_z: float = defaults.PCC_Z             # fused: the z the PCC must cross (0 = z): rare clean scenes reconstruct badly
    short_window: int = defaults.SHORT_WINDOW     # fused: a second, 1-second median so 2-5 s crashes survive (0 = off)
    short_z: float = 4.5       # fused: the stricter z the short window must cross (5.0 before: docs/research/)
    short_pcc_z: float = 0.0   # fused: ... the PCC's z there (0 = short_z * pcc_z / z = 7.875)
    extend_z: float = defaults.EXTEND_Z      # fused, offline: flagged runs grow to their stretch's edges, never within this z (0 = off)
    extend_window: int = defaults.EXTEND_WINDOW    # fused, offline: ... read off medians over this many frames (less smear than window)
    rules: tuple = driving.RULES   # fused: the physical rules (onboard/driving.py); () = off
    frozen_frames: int = driving.DEFAULTS["frozen_frames"]   # rules: this many frames, each but the first a repeat, are a frozen camera
    stuck_share: float = driving.DEFAULTS["stuck_share"]     # rules: a view moving less than this share of the
    #                                                          tub's driving progress has stopped
    stuck_frames: int = driving.DEFAULTS["stuck_frames"]     # rules: ... for this many frames while driven: stuck
    reverse_frames: int = driving.DEFAULTS["reverse_frames"]  # rules: frames of reverse throttle that flag
    stop_share: float = driving.DEFAULTS["stop_share"]       # rules: |throttle| below this share of the tub's
    #                                                          driving throttle is no command
    stop_frames: int = driving.DEFAULTS["stop_frames"]       # rules: ... for this many frames: not driving
    moving_share: float = driving.DEFAULTS["moving_share"]   # static structure is judged only where the view
    #                                                          moves at least this share of the driving progress
    settle_frames: int = driving.DEFAULTS["settle_frames"]   # ... nor this many frames after a stop's run (SETTLES)
    judged_share: float = driving.DEFAULTS["judged_share"]   # ... where the view moved on this share of the
    #                                                          smoothing window (a median's moving frames)
    hunt_frames: int = driving.DEFAULTS["hunt_frames"]       # rules: the light's HUNT_TURNS turns within this many
    hunt_hold: int = driving.DEFAULTS["hunt_hold"]           # frames are hunting, held this many after the last
    lens_z: float = defaults.LENS_Z   # fused: the z the lens signals' summed evidence must cross (0 = off)

    def __post_init__(self):
        for name in ("z", "margin", "margin_floor"):            # first: the checks below are relative to them
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0 or (name == "z" and value == 0):
                raise ValueError("%s must be a finite number %s 0, got %r" % (name, ">" if name == "z" else ">=", value))
        if self.signal not in ("pcc", "fused"):
            raise ValueError("signal must be 'pcc' or 'fused', got %r" % self.signal)
        if self.pcc_pixels not in defaults.PCC_PIXEL_CHOICES:
            raise ValueError("pcc_pixels must be one of %s, got %r" % (", ".join(defaults.PCC_PIXEL_CHOICES),
                                                                       self.pcc_pixels))
        self.signals = tuple(self.signals)
        unknown = [n for n in self.signals if n not in DIRECTIONS]
        if unknown or "pcc" not in self.signals or len(self.signals) < 2:
            raise ValueError("fused signals must include pcc and at least one of %s, got %s"
                             % (", ".join(n for n in DIRECTIONS if n != "pcc"), ",".join(self.signals)))
        if self.static_window < 2 or self.spots_window < 2:
            raise ValueError("static_window and spots_window must be >= 2")
        self.hold_edges = tuple(self.hold_edges)
        if any(n not in DIRECTIONS for n in self.hold_edges):
            raise ValueError("hold_edges must name signals of %s, got %s" % (", ".join(DIRECTIONS),
                                                                             ",".join(self.hold_edges)))
        if self.static_z <= 0 or self.spots_z <= 0:
            raise ValueError("static_z and spots_z must be > 0")
        if self.colour_z <= 0:
            raise ValueError("colour_z must be > 0")
        if self.pcc_z < 0 or self.short_pcc_z < 0:
            raise ValueError("pcc_z and short_pcc_z must be >= 0 (0 = derived from z and short_z)")
        if self.rule not in ("margin", "robust"):
            raise ValueError("threshold rule must be 'margin' or 'robust', got %r" % self.rule)
        if self.short_window < 0 or (self.short_window and self.short_z <= 0):
            raise ValueError("short_window must be >= 0 and short_z > 0")
        if self.window < 1:
            raise ValueError("window must be >= 1")
        if not 0 <= self.extend_z <= self.z:
            raise ValueError("extend_z must be between 0 (off) and z (%g), got %g" % (self.z, self.extend_z))
        if self.extend_window < 1:
            raise ValueError("extend_window must be >= 1")
        self.rules = tuple(self.rules)
        if any(r not in driving.RULES for r in self.rules):
            raise ValueError("rules must be among %s, got %s" % (", ".join(driving.RULES), ",".join(self.rules)))
        driving.check_params({name: getattr(self, name) for name in driving.DEFAULTS})
        if not np.isfinite(self.lens_z) or self.lens_z < 0:
            raise ValueError("lens_z must be >= 0 (0 = off), got %r" % self.lens_z)

    def to_dict(self):
        d = asdict(self)
        d["signals"] = list(self.signals)
        d["hold_edges"] = list(self.hold_edges)
        d["rules"] = list(self.rules)
        return d

    @property
    def active_rules(self):
        """The physical rules the decision applies (none for the paper's PCC-only decision)."""
        return self.rules if self.signal == "fused" else ()

    def rule_params(self):
        return {name: getattr(self, name) for name in driving.DEFAULTS}

    @property
    def image_signals(self):
        """The image signals the decision needs (none for the paper's PCC-only decision)."""
        return tuple(n for n in self.signals if n != "pcc") if self.signal == "fused" else ()

    @property
    def lens_signals(self):
        """The lens signals whose evidence is summed (``lens_z``): none when off or fewer than two."""
        names = tuple(n for n in LENS_SIGNALS if n in self.image_signals)
        return names if self.lens_z and len(names) >= 2 else ()

    @property
    def short_signals(self):
        return tuple(n for n in self.signals if n in SHORT_SIGNALS) if self.signal == "fused" else ()

    def z_for(self, name):
        """The z signal ``name`` must cross on the long scale."""
        if name == "static":
            return self.static_z
        if name == "spots":
            return self.spots_z
        if name in COLOUR_SIGNALS:
            return self.colour_z
        if name == "pcc" and self.signal == "fused" and self.pcc_z:
            return self.pcc_z
        return self.z

    @property
    def spots_own_window(self):
        """The spots' own static window when the decision reads them off a map of their own
        (with a baseline of its own), else None (no spots, or they share the static map)."""
        if "spots" in self.image_signals and self.spots_window != self.static_window:
            return self.spots_window
        return None

    def map_window(self, name):
        """Frames in the static map signal ``name`` ("static" or "spots") is read off."""
        return {"static": self.static_window, "spots": self.spots_window}[name]

    def short_z_for(self, name):
        """The z signal ``name`` must cross on the 1-second scale: its long-scale z times short_z / z
        (short_z itself for the signals at z; the PCC's may be set on its own, ``short_pcc_z``)."""
        if name == "pcc" and self.short_pcc_z:
            return self.short_pcc_z
        return self.short_z * self.z_for(name) / self.z

    def floor(self, name):
        """The smallest change of signal ``name`` that can flag, whatever its spread on a calm tub."""
        return {"pcc": self.margin_floor, "sharpness": self.sharpness_floor, "brightness": self.brightness_floor,
                "static": self.static_floor, "warmth": self.colour_floor, "tint": self.colour_floor,
                "spots": self.spots_floor}[name]


def centred_median(values, window):
    """Centred running median with shrinking edges; NaNs (unscored frames) are ignored."""
    v = np.asarray(values, dtype=np.float64)
    n = len(v)
    if n == 0 or window <= 1:
        return v.copy()
    before = window // 2
    after = window - before - 1
    padded = np.concatenate([np.full(before, np.nan), v, np.full(after, np.nan)])
    windows = sliding_window_view(padded, window)
    with np.errstate(all="ignore"):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows stay NaN
            return np.nanmedian(windows, axis=1)


def smooth_segments(values, segments, window, hold=False, full=False):
    """Apply centred_median to each segment (list of slices) separately.

    ``hold``: in a segment of at least ``window`` frames, the frames whose centred window the
    segment's edge cuts take the median of the nearest full window (else the cut window's
    median, over as few as half the frames: a natural bump at a tub's end weighs double).
    ``full``: a segment shorter than ``window`` gets no value (NaN). Its median is of fewer
    frames, noisier than the full windows a tub's spread is read off and its z's were set for:
    judged as one, a few frames of a rare view after an owner's deletion cross the z, and counted
    in the spread they widen it for the rest of the tub."""
    out = np.full(len(values), np.nan)
    for seg in segments:
        if full and seg.stop - seg.start < window:
            continue
        part = centred_median(values[seg], window)
        n = len(part)
        if hold and window > 1 and n >= window:
            before = window // 2
            after = window - before - 1
            part[:before] = part[before]
            part[n - after:] = part[n - after - 1]
        out[seg] = part
    return out


def robust_stats(values, reference=None):
    """(median, 1.4826 * MAD) of the finite values (of the frames in ``reference``, default all): a
    typical value and a sigma that a 10% contamination barely moves. (nan, nan) when there is no
    finite value."""
    v = np.asarray(values, dtype=np.float64)
    if reference is not None:
        v = v[reference]
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    med = float(np.median(v))
    return med, MAD_TO_SIGMA * float(np.median(np.abs(v - med)))


def robust_z(smoothed, floor, direction="low", reference=None):
    """(x - median) / max(1.4826 * MAD, floor) over the tub: how many robust sigmas a frame is off
    its typical value, oriented by ``direction`` ("low", "high", "both") so anomalous is negative.
    ``reference``: the frames the typical value and sigma are read off (default all)."""
    s = np.asarray(smoothed, dtype=np.float64)
    med, sigma = robust_stats(s, reference)
    if not np.isfinite(med):
        med, sigma = 0.0, 0.0
    z = (s - med) / max(sigma, floor)
    return {"low": z, "high": -z, "both": -np.abs(z)}[direction]


def fused_terms(curves, cfg: DecisionConfig, z_for=None, reference=None):
    """{signal: its oriented robust z over the tub, scaled so that -cfg.z is its threshold}.

    ``curves`` = {signal name: smoothed curve}, each judged at ``z_for(name)`` (default
    ``cfg.z_for``, the long scale). A frame is flagged when any signal is more than its
    z robust sigmas off the tub's typical value, the way corruption moves it: sharpness catches
    what reconstructs *too well* (film, haze, blur, a wall close-up), brightness a view filled
    by a wall or a hand, warmth and tint a view of another colour (a wooden or brick wall as bright as
    the floor), static structure drops on the lens, PCC what the CAE cannot reconstruct.
    """
    out = {}
    for name, curve in curves.items():
        zn = (z_for or cfg.z_for)(name)   # the floor keeps the smallest change that can flag at this z
        out[name] = robust_z(curve, cfg.floor(name) / zn, DIRECTIONS[name], reference) * (cfg.z / zn)
    return out


def fused_decision(curves, cfg: DecisionConfig, z_for=None):
    """Per-frame decision value of the fused signal: the lowest of ``fused_terms``."""
    return np.fmin.reduce(list(fused_terms(curves, cfg, z_for).values()))


def _base_names(decided_by):
    """The signal behind each frame's decision: "pcc@20" (the 1-s scale) counts as "pcc"."""
    return np.array([str(d).split("@")[0] for d in decided_by], dtype=object)


def _majority(names):
    """The most frequent of ``names`` (ties: the first in sort order)."""
    values, counts = np.unique(names, return_counts=True)
    return str(values[np.argmax(counts)])


def hold_unjudged(flags, decided_by, judged, segments, max_frames, ruled=None):
    """``flags`` with each run a static-structure signal (or the summed ``lens``) decided held on across
    the unjudged frames after it, per segment: while the view stands the static signals cannot look,
    and a drop or a film stays on the lens until something takes it off (much as the car's part keeps
    its last judged lens verdict). Only forward: when a corruption arrived during a stand before
    its run is not known. A hold stops at a judged frame, a frame a rule flags (``ruled``: the rule
    names it), the segment's edge, and after ``max_frames`` (a false run is not carried through a
    long crawl). Sharpness judges every frame, so its runs are not held. Returns the flags and
    ``decided_by``, the held frames named ``lens``."""
    out = np.asarray(flags, dtype=bool).copy()
    named = np.asarray(decided_by, dtype=object).copy()
    base = _base_names(decided_by)
    free = ~np.asarray(judged, dtype=bool)
    if ruled is not None:
        free &= ~np.asarray(ruled, dtype=bool)
    static = set(STATIC_SIGNALS + (LENS,))
    for seg in segments:
        lo, hi = seg.start, seg.stop
        for a, b in [(a + lo, b + lo) for a, b in runs(out[seg].copy())]:
            if _majority(base[a:b]) not in static:
                continue
            last, stop = b, min(hi, b + max_frames)
            while last < stop and free[last] and not out[last]:
                last += 1
            out[b:last] = True
            named[b:last] = LENS
    return out, named


def extend_runs(flags, near, segments, floor_z, decided_by=None, half=0.5, shrink=()):
    """Move each flagged run's edges to its stretch's edges: where ``near`` crosses half the run's level.

    A corrupted stretch whose signal is only a little past the threshold crosses it late and
    leaves it early (a centred median of W frames sees half clean frames at its ends). ``near``
    is {signal: its term on shorter medians} (less smear), or one such array; a run grows on the
    term of the signal that decided most of it (``decided_by``; "pcc@20" counts as "pcc"), so a
    drop stretch does not run on into a dark patch of clean track. A smoothed step is halfway
    between its two levels at the step, so the run grows while that term is below half its median
    over the run (full width at half maximum) - and never where it is within ``floor_z`` of
    normal, so a faint run does not spread into noise. Only flagged runs grow: no flag appears
    where there was none. Runs stop at the edges of segments.

    ``shrink``: signals whose runs also shrink to that half level, on a side they did not grow.
    A static-structure map is read over a centred window of frames, so it ramps up over the half
    window before a lens stretch begins; a strong lens signal crosses its threshold early on that
    ramp and its run would start (and end) up to half a window outside the stretch. Only frames
    one of those signals decided are taken off, and a run none of whose frames is beyond the half
    level keeps its frames (it shrinks to its core, never away)."""
    out = np.asarray(flags, dtype=bool).copy()
    terms = near if isinstance(near, dict) else {None: near}
    terms = {k: np.asarray(v, dtype=np.float64) for k, v in terms.items()}
    for seg in segments:
        f, part = out[seg].copy(), out[seg]          # part: a view, so growing it grows ``out``
        decided = None if decided_by is None else _base_names(decided_by[seg])
        here = {k: v[seg] for k, v in terms.items()}
        for a, b in runs(f):
            name = None
            if decided is not None and None not in terms:
                name = _majority(decided[a:b])
            nr = here.get(name)
            if nr is None:
                continue
            level = _half_level(nr[a:b], half, floor_z)
            with np.errstate(invalid="ignore"):
                beyond = nr < level
            start, stop = a, b
            while a > 0 and beyond[a - 1]:
                a -= 1
            while b < len(beyond) and beyond[b]:
                b += 1
            part[a:b] = True
            if name in shrink and beyond[start:stop].any():       # never past the run's own core
                if a == start:
                    while a < b and not beyond[a] and decided[a] in shrink:
                        part[a] = False
                        a += 1
                if b == stop:
                    while b > a and not beyond[b - 1] and decided[b - 1] in shrink:
                        part[b - 1] = False
                        b -= 1
            elif decided is not None and name not in shrink:
                _trim_ramps(part, decided, here, (a, b), (start, stop), shrink, half, floor_z)
    return out


#: the signals whose runs' edges snap to the step in their own per-frame values (``snap_edges``): the
#: level signals; the static-structure maps shrink to their half level instead (``SHRINKING_RUNS``)
SNAPPING_RUNS = ("pcc", "sharpness", "brightness", "warmth", "tint")


def snap_edges(flags, raw, decided_by, segments, reach, names=SNAPPING_RUNS, ruled=None):
    """``flags`` with each run's edge moved in to the step in the per-frame values (``raw``) of the
    signal that decided its edge frame, where that step lies within ``reach`` frames inside the edge.

    A centred median of a noisy signal does not keep a step where it is: next to a naturally blurry
    stretch the smoothed sharpness crosses its threshold up to half a window early. The step is the
    split that best explains the frames from ``reach`` outside the edge to ``2 * reach`` inside it as
    two levels (a mean shift's CUSUM statistic), the run's side the more anomalous; a frame goes only
    while its value is nearer the outside level, so a ramp keeps its half nearer the corrupted level.
    An edge with fewer scored frames outside it in its segment than half of ``reach``, and a run that
    overlaps or touches a frame a rule flags (``ruled``: a crash's wall comes and goes over a few
    frames), keep their edges. Only frames that signal decided go; a run never grows here."""
    out = np.asarray(flags, dtype=bool).copy()
    if reach < 1:
        return out
    base = _base_names(decided_by)
    ruled = np.zeros(len(out), bool) if ruled is None else np.asarray(ruled, dtype=bool)

    def split(x, k, first, last, sign):
        """How well a mean shift at k explains x[first:last] (the CUSUM statistic), in the run's direction."""
        left, right = x[first:k], x[k:last]
        left, right = left[np.isfinite(left)], right[np.isfinite(right)]
        if 2 * len(left) < reach or 2 * len(right) < reach:
            return -np.inf
        weight = math.sqrt(len(left) * len(right)) / (len(left) + len(right))
        return sign * (float(np.mean(left)) - float(np.mean(right))) * weight

    for seg in segments:
        lo, hi = seg.start, seg.stop
        for a, b in runs(out[seg].copy()):
            a, b = a + lo, b + lo
            if ruled[max(lo, a - 1):min(hi, b + 1)].any():
                continue
            for edge in ("start", "end"):
                name = base[a] if edge == "start" else base[b - 1]
                if name not in names or name not in raw or b - a < 2:
                    continue
                x = np.asarray(raw[name], dtype=np.float64)
                if edge == "start":       # the step lies in the run's first ``reach`` frames, or at its edge
                    ks, first, last = range(a, min(a + reach, b - 1) + 1), max(lo, a - reach), min(b, a + 2 * reach)
                    outside = x[first:a]
                else:
                    ks, first, last = range(max(b - reach, a + 1), b + 1), max(a, b - 2 * reach), min(hi, b + reach)
                    outside = x[b:last]
                outside = outside[np.isfinite(outside)]
                if 2 * len(outside) < reach:
                    continue              # a segment's edge: no outside level to step from
                if DIRECTIONS[name] == "both":
                    inside = x[a:b][np.isfinite(x[a:b])]
                    low = bool(inside.size) and np.median(inside) < np.median(outside)
                else:
                    low = DIRECTIONS[name] == "low"
                # the run's side is the right of a start, the left of an end
                sign = (1.0 if low else -1.0) * (1.0 if edge == "start" else -1.0)
                scores = [split(x, k, first, last, sign) for k in ks]
                if not np.isfinite(max(scores)):
                    continue
                k = list(ks)[int(np.argmax(scores))]
                if edge == "start":
                    levels = (np.nanmean(x[first:k]), np.nanmean(x[k:last]))       # (outside, inside)
                    while a < k and base[a] == name and abs(x[a] - levels[0]) < abs(x[a] - levels[1]):
                        out[a] = False
                        a += 1
                else:
                    levels = (np.nanmean(x[k:last]), np.nanmean(x[first:k]))
                    while b > k and base[b - 1] == name and abs(x[b - 1] - levels[0]) < abs(x[b - 1] - levels[1]):
                        out[b - 1] = False
                        b -= 1
    return out


def _half_level(term, half, floor_z):
    """Half a run's level on ``term`` (its median over the run), never within ``floor_z`` of normal."""
    inside = term[np.isfinite(term)]
    return min(half * float(np.median(inside)), -floor_z) if inside.size else -floor_z


def _trim_ramps(part, decided, terms, run, flagged, shrink, half, floor_z):
    """The edge frames of a run that a ``shrink`` signal decided while another signal decided most of
    it: its centred map ramps up before the stretch as well (film blurs the view and leaves static
    creases: the creases' map crosses first). On a side the run did not grow (``run`` against
    ``flagged``, its edges before growing), those frames go while that signal's own term is not
    beyond half its level over the flagged run; the frames the run's own signal decided stay, so the
    run never goes."""
    (a, b), (start, stop) = run, flagged
    levels = {}

    def ramp(k):
        name = decided[k]
        if name not in shrink or name not in terms:
            return False
        if name not in levels:
            levels[name] = _half_level(terms[name][start:stop], half, floor_z)
        return not terms[name][k] < levels[name]          # NaN: no term there, not beyond
    if a == start:
        while a < b and ramp(a):
            part[a] = False
            a += 1
    if b == stop:
        while b > a and ramp(b - 1):
            part[b - 1] = False
            b -= 1


def threshold(smoothed, cfg: DecisionConfig, reference=None):
    """The label-free threshold for one tub's smoothed curve (its typical values read off
    ``reference``, default all frames)."""
    med, sigma = robust_stats(smoothed, reference)
    if not np.isfinite(med):
        return float("nan")
    if cfg.rule == "margin":
        return med - cfg.margin
    return med - max(cfg.margin_floor, cfg.z_for("pcc") * sigma)


def lens_term(terms, cfg: DecisionConfig, judged=None, reference=None):
    """The lens signals' summed evidence as one more term, scaled so that -cfg.z is its threshold.

    A dirty lens moves its signals together: film lowers the sharpness *and* leaves static creases,
    drops leave static discs. On a busy tub each may stay inside its own spread, their sum does not,
    while clean driving moves them apart. The sum of their robust z (``terms`` at the long scale) is
    judged as a robust z of its own, over the frames where the static signals are judged. Its sigma is
    never taken below ``LENS_FLOOR`` (one signal's unit): on a calm tub whose signals each stay within
    their floors, a sum re-scaled by its own tiny spread would flag what no signal's floor lets flag."""
    names = cfg.lens_signals
    if not names or any(n not in terms for n in names):
        return None
    total = sum(terms[n] * (cfg.z_for(n) / cfg.z) for n in names)
    if judged is not None:
        total = np.where(judged, total, np.nan)
    return robust_z(total, LENS_FLOOR, "low", reference) * (cfg.z / cfg.lens_z)


def lens_judged(moving, segments, cfg: DecisionConfig):
    """Where the static-structure terms may flag, from the rules' ``moving`` mask.

    Lens-attached structure is told from the scene only while the scene moves: a car that stands
    still or creeps sees a still world, which the rules judge. A frame is judged where the view moved
    over most (``judged_share``) of its smoothing window: the median is then a moving frame's value,
    and one slow corner or short stop no longer blanks the 100 frames around it. A one-record blip (a
    throttle twitch, a jolt) does not mean the car stood: it is closed first."""
    return driving.steady(driving.close_gaps(moving, driving.PROGRESS_LAG * 2, segments), cfg.window, segments,
                          cfg.judged_share)


def _unjudged_static(terms, judged):
    """Blank the static-structure terms where the view did not move over the smoothing window."""
    for name in STATIC_SIGNALS + (LENS,):
        if name in terms:
            terms[name] = np.where(judged, terms[name], np.nan)


def driving_reference(ruled, window):
    """The frames a tub's typical signal values are read off: those no physical rule flags (a frozen
    camera repeats one value for minutes, a stopped car its own view; either squeezes the spread the
    rest is judged by). All frames when under ``window`` frames are left."""
    keep = ~np.asarray(ruled, dtype=bool)
    return keep if keep.sum() >= window else np.ones(len(keep), dtype=bool)


def driving_frames(result):
    """The frames a decided tub (``TubResult``) read its typical values off, as ``decide`` chose them
    (``rules["reference"]``, spread over every record of a thinned tub); all frames without rules."""
    reference = (result.rules or {}).get("reference")
    return np.ones(len(result.indexes), dtype=bool) if reference is None else np.asarray(reference, dtype=bool)


def decide(raw, segments, cfg: DecisionConfig, actions=None):
    """The whole decision for one tub, from raw per-frame signals (NaN = unscored).

    ``raw`` = {"pcc": array, and each of ``cfg.image_signals``}; ``actions`` = {"progress",
    "repeat", "throttle", and optionally "jitter", "unwritten" and "light"} per record (``onboard.driving.rule_masks``), for
    the physical rules.
    Returns the smoothed curves {name: curve}, the threshold on the smoothed PCC, the fused
    decision value (robust z; flag below -cfg.z), the short-scale curves, the signal or rule that
    decided each frame (e.g. "static", "pcc@20" for the 20-frame scale, "frozen"), the rules'
    masks and the 0/1 flags.
    """
    rules, judged = None, None
    if cfg.active_rules and actions is not None:
        masks, moving, profile, typical = driving.rule_masks(actions["progress"], actions["repeat"],
                                                            actions["throttle"], segments, cfg.rule_params(),
                                                            active=cfg.active_rules, jitter=actions.get("jitter"),
                                                            unwritten=actions.get("unwritten"),
                                                            light=actions.get("light"))
        step = float("nan")
        if actions.get("jitter") is not None:    # driving's change per frame: the car's dead-stop test
            step = driving.driving_progress(actions["jitter"], actions["throttle"], profile, cfg.stop_share)
        rules = {"masks": {r: masks[r] for r in cfg.active_rules}, "moving": moving,
                 "profile": profile.to_dict() if profile else None, "progress": typical, "jitter": step}
        judged = lens_judged(moving, segments, cfg)
        rules["judged"] = judged          # the car's calibration of the summed lens evidence counts these frames
    named, ruled, reference = None, None, None
    if rules is not None:
        named = driving.name_frames(rules["masks"], len(actions["progress"]))
        ruled = named != ""                  # the frames a rule flags: they keep the rule's name
        reference = rules["reference"] = driving_reference(ruled, cfg.window)
        # a frozen camera's repeats, a frame the camera left part unwritten: no view of the road, so no
        # signal smooths its neighbours with them (``driving.CAMERA_RULES``)
        unseen = np.zeros(len(ruled), dtype=bool)
        for rule in driving.CAMERA_RULES:
            unseen |= rules["masks"].get(rule, False)
        raw = {name: np.where(unseen, np.nan, v) for name, v in raw.items()}
    # fused: a segment shorter than the window is judged on the 1-s scale alone (``smooth_segments``),
    # unless the full segments hold fewer than a window of values the spread could be read off (a tub
    # of a few seconds; the long segments unreadable, a frozen camera or a rule's frames), or there is
    # no 1-s scale (``short_window`` 0): then its cut median is all that judges it
    ref = np.ones(len(raw["pcc"]), bool) if reference is None else reference
    full = cfg.signal == "fused" and bool(cfg.short_window) and sum(int(np.isfinite(raw["pcc"][s][ref[s]]).sum()) for s in segments
                                         if s.stop - s.start >= cfg.window) >= cfg.window
    smoothed = {name: smooth_segments(raw[name], segments, cfg.window, hold=name in cfg.hold_edges, full=full)
                for name in ("pcc",) + cfg.image_signals}
    thr = threshold(smoothed["pcc"], cfg, reference)
    decision, decided_by, short = None, None, None
    if cfg.signal == "fused":
        terms = fused_terms(smoothed, cfg, reference=reference)
        lens = lens_term(terms, cfg, judged, reference)
        if cfg.short_window:
            # A centred median of 100 erases any stretch shorter than 50 frames (a 2-s crash):
            # a 1-s median judged against a stricter z catches those; scaled so one threshold applies.
            short = {name: smooth_segments(raw[name], segments, cfg.short_window) for name in cfg.short_signals}
            terms.update(("%s@%d" % (k, cfg.short_window), v)     # "pcc@20": the 20-frame scale
                         for k, v in fused_terms(short, cfg, cfg.short_z_for, reference).items())
        if judged is not None:
            _unjudged_static(terms, judged)
        names = list(terms)
        stacked = np.vstack([terms[n] for n in names])
        decision = np.fmin.reduce(stacked, axis=0)
        # which signal decided each frame (the one furthest past its threshold), for the report
        decided_by = np.array(names, dtype=object)[np.argmin(np.where(np.isnan(stacked), np.inf, stacked), axis=0)]
        if lens is not None:
            # the summed evidence decides only where no signal alone is past its threshold: a run a
            # signal found keeps that signal's name, and its edges are read off that signal
            with np.errstate(invalid="ignore"):
                decided_by = np.where((lens < -cfg.z) & ~(decision < -cfg.z), LENS, decided_by).astype(object)
            decision = np.fmin(decision, lens)
    with np.errstate(invalid="ignore"):
        flags = decision < -cfg.z if cfg.signal == "fused" else smoothed["pcc"] < thr
        if cfg.signal == "fused" and cfg.extend_z:
            # each run's extent is read off shorter medians (less smear) of the signal that decided it
            near = fused_terms({name: smooth_segments(raw[name], segments, cfg.extend_window) for name in smoothed}, cfg,
                               reference=reference)
            near_lens = lens_term(near, cfg, judged, reference)
            if near_lens is not None:
                near[LENS] = near_lens
            if judged is not None:
                _unjudged_static(near, judged)       # a run never grows into frames where the view stood
            flags = extend_runs(flags, near, segments, cfg.extend_z, decided_by, shrink=SHRINKING_RUNS)
            flags = snap_edges(flags, raw, decided_by, segments, cfg.extend_window // 2, ruled=ruled)
        if cfg.signal == "fused" and judged is not None:
            flags, decided_by = hold_unjudged(flags, decided_by, judged, segments, cfg.window, ruled=ruled)
    if rules is not None:
        flags = flags | ruled
        decided_by = np.where(ruled, named, decided_by)
    return {"smoothed": smoothed, "threshold": thr, "decision": decision, "short": short,
            "decided_by": decided_by, "anomaly": flags.astype(np.int64), "rules": rules}
