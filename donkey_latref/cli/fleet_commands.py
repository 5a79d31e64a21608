"""`latref clean --per-tub` and `latref clean|fit|score --engine ray`: many tubs, one task each
(``offline.fleet``); the tubs progress here, one line each, and a failed tub does not stop the others."""
import os
import sys
from pathlib import Path
from types import SimpleNamespace

from donkey_latref.cli.checks import check_output_dir
from donkey_latref.cli.core import _decision_config, _detector, _model_folder_ours, _print_results
from donkey_latref.errors import LatrefError
from donkey_latref.offline import fleet


class Printer(fleet.Console):
    """Each tub's line as its task finishes, its --apply line afterwards, errors on stderr."""

    def __init__(self):
        self.scored = []

    def done(self, tub, written, n_done, total):
        self.scored.append(Path(tub))
        print("[%d/%d] " % (n_done, total), end="")
        _print_results([SimpleNamespace(path=Path(tub), summary=written["summary"], sidecar=Path(written["sidecar"]))])
        sys.stdout.flush()

    def failed(self, tub, line):
        print("latref: error: %s: %s" % (Path(tub).name, line), file=sys.stderr)

    def applied(self, tub, summary):
        line = "%s: --apply: %d newly soft-deleted" % (Path(tub).name, summary.get("newly_deleted", 0))
        if summary.get("undeleted"):
            line += ", %d of latref's earlier deletions restored (no longer flagged)" % summary["undeleted"]
        print(line)

    def note(self, text):
        print(text)
        sys.stdout.flush()


def _start(args):
    """Ray checked first (one line how to install it), then the engine; paths made absolute for the workers."""
    if args.engine == "ray":
        fleet.require_ray()
    if args.workdir:
        args.workdir = os.path.abspath(os.path.expanduser(args.workdir))


def _finish(failed, n_given):
    if failed:
        print("latref: error: %d of %d tub(s) failed (above); the others are done" % (len(failed), n_given),
              file=sys.stderr)
        return 2
    return 0


def _locks(args):
    """The driver's lock on the tubs (as the local command holds it). Not on the model folders: a
    worker on this machine saving the model takes that lock itself, and would wait for ever."""
    from donkey_latref.offline.ledger import one_writer
    return one_writer(args.tubs)


def clean(args):
    _start(args)
    if args.per_tub and args.model_out:
        raise LatrefError("--model-out saves one model; with --per-tub each tub's model is saved beside its "
                          "scores (TUB/latref/model)")
    if args.model_out:
        args.model_out = os.path.abspath(check_output_dir(args.model_out, "--model-out", ours=_model_folder_ours,
                                                          purpose="a latref model"))
    detector = _detector(args)
    engine = fleet.make_engine(args.engine, args.threads)
    printer = Printer()
    with _locks(args):
        if args.per_tub:
            failed = fleet.clean_per_tub(engine, args.tubs, detector, args.workdir, args.apply, printer)
        else:
            failed = fleet.clean_joint(engine, args.tubs, detector, args.workdir, args.apply, args.model_out,
                                       printer)
        if args.report:
            from donkey_latref.offline.report import write_report
            for tub in printer.scored:
                if str(tub) not in failed:
                    print("  report: %s" % write_report(tub, workdir=args.workdir))
    return _finish(failed, len(args.tubs))


def fit(args):
    _start(args)
    args.out = os.path.abspath(check_output_dir(args.out, ours=_model_folder_ours, purpose="a latref model"))
    detector = _detector(args)
    engine = fleet.make_engine(args.engine, args.threads)
    with _locks(args):
        model = fleet.fit(engine, args.tubs, detector, args.out, args.workdir, Printer())
    print("model %s saved to %s (offline threshold %.4f)" % (model["model_id"], args.out, model["threshold"]))
    return 0


def score(args):
    _start(args)
    from donkey_latref.offline.estimator import LatrefDetector
    det = LatrefDetector.load(args.model)           # a model that does not load fails here, once
    decision_config = _decision_config(args, det.decision_config)
    engine = fleet.make_engine(args.engine, args.threads)
    with _locks(args):
        failed = fleet.score(engine, args.tubs, args.model, decision_config, args.workdir, args.apply, Printer())
    return _finish(failed, len(args.tubs))
