"""The one events-file format (labelled stretches of a tub) and event-level evaluation.

An events file is a CSV with the header ``first,last,kind,source,note``, one event a line:

- ``first``, ``last``: tub ``_index`` values, inclusive (``first <= last``);
- ``kind``: a short lower-case word saying what happens (``frozen``, ``crash``, ``feet``,
  ``furniture``, ``cups``, ``not_driving``, ``off_track``, ``person``, ...). The kind ``clean``
  marks a labelled stretch of rare-but-normal driving (a bright wall passed once a lap): any flag
  there is a false flag;
- ``source``: ``label`` (decided by looking at frames), ``owner`` (a run the tub's owner
  soft-deleted: a weak label) or ``review`` (decided on latref's review page);
- ``note``: free text (quoted by the CSV rules when it holds a comma).

Every reader and writer of the format goes through this module (``read_events``,
``write_events``, ``check_events``). ``evaluate`` scores a detector's 0/1 flags over a tub's
live ``_index`` array against such events (see its docstring for the definitions).

Pure numpy and the standard library, Python 3.6-safe (no torch): it may run on the car.
"""
import csv
import io
import re
from typing import NamedTuple

import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import atomic_write
from donkey_latref.runs import runs

HEADER = ["first", "last", "kind", "source", "note"]
SOURCES = ("label", "owner", "review")
CLEAN = "clean"
_KIND = re.compile(r"^[a-z][a-z0-9_]{0,31}$")


class Event(NamedTuple):
    """One labelled stretch: ``first``..``last`` (tub ``_index``, inclusive)."""
    first: int
    last: int
    kind: str
    source: str = "label"
    note: str = ""


# ---------------------------------------------------------------------------------------- the file

