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
import csv
import json
import os
import time
from pathlib import Path

import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.offline.tubs import TubIndex, is_writable, read_manifest_lines

SCORES_CSV = "scores.csv"
SUMMARY_JSON = "summary.json"
LEDGER_JSON = "ledger.json"
SCORE_COLUMNS = ["_index", "pcc", "pcc_smoothed", "anomaly"]


def atomic_write_text(path: Path, text: str):
    """Write-then-rename, with fsync of the file and of its folder."""
    path = Path(path)
    tmp = path.with_name(".%s.latref-tmp" % path.name)
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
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
    return {"_index": np.array([int(r["_index"]) for r in rows], dtype=np.int64),
            "pcc": np.array([num(r["pcc"]) for r in rows]),
            "pcc_smoothed": np.array([num(r["pcc_smoothed"]) for r in rows]),
            "anomaly": np.array([int(r["anomaly"]) if r["anomaly"] != "" else -1 for r in rows], dtype=np.int64)}


def write_summary(sidecar: Path, summary: dict):
    atomic_write_text(sidecar / SUMMARY_JSON, json.dumps(summary, indent=2, sort_keys=True))


def read_summary(sidecar: Path):
    path = Path(sidecar) / SUMMARY_JSON
    if not path.is_file():
        raise LatrefError("no summary at %s; run `latref score` or `latref clean` first" % path)
    return json.loads(path.read_text())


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


def read_ledger(sidecar: Path):
    path = Path(sidecar) / LEDGER_JSON
    if not path.is_file():
        return {"deleted_by_latref": [], "history": []}
    return json.loads(path.read_text())


def check_can_apply(tub: TubIndex):
    """Refuse --apply where donkeycar would skip other records than the flagged ones."""
    if not tub.positions_match_indexes:
        raise LatrefError(
            "%s: record _index values do not match their positions (catalogs do not start at _index 0 or have "
            "holes); donkeycar 5.3 would skip the wrong records, so --apply is refused (run without --apply to get the "
            "scores)" % tub.path)
    if not is_writable(tub.path / "manifest.json") or not is_writable(tub.path):
        raise LatrefError("%s is read-only; cannot --apply (scores are still written)" % tub.path)


def apply_tags(tub: TubIndex, sidecar: Path, flagged_indexes, model_id=None):
    """Soft-delete ``flagged_indexes`` in the tub's manifest; returns how many were added."""
    check_can_apply(tub)
    current = set(int(i) for i in read_manifest_lines(tub.path)[4].get("deleted_indexes", []))
    ledger = read_ledger(sidecar)
    ours = set(ledger["deleted_by_latref"])
    new = set(int(i) for i in flagged_indexes) - current
    ledger["deleted_by_latref"] = sorted(ours | new)
    ledger["history"].append({"time": time.strftime("%Y-%m-%dT%H:%M:%S"), "action": "apply",
                              "added": len(new), "model_id": model_id})
    atomic_write_text(Path(sidecar) / LEDGER_JSON, json.dumps(ledger, indent=1))   # ledger first
    _write_deleted(tub.path, current | new)
    return len(new)


def restore(tub_path: Path, sidecar: Path):
    """Undo every latref deletion, leaving the owner's deletions untouched; returns count restored."""
    ledger = read_ledger(sidecar)
    ours = set(ledger["deleted_by_latref"])
    if not ours:
        return 0
    current = set(int(i) for i in read_manifest_lines(tub_path)[4].get("deleted_indexes", []))
    restored = current & ours
    _write_deleted(tub_path, current - ours)                # manifest first, then the ledger
    ledger["deleted_by_latref"] = []
    ledger["history"].append({"time": time.strftime("%Y-%m-%dT%H:%M:%S"), "action": "restore",
                              "restored": len(restored)})
    atomic_write_text(Path(sidecar) / LEDGER_JSON, json.dumps(ledger, indent=1))
    return len(restored)
