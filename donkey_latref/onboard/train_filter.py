"""The ``donkey train`` filter hook: keep tagged frames out of training.

donkeycar's ``TubDataset.get_records`` calls ``cfg.TRAIN_FILTER(record)`` on
every live record (soft-deleted ones are already skipped) and keeps those for
which it returns True. ``latref_train_filter()`` builds such a function:

* the **offline** tags of ``TUB/latref/scores.csv`` (written by
  ``latref score`` / ``latref clean``) decide for every record they list, by
  ``_index``: 1 drops it, 0 keeps it, -1 or an empty cell (latref could not
  use its frame: missing, empty, truncated or of another camera size, which
  crashes donkey train's loader) drops it - offline wins over the live tag;
* otherwise the **live** tags the car recorded decide: ``latref/anomaly`` True drops, and so does
  a physical rule named in ``latref/rule`` (stuck, reversing, not driving: rules the car reports
  but does not tag, since its guard acts on the tag), and so do the records just before a run of
  one, as far back as the rule needed to name its first frame (``live_reach``: a second of a stuck
  view, half a second of a stand; the car could not know until then, offline tags them too); a
  record with neither (detector off, another template) is kept;
* a record latref soft-deleted with ``--apply`` that the owner has undeleted in donkey ui since
  (the ledger's ``kept_by_owner``) is the owner's word: kept, whatever its tags;
* a record donkey train's loader would fail on is never handed on, whatever the tags or the owner
  say (``unloadable``): one without a finite number for ``user/angle`` or ``user/throttle``
  (donkeycar's ``write_record`` leaves a None out: the drive's first loops), or whose image is
  missing, empty, truncated or not an RGB image (an undeleted record, one appended after scoring,
  a tub only the car tagged, an image changed since, scores written before latref checked the
  image's mode). Each reason is logged once per tub;
* a filter the user already had is applied as well (both must keep a record).

Read-only tubs keep their scores under ``latref score --workdir``: the filter looks there
too, at the ``LATREF_WORKDIR`` of the config donkey train runs with (``record.config``:
config.py *and* myconfig.py, which donkeycar reads after config.py has built the filter),
else at the ``workdir`` it was built with.

Set it in the car's config.py (``donkey ui`` rewrites myconfig.py as plain
``KEY = value`` lines and would drop a function)::

    from donkey_latref.onboard.train_filter import latref_train_filter
    TRAIN_FILTER = latref_train_filter(user_filter=globals().get("TRAIN_FILTER"))

scores.csv is read once per tub and re-read only when the file changes. The sidecar's files and
where they are: ``donkey_latref.sidecar``. Python 3.6-safe: the standard library, Pillow (which
donkey train loads images with) where it is installed, and, for a tub with live rules, donkeycar's
own Tub and the rules' lengths (``onboard.driving``, numpy). A tub still being written is read
again whenever its manifest changes.
"""
import json
import logging
import math
import numbers
import os
import stat

from donkey_latref import sidecar
from donkey_latref.errors import LatrefError

logger = logging.getLogger(__name__)

ANOMALY_KEY = "latref/anomaly"
RULE_KEY = "latref/rule"
IMAGE_KEY = "cam/image_array"
#: what donkey train reads off every record besides its image (donkeycar's models take both)
ACTION_KEYS = ("user/angle", "user/throttle")