def read_events(path):
    """The events of ``path`` in file order. A file that breaks the format -> LatrefError, one line
    naming the file and the line. UTF-8, with or without the byte-order mark a spreadsheet's
    "CSV UTF-8" puts first."""
    path = str(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            text = fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise LatrefError("cannot read events file %s: %s" % (path, getattr(exc, "strerror", None) or exc))
    if "\0" in text:
        raise LatrefError("events file %s is damaged (NUL bytes)" % path)
    rows = csv.reader(io.StringIO(text))
    events = []
    try:
        for row in rows:
            line = rows.line_num
            if line == 1:
                if [c.strip() for c in row] != HEADER:
                    raise LatrefError("events file %s line 1: header must be %s, found %s"
                                      % (path, ",".join(HEADER), ",".join(row) or "an empty line"))
                continue
            if not row or all(not c.strip() for c in row):
                continue                                   # a blank line
            events.append(_parse_row(row, path, line))
    except csv.Error as exc:
        raise LatrefError("events file %s line %d: %s" % (path, rows.line_num, exc))
    if rows.line_num == 0:
        raise LatrefError("events file %s is empty: its first line must be %s" % (path, ",".join(HEADER)))
    return events


def _parse_row(row, path, line):
    where = "events file %s line %d" % (path, line)
    if len(row) != len(HEADER):
        raise LatrefError("%s: %d fields, expected %d (%s)" % (where, len(row), len(HEADER), ",".join(HEADER)))
    first, last, kind, source, note = (c.strip() for c in row)
    try:
        first_i, last_i = int(first), int(last)
    except ValueError:
        raise LatrefError("%s: first and last must be whole _index values, found %r and %r"
                          % (where, first, last))
    problem = _event_problem(Event(first_i, last_i, kind, source, note))
    if problem:
        raise LatrefError("%s: %s" % (where, problem))
    return Event(first_i, last_i, kind, source, note)


def _event_problem(ev):
    """What is wrong with one event on its own ('' when nothing)."""
    if ev.first < 0 or ev.last < 0:
        return "negative _index (%d..%d)" % (ev.first, ev.last)
    if ev.first > ev.last:
        return "first %d is after last %d" % (ev.first, ev.last)
    if not _KIND.match(ev.kind or ""):
        return "kind %r is not a short lower-case word (a-z, 0-9, _)" % (ev.kind,)
    if ev.source not in SOURCES:
        return "source %r is not one of %s" % (ev.source, ", ".join(SOURCES))
    return ""


def format_events(events):
    """The file's text for ``events`` (sorted by first, then last)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(HEADER)
    for ev in sorted(events, key=lambda e: (e.first, e.last, e.source, e.kind)):
        w.writerow([int(ev.first), int(ev.last), ev.kind, ev.source, " ".join(str(ev.note or "").split())])
    return buf.getvalue()


def write_events(path, events):
    """Write ``events`` to ``path`` atomically (a temp file beside it, fsync, rename), sorted.
    Each event is checked on its own first (LatrefError naming the event); nothing is written then."""
    events = [Event(int(e[0]), int(e[1]), *e[2:]) for e in events]
    for ev in events:
        problem = _event_problem(ev)
        if problem:
            raise LatrefError("cannot write %s: event %d..%d: %s" % (path, ev.first, ev.last, problem))
    atomic_write(str(path), format_events(events).encode("utf-8"))


def check_events(events, indexes=None):
    """The problems of a list of events, one line each ([] when none):

    - an event that is wrong on its own (first after last, a negative _index, a bad kind, an
      unknown source);
    - two events of the same source that overlap; a ``clean`` event overlapping a non-clean one
      of any source (an owner's run may repeat a label: that is allowed);
    - with ``indexes`` (every ``_index`` the tub holds, live and soft-deleted): an event whose
      first or last is not a record of the tub.
    """
    problems = []
    for ev in events:
        p = _event_problem(ev)
        if p:
            problems.append("event %d..%d %s: %s" % (ev.first, ev.last, ev.kind, p))
    ordered = sorted(events, key=lambda e: (e.first, e.last))
    for i, a in enumerate(ordered):
        for b in ordered[i + 1:]:
            if b.first > a.last:
                break
            if a.source == b.source:
                problems.append("events %d..%d %s and %d..%d %s (%s) overlap"
                                % (a.first, a.last, a.kind, b.first, b.last, b.kind, a.source))
            elif (a.kind == CLEAN) != (b.kind == CLEAN):
                problems.append("clean event %d..%d overlaps %s event %d..%d"
                                % ((a.first, a.last, b.kind, b.first, b.last) if a.kind == CLEAN
                                   else (b.first, b.last, a.kind, a.first, a.last)))
    if indexes is not None:
        have = np.unique(np.asarray(indexes, dtype=np.int64))
        for ev in events:
            missing = [v for v in (ev.first, ev.last) if not _member(have, v)]
            if missing:
                problems.append("event %d..%d %s: _index %s is not a record of the tub"
                                % (ev.first, ev.last, ev.kind, " and ".join(str(v) for v in missing)))
    return problems


def _member(sorted_values, v):
    k = int(np.searchsorted(sorted_values, v))
    return k < sorted_values.size and int(sorted_values[k]) == int(v)


# --------------------------------------------------------------------------------- making events

def events_from_mask(indexes, mask, kind, source="label", note=""):
    """One event per run of True in ``mask`` over consecutive positions of ``indexes`` (a tub's
    live ``_index`` array in order): how an injected stretch or a flagged run becomes an event."""
    idx = np.asarray(indexes, dtype=np.int64)
    return [Event(int(idx[a]), int(idx[b - 1]), kind, source, note) for a, b in runs(mask)]


# ---------------------------------------------------------------------------------- evaluation

def evaluate(indexes, flags, events, margin=10, sources=None):
    """Event-level and frame-level metrics of 0/1 ``flags`` over a tub's live ``indexes``.

    ``indexes``: the live ``_index`` values (any order; sorted here, ``flags`` with them);
    ``flags``: 1 = flagged; ``events``: Event list; ``sources``: only events of these sources
    (None: all). Distances and margins are in ``_index`` units; a flagged run is a maximal run of
    flagged frames at consecutive live positions.

    - An event's frames are the live frames with first <= _index <= last; an event without live
      frames is counted in ``n_absent`` and left out of the rest.
    - *Caught*: at least half of an event's frames are flagged. ``event_recall`` = caught / events
      (non-clean events only), also per kind.
    - *Clean frames*: live frames farther than ``margin`` from every non-clean event (frames of
      ``clean`` events are clean frames). ``n_clean`` counts them.
    - *False frames*: flagged clean frames; ``false_frames_per_10k`` = 10,000 x false / n_clean.
      One long run over everything is no free pass: its frames outside the events count.
    - *False events*: flagged runs touching no non-clean event widened by ``margin``;
      ``false_events_per_10k`` = 10,000 x those runs / n_clean.
    - *Boundary error* of a caught event: |_index of the first flagged frame - the event's first
      live _index| and the same at the end, taken over the flagged runs that overlap the event;
      ``boundary_start``/``boundary_end`` their means over caught events, ``boundary_error`` the
      mean of both.
    - ``frame_recall``: flagged event frames / event frames; ``frame_precision``: flagged event
      frames / flagged frames (0.0 when nothing is flagged, NaN when there is no event frame).
    - ``per_kind``: for each non-clean kind the same counts; for ``clean`` the frames flagged in
      the clean events and how many clean events hold any flag (``n_touched``).
    - ``events``: one dict per event (first, last, kind, source, n_frames, n_flagged, caught,
      start_error, end_error).

    Rates with nothing to count are NaN.
    """
    idx = np.asarray(indexes, dtype=np.int64).ravel()
    f = np.asarray(flags)
    if f.ndim != 1 or f.size != idx.size:
        raise LatrefError("flags and indexes differ in length: %d vs %d" % (f.size, idx.size))
    if f.size and (not np.all(np.isfinite(f.astype(np.float64))) or not np.isin(f, (0, 1)).all()):
        raise LatrefError("flags must be 0 or 1 (an unscored frame is 0 here)")
    order = np.argsort(idx, kind="mergesort")
    idx, f = idx[order], f[order].astype(bool)
    if idx.size > 1 and np.any(np.diff(idx) == 0):
        raise LatrefError("indexes hold the same _index twice")
    chosen = [e for e in events if sources is None or e.source in set(sources)]
    n = idx.size

    def span(first, last):
        return int(np.searchsorted(idx, first, "left")), int(np.searchsorted(idx, last, "right"))

    in_event = np.zeros(n, bool)        # inside a non-clean event
    near_event = np.zeros(n, bool)      # inside one widened by margin
    for ev in chosen:
        if ev.kind == CLEAN:
            continue
        a, b = span(ev.first, ev.last)
        in_event[a:b] = True
        a, b = span(ev.first - margin, ev.last + margin)
        near_event[a:b] = True
    clean = ~near_event
    n_clean = int(clean.sum())
    flag_runs = runs(f)

    rows, absent = [], 0
    for ev in chosen:
        a, b = span(ev.first, ev.last)
        if b <= a:
            absent += 1
            continue
        k = int(f[a:b].sum())
        row = {"first": int(ev.first), "last": int(ev.last), "kind": ev.kind, "source": ev.source,
               "n_frames": b - a, "n_flagged": k, "caught": bool(2 * k >= (b - a)) and ev.kind != CLEAN,
               "start_error": None, "end_error": None}
        if row["caught"]:
            over = [(s, e) for s, e in flag_runs if s < b and e > a]
            row["start_error"] = abs(int(idx[over[0][0]]) - int(idx[a]))
            row["end_error"] = abs(int(idx[over[-1][1] - 1]) - int(idx[b - 1]))
        rows.append(row)

    false_runs = [(s, e) for s, e in flag_runs if not near_event[s:e].any()]
    false_frames = int((f & clean).sum())
    tp, n_pos, n_flag = int((f & in_event).sum()), int(in_event.sum()), int(f.sum())
    out = {"n_frames": n, "n_flagged": n_flag, "n_clean": n_clean, "margin": margin, "n_absent": absent,
           "false_frames": false_frames, "false_events": len(false_runs),
           "false_frames_per_10k": _per10k(false_frames, n_clean),
           "false_events_per_10k": _per10k(len(false_runs), n_clean),
           "frame_recall": tp / n_pos if n_pos else float("nan"),
           "frame_precision": (tp / n_flag if n_flag else 0.0) if n_pos else float("nan"),
           "n_event_frames": n_pos, "tp": tp,
           "false_runs": [(int(idx[s]), int(idx[e - 1])) for s, e in false_runs]}
    out.update(_event_counts([r for r in rows if r["kind"] != CLEAN]))
    per_kind = {}
    for kind in sorted(set(r["kind"] for r in rows)):
        mine = [r for r in rows if r["kind"] == kind]
        if kind == CLEAN:
            nf, nfl = sum(r["n_frames"] for r in mine), sum(r["n_flagged"] for r in mine)
            per_kind[kind] = {"n_events": len(mine), "n_frames": nf, "n_flagged": nfl,
                              "n_touched": sum(1 for r in mine if r["n_flagged"]),
                              "false_frames_per_10k": _per10k(nfl, nf)}
        else:
            d = _event_counts(mine)
            nf = sum(r["n_frames"] for r in mine)
            d.update(n_frames=nf, n_flagged=sum(r["n_flagged"] for r in mine),
                     frame_recall=sum(r["n_flagged"] for r in mine) / nf)
            per_kind[kind] = d
    out["per_kind"] = per_kind
    out["events"] = rows
    return out


def _per10k(count, n):
    return 1e4 * count / n if n else float("nan")


def _event_counts(rows):
    caught = [r for r in rows if r["caught"]]
    starts = [r["start_error"] for r in caught]
    ends = [r["end_error"] for r in caught]
    nan = float("nan")
    return {"n_events": len(rows), "n_caught": len(caught),
            "event_recall": len(caught) / len(rows) if rows else nan,
            "boundary_start": float(np.mean(starts)) if caught else nan,
            "boundary_end": float(np.mean(ends)) if caught else nan,
            "boundary_error": float(np.mean(starts + ends)) if caught else nan}


def format_metrics(result, title=""):
    """A plain-text table of ``evaluate``'s result: the totals, then one line per kind."""
    def num(v, digits=2):
        if v is None or (isinstance(v, float) and v != v):
            return "-"
        return ("%d" % v) if isinstance(v, int) else ("%.*f" % (digits, v))
    lines = []
    if title:
        lines.append(title)
    r = result
    lines.append("frames %d, flagged %d, clean %d (margin %d)%s"
                 % (r["n_frames"], r["n_flagged"], r["n_clean"], r["margin"],
                    ", %d events without live frames left out" % r["n_absent"] if r["n_absent"] else ""))
    lines.append("event recall %s (%d of %d caught)   false events / 10k clean %s (%d)   "
                 "false frames / 10k clean %s (%d)"
                 % (num(r["event_recall"], 3), r["n_caught"], r["n_events"], num(r["false_events_per_10k"]),
                    r["false_events"], num(r["false_frames_per_10k"], 1), r["false_frames"]))
    lines.append("boundary error %s frames (start %s, end %s)   frame recall %s   frame precision %s"
                 % (num(r["boundary_error"], 1), num(r["boundary_start"], 1), num(r["boundary_end"], 1),
                    num(r["frame_recall"], 3), num(r["frame_precision"], 3)))
    if r["per_kind"]:
        lines.append("%-14s %7s %7s %8s %9s %9s %12s" % ("kind", "events", "caught", "recall", "frames",
                                                          "flagged", "boundary"))
        for kind, d in r["per_kind"].items():
            if kind == CLEAN:
                lines.append("%-14s %7d %7s %8s %9d %9d %12s   (%d clean events touched)"
                             % (kind, d["n_events"], "-", "-", d["n_frames"], d["n_flagged"], "-", d["n_touched"]))
            else:
                lines.append("%-14s %7d %7d %8s %9d %9d %12s"
                             % (kind, d["n_events"], d["n_caught"], num(d["event_recall"], 3), d["n_frames"],
                                d["n_flagged"], num(d["boundary_error"], 1)))
    return "\n".join(lines)
