"""The detection grid's datasets: real tubs with corruptions injected 10:1 in contiguous stretches.

Built once under ``OUT/data/<name>/`` from read-only source tubs via
``tub_subset.copy_subset`` (a ``dataset.json`` beside the tub copy holds the truth per
record and each stretch's look), so every method and seed reads the same frames:

* ``<tub>-plastic`` / ``<tub>-raindrop`` / ``<tub>-softdrop``: lens stretches longer than the
  filter window, each stretch its own ``corruptions.random_lens`` look;
* ``<tub>-wallhit``: several short crashes of 40-100 frames (2-5 s at 20 Hz):
  the view freezes and a blurred close-up wall of varied colour, texture, tilt
  and coverage fills it, approaching and backing off (``WallHit``);
* ``<tub>-frozen`` / ``<tub>-frozen_noisy``: a frozen camera, stretches of 1-10 s (20-200
  frames) where the image stops updating while the recorded actions go on
  (``FrozenCamera``): the same bytes repeated, or (``frozen_noisy``) the same image with fresh
  sensor noise of 1-3 gray levels on each frame, as another camera driver might deliver it;
* the profiles ``heldout``, ``heldout_b`` ... ``heldout_g`` inject the kinds of seven families written
  apart from the detector and from this module (lens kinds; lens kinds the targets name; crashes,
  frozen and blank cameras; camera glitches whose frames keep changing, four times), placed as the lens
  kinds', a wall hit's or a frozen camera's stretches;
* injected datasets exist for all four shared tubs; on a tub with labelled natural events
  (cups, yuki, tlz) the stretches are placed away from them and those events are judged as
  kind ``natural`` (a flag there is neither a hit nor a false event);
* ``cups-natural`` / ``yuki-natural``: records of cl3m3nt_cups_home (soft-deleted
  ones included) and yuki_carpet_dark; frame truth = the owner's deletions (weak labels),
  events = the tub's labelled natural events (``tests/data/events/<tub>.csv``, mapped
  onto the copy; reported, not tuned to);
* ``sim-*``: the simulator's corruption sessions, when its recording API exists;
* ``<tub>-<corruption>-d<k>`` (``draws`` > 1 adds k = 1 .. N-1): the same
  corruption drawn again - other stretches, other looks, another part of the
  source tub - so a result is not one look's luck.

``dataset_events`` gives each dataset's events for the event-level metrics: the injected
stretches (kind = the corruption), plus the ``clean`` events of the source tub's label file
that the copy holds; for a natural dataset every event of its tub's label file.
"""
import json
import logging
import os
import shutil
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from donkey_latref import defaults
from donkey_latref.errors import LatrefError
from donkey_latref.evaluation.heldout_corruptions import HELDOUT_KINDS
from donkey_latref.evaluation.heldout_events_c import HELDOUT_C_KINDS
from donkey_latref.evaluation.heldout_faults_e import HELDOUT_E_KINDS
from donkey_latref.evaluation.heldout_faults_f import HELDOUT_F_KINDS
from donkey_latref.evaluation.heldout_faults_g import HELDOUT_G_KINDS
from donkey_latref.evaluation.heldout_glitches_d import HELDOUT_D_KINDS
from donkey_latref.evaluation.heldout_lens_b import HELDOUT_B_KINDS
from donkey_latref.fsutil import read_json_object
from donkey_latref.runs import runs

logger = logging.getLogger(__name__)

#: 2: injected copies keep the owner's erased runs (deleted), so their two sides are not joined
BENCH_VERSION = 2
TUBS = {"office": "ccloud_office_wood", "tlz": "tlz_vinyl_blacktape", "cups": "cl3m3nt_cups_home",
        "yuki": "yuki_carpet_dark"}
