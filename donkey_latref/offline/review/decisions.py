"""A scored tub's events and the owner's decisions on them, as if made in donkey ui.

An *event* is a run of flagged records (``scores.csv``; its deciding signal from ``summary.json``)
or a range the owner added. The owner decides each one:

* **delete** soft-deletes every record of the event as the owner's own deletion: it goes into the
  manifest's ``deleted_indexes`` and *out of* latref's ledger list, so ``latref restore`` (which
  undoes only latref's deletions) and a later ``--apply`` leave it;
* **keep** marks the event's records ``kept_by_owner`` in the ledger - the rule for a record the
  owner put back in donkey ui: a later ``--apply`` never deletes it and the train filter trains on
  it; latref's own deletions inside the event come back;
* **undo** reverts the last change exactly; edges the owner moved and events the owner added are
  kept in the ledger (``review``), beside which decision came from the review (``history``).

Every manifest change goes through the ledger's journalled write under its lock, and is refused
with the ledger's own reason while another program holds the manifest open. The decided events are
written as an events file (``review_events.csv`` in the sidecar: the format of
``donkey_latref.events``, source ``review``) so a reviewed tub is a labelled tub.
"""
import contextlib
import io
import json
import re
import logging
import threading
import time

import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import is_writable
from donkey_latref import events as events_format
from donkey_latref.offline import ledger as ledger_mod
from donkey_latref.offline.review.reasons import reason_text
from donkey_latref.offline.tubs import check_is_tub, open_tub
from donkey_latref.sidecar import (REVIEW_EVENTS_CSV, SCORES_CSV, read_scores, read_signals, read_summary,
                                   sidecar_dir, spans, tub_identity, write_ledger)

logger = logging.getLogger(__name__)

REVIEW_KEY = "review"                 # the ledger's key for the review's own state
GAP_SECONDS = 1.0                     # a pause between two records longer than this is a gap in the drive
ACTIONS = ("keep", "delete")
DEFAULT_FRAME_S = 0.05                # donkeycar's 20 Hz, for a tub without usable record times
MIN_FRAME_S = 0.005                   # record times closer than this are no camera's (a copied tub)


def read_timestamps(path):
    """Each record's ``_timestamp_ms`` (float, NaN when absent), in donkeycar's record order."""
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.tub_v2 import Tub
    tub = Tub(str(path), read_only=True)
    out = []
    try:
        tub.manifest.deleted_indexes = set()
        for record in tub:
            try:
                out.append(float(record.get("_timestamp_ms")))
            except (TypeError, ValueError):
                out.append(float("nan"))
    except Exception as exc:                 # donkeycar raises what its JSON reader raises
        raise LatrefError("cannot read tub %s: %s" % (path, exc))
    finally:
        with contextlib.suppress(Exception):
            tub.manifest.deleted_indexes = set()
            tub.close()
    return np.asarray(out, dtype=np.float64)


def _round(values, digits=4):
    return [None if not np.isfinite(v) else round(float(v), digits) for v in values]


