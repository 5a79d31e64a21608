"""A tub's recording rate, so that the decision's seconds stay seconds whatever the drive loop ran at.

The default's constants count records at donkeycar's default 20 Hz (``DRIVE_LOOP_HZ``): a 1-s stuck
view is 20 records, the median 100. Measured on the four shared tubs (``docs/results.md``), a tub
judged as if it were 20 Hz loses events at 10 Hz (a 1-s view becomes 2 s) and, at 40 Hz over a
camera that still delivers 20 images a second, gains false events everywhere (0.5-s stops, repeated
images read as a view that stopped dead). So:

* a tub recorded at ``FAST_FROM`` Hz or more is judged on every m-th usable record of each gap-free stretch
  (``onboard.driving.judge_every``, the car's rule too),
  m = round(rate / 20): the rules and signals see the camera at the rate they were set for, and
  each other record takes the decision of the judged record before it;
* a tub recorded below ``SLOW_BELOW`` Hz has the decision's time counts (``TIME_COUNTS``) scaled to
  its rate. ``frozen_frames`` is not: it counts identical images, which only a frozen camera
  repeats, whatever the rate;
* between the two nothing changes; nor for a tub without ``_timestamp_ms`` or whose record times
  read outside ``MIN_HZ``-``MAX_HZ`` (a tub written by a tool faster than real time): 20 Hz is
  assumed.

The paper's recipe (``--paper``) counts records as the paper does and is left as it is.
"""
import dataclasses
import logging

import numpy as np

from donkey_latref.onboard.driving import NATIVE_HZ, SLOW_BELOW

logger = logging.getLogger(__name__)

#: DecisionConfig fields that are durations counted in records
TIME_COUNTS = ("window", "short_window", "extend_window", "stuck_frames", "reverse_frames", "stop_frames",
               "settle_frames", "hunt_frames", "hunt_hold")
MIN_GAPS = 10         # record-to-record gaps needed to tell a rate
MIN_HZ, MAX_HZ = 4.0, 120.0    # a drive loop's rate; record times outside it are not one


def record_rate(times, segments):
    """Records per second: 1000 / the median gap of ``times`` (ms) between consecutive records of a
    gap-free segment; NaN when fewer than ``MIN_GAPS`` gaps are known (no ``_timestamp_ms``) or the
    rate is no drive loop's (outside ``MIN_HZ``-``MAX_HZ``)."""
    if times is None:
        return float("nan")
    times = np.asarray(times, dtype=np.float64)
    gaps = [np.diff(times[s]) for s in segments if s.stop - s.start > 1]
    gaps = np.concatenate(gaps) if gaps else np.zeros(0)
    gaps = gaps[np.isfinite(gaps) & (gaps > 0)]
    if len(gaps) < MIN_GAPS:
        return float("nan")
    rate = float(1000.0 / np.median(gaps))
    if not MIN_HZ <= rate <= MAX_HZ:
        logger.info("record times read as %.0f records a second, no drive loop's rate: taken as %g Hz",
                    rate, NATIVE_HZ)
        return float("nan")
    return rate


def at_rate(cfg, rate):
    """``cfg`` with its ``TIME_COUNTS`` scaled to ``rate`` below ``SLOW_BELOW`` Hz (fused decision only);
    ``cfg`` itself otherwise. A count that is 0 (off) stays 0; a rule's count never goes below 2."""
    if cfg.signal != "fused" or not np.isfinite(rate) or rate >= SLOW_BELOW:
        return cfg
    k = rate / NATIVE_HZ
    least = {"settle_frames": 0, "hunt_hold": 0, "window": 3, "short_window": 3, "extend_window": 3, "hunt_frames": 3}
    changes = {}
    for name in TIME_COUNTS:
        value = getattr(cfg, name)
        if value:
            changes[name] = max(least.get(name, 2), int(value * k + 0.5))
    return dataclasses.replace(cfg, **changes)


def judged_records(segments, usable, m):
    """(judged, their segments, owner) for a tub recorded ``m`` times faster than 20 Hz.

    ``judged``: positions (over the records) of every ``m``-th usable record of each segment, from its
    first; ``owner``: for each record, the index into ``judged`` of its judge - the judged record at
    or before it in its segment, else its segment's first (-1: a segment with no usable record)."""
    usable = np.asarray(usable, dtype=bool)
    n = len(usable)
    judged, out, owner = [], [], np.full(n, -1, dtype=np.int64)
    for s in segments:
        sel = s.start + np.flatnonzero(usable[s])[::m]
        if len(sel):
            k = len(judged)
            at = np.searchsorted(sel, np.arange(s.start, s.stop), side="right") - 1
            owner[s] = k + np.maximum(at, 0)
            out.append(slice(k, k + len(sel)))
            judged.extend(sel.tolist())
    return np.asarray(judged, dtype=np.int64), out, owner


def spread(values, owner):
    """Values over the judged records given to every record: each takes its judge's (``owner``;
    NaN, None for objects, else 0 / False where it has none). Arrays are spread, dicts walked,
    anything else (a profile, a number) returned as it is."""
    if isinstance(values, dict):
        return {k: spread(v, owner) for k, v in values.items()}
    n_judged = max(int(owner.max()) + 1, 0) if len(owner) else 0
    if not (isinstance(values, np.ndarray) and values.ndim >= 1 and len(values) == n_judged):
        return values
    if n_judged == 0:
        values = np.zeros((1,) + values.shape[1:], dtype=values.dtype)     # nothing judged: all filled
    out = values[np.maximum(owner, 0)]
    if (owner < 0).any():
        if out.dtype.kind in "fc":
            out[owner < 0] = np.nan
        elif out.dtype.kind == "O":
            out[owner < 0] = None
        else:
            out[owner < 0] = 0
    return out


def tub_rate(index):
    """A TubIndex's records per second over its live records (``record_rate``)."""
    from donkey_latref.offline.tubs import segments
    live = index.live
    return record_rate(None if index.times is None else index.times[live], segments(index.indexes[live]))
