"""latref over a fleet of tubs, one whole tub per task: in this process or on a Ray cluster.

A tub is the unit of work: the decision needs its frames in driving order (centred medians,
segments split at ``_index`` gaps) and every output lands beside it. A task runs on its tub what
the local command runs (``pipeline.clean`` for ``--per-tub``, ``pipeline.score`` in an actor that
loaded the model once) and writes only that tub's sidecar, each file by write-then-rename, so a
retried or duplicated task leaves one complete result. A joint fit runs once, on one worker: the
same single-process ``pipeline.clean`` / ``pipeline.fit`` as the local command. ``--apply`` runs
afterwards on the driver, one tub at a time (``apply_scored``); it re-decides from the scores, so
a retried task never stacks deletions. A tub that fails is reported with its one-line error and
the others go on. Ray is imported by ``RayEngine`` alone: the base install and the car never
import it. docs/fleet.md.
"""
import dataclasses
import logging
import os
import socket
from pathlib import Path

from donkey_latref.errors import LatrefError

logger = logging.getLogger(__name__)

INSTALL = 'pip install "donkey-latref[fleet]"'
#: how often a task (or an actor) runs again after its worker died: a killed process, a lost node
RETRIES = 3
STORAGE_HELP = ("tubs, --workdir and model folders must be on storage every Ray worker sees at the same path "
                "(a shared file system; docs/fleet.md)")


# -- what runs on a worker (or here, with the local engine) ----------------------------
def run_guarded(fn, threads, args):
    """One task: ``fn(*args)`` with torch and BLAS on ``threads`` threads (0: leave as they are). A LatrefError
    comes back as ("error", its line) - not retried, it would fail again; anything else raises (a
    bug, which keeps its traceback)."""
    from donkey_latref.offline.training import use_threads
    use_threads(threads)
    try:
        return "ok", fn(*args)
    except LatrefError as exc:
        return "error", str(exc)


def run_on_worker(fn, threads, args):
    """``run_guarded`` in a Ray worker, whose log says what the driver's would: warnings and errors
    (donkeycar's INFO lines on opening each tub, repeated by every worker, are left out)."""
    for name in ("donkeycar", "donkey_latref", "PIL", "matplotlib"):
        logging.getLogger(name).setLevel(logging.WARNING)
    return run_guarded(fn, threads, args)


def _written(result):
    return {"summary": result.summary, "sidecar": str(result.sidecar), "host": socket.gethostname()}


def prepare_task(path, contract, decision_config, workdir):
    """Decode the tub's frame cache (what the joint fit then reads) and check it can be fitted."""
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.tub_frames import check_windows
    tubs = pipeline.load_tubs([path], contract, workdir, progress=False)
    check_windows(tubs, decision_config)
    return {"live": int(tubs[0].index.live.sum())}


def clean_tub_task(path, detector, workdir):
    """``--per-tub``: one tub fitted and scored on its own (``pipeline.clean``), nothing applied."""
    from donkey_latref.offline import pipeline
    _, results = pipeline.clean([path], detector, workdir, progress=False)
    return _written(results[0])


def clean_all_task(paths, detector, workdir, model_out):
    """One model on all the tubs, fitted and every tub scored on one worker (``pipeline.clean``)."""
    from donkey_latref.offline import pipeline
    _, results = pipeline.clean(paths, detector, workdir, progress=False, model_out=model_out)
    return [_written(r) for r in results]


def fit_task(paths, detector, workdir, out):
    """``latref fit`` on one worker (``pipeline.fit``), the model saved to ``out``."""
    from donkey_latref.offline import pipeline
    det, _, _ = pipeline.fit(paths, detector, workdir, progress=False)
    det.save(out)
    return {"model_id": det.model_id, "threshold": det.threshold_}


class TubScorer:
    """A Ray actor, one per worker: the model loaded once, then one tub per call (``pipeline.score``)."""

    def __init__(self, model_dir, decision_config, threads, on_ray=False):
        from donkey_latref.offline.estimator import LatrefDetector
        self.threads, self.run = threads, run_on_worker if on_ray else run_guarded
        self.detector = LatrefDetector.load(model_dir)
        self.detector.decision_config = decision_config

    def score(self, path, workdir):
        return self.run(_score_tub, self.threads, (path, self.detector, workdir))


def _score_tub(path, detector, workdir):
    from donkey_latref.offline import pipeline
    return _written(pipeline.score([path], detector, workdir, progress=False)[0])


def stat_paths(files, folders):
    """On a worker: (host, {file: [size, mtime_ns] or None}, [folders it cannot write])."""
    seen = {}
    for f in files:
        try:
            st = os.stat(f)
            seen[f] = [st.st_size, st.st_mtime_ns]
        except OSError:
            seen[f] = None
    from donkey_latref.fsutil import is_writable
    return socket.gethostname(), seen, [d for d in folders if not (os.path.isdir(d) and is_writable(d))]