class TubReview:
    """One scored tub in the review: its timeline (read once) and its events (read from the ledger
    on every request, so a decision made elsewhere - another page, donkey ui - shows)."""

    def __init__(self, tub, workdir=None):
        self.path = check_is_tub(tub)
        self.workdir = workdir
        self.sidecar = sidecar_dir(self.path, workdir, create=False)
        if not (self.sidecar / SCORES_CSV).is_file():
            raise LatrefError("no scores at %s; run `latref clean` or `latref score` on %s first%s" % (
                self.sidecar / SCORES_CSV, self.path,
                "" if workdir else " (scored with --workdir? pass the same --workdir to review)"))
        self.scores = read_scores(self.sidecar)
        self.summary = read_summary(self.sidecar)
        scored, mine = self.summary.get("tub_id"), tub_identity(self.path)
        if scored and mine and scored != mine:
            raise LatrefError("the scores at %s are of another tub that was at %s before; score this one again"
                              % (self.sidecar, self.path))
        self.index = open_tub(self.path)
        self._lock = threading.Lock()
        self._overview = self._overview_json = None
        self._positions = {int(i): p for p, i in enumerate(self.index.indexes)}
        stamps = read_timestamps(self.path)
        if len(stamps) != len(self.index):
            stamps = np.full(len(self.index), np.nan)
        self.seconds = (stamps - np.nanmin(stamps)) / 1000.0 if np.isfinite(stamps).any() else stamps
        steps = np.diff(self.seconds)
        steps = steps[np.isfinite(steps) & (steps > 0)]
        self.frame_s = float(np.median(steps)) if steps.size else 0.0
        if not MIN_FRAME_S <= self.frame_s:      # no times, or a tub written faster than any camera runs
            self.frame_s = DEFAULT_FRAME_S
            self.seconds = np.arange(len(self.index)) * DEFAULT_FRAME_S
        self.rate = 1.0 / self.frame_s
        detected = spans(self.scores["_index"], self.scores["anomaly"])
        names = {}
        by = (self.summary.get("flagged_by") or {}).get("spans") or []
        for span, name in zip(self.summary.get("flagged_spans") or [], by):
            with contextlib.suppress(TypeError, ValueError):
                names[(int(span[0]), int(span[1]))] = str(name)
        self.detected = [(a, b, names.get((a, b), "pcc" if not by else None)) for a, b in detected]
        self.curve, self.threshold, self.curve_label = self._decision_curve()

    # -- the timeline (static) --------------------------------------------------------------
    def _decision_curve(self):
        """The curve the decision was made on, per record position: the fused decision's z when
        signals.csv has it, else the smoothed PCC; its threshold; its name."""
        curve = np.full(len(self.index), np.nan)
        try:
            signals = read_signals(self.sidecar)
        except (OSError, ValueError) as exc:
            logger.warning("%s: signals.csv is unreadable (%s); showing the smoothed PCC", self.path.name, exc)
            signals = None
        rule = self.summary.get("decision_config") or {}
        if signals is not None and "decision_z" in signals and "_index" in signals:
            values, where, label = signals["decision_z"], signals["_index"], "decision (robust z)"
            try:
                threshold = -float(rule.get("z"))
            except (TypeError, ValueError):
                threshold = None
        else:
            values, where, label = self.scores["pcc_smoothed"], self.scores["_index"], "median-filtered PCC"
            threshold = self.summary.get("threshold")
        for i, v in zip(np.asarray(where).astype(np.int64), values):
            p = self._positions.get(int(i))
            if p is not None:
                curve[p] = v
        return curve, (float(threshold) if threshold is not None else None), label

    def _gaps(self):
        steps = np.diff(self.seconds)
        where = np.flatnonzero(np.isfinite(steps) & (steps > max(GAP_SECONDS, 10 * self.frame_s)))
        return [[int(self.index.indexes[p]), int(self.index.indexes[p + 1]), round(float(steps[p]), 1)]
                for p in where]

    def overview(self):
        """What the page draws the timeline from (sent once; the same for the server's life)."""
        if self._overview is None:
            self._overview = self._make_overview()
        return self._overview

    def overview_json(self):
        """``overview()`` as JSON bytes, encoded once (a long tub's is a few hundred kB)."""
        if self._overview_json is None:
            self._overview_json = json.dumps(self.overview(), separators=(",", ":")).encode()
        return self._overview_json

    def _make_overview(self):
        idx = self.index.indexes
        contiguous = len(idx) and int(idx[-1]) - int(idx[0]) == len(idx) - 1
        return {                  # rounded to what the page shows: a long tub's timeline is parsed first
            "name": self.path.name, "path": str(self.path), "records": len(self.index),
            "indexes": None if contiguous else [int(i) for i in idx], "first_index": int(idx[0]),
            "seconds": _round(self.seconds, 2), "curve": _round(self.curve, 3), "curve_label": self.curve_label,
            "threshold": self.threshold, "angles": _round(self.index.angles, 2),
            "throttles": _round(self.index.throttles, 2), "rate": round(self.rate, 2), "gaps": self._gaps(),
            "writable": is_writable(self.path / "manifest.json") and is_writable(self.path),
            "decision": self.summary.get("decision", ""), "events_file": str(self.events_path),
        }

    @property
    def events_path(self):
        return self.sidecar / REVIEW_EVENTS_CSV

    # -- the events (from the ledger) -----------------------------------------------------
    def _records(self, first, last):
        """The _index values of the tub's records within [first, last]."""
        idx = self.index.indexes
        a, b = np.searchsorted(idx, first, "left"), np.searchsorted(idx, last, "right")
        return set(int(i) for i in idx[a:b])

    def _merged(self, led):
        """The review's events: the ones it stored (decided, moved or added by the owner) and the
        detector's flagged runs it has not seen, in record order; a stored detector event whose run is
        no longer flagged and that the owner never touched is dropped."""
        stored = led.get(REVIEW_KEY) or {}
        events = [dict(e) for e in stored.get("events", [])]
        next_id = int(stored.get("next_id", 1))
        by_run = {tuple(e["detected"]): e for e in events if e.get("detected")}
        runs = set((a, b) for a, b, _ in self.detected)
        out = [e for e in events if e.get("source") == "owner" or e.get("decision")
               or tuple(e.get("detected") or ()) in runs or [e["first"], e["last"]] != e.get("detected")]
        for a, b, name in self.detected:
            if (a, b) not in by_run:
                out.append({"id": next_id, "first": a, "last": b, "detected": [a, b], "signal": name,
                            "decision": None, "source": "detector"})
                next_id += 1
        out.sort(key=lambda e: (e["first"], e["last"]))
        # a detector run that now overlaps an event the owner moved or added is that event's
        overlapping = _overlapping(out)
        out = [e for k, e in enumerate(out) if not (k in overlapping and e["source"] == "detector"
                                                     and not e.get("decision")
                                                     and [e["first"], e["last"]] == e["detected"])]
        return {"events": out, "undo": list(stored.get("undo", [])), "next_id": next_id}

    def state(self):
        """The events with their words, the deletions by whom, and what undo would revert."""
        with self._lock:
            led = ledger_mod.read_ledger(self.sidecar, self.path)
            current = ledger_mod.manifest_deleted(self.path)
            review = self._merged(led)
        ours = set(led["deleted_by_latref"]) & current
        kept = set(led.get("kept_by_owner", []))
        if ledger_mod.manifest_is_latrefs(led, ledger_mod.read_manifest_lines(self.path)[3]):
            kept |= set(led["deleted_by_latref"]) - current     # undone in donkey ui since (train_filter's rule)
        events = []
        for e in review["events"]:
            records = self._records(e["first"], e["last"])
            pa, pb = self._positions.get(e["first"]), self._positions.get(e["last"])
            seconds = None
            if pa is not None and pb is not None and np.isfinite(self.seconds[pa]) and np.isfinite(self.seconds[pb]):
                seconds = float(self.seconds[pb] - self.seconds[pa]) + self.frame_s
            events.append(dict(e, frames=len(records), seconds=None if seconds is None else round(seconds, 2),
                               reason=reason_text(e.get("signal"), seconds, len(records))))
        undo = review["undo"][-1] if review["undo"] else None
        return {"events": events, "owner_deleted": sorted(current - ours), "latref_deleted": sorted(ours),
                "kept_by_owner": sorted(kept), "undo": _describe(undo) if undo else None,
                "undo_op": {k: undo.get(k) for k in ("op", "event", "before")} if undo else None}

    # -- changes ----------------------------------------------------------------------------
    def decide(self, event_id, action):
        """Keep or delete one event (a decided event is re-decided: its earlier decision reverted first)."""
        if action not in ACTIONS:
            raise LatrefError("unknown decision %r (keep or delete)" % (action,))
        return self._change(lambda ch: ch.decide(int(event_id), action), manifest=True)

    def undo(self):
        """Revert the last change made in the review (a decision, an edge, an added event)."""
        return self._change(lambda ch: ch.undo(), manifest=None)

    def edges(self, event_id, first, last):
        """Move an undecided event's edges (kept within its neighbours and the tub)."""
        return self._change(lambda ch: ch.edges(int(event_id), int(first), int(last)), manifest=False)

    def add(self, first, last):
        """Add an event the detector missed over [first, last]; returns the state (the new event selected)."""
        return self._change(lambda ch: ch.add(int(first), int(last)), manifest=False)

    def _check_can_decide(self):
        if not self.index.positions_match_indexes:
            raise LatrefError("%s: record _index values do not match their positions; donkeycar 5.3 would skip the "
                              "wrong records, so the review cannot delete or keep here" % self.path)
        ledger_mod.check_writable(self.path, "record review decisions in it (the page still shows it)")

    def _change(self, mutate, manifest):
        """Read the ledger under its lock, let ``mutate`` change the sets and the review, and write:
        through the ledger's journalled manifest write when a decision is involved (refused while
        another program holds the manifest), else the ledger alone. Refused while another latref
        command writes this tub (``ledger.one_writer``: `latref clean --apply`, `restore`)."""
        with self._lock, ledger_mod.one_writer([self.path], sidecars=[self.sidecar]), \
                ledger_mod._ledger_lock(self.sidecar):
            led = ledger_mod.read_ledger(self.sidecar, self.path)
            current = ledger_mod.manifest_deleted(self.path)
            recorded = set(led["deleted_by_latref"])
            ours = recorded & current
            kept = ledger_mod._kept_by_owner(led) | ledger_mod._undone_by_owner(led, self.path, recorded - current)
            change = _Change(self, self._merged(led), current, ours, kept)
            mutate(change)
            if manifest is None:
                manifest = change.touches_decisions
            if manifest:
                self._check_can_decide()
            led["kept_by_owner"] = sorted(change.kept)
            led[REVIEW_KEY] = change.review
            led["tub_id"] = tub_identity(self.path)
            led["history"].append(dict(change.entry, time=time.strftime("%Y-%m-%dT%H:%M:%S%z"), source="review"))
            if manifest:
                led["deleted_by_latref"] = sorted(ours)
                ledger_mod._write_change(self.sidecar, led, self.path, current, change.current, change.ours)
            else:
                led["deleted_by_latref"] = sorted(change.ours)
                write_ledger(self.sidecar, led)
            self._write_events(change.review["events"])
        out = self.state()
        out["selected"] = change.selected
        return out

    def _write_events(self, events):
        """The decided events as labels (``donkey_latref.events``, source ``review``): a deleted event
        under its deciding signal's name (an added one ``missed``), a kept one ``clean``."""
        rows = []
        for e in events:
            if not e.get("decision"):
                continue
            if e["decision"] == "keep":
                kind, note = events_format.CLEAN, "kept by the owner"
            elif e.get("source") == "owner":
                kind, note = "missed", "missed by the detector, deleted by the owner"
            else:
                kind, note = _kind(e.get("signal")), "deleted by the owner"
            rows.append(events_format.Event(int(e["first"]), int(e["last"]), kind, "review", note))
        events_format.write_events(self.events_path, rows)


