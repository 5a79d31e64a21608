"""Tags and reversible cleaning: scores.csv, summary.json, --apply and restore.

``--apply`` soft-deletes flagged records through the manifest's own
``deleted_indexes`` (what ``donkey train`` and ``donkey ui`` honour). Which
indexes latref added is kept in ``SIDECAR/ledger.json``, so ``restore``
removes exactly those and never an index the owner deleted. Both files are
replaced atomically (write a temp file, fsync, rename): a kill at any moment
leaves either the old or the new manifest, never a torn one. The ledger is
written before the manifest, so it always covers every latref deletion.
Nothing is removed from disk.
"""
import contextlib
import csv
import json
import os
import stat
import logging
import time
from pathlib import Path

import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import is_writable
from donkey_latref.offline.tubs import SIDECAR as SIDECAR_NAME
from donkey_latref.offline.tubs import TubIndex, read_manifest_lines

logger = logging.getLogger(__name__)

SCORES_CSV = "scores.csv"
SUMMARY_JSON = "summary.json"
LEDGER_JSON = "ledger.json"
SCORE_COLUMNS = ["_index", "pcc", "pcc_smoothed", "anomaly"]


def atomic_write_text(path: Path, text: str):
    """Write-then-rename, with fsync of the file and of its folder. A file it replaces keeps its
    permissions and (where allowed) its owner: `sudo latref clean --apply` must not leave the
    car's user unable to write its own manifest. LatrefError (one line) when it cannot write."""
    path = Path(path)
    tmp = path.with_name(".%s.latref-tmp" % path.name)
    try:
        before = os.stat(str(path))
    except OSError:
        before = None
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        if before is not None:
            os.chmod(str(tmp), stat.S_IMODE(before.st_mode))
            with contextlib.suppress(OSError, AttributeError):     # only root may give a file away
                if (before.st_uid, before.st_gid) != (os.getuid(), os.getgid()):
                    os.chown(str(tmp), before.st_uid, before.st_gid)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise LatrefError("cannot write %s: %s" % (path, exc.strerror or exc))
    try:
        fd = os.open(str(path.parent), os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def _fmt(v):
    return "" if v is None or not np.isfinite(v) else "%.6f" % v


def write_scores(sidecar: Path, indexes, pcc, smoothed, anomaly):
    """One row per live record; unscored frames have empty pcc/pcc_smoothed/anomaly."""
    rows = ["%s\n" % ",".join(SCORE_COLUMNS)]
    for i, p, s, a in zip(indexes, pcc, smoothed, anomaly):
        flag = "" if a < 0 else str(int(a))
        rows.append("%d,%s,%s,%s\n" % (i, _fmt(p), _fmt(s), flag))
    atomic_write_text(sidecar / SCORES_CSV, "".join(rows))


SIGNALS_CSV = "signals.csv"


def write_signals(sidecar: Path, indexes, signals, decision):
    """The fused decision's image signals (smoothed) and its z, beside scores.csv (whose columns are a
    contract): ``_index,<signal>_smoothed...,decision_z``. A PCC-only decision has none: no file."""
    path = sidecar / SIGNALS_CSV
    if not signals or decision is None:
        if path.exists():
            path.unlink()   # ours, from an earlier fused run: it would describe another decision
        return
    names = list(signals)
    rows = [",".join(["_index"] + ["%s_smoothed" % n for n in names] + ["decision_z"]) + "\n"]
    cols = [signals[n] for n in names] + [decision]
    rows += ["%d,%s\n" % (i, ",".join(_fmt(c[k]) for c in cols)) for k, i in enumerate(indexes)]
    atomic_write_text(path, "".join(rows))


def read_signals(sidecar: Path):
    path = Path(sidecar) / SIGNALS_CSV
    if not path.is_file():
        return None
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {k: np.atleast_1d(data[k]) for k in data.dtype.names}


def read_scores(sidecar: Path):
    """dict with numpy arrays _index, pcc, pcc_smoothed, anomaly (-1 = unscored)."""
    path = Path(sidecar) / SCORES_CSV
    if not path.is_file():
        raise LatrefError("no scores at %s; run `latref score` or `latref clean` first" % path)
    with open(path) as f:
        reader = csv.DictReader(f)
        if reader.fieldnames != SCORE_COLUMNS:
            raise LatrefError("%s has columns %s, expected %s" % (path, reader.fieldnames, SCORE_COLUMNS))
        rows = list(reader)
    num = lambda s: float(s) if s != "" else np.nan  # noqa: E731
    try:
        return {"_index": np.array([int(r["_index"]) for r in rows], dtype=np.int64),
                "pcc": np.array([num(r["pcc"]) for r in rows]),
                "pcc_smoothed": np.array([num(r["pcc_smoothed"]) for r in rows]),
                "anomaly": np.array([int(r["anomaly"]) if r["anomaly"] != "" else -1 for r in rows], dtype=np.int64)}
    except (TypeError, ValueError) as exc:        # a short or edited row
        raise LatrefError("%s is damaged (%s); score the tub again" % (path, exc))


def write_summary(sidecar: Path, summary: dict):
    atomic_write_text(sidecar / SUMMARY_JSON, json.dumps(summary, indent=2, sort_keys=True))


def read_summary(sidecar: Path):
    path = Path(sidecar) / SUMMARY_JSON
    if not path.is_file():
        raise LatrefError("no summary at %s; run `latref score` or `latref clean` first" % path)
    try:
        summary = json.loads(path.read_text())
    except ValueError as exc:
        raise LatrefError("%s is damaged (%s); score the tub again" % (path, exc))
    if not isinstance(summary, dict):
        raise LatrefError("%s is damaged (not a JSON object); score the tub again" % path)
    return summary


def spans(indexes, flags):
    """Contiguous runs of flagged _index values as [first, last] pairs."""
    idx = np.asarray(indexes)[np.asarray(flags) == 1]
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) != 1)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [idx.size - 1]])
    return [[int(idx[a]), int(idx[b])] for a, b in zip(starts, ends)]


