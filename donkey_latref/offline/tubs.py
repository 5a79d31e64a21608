"""Reading tub v2 folders through donkeycar's own ``Tub``, in record order.

A ``TubIndex`` lists every record of one tub (live and soft-deleted) with its
``_index``, its position in donkeycar's iteration, its image path and its
actions. It also tells whether donkeycar 5.3 would skip the right records
(its iterator matches ``deleted_indexes`` against the running position, not
against ``_index``) - tubs where the two differ are read by ``_index`` here,
and ``--apply`` refuses them.

Anything latref writes lives in the tub's sidecar folder (``donkey_latref.sidecar``).
"""
import contextlib
import io
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import List

import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.onboard.train_filter import control_value

logger = logging.getLogger(__name__)

IMAGE_KEY = "cam/image_array"
#: user/mode values under which the pilot, not the user, set the throttle (donkeycar's DriveMode)
PILOT_THROTTLE_MODES = ("local", "pilot")


def drive_command(record, key):
    """The ``angle`` or ``throttle`` that drove the car on this record: ``pilot/<key>`` where
    user/mode says the pilot drove it (throttle: "local"; angle: "local" or "local_angle"), else
    ``user/<key>``; NaN when absent."""
    mode = record.get("user/mode")
    pilot = PILOT_THROTTLE_MODES + (("local_angle",) if key == "angle" else ())
    if mode in pilot and record.get("pilot/" + key) is not None:
        return _control(record.get("pilot/" + key))
    return _control(record.get("user/" + key))


def _import_tub_class():
    with contextlib.redirect_stdout(io.StringIO()):  # donkeycar prints a banner on import
        from donkeycar.parts.tub_v2 import Tub
    return Tub


@dataclass
class TubIndex:
    """All records of one tub, in record order."""
    path: Path
    indexes: np.ndarray          # _index of each record (int64)
    positions: np.ndarray        # running position donkeycar's iterator gives it
    images: List[str]            # absolute image path (or "" when the record has none)
    angles: np.ndarray
    throttles: np.ndarray
    deleted: set = field(default_factory=set)   # manifest deleted_indexes
    broken_lines: int = 0        # catalog lines donkeycar could not parse
    drive_throttles: np.ndarray = None   # the throttle that drove the car: pilot/throttle under autopilot
    #                                      (user/mode "local"), else user/throttle (``drive_command``)
    times: np.ndarray = None     # _timestamp_ms of each record (NaN when absent): the recording rate
    camera_missing: str = None   # why the tub records no IMAGE_KEY (``camera_missing``), else None

    @property
    def live(self) -> np.ndarray:
        """Boolean mask of records that are not soft-deleted (by _index)."""
        if not self.deleted:
            return np.ones(len(self.indexes), dtype=bool)
        return ~np.isin(self.indexes, np.fromiter(self.deleted, dtype=np.int64))

    @property
    def positions_match_indexes(self) -> bool:
        """True when donkeycar's position-based delete hits the record with that _index."""
        return bool(np.array_equal(self.indexes, self.positions))

    def __len__(self):
        return len(self.indexes)


def _control(value):
    """A recorded steering or throttle as a float; NaN where donkey train's loader would take no
    number (``train_filter.control_value``: absent, null, text, a bool): such a record is left out of
    pilot training, never trained on as 0.0, and --apply soft-deletes it."""
    out = control_value(value)
    return float("nan") if out is None else out


def _number(value):
    """A recorded number (a timestamp) as a float, text included; NaN when absent or not one."""
    try:
        out = float(value)
    except (TypeError, ValueError, OverflowError):
        return float("nan")
    return out if np.isfinite(out) else float("nan")


def check_is_tub(path) -> Path:
    path = Path(path).expanduser()
    if not path.exists():
        raise LatrefError("%s does not exist" % path)
    if not path.is_dir() or not (path / "manifest.json").is_file():
        from donkey_latref.offline.tub_v1 import is_v1_tub
        if is_v1_tub(path):
            raise LatrefError("%s is a tub v1 (donkeycar 3: record_N.json files); copy it into a tub v2 first: "
                              "latref convert-v1 %s --out NEW_TUB (the source is only read)" % (path, path))
        try:                                       # donkeycar's data/ folder, given for the tubs it holds
            held = sorted(p.name for p in path.iterdir() if (p / "manifest.json").is_file()) if path.is_dir() else []
        except OSError:
            held = []
        if held:
            raise LatrefError("%s is a folder of %d tub(s) (%s%s), not a tub; pass them: %s/*" % (
                path, len(held), ", ".join(held[:3]), ", ..." if len(held) > 3 else "", path))
        raise LatrefError("%s is not a tub (no manifest.json); pass a tub v2 folder" % path)
    return path.resolve()


def unique_tubs(paths) -> List[Path]:
    """The tubs of ``paths``, each once (resolved; the same tub given twice, by another spelling
    or a link, would train on every record twice and validate on copies of training frames)."""
    out = []
    for p in paths:
        path = check_is_tub(p)
        if path in out:
            logger.warning("%s is given more than once; it is used once", p)
            continue
        out.append(path)
    return out