def _kind(signal):
    """A signal name as an events-file kind (a short lower-case word)."""
    word = re.sub(r"[^a-z0-9_]", "_", str(signal or "").split("@")[0].lower())[:32]
    return word if re.match(r"^[a-z]", word) else "flagged"


def _overlapping(events):
    """Positions of the events (sorted by first) that overlap another one, in one pass: an event overlaps an
    earlier one when the latest end before it reaches it, a later one when the next one starts inside it."""
    out, reach = set(), None
    for k, e in enumerate(events):
        if reach is not None and reach >= e["first"]:
            out.add(k)
        if k + 1 < len(events) and events[k + 1]["first"] <= e["last"]:
            out.add(k)
        reach = e["last"] if reach is None else max(reach, e["last"])
    return out


def _describe(op):
    what = {"delete": "the deletion of", "keep": "the keep of", "edges": "the edge change of",
            "add": "the added event"}.get(op.get("op"), op.get("op"))
    return "%s %d-%d" % (what, op.get("first", 0), op.get("last", 0))


class _Change(object):
    """One change to a tub's deletion sets and review state, in memory (``TubReview._change`` writes it)."""

    def __init__(self, review_of, review, current, ours, kept):
        self.tub = review_of
        self.review = review
        self.current, self.ours, self.kept = set(current), set(ours), set(kept)
        self.owner_before = self.current - self.ours        # the owner's own deletions: never touched
        self.entry = {}
        self.selected = None
        self.touches_decisions = False

    def _event(self, event_id):
        for e in self.review["events"]:
            if e["id"] == event_id:
                return e
        raise LatrefError("there is no event %d in %s (reload the page)" % (event_id, self.tub.path.name))

    def _op_of(self, event_id):
        for k in range(len(self.review["undo"]) - 1, -1, -1):
            op = self.review["undo"][k]
            if op.get("event") == event_id and op.get("op") in ACTIONS:
                return k
        return None

    # decisions
    def decide(self, event_id, action):
        e = self._event(event_id)
        self.touches_decisions = True
        if e.get("decision"):
            k = self._op_of(event_id)
            if k is not None:
                self._revert(self.review["undo"].pop(k))
            self.owner_before = self.current - self.ours      # the reverted decision's deletions were not
        records = self.tub._records(e["first"], e["last"])
        op = {"op": action, "event": event_id, "first": e["first"], "last": e["last"]}
        if action == "delete":
            op["added"] = sorted(records - self.current)
            op["taken"] = sorted(records & self.ours)        # latref's deletions that become the owner's
            op["unkept"] = sorted(records & self.kept)
            self.current |= records
            self.ours -= records
            self.kept -= records
        else:
            op["restored"] = sorted(records & self.ours)     # latref's deletions the owner puts back
            op["kept"] = sorted((records - self.owner_before) - self.kept)
            self.current -= records & self.ours
            self.ours -= records
            self.kept |= set(op["kept"])
        e["decision"] = action
        self.review["undo"].append(op)
        self.entry = {"action": "review-" + action, "first": e["first"], "last": e["last"],
                      "records": len(records), "event": event_id}
        self.selected = event_id

    def _revert(self, op):
        kind = op.get("op")
        if kind == "delete":
            added = set(op.get("added", []))
            self.current -= added
            self.ours |= set(op.get("taken", [])) & self.current
            self.kept |= set(op.get("unkept", []))
        elif kind == "keep":
            back = set(op.get("restored", [])) - self.current
            self.current |= back
            self.ours |= back
            self.kept -= set(op.get("kept", []))
        if kind in ACTIONS:
            with contextlib.suppress(LatrefError):
                self._event(op["event"])["decision"] = None
        elif kind == "edges":
            e = self._event(op["event"])
            e["first"], e["last"] = op["before"]
        elif kind == "add":
            self.review["events"] = [e for e in self.review["events"] if e["id"] != op["event"]]

    def undo(self):
        if not self.review["undo"]:
            raise LatrefError("nothing to undo in %s" % self.tub.path.name)
        op = self.review["undo"].pop()
        self.touches_decisions = op.get("op") in ACTIONS
        self._revert(op)
        self.entry = {"action": "review-undo", "undone": op.get("op"), "first": op.get("first"),
                      "last": op.get("last"), "event": op.get("event")}
        self.selected = op.get("event") if op.get("op") != "add" else None

    # edges and added events
    def _bounds(self, e):
        """The range an event may grow into: up to its neighbours, within the tub."""
        idx = self.tub.index.indexes
        low, high = int(idx[0]), int(idx[-1])
        for o in self.review["events"]:
            if o is e:
                continue
            if o["last"] < e["first"]:
                low = max(low, o["last"] + 1)
            elif o["first"] > e["last"]:
                high = min(high, o["first"] - 1)
        return low, high

    def edges(self, event_id, first, last):
        e = self._event(event_id)
        if e.get("decision"):
            raise LatrefError("event %d-%d is decided (%s); undo it (u) before moving its edges"
                              % (e["first"], e["last"], e["decision"]))
        low, high = self._bounds(e)
        first, last = max(first, low), min(last, high)
        if last < first:
            raise LatrefError("an event needs at least one frame")
        op = {"op": "edges", "event": event_id, "before": [e["first"], e["last"]], "first": first, "last": last}
        e["first"], e["last"] = first, last
        self.review["undo"].append(op)
        self.entry = {"action": "review-edges", "event": event_id, "before": op["before"], "first": first,
                      "last": last}
        self.selected = event_id

    def add(self, first, last):
        first, last = min(first, last), max(first, last)
        idx = self.tub.index.indexes
        first, last = max(first, int(idx[0])), min(last, int(idx[-1]))
        if last < first or not self.tub._records(first, last):
            raise LatrefError("%d-%d holds no record of %s" % (first, last, self.tub.path.name))
        for o in self.review["events"]:
            if o["first"] <= last and first <= o["last"]:
                raise LatrefError("%d-%d overlaps event %d-%d; move that event's edges instead"
                                  % (first, last, o["first"], o["last"]))
        event_id = self.review["next_id"]
        self.review["next_id"] = event_id + 1
        self.review["events"].append({"id": event_id, "first": first, "last": last, "detected": None,
                                      "signal": "owner", "decision": None, "source": "owner"})
        self.review["events"].sort(key=lambda e: (e["first"], e["last"]))
        self.review["undo"].append({"op": "add", "event": event_id, "first": first, "last": last})
        self.entry = {"action": "review-add", "event": event_id, "first": first, "last": last}
        self.selected = event_id