# -- manifest ------------------------------------------------------------------
def _write_deleted(tub_path: Path, deleted):
    """Rewrite manifest line 5 (catalog metadata) with a new deleted_indexes, atomically."""
    lines = read_manifest_lines(tub_path)
    lines[4]["deleted_indexes"] = sorted(int(i) for i in deleted)
    atomic_write_text(tub_path / "manifest.json", "".join(json.dumps(x) + "\n" for x in lines))


def tub_identity(tub_path: Path):
    """The tub's manifest ``created_at``, as text ('' when absent): tells this tub from another one
    recorded later at the same path (a `--workdir` sidecar is keyed by the path only)."""
    try:
        return repr(float(read_manifest_lines(Path(tub_path))[3].get("created_at")))
    except (LatrefError, TypeError, ValueError, AttributeError, IndexError, OSError):
        return ""


def read_ledger(sidecar: Path, tub_path: Path = None):
    """{"deleted_by_latref": [_index...], "history": [...], "tub_id": ...}; empty when latref never
    applied here. A damaged ledger is an error, not an empty one: it is the only record of which
    deletions are ours; so is a ledger of another tub that was at ``tub_path`` before."""
    path = Path(sidecar) / LEDGER_JSON
    if not path.is_file():
        return {"deleted_by_latref": [], "history": []}
    try:
        ledger = json.loads(path.read_text())
        ledger["deleted_by_latref"] = [int(i) for i in ledger["deleted_by_latref"]]
        ledger.setdefault("history", [])
        if not isinstance(ledger["history"], list):
            raise TypeError("history is not a list")
    except (ValueError, TypeError, KeyError, IndexError) as exc:
        raise LatrefError("%s is damaged (%s): it records which soft-deletions latref made, so nothing is "
                          "changed; repair it from its history or a backup" % (path, exc))
    if tub_path is not None:
        mine, theirs = tub_identity(tub_path), ledger.get("tub_id")
        if mine and theirs and mine != theirs:
            raise LatrefError("%s belongs to another tub that was at %s (created at %s; this one at %s), so it "
                              "cannot tell which deletions here are latref's; move that folder away"
                              % (path, tub_path, theirs, mine))
    return ledger


def latref_deletions(sidecar: Path, tub_path: Path = None):
    """The _index values latref soft-deleted in this tub (its ledger), as a set; a ledger of
    another tub counts as none (logged)."""
    try:
        return set(read_ledger(sidecar, tub_path)["deleted_by_latref"])
    except LatrefError as exc:
        if "belongs to another tub" not in str(exc):
            raise
        logger.warning("latref: %s; its deletions are treated as the owner's", exc)
        return set()


