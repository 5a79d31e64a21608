"""`latref eval`: a scored tub's flags against an events file; `latref events scan | check`: make
and check events files (the format: donkey_latref/events.py)."""
import argparse
import json
import logging
import math
import os

from donkey_latref.cli.checks import non_negative_int, positive_int


def _events_for(args):
    """One events file for every tub, or one per tub in order."""
    from donkey_latref.errors import LatrefError
    files = args.events
    if len(files) not in (1, len(args.tubs)):
        raise LatrefError("give one --events file for every tub or one per tub (%d tubs, %d files)"
                          % (len(args.tubs), len(files)))
    return files * len(args.tubs) if len(files) == 1 else files


def _clean_json(value):
    """NaN -> null, so the output is JSON every reader takes."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean_json(v) for v in value]
    return value


def evaluate_tub(tub, events_file, workdir=None, margin=10, sources=None):
    """``evaluate``'s result for one scored tub (its scores.csv, in the tub's sidecar or ``workdir``),
    with ``tub``, ``events_file`` and ``n_unscored`` (unscored frames count as not flagged)."""
    import numpy as np
    from donkey_latref.errors import LatrefError
    from donkey_latref.events import check_events, evaluate, read_events
    from donkey_latref.sidecar import read_scores
    from donkey_latref.offline.tubs import check_is_tub
    from donkey_latref.sidecar import sidecar_dir
    path = check_is_tub(tub)
    events = read_events(events_file)
    problems = check_events(events)
    if problems:
        raise LatrefError("%s: %s (%d problem(s); see `latref events check %s`)"
                          % (events_file, problems[0], len(problems), events_file))
    from donkey_latref.offline.tubs import open_tub
    for problem in check_events(events, open_tub(path).indexes):    # counted as frames it does not have
        logging.getLogger(__name__).warning("%s: %s; it is judged on the records it covers", events_file, problem)
    scores = read_scores(sidecar_dir(path, workdir, create=False))
    flags = scores["anomaly"]
    result = evaluate(scores["_index"], (flags == 1).astype(np.int8), events, margin=margin, sources=sources)
    result.update(tub=str(path), events_file=str(events_file), n_unscored=int((flags < 0).sum()))
    return result


def cmd_eval(args):
    from donkey_latref.events import format_metrics
    results = [evaluate_tub(tub, ev, args.workdir, args.margin, args.sources)
               for tub, ev in zip(args.tubs, _events_for(args))]
    if args.json:
        for r in results:
            if not args.per_event:
                r.pop("events", None)
        print(json.dumps(_clean_json(results if len(results) > 1 else results[0]), indent=2, sort_keys=True))
        return 0
    for r in results:
        title = "%s  (events: %s%s)" % (os.path.basename(r["tub"]), r["events_file"],
                                        ", %d unscored frames counted unflagged" % r["n_unscored"]
                                        if r["n_unscored"] else "")
        print(format_metrics(r, title))
        if args.per_event:
            for e in r["events"]:
                print("  %6d..%-6d %-12s %-6s %5d frames %5d flagged %s" % (
                    e["first"], e["last"], e["kind"], e["source"], e["n_frames"], e["n_flagged"],
                    "caught (start off by %d, end off by %d)" % (e["start_error"], e["end_error"]) if e["caught"] else ""))
        print()
    return 0


def _index_range(text):
    import argparse
    try:
        first, last = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError("%r is not FIRST:LAST (two _index values)" % text)
    if first < 0 or first > last:
        raise argparse.ArgumentTypeError("%r: FIRST must be >= 0 and <= LAST" % text)
    return first, last


class _Every(argparse.Action):
    """--every, remembering it was given (a --range sheet shows every frame unless told)."""
    def __call__(self, parser, namespace, values, option_string=None):
        namespace.every, namespace.every_given = values, True


def cmd_events_check(args):
    from donkey_latref.events import check_events, read_events
    events = read_events(args.file)
    indexes = None
    if args.tub:
        from donkey_latref.offline.tubs import open_tub
        indexes = open_tub(args.tub).indexes
    problems = check_events(events, indexes)
    for p in problems:
        print("%s: %s" % (args.file, p))
    kinds = {}
    for e in events:
        kinds[e.kind] = kinds.get(e.kind, 0) + 1
    print("%s: %d events (%s)%s, %d problem(s)" % (
        args.file, len(events), ", ".join("%s %d" % kv for kv in sorted(kinds.items())) or "none",
        " checked against %s" % args.tub if args.tub else "", len(problems)))
    return 1 if problems else 0


def cmd_events_scan(args):
    from donkey_latref.cli.checks import check_output_dir
    from donkey_latref.evaluation import label_scan
    out = check_output_dir(args.out, purpose="the scan's sheets and lists")
    if args.range:
        first, last = args.range
        written = [label_scan.sheet(args.tub, out, first, last, every=args.every if args.every_given else 1,
                                    columns=args.columns)]
    else:
        written = label_scan.scan(args.tub, out, every=args.every, columns=args.columns, top=args.top)
    for path in written:
        print(path)
    return 0


def register(subparsers):
    p = subparsers.add_parser("eval", help="score a tub's flags against labelled events (event recall, false events)")
    p.add_argument("tubs", nargs="+", metavar="TUB", help="tubs scored by `latref clean` or `latref score`")
    p.add_argument("--events", action="append", required=True, metavar="FILE",
                   help="events CSV (first,last,kind,source,note); once for every tub, or once per tub in order")
    p.add_argument("--workdir", default=None, help="where the scores live when not in TUB/latref/")
    p.add_argument("--margin", type=non_negative_int, default=10,
                   help="frames around an event where a flag is not false (default 10)")
    p.add_argument("--sources", nargs="+", default=None, choices=["label", "owner", "review"],
                   help="use only events of these sources (default: all)")
    p.add_argument("--per-event", action="store_true", help="also list every event and how it was flagged")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(handler=cmd_eval)

    p = subparsers.add_parser("events", help="make and check events files (labelled stretches of a tub)")
    sub = p.add_subparsers(dest="events_command", metavar="EVENTS")
    p.set_defaults(handler=lambda args: p.print_help() or 2)
    s = sub.add_parser("scan", help="contact sheets, largest frame changes, repeated frames, actions and the "
                                    "owner's deleted runs of a tub: suspects to look at (no detector)")
    s.add_argument("tub", metavar="TUB")
    s.add_argument("--out", required=True, metavar="DIR", help="folder for the sheets and lists (not in the tub)")
    s.add_argument("--every", type=positive_int, default=25, action=_Every,
                   help="contact sheets: one frame every N (default 25; with --range 1)")
    s.add_argument("--range", type=_index_range, default=None, metavar="FIRST:LAST",
                   help="only one sheet of the records FIRST..LAST (_index), to decide an event's edges")
    s.set_defaults(every_given=False)
    s.add_argument("--columns", type=positive_int, default=10, help="contact sheets: frames per row (default 10)")
    s.add_argument("--top", type=positive_int, default=40, help="how many of the largest changes to list (default 40)")
    s.set_defaults(handler=cmd_events_scan)
    c = sub.add_parser("check", help="check an events file (format, overlaps, and with --tub its _index values)")
    c.add_argument("file", metavar="FILE")
    c.add_argument("--tub", default=None, metavar="TUB", help="also check every first/last is a record of TUB")
    c.set_defaults(handler=cmd_events_check)
