"""Write a new tub from a slice of an existing one, optionally corrupting frames.

Used by tests and benchmarks to make small real tubs from ``../shared/tubs``
(which are read-only) through donkeycar's own ``Tub.write_record``, so the
result is a tub v2 exactly as a car would write it.
"""
import contextlib
import io
import time
from pathlib import Path

import cv2
import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation.record_clock import FRAME_MS, record_clock
from donkey_latref.offline.tubs import open_tub

INPUTS = ["cam/image_array", "user/angle", "user/throttle", "user/mode"]
TYPES = ["image_array", "float", "float", "str"]
#: the keys a drive under autopilot adds (donkeycar's pilot part; DriveMode drives on them in "local")
PILOT_INPUTS, PILOT_TYPES = ["pilot/angle", "pilot/throttle"], ["float", "float"]


def _read_frame(path, keep_grey):
    """A record's frame as RGB, or None when unreadable; a grey camera's one-channel JPEG stays HxW where
    ``keep_grey`` (a copy of a grey camera's tub is a grey camera's tub; a transform takes RGB)."""
    img = cv2.imread(path, cv2.IMREAD_ANYCOLOR)      # 8-bit, its EXIF orientation applied, grey left grey
    if img is None:
        return None
    if img.ndim == 2:
        return img if keep_grey else cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def copy_subset(src, dst, start=0, count=None, transform=None, live_only=True, actions=None, keep_deleted=False,
                every=1, repeat=1, autopilot=False):
    """Copy ``count`` records of ``src`` from position ``start`` into a new tub at ``dst``.

    ``transform(position_in_subset, rgb_frame) -> rgb_frame`` may corrupt frames;
    ``actions(angles, throttles) -> (angles, throttles)`` may rewrite the copy's actions
    (arrays over the subset's positions, e.g. ``corruptions.LaggedActions``).
    ``keep_deleted`` (with ``live_only``): the copy also holds the owner's soft-deleted records
    between the first and the last live one, deleted in the copy too and copied as they are (no
    transform, their own actions), so the copy has the source's gaps: two sides of an erased run
    are not consecutive frames. Positions in the subset still count the live records only.
    ``every`` k: only every k-th of those records (a drive loop k times slower); ``repeat`` r: each
    record written r times, r stamps within its frame time (a loop r times faster than its camera).
    ``autopilot``: the copy as a drive under autopilot records it: the actions in ``pilot/angle`` and
    ``pilot/throttle``, ``user/mode`` "local", the user's joystick at rest (0).
    Returns the number of records written. Records get new ``_index`` 0..n-1 and keep the source's
    ``_timestamp_ms`` (20 Hz on from the last known one where the source has none).
    """
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.tub_v2 import Tub
    index = open_tub(src)
    positions = np.flatnonzero(index.live) if live_only else np.arange(len(index))
    positions = positions[start:None if count is None else start + count]
    if every < 1 or repeat < 1 or (every > 1 and keep_deleted):
        raise ValueError("every and repeat must be >= 1, and every > 1 cannot keep the deleted records between")
    positions = positions[::every]
    angles, throttles = index.angles[positions], index.throttles[positions]
    if actions is not None:
        angles, throttles = actions(angles, throttles)
    rows = positions
    if keep_deleted and live_only and len(positions):
        rows = np.arange(positions[0], positions[-1] + 1)       # the records between, deleted ones too
    subset = {int(p): k for k, p in enumerate(positions)}
    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    tub = Tub(str(dst), inputs=INPUTS + (PILOT_INPUTS if autopilot else []),
              types=TYPES + (PILOT_TYPES if autopilot else []))
    deleted, frame, stamp = [], None, None
    try:
        with record_clock() as clock:
            for p in rows:
                # the source's record time (the decision reads the recording rate off it)
                source = index.times[p] if index.times is not None else float("nan")
                if np.isfinite(source):
                    stamp = source
                else:
                    stamp = stamp + FRAME_MS if stamp is not None else time.time() * 1e3
                k = subset.get(int(p))
                read = _read_frame(index.images[p], keep_grey=transform is None or k is None)
                if read is None and k is None and frame is not None:
                    read = np.zeros_like(frame)         # an unreadable deleted record stays a deleted placeholder
                if read is None:
                    raise LatrefError("%s: record _index %d has no readable image to copy"
                                      % (src, int(index.indexes[p])))
                frame = read
                if k is None:
                    angle, throttle = index.angles[p], index.throttles[p]
                else:
                    if transform is not None:
                        frame = transform(k, frame)
                    angle, throttle = angles[k], throttles[k]
                for j in range(repeat):
                    if k is None:
                        deleted.append(tub.manifest.current_index)     # the _index this record is written with
                    clock(stamp + j * FRAME_MS / repeat)
                    record = {"cam/image_array": frame, "user/angle": float(angle),
                              "user/throttle": float(throttle), "user/mode": "user"}
                    if autopilot:
                        record.update({"user/angle": 0.0, "user/throttle": 0.0, "user/mode": "local",
                                       "pilot/angle": float(angle), "pilot/throttle": float(throttle)})
                    tub.write_record(record)
        if deleted:
            tub.delete_records(deleted)
    finally:
        tub.close()
    return len(rows) * repeat


def occlusion(frame, seed=0):
    """An obvious occlusion: a dark close-up 'wall' over most of the view, like a crash."""
    rng = np.random.RandomState(seed)
    h, w = frame.shape[:2]
    out = frame.copy()
    top = int(h * 0.15)
    wall = np.full((h - top, w, 3), (70, 60, 55), np.uint8)
    wall = np.clip(wall + rng.randint(-12, 12, wall.shape), 0, 255).astype(np.uint8)
    out[top:] = wall
    return out
