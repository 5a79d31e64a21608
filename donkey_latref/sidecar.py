"""The tub sidecar: where latref keeps a tub's files, their names, the scores.csv schema, and the one
reader and writer of each. Every room goes through this module: offline scoring and --apply, donkey
train's filter, the CLI, the review page and the simulator.

Where: ``TUB/latref/`` (``FOLDER``), the one folder of a tub latref writes; for a read-only tub
``WORKDIR/<tub name>-<8 hex digits of sha1(tub path)>/`` (``--workdir``). What is in it:

* ``scores.csv`` - ``_index,pcc,pcc_smoothed,anomaly``, one row per live record, in record order;
  ``anomaly`` 1 (flagged), 0, or empty (latref could not use the frame). donkey train's filter,
  `latref eval`, `latref review` and users (pandas) read it.
* ``signals.csv`` - the fused decision's smoothed image signals and its z (none for a PCC decision).
* ``summary.json`` - what the run decided and how; ``tub_id`` tells the tub it scored.
* ``ledger.json`` - which soft-deletions are latref's (``restore`` undoes exactly those), and the
  journal of a change in flight (``pending``); ``.ledger.lock`` beside it.
* ``review_events.csv``, ``cache/``, ``model/``, ``report*``; from the simulator ``truth.csv``,
  ``session.json`` and the overhead camera's ``overhead.mp4`` + ``overhead_calibration.json``.

Versions: summary.json and ledger.json say ``"sidecar_version": SCHEMA_VERSION``; those of 0.1.0 say
nothing and are version 1, read in this version's words (``read_summary``). scores.csv keeps its bare
header (readers in the field compare it whole), so its version is its summary's. A newer version than
this module reads is refused in one line. Version 2: the summary's decision config is
``decision_config`` (version 1: ``threshold_rule``).

Python 3.6-safe and the standard library only (numpy for the readers that return arrays, imported
there): the filter runs where donkey train runs, and the CLI's checks import it for `latref --help`.
"""
import csv
import hashlib
import json
import math
import os
from pathlib import Path

from donkey_latref import fsutil
from donkey_latref.errors import LatrefError

#: the one folder of a tub that latref writes
FOLDER = "latref"
SCORES_CSV = "scores.csv"
SIGNALS_CSV = "signals.csv"
SUMMARY_JSON = "summary.json"
LEDGER_JSON = "ledger.json"
LEDGER_LOCK = ".ledger.lock"
REVIEW_EVENTS_CSV = "review_events.csv"
CACHE_DIR = "cache"
MODEL_DIR = "model"
REPORT_HTML = "report.html"
REPORT_CURVE_PNG = "report_pcc.png"
REPORT_GALLERY_PNG = "report_gallery.png"
TRUTH_CSV = "truth.csv"                     # the simulator's ground truth, which no detector reads
SESSION_JSON = "session.json"               # how the simulator recorded the session
OVERHEAD_MP4 = "overhead.mp4"               # the simulator's ceiling camera (`latref cte`)
OVERHEAD_CALIBRATION_JSON = "overhead_calibration.json"

#: the scores.csv columns, in order: the file's header line is exactly these
SCORE_COLUMNS = ["_index", "pcc", "pcc_smoothed", "anomaly"]
#: the version of the sidecar files this module writes, and the newest it reads
SCHEMA_VERSION = 2
VERSION_KEY = "sidecar_version"
#: the key in the manifest's session line (its 4th JSON line) naming latref's last write of it
WRITE_KEY = "latref_write"
#: ... and the one holding a copy of its ledger as that write left it - {"deleted": [_index...],
#: "kept_by_owner": [...], "at": the ledger's folder}: it travels with the manifest, so a sidecar
#: folder deleted or left behind by a copy does not make latref's deletions the owner's
LEDGER_COPY_KEY = "latref_ledger"


