"""The image signals beside the PCC (sharpness, brightness, static structure), over whole tubs.

The car computes the very same numbers: both run ``onboard.image_signals``,
frame by frame in driving order, one extractor per gap-free segment (the
static-structure signal remembers the last frames, and a gap in ``_index`` is
a cut in time). docs/method.md says what each signal catches.
"""
import numpy as np

from donkey_latref.onboard.image_signals import (IMAGE_SIGNALS, STATIC_WINDOW, STATIC_SIGNALS, FrameSignals,
                                                 frame_sharpness)

#: at most this many static-structure maps go into the baseline's per-pixel median (32 MB at 64x64)
BASELINE_MAPS = 2000


def usable_groups(segments, usable):
    """Slices over the usable records (``usable``: a mask over the live records) that are gap-free in
    time: ``segments`` (of the live records) with the unreadable frames simply left out, so a hole
    never cuts the static-structure memory or leaves a short segment judged on its own."""
    ends = np.cumsum(np.asarray(usable, dtype=np.int64))
    out = []
    for seg in segments:
        a = int(ends[seg.start - 1]) if seg.start else 0
        b = int(ends[seg.stop - 1]) if seg.stop else 0
        if b > a:
            out.append(slice(a, b))
    return out


#: the physical rules' inputs per frame that ``motion_signals`` computes (the throttle is read off the tub)
RULE_INPUTS = ("progress", "repeat", "jitter", "unwritten", "light")


def motion_signals(frames, positions, groups, chunk=4096):
    """{progress, repeat, jitter, unwritten, light} over ``positions``: ``onboard.driving.view_progress`` to the
    position ``PROGRESS_LAG`` earlier within its group (NaN before that), ``repeat_motion`` to the
    ``RING`` previous positions whatever the gap (NaN for the first), ``view_progress`` to the previous
    position within its group (NaN for a group's first), ``unwritten_share`` and ``light_level``: the
    physical rules' inputs, computed as the car computes them."""
    import cv2
    from donkey_latref.onboard.driving import (PROGRESS_LAG, light_level, normalised_view, remember, repeat_motion,
                                               unwritten_share, view_progress)
    n = len(positions)
    repeat, progress, jitter = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    unwritten, light = np.full(n, np.nan), np.full(n, np.nan)
    start_of = np.zeros(n, dtype=np.int64)
    for g in groups:
        start_of[g] = g.start
    grays, views = [], {}
    for s in range(0, n, chunk):
        block = np.asarray(frames[positions[s:s + chunk]])
        for k, frame in enumerate(block):
            i = s + k
            gray = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
            repeat[i] = repeat_motion(grays, gray)
            unwritten[i] = unwritten_share(gray)
            light[i] = light_level(gray)
            grays = remember(grays, gray)
            views[i] = normalised_view(gray)
            views.pop(i - PROGRESS_LAG - 1, None)
            if i - 1 >= start_of[i]:
                jitter[i] = view_progress(views[i - 1], views[i])
            if i - PROGRESS_LAG >= start_of[i]:
                progress[i] = view_progress(views[i - PROGRESS_LAG], views[i])
    return dict(zip(RULE_INPUTS, (progress, repeat, jitter, unwritten, light)))


def sharpness(frames_u8):
    """log variance of the Laplacian of each frame's gray image, at model size."""
    return np.array([frame_sharpness(f) for f in frames_u8], dtype=np.float64)


def image_signals(frames, positions, segments, static_baseline=None, static_window=STATIC_WINDOW, chunk=4096,
                  centred=True, static=True, spots=True, spots_window=None, spots_baseline=None):
    """{signal: array over ``positions``} for frames read in order from ``frames`` (a memory map is fine).

    ``segments``: slices of ``positions`` that are gap-free in time; the static-structure
    memory restarts at each. NaN where a signal is unknown (no baseline yet).

    ``centred``: the static-structure value of a window of frames belongs to the frame at
    its centre, as the offline median filter is centred: offline, frame t gets the value
    the car computes at t + window // 2 (the last frames of a segment keep its last
    value). False gives the car's own trailing values. Measured on the detection grid:
    the same recall, and the flags no longer trail a drop stretch by half a window
    (precision 0.96 -> 1.00 office, 0.89 -> 0.96 tlz; docs/research/).

    ``static``: False skips the static-structure maps (``static`` and ``spots`` all NaN);
    ``spots``: False skips only the spots (a model calibrated before they existed);
    ``spots_window`` / ``spots_baseline``: the spots' own static map (``FrameSignals``), each
    centred on its own window.
    """
    out = {name: np.full(len(positions), np.nan) for name in IMAGE_SIGNALS}
    for seg in segments:
        extract = FrameSignals(static_baseline=static_baseline, static_window=static_window, static=static,
                               spots=spots, spots_window=spots_window, spots_baseline=spots_baseline)
        idx = np.arange(len(positions))[seg]
        for s in range(0, len(idx), chunk):
            rows = idx[s:s + chunk]
            block = np.asarray(frames[positions[rows]])
            for i, frame in zip(rows, block):
                for name, value in extract(frame).items():
                    out[name][i] = value
        if centred:
            windows = {"static": static_window, "spots": spots_window or static_window}
            for name in STATIC_SIGNALS:
                lag = windows[name] // 2
                if len(idx) > lag:
                    trailing = out[name][idx]
                    out[name][idx] = np.concatenate([trailing[lag:], np.full(lag, trailing[-1])])
    return out


def static_baseline(frames, positions, segments, static_window=STATIC_WINDOW, max_maps=BASELINE_MAPS):
    """The track's usual static-structure map: per-pixel median over (a regular sample of) the frames.

    The horizon, the car's bumper and slow far-away scenery are always still; the
    static signal is the excess over this map. A median, so a lens stretch of a few
    percent of the tub does not become part of "usual".
    """
    return static_baselines(frames, positions, segments, static_window, None, max_maps)[0]


def static_baselines(frames, positions, segments, static_window=STATIC_WINDOW, spots_window=None,
                    max_maps=BASELINE_MAPS):
    """(static baseline, spots baseline) in one pass: ``static_baseline`` for each of the two
    static windows; the second is None when ``spots_window`` is None or ``static_window``."""
    step = max(1, int(np.ceil(len(positions) / float(max_maps))))
    own = spots_window is not None and int(spots_window) != int(static_window)
    maps, spot_maps = [], []
    k = 0
    for seg in segments:
        extract = FrameSignals(static_window=static_window, spots_window=spots_window if own else None)
        for p in positions[seg]:
            extract(np.asarray(frames[p]))
            if k % step == 0:
                maps.append(extract.last_ratio_map.copy())
                if own:
                    spot_maps.append(extract.last_spots_map.copy())
            k += 1
    if not maps:
        return None, None
    return _pixel_median(maps), (_pixel_median(spot_maps) if own else None)


def _pixel_median(maps):
    return np.median(np.stack(maps), axis=0).astype(np.float32)
