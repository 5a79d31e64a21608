"""TubFrames: one tub's ordered frames as the detector reads them, and what is read off a set of them.

The detector's ``fit``, ``score_samples``, ``decision_function`` and
``predict`` take these: the decision needs the frames' order (median filters
run per gap-free stretch of ``_index``), which frames are usable, and the
throttle that drove the car (the physical rules). ``pipeline.load_tubs``
builds them from tub folders; ``TubFrames.from_array`` makes one of a plain
frame array (one gap-free stretch, every frame usable, no throttle).
"""
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import List

import numpy as np

from donkey_latref.contract import same_aspect
from donkey_latref.errors import LatrefError
from donkey_latref.offline.frame_cache import FrameCache
from donkey_latref.offline.tubs import TubIndex, segments

logger = logging.getLogger(__name__)


@dataclass
class TubFrames:
    index: TubIndex
    cache: FrameCache
    sidecar: Path = None
    rescored: frozenset = frozenset()   # _index of latref's own earlier soft-deletions: scored, never trained on

    @classmethod
    def from_array(cls, frames, name="frames"):
        """A tub of ``frames`` (uint8 N x H x W x 3 at the model's size) in driving order: one
        gap-free stretch, every frame usable, no throttle recorded."""
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.dtype != np.uint8:
            raise LatrefError("frames must be uint8 N x H x W x 3, got %s %s" % (frames.dtype, frames.shape))
        n = len(frames)
        nan = np.full(n, np.nan)
        index = TubIndex(path=Path(name), indexes=np.arange(n, dtype=np.int64), positions=np.arange(n),
                         images=[""] * n, angles=nan, throttles=nan)
        return cls(index, FrameCache(frames, np.ones(n, bool), {}, None, False))

    @property
    def usable(self):
        """Positions of the records to train and fit baselines on: live, with a usable frame, and not
        one latref soft-deleted before (a second `clean` must not learn the frames it removed)."""
        keep = self.index.live & self.cache.valid
        if self.rescored:
            keep &= ~np.isin(self.index.indexes, np.fromiter(self.rescored, dtype=np.int64))
        return np.flatnonzero(keep)


def as_tubs(X) -> List[TubFrames]:
    """``X`` as a list of TubFrames: a TubFrames, a list of them, or one frame array."""
    if isinstance(X, TubFrames):
        return [X]
    if isinstance(X, np.ndarray):
        return [TubFrames.from_array(X)]
    tubs = list(X)
    if not tubs or not all(isinstance(t, TubFrames) for t in tubs):
        raise LatrefError("fit takes TubFrames (pipeline.load_tubs) or one uint8 frame array")
    return tubs


def training_frames(tubs: List[TubFrames], per_tub_sample=0, seed=0):
    """The usable live frames of all tubs: the memory-mapped cache itself when one tub is wholly
    usable (a 2-hour tub is then paged in batch by batch, never copied), else a copy in RAM.
    ``per_tub_sample`` N: at most N frames of each tub (``per_tub_positions``), so one long tub
    does not drown the others in a fleet model."""
    if per_tub_sample:
        return np.concatenate([np.asarray(t.cache.frames[p]) for t, p in
                               zip(tubs, per_tub_positions(tubs, per_tub_sample, seed))])
    if len(tubs) == 1 and len(tubs[0].usable) == len(tubs[0].cache.frames):
        return tubs[0].cache.frames
    return np.concatenate([np.asarray(t.cache.frames[t.usable]) for t in tubs])


def per_tub_positions(tubs: List[TubFrames], n, seed=0):
    """Per tub, the record positions of its stratified training sample, in driving order: all its
    usable frames when it has at most ``n``, else ``n`` of them drawn without replacement (one RNG
    per tub from ``seed`` and the tub's place in the list: a tub's draw does not depend on the others)."""
    out = []
    for i, t in enumerate(tubs):
        usable = t.usable
        if len(usable) > n:
            usable = np.sort(np.random.RandomState([seed, i]).choice(usable, n, replace=False))
        out.append(usable)
    return out


def check_windows(tubs: List[TubFrames], cfg):
    """Refuse a tub with fewer scorable frames than the filter window - for every tub given, before
    any training or any write to a tub, not minutes later or after the tubs before it were changed."""
    from donkey_latref.offline import frame_rate
    from donkey_latref.onboard.driving import judge_every
    for t in tubs:
        n_scored = int((t.index.live & t.cache.valid).sum())
        rate = frame_rate.tub_rate(t.index) if cfg.signal == "fused" else float("nan")
        window, m = frame_rate.at_rate(cfg, rate).window, judge_every(rate)
        n_judged = n_scored
        if m > 1:                                             # a fast tub is judged on every m-th frame
            live = t.index.live
            n_judged = len(frame_rate.judged_records(segments(t.index.indexes[live]), t.cache.valid[live], m)[0])
        if n_judged < window:
            raise LatrefError("%s has %d scorable frames%s, fewer than the filter window %d%s; pass a smaller --window"
                              % (t.index.path, n_scored, " (%d judged at its %.0f Hz)" % (n_judged, rate)
                                 if m > 1 else "", window,
                                 " (%d at 20 Hz, scaled to its %.0f Hz)" % (cfg.window, rate) if window != cfg.window
                                 else ""))


def camera_size(tubs: List[TubFrames]):
    """'WxH' of the tubs' camera frames (the most common size over their usable frames), or None:
    what the car checks its camera against."""
    sizes = {}
    for t in tubs:
        if t.cache.source_size and all(t.cache.source_size):
            key = "%dx%d" % tuple(t.cache.source_size[:2])
            sizes[key] = sizes.get(key, 0) + len(t.usable)
    size = max(sizes, key=sizes.get) if sizes else None
    for t in tubs:
        if size and t.cache.source_size and all(t.cache.source_size) and \
                not same_aspect(t.cache.source_size, parse_wxh(size)):
            logger.warning("%s: its camera frames are %dx%d, another aspect ratio than the %s the model will ask "
                           "of the car's camera (the most common among the tubs); fit one model per camera",
                           t.index.path.name, t.cache.source_size[0], t.cache.source_size[1], size)
    return size


def camera_depth(tubs: List[TubFrames]):
    """3 for RGB cameras' tubs, 1 for a grayscale camera's (``IMAGE_DEPTH = 1``): what the car checks
    its camera against. One model sees one kind of camera: tubs of both are refused in one line."""
    return one_kind_of_camera([(t.index.path.name, t.cache.source_depth) for t in tubs])


def one_kind_of_camera(named_depths):
    """The one camera depth of [(tub name, depth)] (3 for none); LatrefError naming the tubs of each
    kind where both are there (a model, detector or pilot, is fitted on one kind of camera)."""
    depths = {}
    for name, depth in named_depths:
        depths.setdefault(int(depth), []).append(name)
    if len(depths) > 1:
        def names(group):
            return ", ".join(group[:3]) + (" and %d more" % (len(group) - 3) if len(group) > 3 else "")
        raise LatrefError("%s %s a grayscale camera's and %s an RGB camera's: one model sees one kind of camera, "
                          "fit one per camera" % (names(depths[1]), "is" if len(depths[1]) == 1 else "are",
                                                  names(depths[3])))
    return next(iter(depths), 3)


def parse_wxh(text):
    width, _, height = str(text).partition("x")
    return int(width), int(height)


def driven_throttles(index: TubIndex):
    """The throttle that drove the car on each record (NaN where none was recorded)."""
    t = index.drive_throttles
    return np.asarray(index.throttles if t is None else t, dtype=np.float64)