class LatrefTrainFilter(object):
    """A picklable TRAIN_FILTER: ``filter(record) -> bool`` (True = train on it).

    Args:
        user_filter: another ``record -> bool`` filter to apply as well.
        live: use the live ``latref/anomaly`` tag and ``latref/rule`` recorded by the car.
        offline: use ``scores.csv`` (offline tags win where present).
        workdir: where ``latref score --workdir`` put scores for read-only tubs, when the
            record's config sets no ``LATREF_WORKDIR``.
        loadable: also leave out the records donkey train's loader would fail on (``unloadable``);
            latref's own pilot training reads its frame cache and the controls itself.
    """

    def __init__(self, user_filter=None, live=True, offline=True, workdir=None, loadable=True):
        if user_filter is not None and not callable(user_filter):
            raise TypeError("user_filter must be a function record -> bool, got %r" % (user_filter,))
        self.user_filter = user_filter
        self.live = bool(live)
        self.offline = bool(offline)
        self.workdir = workdir
        self.loadable = bool(loadable)
        self._scores = {}      # tub -> (scores.csv path, its version, tags) or (None, None, None)
        self._reached = {}     # tub -> (its manifest's version, the _index values a live rule's run reaches back to)
        self._passed_over = {}  # scores.csv path -> a version of it that is another tub's or damaged
        self._told = set()
        self.kept = 0
        self.dropped = 0

    def __call__(self, record):
        keep = self._latref_keeps(record)
        if keep and self.user_filter is not None:
            keep = bool(self.user_filter(record))
        if keep:
            self.kept += 1
        else:
            self.dropped += 1
        return keep

    # -- the decision ----------------------------------------------------
    def _latref_keeps(self, record):
        underlying = getattr(record, "underlying", record)
        base_path = getattr(record, "base_path", None)
        if not isinstance(underlying, dict):
            return True
        keep = self._tags_keep(record, underlying, base_path)
        if keep and base_path and self.loadable:
            depth = getattr(getattr(record, "config", None), "IMAGE_DEPTH", 3)
            why = unloadable(underlying, base_path, depth=depth)
            if why:
                self._tell_once((str(base_path), why), "latref: %s: records donkey train could not load are "
                                "left out (%s; the first: _index %s)" % (base_path, why, underlying.get("_index")))
                return False
        return keep

    def _tags_keep(self, record, underlying, base_path):
        """What the tags say."""
        if self.offline and base_path:
            workdir = getattr(getattr(record, "config", None), "LATREF_WORKDIR", None) or self.workdir
            tags = self._offline_tags(base_path, workdir)
            if tags is not None:
                index = underlying.get("_index")
                if index is not None and int(index) in tags:
                    # offline wins; -1: latref could not use the frame (missing, empty, truncated,
                    # another camera size), which would crash donkey train's loader - never handed on
                    return tags[int(index)] == 0
        if self.live:
            tag, rule = underlying.get(ANOMALY_KEY), underlying.get(RULE_KEY)
            if isinstance(rule, str) and rule.strip():
                return False                  # a physical rule held: the car was stuck, reversing or not driving
            index = underlying.get("_index")
            if rule is not None and base_path and index is not None and int(index) in self._live_reached(base_path):
                return False                  # the first frames of a rule's run, before the car could name it
            if tag is not None:
                return not _truthy(tag)
            self._tell_once(base_path, "latref: %s has records with no latref tag and no offline score (the "
                                       "detector's first frames of a drive, the detector off, or another template); "
                                       "they are kept" % base_path)
        return True

    def _offline_tags(self, base_path, workdir=None):
        """{_index: tag} from the tub's scores.csv (the workdir's first, then TUB/latref/), cached per
        tub and re-read when it changes. Scores written for another tub once at this path, or
        damaged, are passed over. This runs per record: a few stats, and the files are read again only
        when a stat (inode, size, mtime; of the scores, the tub's manifest or a ledger) changes."""
        key = (str(base_path), str(workdir))
        cached = self._scores.get(key)
        manifest = _stat_key(os.path.join(str(base_path), "manifest.json"))
        folders = sidecar.candidates(base_path, workdir)
        ledgers = None
        for folder in folders:
            path = os.path.join(folder, sidecar.SCORES_CSV)
            version = _stat_key(path)
            if version is None:
                continue
            if ledgers is None:
                ledgers = tuple(_stat_key(os.path.join(f, sidecar.LEDGER_JSON)) for f in folders)
            version = (version, manifest, ledgers)
            if cached is not None and cached[0] == path and cached[1] == version:
                return cached[2]
            if self._passed_over.get(path) == version:
                continue
            scored, mine = sidecar.scored_tub_id(folder), sidecar.tub_identity(base_path)
            if scored and mine and scored != mine:      # a --workdir sidecar of an older tub at this path
                self._pass_over(path, version, "latref: ignoring %s: it scored another tub that was at %s before"
                                % (path, base_path))
                continue
            try:
                tags = sidecar.read_tags(folder)
            except (OSError, LatrefError) as exc:
                self._pass_over(path, version, "latref: ignoring %s (%s)" % (path, exc))
                continue
            for folder in folders:                                    # the owner put them back: trained on
                for index in _kept_by_owner(folder, mine, base_path):  # (either ledger: --apply may have
                    if tags.get(index) in (1, -1):                      # run with or without the workdir;
                        tags[index] = 0                                 # what no loader reads: ``unloadable``
            flagged = sum(1 for v in tags.values() if v == 1)
            logger.info("latref: %s: offline tags for %d records, %d anomalous", path, len(tags), flagged)
            self._scores[key] = (path, version, tags)
            return tags
        self._scores[key] = (None, None, None)
        return None

    def _live_reached(self, base_path):
        """The ``_index`` values of the tub's records that the runs of its live ``latref/rule`` reach back
        to (``live_reach``), read once per tub and again when its manifest changes; only asked of a tub
        whose records carry the key."""
        version = _stat_key(os.path.join(str(base_path), "manifest.json"))
        cached = self._reached.get(str(base_path))
        if cached is not None and cached[0] == version:
            return cached[1]
        try:
            reached = live_reached((r.get("_index"), r.get(RULE_KEY)) for r in live_records(base_path))
        except Exception as exc:          # a damaged catalog: the per-record keys still decide
            self._tell_once(("reach", str(base_path)), "latref: %s: cannot read its live rules (%s); the "
                            "records before a rule's run are kept" % (base_path, exc))
            reached = frozenset()
        self._reached[str(base_path)] = (version, reached)
        return reached

    def _pass_over(self, path, version, message):
        self._passed_over[path] = version
        self._tell_once(path, message)

    def _tell_once(self, key, message):
        if key not in self._told:
            self._told.add(key)
            logger.warning(message)

    def __getstate__(self):  # the scores cache is rebuilt where the filter is unpickled
        state = dict(self.__dict__)
        state["_scores"] = {}
        state["_passed_over"] = {}
        state["_reached"] = {}
        return state