# -- where ----------------------------------------------------------------------------
def candidates(tub_path, workdir=None):
    """The sidecar folders of ``tub_path``, first choice first: ``workdir``'s (when given), then the
    tub's own. Names only: nothing is checked or created."""
    tub = os.path.realpath(os.path.expanduser(str(tub_path)))
    out = []
    if workdir:
        digest = hashlib.sha1(os.fsencode(tub)).hexdigest()[:8]     # the path's bytes: no locale surprises
        out.append(os.path.join(os.path.realpath(os.path.expanduser(str(workdir))),
                                "%s-%s" % (os.path.basename(tub), digest)))
    out.append(os.path.join(tub, FOLDER))
    return out


def sidecar_dir(tub_path, workdir=None, create=True):
    """The folder latref keeps this tub's files in (``candidates``' first) as a Path, created unless
    ``create`` is False; LatrefError (one line) where it is a link, read-only or inside a tub."""
    if workdir:
        for given in (Path(workdir).expanduser(), Path(workdir).expanduser().resolve()):
            refuse_tub_path(str(given), "--workdir", folder_ok=True)     # never a tub's images or catalogs
    out = Path(candidates(tub_path, workdir)[0])
    if out.is_symlink():       # written through, it would overwrite another tub's scores and ledger
        raise LatrefError("%s is a link (to %s); latref writes a tub's files only into a folder of its own: "
                          "remove the link, or pass --workdir DIR" % (out, os.readlink(str(out))))
    if create and not workdir and not out.exists() and not fsutil.is_writable(str(out.parent)):
        raise LatrefError("%s is read-only; pass --workdir DIR to keep latref's files elsewhere" % out.parent)
    if create:
        where = fsutil.nearest_existing(out)      # the folder the new ones would go in (root ignores permissions)
        if not fsutil.is_writable(where):
            raise LatrefError("cannot write latref files to %s: %s is read-only%s" % (
                out, where, "; give another --workdir" if workdir else "; pass --workdir DIR for a read-only tub"))
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise LatrefError("cannot write latref files to %s (%s); pass --workdir DIR for a read-only tub"
                              % (out, exc.strerror or exc))
    return out


def is_tub_folder(folder):
    """A donkeycar tub v2 folder: images/ beside a manifest.json whose first line is the JSON list of
    the record's inputs (a web app's or a browser extension's manifest.json is one JSON object)."""
    if not os.path.isdir(os.path.join(folder, "images")):
        return False
    try:
        with open(os.path.join(folder, "manifest.json")) as fh:
            return isinstance(json.loads(fh.readline(65536)), list)
    except (OSError, ValueError, UnicodeDecodeError):
        return False


def tub_holding(path, folder_ok=False):
    """The tub ``path`` would write into (the tub folder itself or anything below it but inside its
    sidecar, through which alone latref writes into a tub), or None. ``folder_ok``: the sidecar
    folder itself is fine as an output folder (never as a file: it would block the sidecar)."""
    path = os.path.abspath(path)
    below, deeper = None, False                    # the first part under ``folder`` on the way to path
    folder = path
    while True:
        if is_tub_folder(folder):
            return None if below == FOLDER and (deeper or folder_ok) else folder
        parent = os.path.dirname(folder)
        if parent == folder:
            return None
        deeper = below is not None
        below, folder = os.path.basename(folder), parent


def refuse_tub_path(path, what, folder_ok=False):
    """LatrefError (one line) when writing ``path`` would write a tub's own files (see tub_holding)."""
    tub = tub_holding(path, folder_ok)
    if tub is not None:
        raise LatrefError("%s %s is %s tub %s; give a path outside it (latref never writes a tub's own files)"
                          % (what, path, "the" if os.path.abspath(path) == tub else "inside the", tub))


def tub_identity(tub_path):
    """The tub's manifest ``created_at`` as text ('' when unreadable): the ``tub_id`` of summaries and
    ledgers, which tells a tub from another one recorded later at the same path (a ``--workdir``
    sidecar is named after the path only)."""
    try:
        with open(os.path.join(str(tub_path), "manifest.json")) as f:
            lines = [ln for ln in f.read().split("\n") if ln.strip()]
        return repr(float(json.loads(lines[3])["created_at"]))
    except (OSError, ValueError, KeyError, IndexError, TypeError, AttributeError):
        return ""