# -- engines ---------------------------------------------------------------------------
class LocalEngine:
    """This process, the tasks one after another (``--engine local``)."""
    name = "local"

    def __init__(self, threads=0):
        self.threads = threads

    def prepared(self, detector):
        return detector

    def check_storage(self, tubs, folders=(), files=()):
        pass

    def run(self, calls, on_done):
        """``calls``: (key, fn, args); ``on_done(key, status, value)`` as each finishes."""
        for key, fn, args in calls:
            on_done(key, *run_guarded(fn, self.threads, args))


def require_ray():
    """LatrefError (one line, how to install it) where Ray is not installed; checked before any work."""
    try:
        import ray  # noqa: F401
    except ImportError as exc:
        if (exc.name or "").split(".")[0] != "ray":
            raise                   # Ray is there but broken (one of its own packages): keep the traceback
        raise LatrefError("--engine ray needs Ray, which this Python lacks: %s (on this machine and every worker); "
                          "or run without --engine ray" % INSTALL)


def init_ray(ray, num_cpus=None):
    """Join the cluster ``RAY_ADDRESS`` names, else start a local Ray instance (no dashboard) whose
    workers run at latref's own priority, as `--engine local` does: Ray's default renices them by 15,
    which on a machine shared with other work starves them (2 workers gained 1.2x, not 2x)."""
    if not os.environ.get("RAY_ADDRESS"):
        os.environ.setdefault("RAY_worker_niceness", "0")
    ray.init(address=os.environ.get("RAY_ADDRESS") or None, num_cpus=num_cpus, include_dashboard=False,
             logging_level=logging.WARNING)