def live_reach(rule):
    """Records before the first one ``rule`` names live that its run covers: the frames the car's rule
    counts before it may name one (``driving.DEFAULTS``, 20 Hz frames). A frozen camera's first
    repeats, the second of a stuck view, the half second of a stand: offline tags them too. A loop
    the car judges on every m-th record (30 Hz and up) is reached back 1/m as far: too short, never
    too long."""
    from donkey_latref.onboard.driving import DEFAULTS
    return {"frozen": DEFAULTS["frozen_frames"] - 1, "hunting": DEFAULTS["hunt_frames"],
            "stuck": DEFAULTS["stuck_frames"], "reversing": DEFAULTS["reverse_frames"],
            "not_driving": DEFAULTS["stop_frames"]}.get(rule, 0)


def live_reached(records):
    """The ``_index`` values a run of a live rule reaches back to: ``records``, (``_index``,
    ``latref/rule``) in recording order, deleted ones included (the car saw them). A record without
    the key (no result) neither starts nor ends a run, as it does not break the car's count."""
    reached, before = set(), ""
    for index, rule in records:
        if index is None or rule is None:
            continue
        rule = rule.strip() if isinstance(rule, str) else ""
        if rule and not before:
            reached.update(range(int(index) - live_reach(rule), int(index)))
        before = rule
    return frozenset(reached)


def live_records(base_path):
    """Every record of the tub in recording order, deleted ones too (the car saw them), as
    {``_index``, and the live keys it has: ``latref/anomaly``, ``latref/rule``}."""
    import contextlib
    import io
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.tub_v2 import Tub
    quiet = logging.getLogger("donkeycar")
    level = quiet.level
    quiet.setLevel(logging.WARNING)        # its "Found datastore", "Closing tub" lines, once per tub read
    try:
        tub = Tub(str(base_path), read_only=True)
        try:
            tub.manifest.deleted_indexes = set()
            return [dict((k, r[k]) for k in ("_index", ANOMALY_KEY, RULE_KEY) if r.get(k) is not None) for r in tub]
        finally:
            tub.close()
    finally:
        quiet.setLevel(level)


def _stat_key(path):
    """(inode, size, mtime_ns) of a file, None when absent: a rewrite within one mtime tick of a
    coarse file system still changes the inode (latref writes by rename) or the size."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)


def _kept_by_owner(folder, tub_id, tub_path):
    """_index values latref soft-deleted that the owner undeleted in donkey ui: the ledger's
    ``kept_by_owner`` (offline/ledger.py) and its deletions the manifest no longer holds, undone
    since latref last ran - only while the manifest is the one latref last wrote (its write stamp:
    a copy or a backup put back lost latref's deletions, not the owner's word) and no apply was cut
    off (its journal is settled by the next run). Empty without a ledger, or one of another tub."""
    try:
        ledger = sidecar.read_ledger_file(folder)
        if ledger is None:
            return set()
        if tub_id and ledger.get("tub_id") and str(ledger["tub_id"]) != tub_id:
            return set()
        kept = set(int(i) for i in ledger.get("kept_by_owner", []))
        if not ledger.get("pending"):
            with open(os.path.join(str(tub_path), "manifest.json")) as f:
                lines = [ln for ln in f.read().split("\n") if ln.strip()]
            if sidecar.manifest_is_latrefs(ledger, json.loads(lines[3])):          # the manifest latref last wrote,
                deleted = set(int(i) for i in json.loads(lines[4]).get("deleted_indexes", []))   # edited since
                kept |= set(int(i) for i in ledger.get("deleted_by_latref", [])) - deleted
        return kept
    except (OSError, ValueError, TypeError, AttributeError, IndexError, LatrefError):
        return set()


def unloadable(underlying, base_path, check_image=True, depth=3):
    """Why donkey train's loader would fail on a record (None when it would not): no finite number for
    one of ``ACTION_KEYS``, or (``check_image``) its image (``image_unloadable``)."""
    for key in ACTION_KEYS:
        if control_value(underlying.get(key)) is None:
            return "no number for %s" % key
    if not check_image:
        return None
    name = underlying.get(IMAGE_KEY)
    if not isinstance(name, str) or not name:
        return "no image"
    return image_unloadable(os.path.join(str(base_path), "images", name), depth)


def control_value(value):
    """A recorded steering or throttle as donkey train's loader takes it: a finite real number, as a
    float; None for anything else (None, NaN, a bool, text such as "0.5"). One home: latref reads the
    tub's actions (``offline.tubs``) by the same rule, so --apply and this filter agree."""
    if isinstance(value, (bool, str)) or not isinstance(value, numbers.Real):
        return None
    try:
        value = float(value)
    except OverflowError:               # an integer of hundreds of digits in a hand-edited catalog
        return None
    return value if math.isfinite(value) else None