# -- versions -------------------------------------------------------------------------
def _checked_version(data, path):
    """``data`` (a summary or a ledger) when this module reads its version; LatrefError if newer."""
    version = data.get(VERSION_KEY, 1)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise LatrefError("%s is damaged (%s %r is not a version); score the tub again" % (path, VERSION_KEY, version))
    if version > SCHEMA_VERSION:
        raise LatrefError("%s was written by a newer donkey-latref (sidecar version %d; this one reads up to %d); "
                          "upgrade donkey-latref" % (path, version, SCHEMA_VERSION))
    return data


def _refuse_newer(folder, path):
    """LatrefError when ``folder``'s summary says its files (``path``: scores.csv) are of a newer schema
    than this one reads: their columns may mean something else even where the header is the same."""
    try:
        with open(os.path.join(str(folder), SUMMARY_JSON)) as f:
            summary = json.load(f)
    except (OSError, ValueError, UnicodeDecodeError):
        return
    if isinstance(summary, dict) and isinstance(summary.get(VERSION_KEY), int):
        _checked_version(summary, path)


def _stamped(data):
    out = dict(data)
    out[VERSION_KEY] = SCHEMA_VERSION
    return out


# -- scores.csv -----------------------------------------------------------------------
def _fmt(v):
    return "" if v is None or not math.isfinite(v) else "%.6f" % v


def write_scores(folder, indexes, pcc, smoothed, anomaly):
    """scores.csv: one row per live record; unscored frames (anomaly < 0) have empty cells."""
    rows = ["%s\n" % ",".join(SCORE_COLUMNS)]
    for i, p, s, a in zip(indexes, pcc, smoothed, anomaly):
        rows.append("%d,%s,%s,%s\n" % (i, _fmt(p), _fmt(s), "" if a < 0 else str(int(a))))
    fsutil.atomic_write(os.path.join(str(folder), SCORES_CSV), "".join(rows))


def _score_rows(folder):
    """(_index, pcc, pcc_smoothed, anomaly) of each row of ``folder``'s scores.csv: NaN for an empty
    score, -1 for an empty tag. LatrefError (one line) when absent, damaged or of a newer schema."""
    path = os.path.join(str(folder), SCORES_CSV)
    if not os.path.isfile(path):
        raise LatrefError("no scores at %s; run `latref score` or `latref clean` first" % path)
    _refuse_newer(folder, path)
    num = lambda s: float(s) if s.strip() else float("nan")  # noqa: E731
    with open(path) as f:
        reader = csv.reader(f)
        try:
            header = next(reader, None)
            if header != SCORE_COLUMNS:
                raise LatrefError("%s has columns %s, expected %s" % (path, header, SCORE_COLUMNS))
            rows = []
            for row in reader:
                if len(row) != len(SCORE_COLUMNS):
                    raise ValueError("a row has %d cells, not %d" % (len(row), len(SCORE_COLUMNS)))
                tag = row[3].strip()
                rows.append((int(row[0]), num(row[1]), num(row[2]), int(tag) if tag else -1))
        except (csv.Error, TypeError, ValueError) as exc:  # NUL bytes or a block of zeros from a power loss,
            raise LatrefError("%s is damaged (%s); score the tub again" % (path, exc))   # a short or edited row
    return rows


def read_scores(folder):
    """scores.csv as numpy arrays: ``_index`` and ``anomaly`` (int64, -1 = unscored), ``pcc``,
    ``pcc_smoothed`` (float, NaN = unscored; ``pcc_smoothed`` also on a segment shorter than the
    window, which the fused decision judges on the 1-s scale alone)."""
    import numpy as np
    rows = _score_rows(folder)
    cols = list(zip(*rows)) if rows else [(), (), (), ()]
    return {"_index": np.array(cols[0], dtype=np.int64), "pcc": np.array(cols[1], dtype=np.float64),
            "pcc_smoothed": np.array(cols[2], dtype=np.float64), "anomaly": np.array(cols[3], dtype=np.int64)}


def read_tags(folder):
    """scores.csv as {_index: 1 | 0 | -1 (unscored)}: what donkey train's filter needs."""
    return dict((row[0], row[3]) for row in _score_rows(folder))