#: the paper's corruptions (Table II)
CORRUPTIONS = ("wallhit", "plastic", "raindrop")
#: every injected kind of the real-tub datasets: the paper's, soft (out-of-focus) drops, a frozen camera
INJECTED = CORRUPTIONS + ("softdrop", "frozen", "frozen_noisy")
#: the lens kinds (``corruptions.LENS_KINDS``): stretches longer than the filter window
LENS = ("plastic", "raindrop", "softdrop")
#: lens kinds written apart from the detector and from ``corruptions`` (``heldout_corruptions``): the
#: ``heldout`` profile injects them, stretches placed as the lens kinds'; never used to choose a constant
HELDOUT = HELDOUT_KINDS
#: a second family written apart (``heldout_lens_b``), of the lens kinds the targets name - film, sharp
#: drops, soft drops - written after the default was frozen: the ``heldout_b`` profile injects them
HELDOUT_B = HELDOUT_B_KINDS
#: a third family written apart (``heldout_events_c``), of the camera and driving failures the targets name
#: - a crash the car keeps pushing into, a frozen camera, a blank one - written after the default was
#: frozen: the ``heldout_c`` profile injects them, stretches placed as a wall hit's or a frozen camera's
HELDOUT_C = HELDOUT_C_KINDS
#: a fourth family written apart (``heldout_glitches_d``), of camera glitches whose frames keep changing -
#: partial frames, interference bands, a lost sync - written after the default was frozen: the
#: ``heldout_d`` profile injects them, stretches placed as a frozen camera's
HELDOUT_D = HELDOUT_D_KINDS
#: a fifth (``heldout_faults_e``), of faults of the capture path (a CSI link, a USB webcam's MJPEG or YUYV
#: stream, the image processor), asked for after family D's results were read and written by a hand that
#: saw neither them nor the detector: the ``heldout_e`` profile injects them, placed as a frozen camera's
HELDOUT_E = HELDOUT_E_KINDS
#: a sixth (``heldout_faults_f``), of a WiFi camera's H.264 stream, a rolling shutter on a shaking mount, a
#: misconfigured capture pipeline and the sensor's electronics, written by a hand that saw neither the
#: detector nor the other families: the ``heldout_f`` profile injects them, placed as a frozen camera's
HELDOUT_F = HELDOUT_F_KINDS
#: a seventh (``heldout_faults_g``), of the car's power supply, its camera mount, heat and light, and the
#: capture software racing the drive loop, written by a hand that saw neither the detector nor the other
#: families: the ``heldout_g`` profile injects them, placed as a frozen camera's
HELDOUT_G = HELDOUT_G_KINDS
#: the lens families written apart: their kinds are injected as the lens kinds are
WRITTEN_APART_LENS = (HELDOUT, HELDOUT_B)
#: every family written apart, each a profile's kinds
WRITTEN_APART = WRITTEN_APART_LENS + (HELDOUT_C, HELDOUT_D, HELDOUT_E, HELDOUT_F, HELDOUT_G)
#: the kinds placed as a frozen camera's stretches (1-10 s, one of 1 s); the others not lens, as a wall hit's (2-5 s)
FROZEN_KINDS = ("frozen", "frozen_noisy", "frozen_c", "blank_c") + HELDOUT_D + HELDOUT_E + HELDOUT_F + HELDOUT_G
#: every kind injected into the real tubs, by any profile
ALL_INJECTED = INJECTED + HELDOUT + HELDOUT_B + HELDOUT_C + HELDOUT_D + HELDOUT_E + HELDOUT_F + HELDOUT_G
#: a frozen camera stretch: 1-10 s at 20 Hz; sensor noise of the noisy variant, gray levels (sigma)
FROZEN_LENGTHS = (20, 200)
FROZEN_NOISE = (1.0, 3.0)
#: the kind a source tub's labelled (non-clean) natural events take in an injected dataset
NATURAL = "natural"
WINDOW = defaults.WINDOW                    # the decision's median filter: stretches are placed by it


@dataclass(frozen=True)
class Profile:
    name: str
    n_clean: int
    n_corrupt: int
    epochs_lens: int
    epochs_wall: int
    start: int               # first live record of the source tub that is used
    natural_count: int       # records of cups_home (0 = all)
    data: str = ""           # the profile whose datasets (stretches, looks) it draws; "" = its own
    kinds: tuple = ()        # the injected kinds of its grid, on the real tubs only; () = the design grid

    def epochs(self, kind):
        return self.epochs_wall if kind == "wallhit" else self.epochs_lens