def _jpeg_ends(data):
    """Whether a JPEG's bytes hold its end-of-image marker where a decoder meets it: after the
    entropy-coded data of its first scan. The header segments before it are stepped over by their
    lengths, so an FF D9 inside a comment or an EXIF thumbnail (a JPEG of its own) does not count;
    inside the coded data an FF is always followed by 00 or a restart marker, never by D9. Headers
    it cannot walk (stray bytes between segments, which decoders skip) fall back to any FF D9."""
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            break                              # stray bytes where a marker belongs
        marker = data[i + 1]
        if marker == 0xFF:                     # fill bytes before a marker
            i += 1
            continue
        if marker < 0xC0 and marker != 0x01:
            break                              # FF 00 or a reserved code between segments: decoders skip it
        if marker == 0xD9:
            return False                       # the end before any scan: no image data to decode
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:
            i += 2                             # markers without a length
            continue
        length = (data[i + 2] << 8) | data[i + 3]
        if marker == 0xDA:                     # start of scan: the coded data follows its header
            return data.find(b"\xff\xd9", i + 2 + length) >= 0
        i += 2 + length
    else:
        return False                           # cut off inside the headers
    return b"\xff\xd9" in data


def image_unloadable(path, depth=3):
    """Why donkey train's loader would or may fail on an image file (None when it would not): missing,
    empty, a JPEG without its end-of-image marker (Pillow refuses most such files, loads a few) or,
    for an RGB model (``depth`` 3), not an RGB image as Pillow opens it (a CMYK JPEG, a palette, grey
    or alpha PNG: donkeycar hands the model its channels as they are); ``depth`` 1 (donkeycar makes
    any image grey) takes every mode, and None (latref's own reading, either camera) RGB or grey ("L").
    A stat and a 64-byte read (the whole file only for a JPEG with a trailer); Pillow reads the header only."""
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            return "a missing image file"                 # a folder; a FIFO would block the read
        if st.st_size == 0:
            return "an empty image file"
        with open(path, "rb") as f:
            head = f.read(8)
            f.seek(max(0, st.st_size - 64))
            tail = f.read()
            ended = head[:2] != b"\xff\xd8" or b"\xff\xd9" in tail
            if not ended:
                f.seek(0)
                ended = _jpeg_ends(f.read())              # bytes after the end-of-image marker: a trailer
    except (OSError, ValueError):                         # ValueError: a NUL byte in the file name
        return "a missing image file"
    if not ended or (head == b"\x89PNG\r\n\x1a\n" and b"IEND" not in tail):
        return "a truncated %s" % ("JPEG" if head[:2] == b"\xff\xd8" else "PNG")
    try:
        from PIL import Image
    except ImportError:
        return None
    try:
        with Image.open(path) as img:
            mode = img.mode
    except Exception:                       # Pillow's own errors are of many kinds: it cannot open it
        return "an image Pillow cannot open"
    if depth is None and mode not in ("RGB", "L"):
        return "a %s image, neither RGB nor grey" % mode
    if depth is not None and depth != 1 and mode != "RGB":
        return "a %s image, not RGB" % mode
    return None


def _truthy(value):
    if isinstance(value, str):
        return value.strip().lower() in ("1", "true", "yes")
    return bool(value)


def latref_train_filter(user_filter=None, live=True, offline=True, workdir=None):
    """The TRAIN_FILTER for cfg_latref.py; composes with ``user_filter`` (see module docstring)."""
    if isinstance(user_filter, LatrefTrainFilter):  # config.py evaluated twice: do not nest
        return user_filter
    return LatrefTrainFilter(user_filter=user_filter, live=live, offline=offline, workdir=workdir)