def read_manifest_lines(path: Path):
    """The manifest's five JSON lines, parsed; a clear error if it is damaged."""
    text = (path / "manifest.json").read_text()
    lines = [ln for ln in text.split("\n") if ln.strip()]
    if len(lines) < 5:
        raise LatrefError("%s/manifest.json is damaged (%d of 5 lines)" % (path, len(lines)))
    try:
        parsed = [json.loads(ln) for ln in lines[:5]]
    except ValueError as exc:
        raise LatrefError("%s/manifest.json is damaged: %s" % (path, exc))
    # donkeycar's layout: inputs, types, metadata, manifest metadata, catalog state
    if not (isinstance(parsed[0], list) and isinstance(parsed[1], list)
            and all(isinstance(line, dict) for line in parsed[2:])):
        raise LatrefError("%s/manifest.json is damaged: its lines are not donkeycar's (two lists, then three "
                          "objects)" % path)
    catalog = parsed[4]
    deleted, current = catalog.get("deleted_indexes", []), catalog.get("current_index", 0)
    if not (isinstance(deleted, list) and all(_whole(i) for i in deleted) and _whole(current)):
        raise LatrefError("%s/manifest.json is damaged: its current_index / deleted_indexes are not whole numbers"
                          % path)
    return parsed


def camera_missing(path, inputs, types):
    """None when a tub's manifest lists ``IMAGE_KEY``, else the one line that says what it records
    instead (a stereo car's ``cam/image_array_a`` and ``_b``): latref judges the camera donkey train
    reads. Its frames are refused where they are needed (the frame cache); its index reads as any."""
    if IMAGE_KEY in inputs:
        return None
    images = [k for k, t in zip(inputs, types) if isinstance(t, str) and ("image" in t or t.endswith("_array"))]
    return "%s records no %s, the camera latref and donkey train read%s" % (
        path, IMAGE_KEY, " (its images: %s)" % ", ".join(map(str, images[:4])) if images else " (nor any image)")


def _whole(value):
    return isinstance(value, int) and not isinstance(value, bool)


def open_tub(path) -> TubIndex:
    """Index every record of a tub (live and deleted) through donkeycar's Tub."""
    path = check_is_tub(path)
    lines = read_manifest_lines(path)  # fail with one line before donkeycar asserts
    if int(lines[4].get("current_index", 0)) == 0:
        raise LatrefError("%s is empty (no records)" % path)
    Tub = _import_tub_class()
    try:
        tub = Tub(str(path), read_only=True)
    except Exception as exc:  # donkeycar raises bare asserts / JSON errors
        raise LatrefError("cannot open tub %s: %s" % (path, exc))
    try:
        manifest = tub.manifest
        deleted = set(int(i) for i in manifest.deleted_indexes)
        manifest.deleted_indexes = set()  # see every record; live mask is ours
        indexes, positions, images, angles, throttles, driven, times = [], [], [], [], [], [], []
        img_dir = path / "images"
        it = iter(tub)
        while True:
            try:
                record = next(it)
            except StopIteration:
                break
            except Exception as exc:
                raise LatrefError("cannot read tub %s: %s" % (path, exc))
            if not isinstance(record, dict):
                continue                 # a line of JSON that is no record: counted as unparsed below
            # ManifestIterator already advanced its counter past this record
            positions.append(it.current_index - 1)
            index = record.get("_index", it.current_index - 1)
            if not _whole(index):
                raise LatrefError("%s: a catalog record has _index %r, not a whole number; the catalog is damaged"
                                  % (path, index))
            indexes.append(index)
            name = record.get(IMAGE_KEY)
            # a number, a list, an empty name: no image file to read (the frame is unusable, counted)
            images.append(str(img_dir / name) if isinstance(name, str) and name else "")
            angles.append(_control(record.get("user/angle")))
            throttles.append(_control(record.get("user/throttle")))
            driven.append(drive_command(record, "throttle"))
            times.append(_number(record.get("_timestamp_ms")))
        broken = int(it.current_index) - len(indexes)   # catalog lines read: a tub may start at _index 1000
    finally:
        with contextlib.suppress(Exception):
            tub.manifest.deleted_indexes = set()
            tub.close()
    if broken > 0:
        logger.warning("%s: %d catalog line(s) could not be parsed and are skipped", path.name, broken)
    idx = TubIndex(path=path, indexes=np.asarray(indexes, dtype=np.int64),
                   positions=np.asarray(positions, dtype=np.int64), images=images,
                   angles=np.asarray(angles, dtype=np.float32), throttles=np.asarray(throttles, dtype=np.float32),
                   deleted=deleted, broken_lines=max(broken, 0),
                   drive_throttles=np.asarray(driven, dtype=np.float32), times=np.asarray(times, dtype=np.float64),
                   camera_missing=camera_missing(path, lines[0], lines[1]))
    if len(idx) and np.any(np.diff(idx.indexes) <= 0):
        raise LatrefError("%s: record _index values are not increasing; the catalogs are out of order" % path)
    return idx


def segments(indexes: np.ndarray) -> List[slice]:
    """Split a sorted _index sequence into runs without gaps (one filter window each)."""
    if len(indexes) == 0:
        return []
    breaks = np.flatnonzero(np.diff(indexes) != 1) + 1
    bounds = [0] + breaks.tolist() + [len(indexes)]
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])]