PROFILES = {
    # tests: one short stretch, one epoch
    "tiny": Profile("tiny", 360, 40, 1, 1, 2000, 400),
    # a 2-core CPU: about 2,400 frames per dataset, a few epochs
    "quick": Profile("quick", 2200, 220, 5, 4, 1000, 2420),
    # the quick profile's very datasets, trained longer: the paper's 10 wall-hit epochs, 30 lens epochs
    # (a third of its 100); checks that what the quick grid shows is not an under-training artefact
    "long": Profile("long", 2200, 220, 30, 10, 1000, 2420, data="quick"),
    # every injected kind on every shared tub on a shared 2-core CPU (docs/research/injected.md): the
    # quick profile (its 5 lens / 4 wall-hit epochs) cut to 1,320 frames a dataset, so that 24 cells fit in
    # about 30 minutes (with --threads 1)
    "injected": Profile("injected", 1200, 120, 5, 4, 1000, 2420),
    # the injected profile's sizes with the lens kinds written apart (``heldout_corruptions``): an
    # out-of-sample check of the lens signals on the four shared tubs
    "heldout": Profile("heldout", 1200, 120, 5, 4, 1000, 2420, kinds=HELDOUT),
    # the same sizes with the second family written apart (``heldout_lens_b``): film, drops, soft drops
    "heldout_b": Profile("heldout_b", 1200, 120, 5, 4, 1000, 2420, kinds=HELDOUT_B),
    # the same sizes with the third family written apart (``heldout_events_c``): crashes, frozen and blank cameras
    "heldout_c": Profile("heldout_c", 1200, 120, 5, 4, 1000, 2420, kinds=HELDOUT_C),
    # ... and with the fourth (``heldout_glitches_d``): partial frames, interference bands, a lost sync
    "heldout_d": Profile("heldout_d", 1200, 120, 5, 4, 1000, 2420, kinds=HELDOUT_D),
    # ... and with the fifth (``heldout_faults_e``): a CSI link's, a USB webcam's and an image processor's faults
    "heldout_e": Profile("heldout_e", 1200, 120, 5, 4, 1000, 2420, kinds=HELDOUT_E),
    # ... and with the sixth (``heldout_faults_f``): a WiFi stream's, a rolling shutter's, a pipeline's, a sensor's
    "heldout_f": Profile("heldout_f", 1200, 120, 5, 4, 1000, 2420, kinds=HELDOUT_F),
    # ... and with the seventh (``heldout_faults_g``): the car's power, its mount, heat and light, capture races
    "heldout_g": Profile("heldout_g", 1200, 120, 5, 4, 1000, 2420, kinds=HELDOUT_G),
    # the paper's setup (16,000 + 1,600 frames, 100 / 10 epochs) for a GPU machine; tubs with fewer
    # frames use all they have at the same 10:1 ratio
    "paper": Profile("paper", 16000, 1600, 100, 10, 0, 0),
}



@dataclass
class Dataset:
    name: str
    kind: str                 # wallhit / plastic / raindrop / natural
    tub: Path
    truth: np.ndarray         # bool per record position of the tub copy
    info: dict


NATURAL_KEYS = ("cups", "yuki")             # real tubs benchmarked on their labelled natural events
REAL_TUB_KEYS = ("office", "tlz") + NATURAL_KEYS   # real tubs the corruptions are injected into


def dataset_names(tubs_root=None, draws=1, kinds=()):
    """The grid's datasets; ``draws`` > 1 adds each real-tub corruption drawn again (``<name>-d<k>``).
    ``kinds`` (a profile's): those kinds on the real tubs alone; () = the design grid (every injected
    kind, the natural events, the simulator)."""
    injected = tuple(kinds) or INJECTED
    names = ["%s-%s" % (t, c) for t in REAL_TUB_KEYS for c in injected]
    extra = ["%s-%s-d%d" % (t, c, k) for k in range(1, int(draws)) for t in REAL_TUB_KEYS for c in injected]
    if kinds:
        return names + extra
    return names + ["%s-natural" % t for t in NATURAL_KEYS] + ["sim-%s" % c for c in CORRUPTIONS] + extra


def split_name(name):
    """'office-raindrop-d2' -> ('office', 'raindrop', 2); a name without a draw suffix is draw 0."""
    parts = name.split("-")
    draw = 0
    if len(parts) == 3 and parts[2][:1] == "d" and parts[2][1:].isdigit():
        draw = int(parts[2][1:])
        parts = parts[:2]
    return parts[0], "-".join(parts[1:]), draw


def base_name(name):
    """The dataset a draw was drawn from: 'office-raindrop-d2' -> 'office-raindrop'."""
    src, kind, _ = split_name(name)
    return "%s-%s" % (src, kind)


def select(names, wanted, what, key=None):
    """Names matching ``wanted`` (exact names or prefixes like 'office'); LatrefError on an unknown one.

    ``key`` maps a name to what prefixes and suffixes are matched against (datasets: the name
    without its draw, so 'raindrop' or 'office-raindrop' also select every draw of it)."""
    if not wanted:
        return list(names)
    key = key or (lambda n: n)
    out = []
    for w in wanted:
        # an exact name means that one ("latref", not also "latref-central"); else a prefix or suffix
        hit = [n for n in names if n == w or key(n) == w] or \
            [n for n in names if key(n).startswith(w + "-") or key(n).endswith("-" + w)]
        if not hit:
            raise LatrefError("unknown %s %r; choose from %s" % (what, w, ", ".join(names)))
        out += [n for n in hit if n not in out]
    return [n for n in names if n in out]


def _rng(*keys):
    return np.random.default_rng([zlib.crc32(str(k).encode()) for k in keys])