class RayEngine:
    """One tub per Ray task, ``threads`` CPUs and torch threads each, on the cluster ``RAY_ADDRESS``
    names, else a local Ray instance (one started already in this process is used as it is)."""
    name = "ray"

    def __init__(self, threads=1):
        require_ray()
        import ray
        self.ray = ray
        self.threads = max(1, int(threads or 1))
        if not ray.is_initialized():
            init_ray(ray)

    def prepared(self, detector):
        """The detector as a task trains it: on the task's own CPUs."""
        return _with_threads(detector, self.threads)

    def _options(self, name):
        return dict(num_cpus=self.threads, max_retries=RETRIES, retry_exceptions=False, name=name)

    def run(self, calls, on_done):
        task = self.ray.remote(run_on_worker)
        pending = {task.options(**self._options("latref-%s" % fn.__name__)).remote(fn, self.threads, args): key
                   for key, fn, args in calls}
        while pending:
            ready, _ = self.ray.wait(list(pending), num_returns=1)
            key = pending.pop(ready[0])
            on_done(key, *self._get(ready[0]))

    def score(self, paths, model_dir, decision_config, workdir, on_done):
        """Every tub by an actor pool, one actor per ``threads`` CPUs of the cluster (at most one per tub)."""
        ray = self.ray
        scorer = ray.remote(TubScorer).options(num_cpus=self.threads, max_restarts=RETRIES,
                                               max_task_retries=RETRIES)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        actors = [scorer.remote(str(model_dir), decision_config, self.threads, True)
                  for _ in range(max(1, min(len(paths), cpus // self.threads)))]
        queue, pending = list(paths), {}

        def submit(actor):
            path = queue.pop(0)
            pending[actor.score.remote(path, workdir)] = (path, actor)
        try:
            for actor in actors[:len(queue)]:
                submit(actor)
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                path, actor = pending.pop(ready[0])
                status, value = self._get(ready[0])
                on_done(path, status, value)
                if queue and not (status == "error" and value.startswith("its Ray worker")):
                    submit(actor)
            for path in queue:                  # every actor lost for good
                on_done(path, "error", "no scoring worker is left (each was lost %d times)" % (RETRIES + 1))
        finally:
            for actor in actors:
                ray.kill(actor)

    def _get(self, ref):
        exceptions = self.ray.exceptions
        try:
            return self.ray.get(ref)
        except exceptions.RayTaskError as exc:          # a bug in the task: its traceback, then one line
            logger.error("%s", exc)
            cause = getattr(exc, "cause", None) or exc
            return "error", "unexpected %s: %s (the traceback is above)" % (
                type(cause).__name__, str(cause).strip().splitlines()[0] if str(cause).strip() else "")
        except exceptions.RayError as exc:              # the worker (or its node) died, every retry too
            return "error", "its Ray worker was lost %d times (%s)" % (RETRIES + 1, type(exc).__name__)

    def check_storage(self, tubs, folders=(), files=()):
        """LatrefError (one line) unless every node that runs tasks sees each tub's manifest and each of
        ``files`` as this machine does (size and time), and can write each of ``folders`` (made here
        first) - where this machine writes a marker file that each worker must see."""
        import binascii
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
        from donkey_latref.sidecar import refuse_tub_path
        expected, markers = {}, []
        try:
            for folder in folders:
                refuse_tub_path(str(folder), "the output folder", folder_ok=True)
                try:
                    os.makedirs(str(folder), exist_ok=True)
                    marker = os.path.join(str(folder), ".latref-storage-check-%s"
                                          % binascii.hexlify(os.urandom(4)).decode())
                    with open(marker, "w") as fh:
                        fh.write(socket.gethostname())
                except OSError as exc:
                    raise LatrefError("cannot write %s: %s" % (folder, exc.strerror or exc))
                markers.append(marker)
            for path in [Path(t) / "manifest.json" for t in tubs] + [Path(f) for f in files] + \
                    [Path(m) for m in markers]:
                try:
                    st = path.stat()
                except OSError:
                    continue                    # not here either: the command says so itself
                expected[str(path)] = [st.st_size, st.st_mtime_ns]
            check = self.ray.remote(stat_paths)
            nodes = [n for n in self.ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) > 0]
            refs = [check.options(num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(
                n["NodeID"], soft=False)).remote(list(expected), [str(f) for f in folders]) for n in nodes]
            for host, seen, unwritable in self.ray.get(refs):
                wrong = [p for p in expected if seen.get(p) != expected[p]]
                if wrong or unwritable:
                    what = ("%s is missing or another file there" % wrong[0]) if wrong else \
                        ("%s is not writable there" % unwritable[0])
                    more = len(wrong) + len(unwritable) - 1
                    raise LatrefError("the Ray workers on %s do not see this machine's files: %s%s; %s"
                                      % (host, what, " (and %d more)" % more if more else "", STORAGE_HELP))
        finally:
            for marker in markers:
                try:
                    os.unlink(marker)
                except OSError:
                    pass


def _with_threads(detector, threads):
    detector.train = dataclasses.replace(detector.train, threads=threads)
    return detector


def make_engine(name, threads=0):
    """The engine ``--engine`` names; Ray's tasks take ``threads`` CPUs each (0: 1)."""
    return RayEngine(threads) if name == "ray" else LocalEngine(threads)


# -- the commands, on either engine ----------------------------------------------------
class Console:
    """What the driver says as tubs finish; the CLI prints, a test may collect."""

    def done(self, tub, written, n_done, total):
        logger.info("[%d/%d] %s: scored", n_done, total, Path(tub).name)

    def failed(self, tub, line):
        logger.error("%s: %s", tub, line)

    def applied(self, tub, summary):
        logger.info("%s: %d newly soft-deleted", Path(tub).name, summary.get("newly_deleted", 0))

    def note(self, text):
        logger.info("%s", text)


class _Tally:
    """Failed tubs, counted as they are reported."""

    def __init__(self, console):
        self.console, self.failed = console, []

    def fail(self, tub, line):
        self.failed.append(str(tub))
        self.console.failed(str(tub), line)


def _tubs(paths, tally, workdir=None, apply=False, strict=False):
    """The tubs of ``paths`` each once, resolved; one that is not a tub (or, ``apply``, cannot take
    --apply) is reported and left out - ``strict``: LatrefError instead, nothing run."""
    from donkey_latref.offline import ledger
    from donkey_latref.offline.tubs import check_is_tub, open_tub
    from donkey_latref.sidecar import sidecar_dir
    out = []
    for p in paths:
        try:
            tub = check_is_tub(p)
            if tub in out:
                logger.warning("%s is given more than once; it is used once", p)
                continue
            if apply:       # refused before any task runs, as the local command does
                ledger.check_can_apply(open_tub(tub), sidecar_dir(tub, workdir, create=False))
        except LatrefError as exc:
            if strict:
                raise
            tally.fail(p, str(exc))
            continue
        out.append(tub)
    return out


def apply_scored(tub, workdir=None):
    """--apply on the driver, from the scores a task wrote (``pipeline.apply_flags``): the summary."""
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.sidecar import read_scores, read_summary, sidecar_dir
    index = open_tub(tub)
    sidecar = sidecar_dir(index.path, workdir)
    scores, summary = read_scores(sidecar), read_summary(sidecar)
    return pipeline.apply_flags(index, sidecar, scores["_index"], scores["anomaly"], summary.get("model_id"),
                                summary)


def _collect(tubs, tally, console):
    """An ``on_done`` that reports each tub as it finishes; ``.written`` keeps what succeeded."""
    written = {}

    def on_done(tub, status, value):
        if status == "ok":
            written[tub] = value
            console.done(tub, value, len(written) + len(tally.failed), len(tubs) + len(tally.failed))
        else:
            tally.fail(tub, value)
    on_done.written = written
    return on_done


def _apply_all(tubs, written, workdir, tally, console):
    for tub in tubs:                    # one tub at a time, in the order given
        if tub not in written:
            continue
        try:
            console.applied(tub, apply_scored(tub, workdir))
        except LatrefError as exc:
            tally.fail(tub, "--apply: %s" % exc)


def _folders(workdir, extra=()):
    """The folders besides the tubs that the tasks write: --workdir and model folders."""
    return [str(f) for f in [workdir] + list(extra) if f]


def clean_per_tub(engine, paths, detector, workdir=None, apply=False, console=None):
    """``latref clean --per-tub``: each tub fitted and scored on its own, one task each; returns the
    tubs that failed (each reported with its line; the others finish)."""
    console = console or Console()
    tally = _Tally(console)
    tubs = _tubs(paths, tally, workdir, apply)
    if tubs:
        engine.check_storage(tubs, _folders(workdir))
        detector = engine.prepared(detector)
        on_done = _collect(tubs, tally, console)
        engine.run([(t, clean_tub_task, (str(t), detector, workdir)) for t in tubs], on_done)
        if apply:
            _apply_all(tubs, on_done.written, workdir, tally, console)
    return tally.failed


def _prepare(engine, tubs, detector, workdir, tally, console):
    """Decode every tub, one task each, before the joint fit: LatrefError listing the count when any
    cannot be fitted (each reported with its line) - one model on all the tubs given, or none."""
    def on_done(tub, status, value):
        if status == "ok":
            console.note("%s: decoded (%d live records)" % (Path(tub).name, value["live"]))
        else:
            tally.fail(tub, value)
    engine.run([(t, prepare_task, (str(t), detector.contract, detector.decision_config, workdir)) for t in tubs], on_done)
    if tally.failed:
        raise LatrefError("%d of %d tubs cannot be fitted (above); nothing was fitted" % (len(tally.failed),
                                                                                        len(tubs)))


def clean_joint(engine, paths, detector, workdir=None, apply=False, model_out=None, console=None):
    """``latref clean`` on one model: every tub decoded in its own task, then fitted and scored on one
    worker; --apply afterwards here. Returns the tubs that failed."""
    console = console or Console()
    tally = _Tally(console)
    tubs = _tubs(paths, tally, workdir, apply, strict=True)
    engine.check_storage(tubs, _folders(workdir, [model_out]))
    detector = engine.prepared(detector)
    _prepare(engine, tubs, detector, workdir, tally, console)
    console.note("fitting one model on %d tub(s), on one worker" % len(tubs))
    on_done = _collect(tubs, tally, console)

    def each(key, status, value):
        if status != "ok":
            raise LatrefError(value)            # the one model of all the tubs: none, nothing written
        for tub, one in zip(tubs, value):
            on_done(tub, status, one)
    engine.run([("all", clean_all_task, ([str(t) for t in tubs], detector, workdir, model_out))], each)
    if apply:
        _apply_all(tubs, on_done.written, workdir, tally, console)
    return tally.failed



def fit(engine, paths, detector, out, workdir=None, console=None):
    """``latref fit``: every tub decoded in its own task, then one fit on one worker, saved to ``out``."""
    console = console or Console()
    tally = _Tally(console)
    tubs = _tubs(paths, tally, strict=True)
    engine.check_storage(tubs, _folders(workdir, [out]))
    detector = engine.prepared(detector)
    _prepare(engine, tubs, detector, workdir, tally, console)
    console.note("fitting one model on %d tub(s), on one worker" % len(tubs))
    box = {}

    def on_done(key, status, value):
        box["status"], box["value"] = status, value
    engine.run([("fit", fit_task, ([str(t) for t in tubs], detector, workdir, str(out)))], on_done)
    if box["status"] != "ok":
        raise LatrefError(box["value"])
    return box["value"]


def score(engine, paths, model_dir, decision_config, workdir=None, apply=False, console=None):
    """``latref score --engine ray``: one tub per call of an actor that loaded the model once; --apply
    afterwards here. Returns the tubs that failed. (The local command is ``pipeline.score``.)"""
    console = console or Console()
    tally = _Tally(console)
    tubs = _tubs(paths, tally, workdir, apply)
    if tubs:
        model_dir = Path(model_dir).resolve()
        engine.check_storage(tubs, _folders(workdir), [model_dir / "config.json"])
        on_done = _collect(tubs, tally, console)
        engine.score([str(t) for t in tubs], model_dir, decision_config, workdir,
                     lambda tub, status, value: on_done(Path(tub), status, value))
        if apply:
            _apply_all(tubs, on_done.written, workdir, tally, console)
    return tally.failed