def spans(indexes, flags):
    """Contiguous runs of flagged _index values as [first, last] pairs (the summary's ``flagged_spans``)."""
    import numpy as np
    from donkey_latref.runs import index_runs
    return [list(r) for r in index_runs(np.asarray(indexes)[np.asarray(flags) == 1])]


# -- signals.csv ----------------------------------------------------------------------
def write_signals(folder, indexes, signals, decision):
    """The fused decision's image signals (smoothed) and its z: ``_index,<signal>_smoothed...,decision_z``.
    A PCC-only decision has none: no file (one left by an earlier fused run is removed)."""
    path = os.path.join(str(folder), SIGNALS_CSV)
    if not signals or decision is None:
        if os.path.exists(path):
            os.unlink(path)
        return
    names = list(signals)
    rows = [",".join(["_index"] + ["%s_smoothed" % n for n in names] + ["decision_z"]) + "\n"]
    cols = [signals[n] for n in names] + [decision]
    rows += ["%d,%s\n" % (i, ",".join(_fmt(c[k]) for c in cols)) for k, i in enumerate(indexes)]
    fsutil.atomic_write(path, "".join(rows))


def read_signals(folder):
    """signals.csv as {column: array}, or None when the decision wrote none."""
    import numpy as np
    path = os.path.join(str(folder), SIGNALS_CSV)
    if not os.path.isfile(path):
        return None
    data = np.genfromtxt(path, delimiter=",", names=True)
    return dict((k, np.atleast_1d(data[k])) for k in data.dtype.names)


# -- summary.json ---------------------------------------------------------------------
def write_summary(folder, summary):
    fsutil.atomic_write(os.path.join(str(folder), SUMMARY_JSON), json.dumps(_stamped(summary), indent=2,
                                                                            sort_keys=True))


def read_summary(folder):
    """summary.json as a dict; LatrefError (one line) when absent, damaged or of a newer schema."""
    path = os.path.join(str(folder), SUMMARY_JSON)
    if not os.path.isfile(path):
        raise LatrefError("no summary at %s; run `latref score` or `latref clean` first" % path)
    try:
        with open(path) as f:
            summary = json.load(f)
    except (ValueError, UnicodeDecodeError) as exc:
        raise LatrefError("%s is damaged (%s); score the tub again" % (path, exc))
    if not isinstance(summary, dict):
        raise LatrefError("%s is damaged (not a JSON object); score the tub again" % path)
    if _checked_version(summary, path).get(VERSION_KEY, 1) < 2 and "threshold_rule" in summary:
        summary.setdefault("decision_config", summary.pop("threshold_rule"))      # version 1's word for it
    return summary


def scored_tub_id(folder):
    """The ``tub_id`` the scores in ``folder`` were written for, '' when unknown (no or a damaged summary)."""
    try:
        return str(read_summary(folder).get("tub_id") or "")
    except (LatrefError, OSError):
        return ""


# -- ledger.json ----------------------------------------------------------------------
def read_ledger_file(folder):
    """ledger.json as a dict, None when there is none. ValueError when it is not JSON or not an object
    (the caller knows what a damaged ledger costs), LatrefError when it is of a newer schema."""
    path = os.path.join(str(folder), LEDGER_JSON)
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        ledger = json.load(f)
    if not isinstance(ledger, dict):
        raise ValueError("not a JSON object")
    return _checked_version(ledger, path)


def write_ledger(folder, ledger):
    """Replace ledger.json atomically (``fsutil.atomic_write``), stamped with this schema's version."""
    fsutil.atomic_write(os.path.join(str(folder), LEDGER_JSON), json.dumps(_stamped(ledger), indent=1))


def manifest_is_latrefs(ledger, session_line):
    """Whether the manifest whose session line (its 4th JSON line) is ``session_line`` is the one
    latref last wrote, edited since or not (donkeycar keeps the write stamp through its own saves):
    only then is a deletion of latref's missing from it the owner's undelete. A copy or a backup
    put back never saw latref's write."""
    return bool(ledger.get("write")) and session_line.get(WRITE_KEY) == ledger["write"]