def stretch_lengths(kind, n_corrupt, rng):
    """Lens stretches > WINDOW frames (about 110 each); crashes of 40-100 frames; frozen stretches
    of ``FROZEN_LENGTHS`` (1-10 s), one of them as short as the range allows."""
    if kind in LENS or any(kind in family for family in WRITTEN_APART_LENS):
        k = max(1, n_corrupt // (WINDOW + 10))
        base = [n_corrupt // k] * k
        for i in range(n_corrupt - sum(base)):
            base[i] += 1
        return base
    frozen = kind in FROZEN_KINDS
    k = max(1, int(round(n_corrupt / (70.0 if frozen else 65.0))))
    lengths = [n_corrupt // k] * k
    for i in range(n_corrupt - sum(lengths)):
        lengths[i] += 1
    lo, hi = FROZEN_LENGTHS if frozen else (40, 100)
    for _ in range(20 * k):  # jitter while keeping the total and the 2-5 s bounds
        i, j = rng.integers(0, k, 2)
        d = int(rng.integers(1, 30))
        if i != j and lengths[i] - d >= lo and lengths[j] + d <= hi:
            lengths[i] -= d
            lengths[j] += d
    if frozen and k > 1:             # the shortest freeze (1 s) a rule must still see whole
        i = int(np.argmin(lengths))
        spare, lengths[i] = lengths[i] - lo, lo
        others = [j for j in range(k) if j != i]
        for n in range(spare):
            lengths[others[n % len(others)]] += 1
    return lengths


def place_stretches(n, lengths, rng, gap=WINDOW):
    """Start positions of non-overlapping stretches, at least ``gap`` clean frames apart and from the ends."""
    free = n - sum(lengths)
    k = len(lengths)
    gap = min(gap, free // (k + 1))
    w = rng.uniform(0.2, 1.0, k + 1)
    gaps = gap + np.floor(w / w.sum() * (free - (k + 1) * gap)).astype(int)
    order = rng.permutation(k)
    starts, pos = [], 0
    for i in range(k):
        pos += int(gaps[i])
        starts.append(pos)
        pos += lengths[order[i]]
    return [(s, s + lengths[order[i]]) for i, s in enumerate(starts)]


def place_away(n, lengths, rng, forbidden, gap=WINDOW):
    """``place_stretches`` that keeps the stretches off ``forbidden`` positions (a tub's natural
    events): the plain placement when it already does (so a tub without events gets the same
    stretches as before), else one stretch after the other at a random free start, at least
    ``gap`` frames from every event and other stretch (the gap halved until they fit)."""
    forbidden = np.asarray(forbidden, bool)
    spans = place_stretches(n, lengths, rng, gap)

    def clear(a, b, g, taken):
        lo, hi = max(0, a - g), min(n, b + g)
        return not forbidden[lo:hi].any() and not taken[lo:hi].any()
    if not forbidden.any() or all(clear(a, b, min(gap, 20), np.zeros(n, bool)) for a, b in spans):
        return spans
    g = gap
    while g >= 1:
        taken, out = np.zeros(n, bool), []
        for i in rng.permutation(len(lengths)):
            L = lengths[i]
            ok = [s for s in range(g, n - L - g + 1) if clear(s, s + L, g, taken)]
            if not ok:
                break
            s = int(ok[int(rng.integers(len(ok)))])
            taken[s:s + L] = True
            out.append((s, s + L))
        else:
            return sorted(out)
        g //= 2
    raise LatrefError("no room for %d stretches of %s frames away from the tub's %d event frames"
                      % (len(lengths), lengths, int(forbidden.sum())))


class WallHit(object):
    """One crash: the car stops against a wall; a blurred close-up wall fills most of the view.

    Varied per crash (``seed``): wall colour and texture, edge tilt, how much of the view it
    covers, how fast the car closes in and backs off, camera shake and auto-exposure.
    """
    PALETTE = [(205, 195, 175), (235, 235, 230), (120, 120, 125), (95, 70, 50), (40, 40, 45),
               (170, 140, 100), (150, 170, 185), (190, 80, 60)]

    def __init__(self, length, seed=0):
        rng = np.random.default_rng([int(seed), 4242])
        self.length = int(length)
        self.colour = np.array(self.PALETTE[int(rng.integers(len(self.PALETTE)))], np.float32)
        self.colour += rng.uniform(-15, 15, 3).astype(np.float32)
        self.tilt = float(rng.uniform(-0.35, 0.35))            # edge slope
        self.cover = float(rng.uniform(0.7, 1.0))              # final fraction of the height covered
        self.ramp_in = int(rng.integers(2, 8))
        self.ramp_out = int(rng.integers(3, 12))
        self.grain = float(rng.uniform(4, 18))
        self.texture_seed = int(rng.integers(1 << 30))
        self.gain = float(rng.uniform(0.85, 1.25))
        self.shake = float(rng.uniform(0.3, 2.0))
        self._tex = {}

    def _texture(self, h, w):
        if (h, w) not in self._tex:
            rng = np.random.default_rng(self.texture_seed)
            coarse = cv2.resize(rng.standard_normal((6, 8)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
            fine = rng.standard_normal((h, w)).astype(np.float32)
            tex = self.colour[None, None, :] * (1 + 0.08 * coarse[..., None]) + self.grain * fine[..., None]
            shade = np.linspace(0.85, 1.1, h, dtype=np.float32)[:, None, None]   # the car's shadow at the bottom
            self._tex[(h, w)] = cv2.GaussianBlur(tex * shade, (0, 0), max(1.0, w / 80.0))
        return self._tex[(h, w)]

    def apply(self, frozen, t):
        """Frame ``t`` (0..length-1) of the crash, ``frozen`` = the last frame before impact."""
        h, w = frozen.shape[:2]
        rng = np.random.default_rng([self.texture_seed, t])
        progress = min(1.0, (t + 1) / self.ramp_in, (self.length - t) / self.ramp_out)
        cover = self.cover * (0.35 + 0.65 * max(progress, 0.0))
        dx, dy = rng.normal(0, self.shake, 2)
        M = np.float32([[1, 0, dx], [0, 1, dy]])
        scene = cv2.warpAffine(frozen, M, (w, h), borderMode=cv2.BORDER_REFLECT).astype(np.float32)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        edge = h * (1 - cover) + self.tilt * (xx - w / 2)
        alpha = np.clip((yy - edge) / max(2.0, h / 30.0), 0, 1)[..., None]
        out = scene * (1 - alpha) + self._texture(h, w) * alpha
        out = out * self.gain * (1 + rng.normal(0, 0.02)) + rng.normal(0, 2.0, out.shape)
        return np.clip(out, 0, 255).astype(np.uint8)


class FrozenCamera(object):
    """A camera that stops updating: every frame of the stretch is its first frame again.

    ``noise`` = 0: the very same image (the tub holds the same bytes); > 0: the same image with
    fresh Gaussian sensor noise of that sigma (gray levels) on each frame, as a driver that
    re-delivers a stale buffer through a noisy pipeline might. The recorded actions are not
    touched: the car drives on blind.
    """

    def __init__(self, length, noise=0.0, seed=0):
        if float(noise) < 0:
            raise LatrefError("frozen camera noise must be >= 0, got %g" % noise)
        self.length = int(length)
        self.noise = float(noise)
        self.seed = int(seed)

    def apply(self, frozen, t):
        """Frame ``t`` (0..length-1) of the stretch, ``frozen`` = its first frame (uint8 HxWx3)."""
        if not self.noise:
            return frozen
        rng = np.random.default_rng([self.seed, 777, int(t)])
        out = frozen.astype(np.float32) + rng.normal(0.0, self.noise, frozen.shape).astype(np.float32)
        return np.clip(np.round(out), 0, 255).astype(np.uint8)

    def __repr__(self):
        return "FrozenCamera(length=%d, noise=%.2f, seed=%d)" % (self.length, self.noise, self.seed)


class _InBGR(object):
    """Families C to G draw on OpenCV's BGR frames; ``copy_subset`` hands RGB ones: converted both ways here."""

    def __init__(self, event):
        self.event = event

    def apply(self, frame, t):
        bgr = self.event.apply(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), t)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def __repr__(self):
        return repr(self.event)


def _corrupting_transform(kind, stretches, seed):
    """``copy_subset`` transform that corrupts the frames inside ``stretches``."""
    from donkey_latref.evaluation.corruptions import random_lens
    from donkey_latref.evaluation.heldout_corruptions import random_heldout
    from donkey_latref.evaluation.heldout_events_c import random_event_c
    from donkey_latref.evaluation.heldout_faults_e import random_fault_e
    from donkey_latref.evaluation.heldout_faults_f import random_fault_f
    from donkey_latref.evaluation.heldout_faults_g import random_fault_g
    from donkey_latref.evaluation.heldout_glitches_d import random_glitch_d
    from donkey_latref.evaluation.heldout_lens_b import random_lens_b
    starts = {a: (i, a, b) for i, (a, b) in enumerate(stretches)}
    state = {"cur": None}
    looks = []

    def transform(k, frame):
        if k in starts:
            i, a, b = starts[k]
            sseed = seed * 1000 + i
            if kind == "wallhit":
                state["cur"] = (a, b, WallHit(b - a, sseed), frame.copy())
            elif kind in ("frozen", "frozen_noisy"):
                noise = _rng("frozen-noise", sseed).uniform(*FROZEN_NOISE) if kind == "frozen_noisy" else 0.0
                state["cur"] = (a, b, FrozenCamera(b - a, noise, sseed), frame.copy())
            elif kind in HELDOUT:
                state["cur"] = (a, b, random_heldout(kind, sseed), None)
            elif kind in HELDOUT_B:
                state["cur"] = (a, b, random_lens_b(kind, sseed), None)
            elif kind in HELDOUT_C:               # it keeps what it needs of the frames it is handed
                state["cur"] = (a, b, _InBGR(random_event_c(kind, sseed, b - a)), None)
            elif kind in HELDOUT_D:               # as family C: it keeps the frames it was handed
                state["cur"] = (a, b, _InBGR(random_glitch_d(kind, sseed, b - a)), None)
            elif kind in HELDOUT_E:
                state["cur"] = (a, b, _InBGR(random_fault_e(kind, sseed, b - a)), None)
            elif kind in HELDOUT_F:
                state["cur"] = (a, b, _InBGR(random_fault_f(kind, sseed, b - a)), None)
            elif kind in HELDOUT_G:
                state["cur"] = (a, b, _InBGR(random_fault_g(kind, sseed, b - a)), None)
            else:
                state["cur"] = (a, b, random_lens(kind, sseed), None)
            looks.append({"start": a, "end": b, "look": repr(state["cur"][2]) if kind != "wallhit"
                          else "WallHit(seed=%d, cover=%.2f, tilt=%.2f)" % (sseed, state["cur"][2].cover,
                                                                           state["cur"][2].tilt)})
        cur = state["cur"]
        if cur is None or not (cur[0] <= k < cur[1]):
            return frame
        a, b, effect, frozen = cur
        return effect.apply(frozen, k - a) if frozen is not None else effect.apply(frame, k - a)
    return transform, looks


def write_json(path, obj):
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=_jsonable))
    os.replace(tmp, path)


def _jsonable(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o).__name__)


def build_dataset(name, profile: Profile, out: Path, tubs_root: Path):
    """Build (or reuse) one dataset; returns a Dataset, or a dict {'skipped': reason}."""
    from donkey_latref.evaluation.tub_subset import copy_subset
    from donkey_latref.offline.tubs import open_tub, segments
    home = out / "data" / name
    meta_path = home / "dataset.json"
    meta = read_json_object(meta_path) if meta_path.is_file() else None
    if meta is not None and meta.get("skipped"):
        return meta
    current = meta is not None and meta.get("bench_version", 1) == BENCH_VERSION
    if current and "kind" in meta and isinstance(meta.get("truth"), list):
        return Dataset(name, meta["kind"], home / "tub", np.asarray(meta["truth"], bool), meta)
    if meta is not None and not current:
        logger.info("%s was built by an older bench (version %s); building it again", name,
                    meta.get("bench_version", 1))
    elif meta_path.is_file():
        logger.warning("%s is damaged; building the dataset again", meta_path)
    if home.exists():
        shutil.rmtree(home)  # a half-built dataset from an interrupted run (the bench's own folder)
    src_key, kind, draw = split_name(name)
    if src_key == "sim":
        return _build_sim(name, kind, profile, home)
    src = Path(tubs_root) / TUBS[src_key]
    if not src.is_dir():
        raise LatrefError("source tub %s is missing; pass --tubs DIR (the folder holding %s)" % (src, TUBS[src_key]))
    index = open_tub(src)
    home.mkdir(parents=True)
    t0 = time.perf_counter()
    if kind == "natural":
        positions = np.arange(len(index))
        count = profile.natural_count or len(positions)
        start = min(profile.start, max(len(positions) - count, 0))
        sel = positions[start:start + count]
        deleted = np.fromiter(index.deleted, dtype=np.int64) if index.deleted else np.zeros(0, np.int64)
        truth = np.isin(index.indexes[sel], deleted)
        copy_subset(src, home / "tub", start=start, count=len(sel), live_only=False)
        meta = {"kind": kind, "source": str(src), "start": int(start), "n": int(len(sel)),
                "truth": truth.astype(int).tolist(), "stretches": [], "weak_labels": "owner soft-deletions",
                "source_indexes": index.indexes[sel].tolist()}
    else:
        n_live = int(index.live.sum())
        n_total = profile.n_clean + profile.n_corrupt
        if n_total > n_live - profile.start:   # keep 10:1 on what the tub has
            n_total = n_live - profile.start
        n_corrupt = int(round(n_total / 11.0))
        # a draw reads another part of the tub (wrapping round it) with its own stretches and looks
        start = profile.start if not draw else (profile.start + draw * n_total) % max(n_live - n_total, 1)
        rng = _rng(profile.data or profile.name, name)
        lengths = stretch_lengths(kind, n_corrupt, rng)
        live_rows = np.flatnonzero(index.live)[start:start + n_total]
        # a stretch lies in one stretch of recording: off the natural events and never across a run
        # the owner erased (a crash does not go on through 5 s that are not there)
        seams = np.zeros(n_total, bool)
        pieces = segments(live_rows)              # gap-free runs of records: the cuts lie between them
        for before, after in zip(pieces[:-1], pieces[1:]):
            seams[before.stop - 1] = seams[after.start] = True
        stretches = place_away(n_total, lengths, rng, natural_mask(src, index.indexes[live_rows]) | seams)
        transform, looks = _corrupting_transform(kind, stretches, zlib.crc32(name.encode()) % 10000)
        # the owner's erased runs stay in the copy, deleted: its live records are not joined across them
        copy_subset(src, home / "tub", start=start, count=n_total, transform=transform, keep_deleted=True)
        rows = np.arange(live_rows[0], live_rows[-1] + 1)
        live = np.isin(rows, live_rows)
        truth = np.zeros(len(rows), bool)
        for a, b in stretches:                   # stretches count live records (the transform's positions)
            truth[np.flatnonzero(live)[a:b]] = True
        meta = {"kind": kind, "source": str(src), "start": int(start), "n": n_total, "draw": draw,
                "truth": truth.astype(int).tolist(), "stretches": looks,
                "deleted": np.flatnonzero(~live).tolist(), "source_indexes": index.indexes[rows].tolist()}
    meta.update(name=name, profile=profile.name, seconds=round(time.perf_counter() - t0, 1),
                bench_version=BENCH_VERSION)
    write_json(meta_path, meta)
    return Dataset(name, kind, home / "tub", truth, meta)


def _build_sim(name, kind, profile, home):
    """The simulator's corruption session (``sim.recorder.record_session``), if it is in this tree."""
    try:
        from donkey_latref.evaluation.sim.recorder import read_truth, record_session
    except ImportError as exc:
        return {"skipped": "the simulator's record_session API is not importable here (%s)" % exc}
    from donkey_latref.offline.tubs import open_tub
    t0 = time.perf_counter()
    n_total = profile.n_clean + profile.n_corrupt
    home.mkdir(parents=True)
    record_session(str(home / "tub"), frames=int(n_total), corruption={"wallhit": "collision"}.get(kind, kind),
                   ratio=profile.n_corrupt / float(n_total), seed=0)
    table = read_truth(home / "tub")
    index = open_tub(home / "tub")
    label = dict(zip(table["_index"].astype(int), table["label"].astype(int)))
    truth = np.array([label.get(int(i), 0) == 1 for i in index.indexes], bool)
    meta = {"kind": kind, "source": "simulator record_session(seed=0)", "start": 0, "n": int(len(truth)),
            "truth": truth.astype(int).tolist(), "stretches": [[int(a), int(b)] for a, b in runs(truth)],
            "name": name, "profile": profile.name, "seconds": round(time.perf_counter() - t0, 1),
            "bench_version": BENCH_VERSION}
    write_json(home / "dataset.json", meta)
    return Dataset(name, kind, home / "tub", truth, meta)


def default_tubs_root():
    env = os.environ.get("LATREF_SHARED_TUBS")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parents[2] / ".." / "shared" / "tubs"
    return here.resolve() if here.is_dir() else Path("../shared/tubs").resolve()


#: a pixel counts as changed by a corruption when its gray level at model size moves more than this
VISIBLE_LEVELS = 12


def stretch_visibility(home: Path, step=5):
    """How much of the frame each corrupted stretch changes: the median over its frames (every ``step``-th)
    of the fraction of pixels whose gray level at model size moved > VISIBLE_LEVELS from the clean frame.

    Real-tub datasets only (the clean frame is the source tub's same record); cached in
    ``visibility.json`` beside the dataset. It tells an invisible corruption from a missed one.
    """
    import cv2
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.tubs import open_tub
    cache = home / "visibility.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    meta = json.loads((home / "dataset.json").read_text())
    if not meta.get("stretches") or not meta.get("source") or not Path(meta["source"]).is_dir():
        return None
    contract = FrameContract()
    src, dst = open_tub(meta["source"]), open_tub(home / "tub")
    src_images = [src.images[i] for i in np.flatnonzero(src.live)][meta["start"]:meta["start"] + meta["n"]]
    dst_images = [dst.images[i] for i in np.flatnonzero(dst.live)]    # stretches count live records

    def gray(path):
        img = cv2.imread(str(path))
        if img is None:
            return None
        return cv2.cvtColor(contract.resize(cv2.cvtColor(img, cv2.COLOR_BGR2RGB)), cv2.COLOR_RGB2GRAY).astype(np.int16)
    out = []
    for st in meta["stretches"]:
        fractions = []
        for k in range(st["start"], st["end"], step):
            dirty, clean = gray(dst_images[k]), gray(src_images[k])
            if dirty is not None and clean is not None:     # an unreadable frame is left out, not fatal
                fractions.append(float(np.mean(np.abs(dirty - clean) > VISIBLE_LEVELS)))
        out.append(float(np.median(fractions)) if fractions else float("nan"))
    write_json(cache, out)
    return out


# -- events ---------------------------------------------------------------------------------
#: frames around an event where a flag is not a false one (events.evaluate's margin)
EVENT_MARGIN = 10


def events_dir():
    """Where the shared tubs' label files are: ``$LATREF_EVENTS_DIR`` or the project's tests/data/events."""
    env = os.environ.get("LATREF_EVENTS_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "tests" / "data" / "events"


def source_indexes(meta):
    """The source tub's ``_index`` of each record of a dataset's copy (None for the simulator's)."""
    if "source_indexes" in meta:
        return np.asarray(meta["source_indexes"], np.int64)
    src = Path(str(meta.get("source", "")))
    if not src.is_dir():
        return None
    from donkey_latref.offline.tubs import open_tub
    index = open_tub(src)              # a dataset built before its meta kept them: the same selection again
    positions = np.arange(len(index)) if meta["kind"] == "natural" else np.flatnonzero(index.live)
    return index.indexes[positions[int(meta["start"]):int(meta["start"]) + int(meta["n"])]]


def map_events(events, src_indexes):
    """Events of a source tub onto a copy whose record k is the source's ``src_indexes[k]``: each
    becomes the copy's records it holds (first..last of them); one the copy does not hold is dropped."""
    from donkey_latref.events import Event
    src = np.asarray(src_indexes, np.int64)
    out = []
    for e in events:
        k = np.flatnonzero((src >= e.first) & (src <= e.last))
        if k.size:
            out.append(Event(int(k[0]), int(k[-1]), e.kind, e.source, e.note))
    return out


def natural_mask(src, src_indexes):
    """Per record of a copy (record k = the source's ``src_indexes[k]``): inside a labelled, non-clean
    natural event of the source tub (``tests/data/events/<tub>.csv``; all False without a file)."""
    from donkey_latref.events import CLEAN, read_events
    src_indexes = np.asarray(src_indexes, np.int64)
    mask = np.zeros(len(src_indexes), bool)
    label_file = events_dir() / ("%s.csv" % Path(str(src)).name)
    if label_file.is_file():
        for e in read_events(label_file):
            if e.kind != CLEAN:
                mask |= (src_indexes >= e.first) & (src_indexes <= e.last)
    return mask


_EVENTS = {}


def dataset_events(ds: "Dataset"):
    """The events a dataset's flags are judged against (in the copy's ``_index`` = record position)."""
    from donkey_latref.events import CLEAN, events_from_mask, read_events
    key = (ds.name, str(ds.tub))
    if key in _EVENTS:
        return _EVENTS[key]
    injected = ds.kind != "natural"
    live = np.ones(len(ds.truth), bool)
    live[np.asarray(ds.info.get("deleted", []), np.int64)] = False     # the owner's erased runs in the copy
    events = events_from_mask(np.flatnonzero(live), ds.truth[live], ds.kind, "label", "injected") if injected else []
    label_file = events_dir() / ("%s.csv" % Path(str(ds.info.get("source", ""))).name)
    src = source_indexes(ds.info) if label_file.is_file() else None
    if src is not None:
        # onto the copy's live records only: an owner's erased run, deleted in the copy too, is no event there
        mapped = map_events(read_events(label_file), np.where(live, src, -1) if len(src) == len(live) else src)
        if injected:
            # the source's rare-but-normal scenes the copy keeps clean, and its natural events as
            # kind "natural": flagging those is neither a hit on the injected kind nor a false event
            near = np.convolve(ds.truth.astype(float), np.ones(2 * EVENT_MARGIN + 1), mode="same") > 0
            from donkey_latref.events import Event
            mapped = [e for e in mapped if e.kind == CLEAN and not near[e.first:e.last + 1].any()] + \
                [Event(e.first, e.last, NATURAL, e.source, "%s: %s" % (e.kind, e.note)) for e in mapped
                 if e.kind != CLEAN]
        events += mapped
    _EVENTS[key] = events
    return events