def check_writable(tub_path: Path, what):
    if not is_writable(Path(tub_path) / "manifest.json") or not is_writable(tub_path):
        raise LatrefError("%s is read-only; cannot %s" % (tub_path, what))


def check_can_apply(tub: TubIndex):
    """Refuse --apply where donkeycar would skip other records than the flagged ones."""
    if not tub.positions_match_indexes:
        raise LatrefError(
            "%s: record _index values do not match their positions (catalogs do not start at _index 0 or have "
            "holes); donkeycar 5.3 would skip the wrong records, so --apply is refused (run without --apply to get the "
            "scores)" % tub.path)
    check_writable(tub.path, "--apply (score it without --apply, with --workdir, to get the tags)")


def apply_tags(tub: TubIndex, sidecar: Path, flagged_indexes, model_id=None):
    """Make latref's soft-deletions in the tub's manifest exactly ``flagged_indexes``; returns
    (how many were added, how many of latref's earlier deletions were undone).

    The owner's deletions are never touched. latref's earlier ones that this run no longer flags
    come back (the tags say why: scores.csv covers them, ``pipeline.load_tubs``); those the owner
    has undone in donkey ui since are forgotten, not redone."""
    check_can_apply(tub)
    other = tub.path / SIDECAR_NAME
    if Path(sidecar) != other and latref_deletions(other, tub.path) & _manifest_deleted(tub.path):
        raise LatrefError("%s records soft-deletions latref made without --workdir; undo them first "
                          "(`latref restore %s`) or --apply without --workdir" % (other / LEDGER_JSON, tub.path))
    current = _manifest_deleted(tub.path)
    ledger = read_ledger(sidecar, tub.path)
    ours = set(ledger["deleted_by_latref"]) & current     # the rest the owner has restored in donkey ui
    owner = current - ours
    flagged = set(int(i) for i in flagged_indexes) - owner
    added, undone = flagged - current, ours - flagged
    ledger["tub_id"] = tub_identity(tub.path)
    ledger["history"].append({"time": time.strftime("%Y-%m-%dT%H:%M:%S"), "action": "apply",
                              "added": len(added), "undone": len(undone), "model_id": model_id})
    # the ledger always covers every latref deletion in the manifest: old and new first, then the new
    ledger["deleted_by_latref"] = sorted(ours | flagged)
    atomic_write_text(Path(sidecar) / LEDGER_JSON, json.dumps(ledger, indent=1))
    _write_deleted(tub.path, owner | flagged)
    ledger["deleted_by_latref"] = sorted(flagged)
    atomic_write_text(Path(sidecar) / LEDGER_JSON, json.dumps(ledger, indent=1))
    return len(added), len(undone)


def _manifest_deleted(tub_path: Path):
    return set(int(i) for i in read_manifest_lines(Path(tub_path))[4].get("deleted_indexes", []))


def restore(tub_path: Path, sidecar: Path):
    """Undo every latref deletion, leaving the owner's deletions untouched; returns count restored.

    No ledger in ``sidecar`` is an error: latref never applied there - or applied with another
    ``--workdir`` - and "restored 0" would hide the deletions still in place."""
    if not (Path(sidecar) / LEDGER_JSON).is_file():
        raise LatrefError("no latref ledger at %s: latref has soft-deleted nothing there (if --apply ran with "
                          "--workdir, pass the same --workdir to restore)" % (Path(sidecar) / LEDGER_JSON))
    ledger = read_ledger(sidecar, tub_path)
    ours = set(ledger["deleted_by_latref"])
    if not ours:
        return 0
    check_writable(tub_path, "restore")
    current = _manifest_deleted(tub_path)
    restored = current & ours
    _write_deleted(tub_path, current - ours)                # manifest first, then the ledger
    ledger["deleted_by_latref"] = []
    ledger["history"].append({"time": time.strftime("%Y-%m-%dT%H:%M:%S"), "action": "restore",
                              "restored": len(restored)})
    atomic_write_text(Path(sidecar) / LEDGER_JSON, json.dumps(ledger, indent=1))
    if (Path(sidecar) / SUMMARY_JSON).is_file():              # the report must not say "soft-deleted" any more
        with contextlib.suppress(LatrefError):
            summary = read_summary(sidecar)
            summary["applied"] = False
            summary["newly_deleted"] = 0
            write_summary(sidecar, summary)
    return len(restored)
