"""The tags latref writes beside a tub: scores.csv (a contract: the filter hook and users read it),
signals.csv and summary.json, each replaced atomically (write a temp file, fsync, rename).
Soft-deleting the flagged records (``--apply``) and undoing it is ``ledger``.
"""
import csv
import json
from pathlib import Path

import numpy as np

from donkey_latref import fsutil
from donkey_latref.errors import LatrefError

SCORES_CSV = "scores.csv"
SUMMARY_JSON = "summary.json"
SCORE_COLUMNS = ["_index", "pcc", "pcc_smoothed", "anomaly"]


def atomic_write_text(path: Path, text: str):
    """Write-then-rename, with fsync of the file and of its folder (``fsutil.atomic_write``). A file it
    replaces keeps its permissions and (where allowed) its owner: `sudo latref clean --apply` must not
    leave the car's user unable to write its own manifest. LatrefError (one line) when it cannot write."""
    fsutil.atomic_write(path, text)


def stage_write(path: Path, text: str):
    """The first half of ``atomic_write_text``: the temp file beside ``path`` holding ``text`` (fsynced,
    mode and owner of ``path``)."""
    fsutil.sweep_temps(path)
    return Path(fsutil.stage_file(path, text))


def commit_write(tmp: Path, path: Path):
    """The second half of ``atomic_write_text``: the rename, and the folder's fsync."""
    fsutil.commit_file(tmp, path)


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
        try:
            if reader.fieldnames != SCORE_COLUMNS:
                raise LatrefError("%s has columns %s, expected %s" % (path, reader.fieldnames, SCORE_COLUMNS))
            rows = list(reader)
        except csv.Error as exc:                  # NUL bytes, or a block of zeros left by a power loss
            raise LatrefError("%s is damaged (%s); score the tub again" % (path, exc))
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
