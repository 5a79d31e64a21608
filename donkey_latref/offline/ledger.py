"""Reversible cleaning: --apply soft-deletes flagged records, restore undoes exactly that.

``--apply`` works through the manifest's own ``deleted_indexes`` (what ``donkey train`` and
``donkey ui`` honour). Which indexes latref deleted is kept in the sidecar's ``ledger.json``, so
``restore`` removes exactly those and never an index the owner deleted; the manifest carries a copy
(``LEDGER_COPY_KEY``) for a sidecar folder that is lost (``_ledger_or_copy``). Every change is
journalled (``_write_change``: the ledger with the change pending, the manifest, the ledger)
and each manifest write stamps an id the journal names, so a kill at any moment - and owner
edits in donkey ui after it, and copies of the tub - settle to exactly latref's deletions
(``_settle``). Nothing is removed from disk. docs/method.md has the rules.
"""
import contextlib
import json
import logging
import os
import time
import uuid
from pathlib import Path

from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import Busy, commit_file, is_writable, stage_file, sweep_temps, writer_lock
from donkey_latref.offline.tubs import TubIndex, read_manifest_lines
from donkey_latref.sidecar import (FOLDER, LEDGER_COPY_KEY, LEDGER_JSON, LEDGER_LOCK, SUMMARY_JSON, WRITE_KEY,
                                   manifest_is_latrefs, read_ledger_file, read_summary, tub_identity, write_ledger,
                                   write_summary)

logger = logging.getLogger(__name__)


def read_ledger(sidecar: Path, tub_path: Path = None):
    """{"deleted_by_latref": [_index...], "kept_by_owner": [...], "history": [...], "tub_id": ...}; empty when latref never
    applied here. A damaged ledger is an error, not an empty one: it is the only record of which
    deletions are ours; so is a ledger of another tub that was at ``tub_path`` before."""
    path = Path(sidecar) / LEDGER_JSON
    try:
        ledger = read_ledger_file(sidecar)
        if ledger is None:
            return {"deleted_by_latref": [], "history": []}
        ledger["deleted_by_latref"] = [int(i) for i in ledger["deleted_by_latref"]]
        ledger["kept_by_owner"] = [int(i) for i in ledger.get("kept_by_owner", [])]
        ledger.setdefault("history", [])
        if not isinstance(ledger["history"], list):
            raise TypeError("history is not a list")
        pending = ledger.get("pending")
        if pending:
            for key in ("before", "after", "ours_before", "ours_after"):
                pending[key] = [int(i) for i in pending[key]]
    except (ValueError, TypeError, KeyError, IndexError) as exc:
        raise LatrefError("%s is damaged (%s): it records which soft-deletions latref made, so nothing is "
                          "changed; repair it from its history or a backup" % (path, exc))
    if tub_path is not None:
        mine, theirs = tub_identity(tub_path), ledger.get("tub_id")
        if mine and not theirs:         # a ledger from before tub ids: older than the tub means another tub's
            theirs = _older_than(ledger, float(mine))
        if mine and theirs and mine != theirs:
            raise ForeignLedger("%s belongs to another tub that was at %s (created at %s; this one at %s), so it "
                                "cannot tell which deletions here are latref's; move that folder away"
                                % (path, tub_path, theirs, mine))
        if ledger.get("pending"):
            _settle(ledger, tub_path, path)      # in memory only: the next apply / restore writes it
    return ledger


def _older_than(ledger, created_at):
    """For a ledger without a tub id: "before <its first entry>" when that entry predates the
    tub by more than a day, else None. Its times are local and zone-less (written on whichever
    machine ran latref), so anything within UTC-12 .. UTC+14 plus DST of the tub is its own."""
    try:
        first = time.mktime(time.strptime(ledger["history"][0]["time"][:19], "%Y-%m-%dT%H:%M:%S"))
    except (IndexError, KeyError, TypeError, ValueError, OverflowError):
        return None
    return "before %s" % ledger["history"][0]["time"] if first < created_at - 27 * 3600 else None


class ForeignLedger(LatrefError):
    """A ledger written for another tub that was at the same path."""


def _settle(ledger, tub_path, path):
    """A ledger whose last change was cut off (journal written, manifest maybe, ledger not):
    which deletions are latref's now. Each latref manifest write stamps a fresh id into the
    manifest's session line (``WRITE_KEY``), which donkeycar and donkey ui keep through their own
    edits and every copy of the tub carries: the id there says whether latref's write happened,
    so owner edits since do not confuse it - latref's are its deletions of that state still in the
    manifest. A manifest with neither id (edited by something that dropped it): by the deletions
    themselves - exactly the state before or after, that one; else only indexes latref had
    deleted in both, so an owner's deletion is never undone."""
    pending = ledger.pop("pending")
    lines = read_manifest_lines(Path(tub_path))
    now = _deleted_of(lines)
    stamp = lines[3].get(WRITE_KEY)
    ours_before, ours_after = set(pending["ours_before"]), set(pending["ours_after"])
    stamped = "write_after" in pending
    write_before, write_after = pending.get("write_before"), pending.get("write_after")
    state, ledger["write"] = None, None  # latref's deletions in the state the manifest was left in
    if stamped and write_after is not None and stamp == write_after:
        state, ledger["write"] = ours_after, write_after
    elif stamped and write_before is not None and stamp == write_before:
        state, ledger["write"] = ours_before, write_before
    elif stamped and write_after is None and write_before is not None and stamp is None:
        state = ours_after               # a restore's write, which takes the stamp out, happened
    elif now == set(pending["after"]):
        state = ours_after
    elif now == set(pending["before"]):
        state = ours_before
    if state is not None:
        ours = state & now
        # what of that state is live now the owner undid in donkey ui since: theirs to keep
        ledger["kept_by_owner"] = sorted(_kept_by_owner(ledger) | (state - now))
    else:
        ours = ours_before & ours_after & now
        logger.warning("latref: %s: the last apply/restore was interrupted and the manifest lost latref's write "
                       "stamp since; counting %d deletion(s) as latref's (the others stay as they are)",
                       path, len(ours))
    ledger["deleted_by_latref"] = sorted(ours)


def _ledger_lock(sidecar: Path):
    """One latref process at a time changes a tub's deletions: a POSIX advisory lock on a file
    beside the ledger, opened read-only (so a lock file root left behind locks nobody out). Where
    there is none - Windows, a read-only or lock-less (NFS) folder - it goes on unlocked, warned.
    Inside ``one_writer`` (which holds the whole command) it is the same lock, taken again."""
    return writer_lock(sidecar, LEDGER_LOCK)


@contextlib.contextmanager
def one_writer(tubs=(), sidecars=(), model_dirs=()):
    """The whole of a command that writes: one latref process at a time writes a tub's sidecar
    (``TUB/latref`` or its ``--workdir`` one: the lock is on the tub folder itself), an existing
    sidecar of ``sidecars`` (its ledger lock) and an existing model folder of ``model_dirs`` (the
    folder itself), so a second `latref clean --apply` on the same tub is refused with one line
    instead of mixing two fits' files. Nothing is created here: a path that is not a tub, or a folder
    that does not exist yet, is left to the command's own checks (a model folder made later is locked
    by ``LatrefDetector.save``)."""
    from donkey_latref.offline.tubs import check_is_tub
    targets = []
    for tub in tubs:
        try:
            targets.append((check_is_tub(tub), None))
        except LatrefError:
            continue
    targets += [(Path(s), LEDGER_LOCK) for s in sidecars if s and Path(s).is_dir()]
    targets += [(Path(m).expanduser(), None) for m in model_dirs if m and Path(m).expanduser().is_dir()]
    with contextlib.ExitStack() as stack:
        for folder, name in targets:
            try:
                stack.enter_context(writer_lock(folder, name, wait=False))
            except Busy as exc:
                raise LatrefError("%s is being written by another latref process%s; run again when it has finished"
                                  % (folder, " (pid %d)" % exc.pid if exc.pid else ""))
        yield


def _holders_elsewhere(path):
    """PIDs of other processes that have ``path`` open for writing (Linux /proc, the file itself
    compared, so bind mounts and container paths count; elsewhere, or where /proc hides other
    users' processes, none). donkey ui and a recording car keep their tub's manifest open and
    rewrite it in place: a manifest latref replaced under them would take their next save into a
    deleted file. Readers (donkey train) do not matter."""
    try:
        st = os.stat(str(path))
        entries = os.listdir("/proc")
    except OSError:
        return []
    target, pids = (st.st_dev, st.st_ino), []
    for pid in entries:
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        fd_dir = os.path.join("/proc", pid, "fd")
        try:
            fds = os.listdir(fd_dir)
        except OSError:
            continue
        for fd in fds:
            try:
                fst = os.stat(os.path.join(fd_dir, fd))
                if (fst.st_dev, fst.st_ino) != target:
                    continue
                with open(os.path.join("/proc", pid, "fdinfo", fd)) as f:
                    flags = next((int(ln.split()[1], 8) for ln in f if ln.startswith("flags:")), os.O_RDWR)
            except (OSError, ValueError, IndexError):
                continue
            if flags & os.O_ACCMODE != os.O_RDONLY:
                pids.append(int(pid))
                break
    return pids


def _write_change(sidecar, ledger, tub_path, deleted_before, deleted_after, ours_after, stamp=True):
    """Journal, manifest, ledger: a kill at any moment leaves a ledger that ``_settle`` reads right.
    The manifest is staged first with a fresh write id, so the journal can name both states; if the
    manifest changed meanwhile (donkey ui saving), nothing is committed and the journal settles to
    the state before. ``stamp=False`` (restore) takes the stamp out instead: its after-state has no
    latref deletion to tell, and a restored tub's manifest is byte for byte the one before latref."""
    manifest = Path(tub_path) / "manifest.json"
    holders = _holders_elsewhere(manifest)
    if holders:
        raise LatrefError("%s is open for writing in another program (pid %s: donkey ui, or the car recording?); "
                          "close the tub there first - its next save would undo this change" % (
                              manifest, ", ".join(str(p) for p in holders)))
    original = read_manifest_lines(Path(tub_path))
    lines = json.loads(json.dumps(original))                      # a copy to change
    if _deleted_of(lines) != set(deleted_before):
        raise LatrefError("%s changed while latref was deciding (is donkey ui saving it?); run again" % manifest)
    write_before = lines[3].get(WRITE_KEY)
    stamp = stamp or write_before is None      # an unstamped manifest (from before stamps) gets one: else
    write_after = uuid.uuid4().hex if stamp else None    # before and after would both read "no stamp"
    if stamp:
        lines[3][WRITE_KEY] = write_after
        lines[3][LEDGER_COPY_KEY] = {"deleted": sorted(int(i) for i in ours_after),
                                     "kept_by_owner": sorted(int(i) for i in ledger.get("kept_by_owner", [])),
                                     "at": _ledger_at(sidecar, tub_path)}
    else:
        lines[3].pop(WRITE_KEY, None)
        lines[3].pop(LEDGER_COPY_KEY, None)
    lines[4]["deleted_indexes"] = sorted(int(i) for i in deleted_after)
    kept = [ln for ln in manifest.read_text().split("\n") if ln.strip()][5:]   # lines another tool added: theirs
    sweep_temps(manifest)
    staged = Path(stage_file(manifest, "".join(json.dumps(x) + "\n" for x in lines) + "".join(ln + "\n" for ln in kept)))
    try:
        ledger["pending"] = {"before": sorted(deleted_before), "after": sorted(deleted_after),
                             "ours_before": sorted(ledger["deleted_by_latref"]), "ours_after": sorted(ours_after),
                             "write_before": write_before, "write_after": write_after}
        ledger["deleted_by_latref"] = sorted(set(ledger["deleted_by_latref"]) | set(ours_after))  # old readers
        write_ledger(sidecar, ledger)
        if read_manifest_lines(Path(tub_path)) != original:
            raise LatrefError("%s changed while latref was writing (is donkey ui saving it?); nothing was changed, "
                              "run again" % manifest)
    except BaseException:
        with contextlib.suppress(OSError):
            staged.unlink()
        raise
    commit_file(staged, manifest)
    del ledger["pending"]
    ledger["deleted_by_latref"] = sorted(ours_after)
    ledger["write"] = write_after         # the manifest latref left: see ``_undone_by_owner``
    write_ledger(sidecar, ledger)


def _ledger_at(sidecar, tub_path):
    """Where a ledger is, as the manifest's copy names it: the tub's own folder by its name (so that
    every copy of the tub names its own), a --workdir one by its real path."""
    own = os.path.realpath(os.path.join(str(tub_path), FOLDER))
    where = os.path.realpath(str(sidecar))
    return FOLDER if where == own else where


def _ledger_or_copy(sidecar: Path, tub_path: Path, what):
    """The sidecar's ledger; where it has none but the manifest carries latref's write stamp, one
    made from the copy of the ledger that write left there (``_from_copy``, logged): the sidecar
    folder was deleted (to free the frame cache) or stayed behind when the tub was copied. None
    where latref never wrote the manifest."""
    if (Path(sidecar) / LEDGER_JSON).is_file():
        return read_ledger(sidecar, tub_path)
    ledger = _from_copy(sidecar, tub_path, what)
    if ledger is not None:
        logger.warning("%s: no ledger at %s; latref's %d soft-deletion(s) are read from the copy its manifest "
                       "carries", Path(tub_path).name, sidecar, len(ledger["deleted_by_latref"]))
    return ledger


def _from_copy(sidecar: Path, tub_path: Path, what):
    """The ledger the manifest's copy gives (None without latref's stamp), for a sidecar that has none;
    quiet, so that the refusals can be checked before the lock makes a sidecar folder.

    Refused in one line: a stamp without a copy (written by a latref before copies), a damaged copy,
    and a copy whose ledger is alive in another folder (an ``--apply`` with another ``--workdir``:
    two ledgers of one tub would each take the deletions for theirs, and one restore would undo an
    owner's deletion made after the other's)."""
    session = read_manifest_lines(Path(tub_path))[3]
    stamp, copy = session.get(WRITE_KEY), session.get(LEDGER_COPY_KEY)
    if not stamp:
        return None
    if copy is None:
        raise LatrefError("%s: its manifest says latref soft-deleted records in it, but %s is gone and the manifest "
                          "holds no copy of which; put ledger.json back from a backup (or pass the --workdir "
                          "--apply used) before %s" % (tub_path, Path(sidecar) / LEDGER_JSON, what))
    try:
        deleted = set(int(i) for i in copy["deleted"])
        kept = set(int(i) for i in copy.get("kept_by_owner", []))
        at = str(copy.get("at") or "")
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise LatrefError("%s: the copy of latref's ledger in its manifest (%s) is damaged (%s); put ledger.json "
                          "back from a backup before %s" % (tub_path, LEDGER_COPY_KEY, exc, what))
    if at and at != _ledger_at(sidecar, tub_path):
        at = os.path.join(str(tub_path), at)                     # the tub's own folder; else absolute
        try:
            alive = (read_ledger_file(at) or {}).get("write") == stamp
        except (OSError, ValueError, LatrefError):
            alive = False
        if alive:
            raise LatrefError("latref's deletions in %s are in the ledger at %s: pass the --workdir --apply used "
                              "(or none, where it used none) to %s" % (tub_path, at, what))
    current = manifest_deleted(tub_path)
    # of the copy's deletions, those no longer in the manifest the owner undid (the stamp: latref's file)
    return {"deleted_by_latref": sorted(deleted & current), "kept_by_owner": sorted(kept | (deleted - current)),
            "history": [], "write": stamp}


def latref_deletions(sidecar: Path, tub_path: Path = None):
    """The _index values latref soft-deleted in this tub (its ledger), as a set; a ledger of
    another tub counts as none (logged)."""
    try:
        return set(read_ledger(sidecar, tub_path)["deleted_by_latref"])
    except ForeignLedger as exc:
        logger.warning("latref: %s; its deletions are treated as the owner's", exc)
        return set()


def check_writable(tub_path: Path, what):
    if not is_writable(Path(tub_path) / "manifest.json") or not is_writable(tub_path):
        raise LatrefError("%s is read-only; cannot %s" % (tub_path, what))


def check_can_apply(tub: TubIndex, sidecar: Path = None):
    """Refuse --apply where donkeycar would skip other records than the flagged ones, where the
    tub is read-only, and (``sidecar`` a --workdir one) while the tub's own ledger holds deletions:
    before any training and before the first tub of several is changed."""
    if not tub.positions_match_indexes:
        raise LatrefError(
            "%s: record _index values do not match their positions (catalogs do not start at _index 0 or have "
            "holes); donkeycar 5.3 would skip the wrong records, so --apply is refused (run without --apply to get the "
            "scores)" % tub.path)
    check_writable(tub.path, "--apply (score it without --apply, with --workdir, to get the tags)")
    own = tub.path / FOLDER
    if sidecar is not None and Path(sidecar) != own and latref_deletions(own, tub.path) & manifest_deleted(tub.path):
        raise LatrefError("%s records soft-deletions latref made without --workdir; undo them first "
                          "(`latref restore %s`) or --apply without --workdir" % (own / LEDGER_JSON, tub.path))


def _undone_by_owner(ledger, tub_path, missing):
    """Which of latref's deletions ``missing`` from the manifest the owner undid in donkey ui: all of
    them while the manifest is the one latref last wrote, edited since (donkeycar keeps the write
    stamp through its own saves); none where it is another file - a copy from the car or a backup put
    back, which never saw latref's write - so those are deleted again if still flagged."""
    if not missing:
        return set()
    if manifest_is_latrefs(ledger, read_manifest_lines(Path(tub_path))[3]):
        return set(missing)
    logger.warning("%s: %d of latref's soft-deletions are gone from the manifest, which %s; they are not taken "
                   "for the owner's undeletes", Path(tub_path).name, len(missing),
                   "is not the one latref wrote (a copy or a backup put back?)" if ledger.get("write") else
                   "latref wrote before it recorded its writes")
    return set()


def _kept_by_owner(ledger):
    """latref's deletions the owner undid in donkey ui (the ledger's ``kept_by_owner``), as a set."""
    return set(ledger.get("kept_by_owner", []))


def apply_tags(tub: TubIndex, sidecar: Path, flagged_indexes, model_id=None):
    """Make latref's soft-deletions in the tub's manifest exactly ``flagged_indexes``; returns
    (how many were added, how many of latref's earlier deletions were undone).

    The owner's deletions are never touched. latref's earlier ones that this run no longer flags
    come back (the tags say why: scores.csv covers them, ``pipeline.load_tubs``); those the owner
    has undone in donkey ui since are the owner's word on those frames: remembered in the ledger
    (``kept_by_owner``) and never deleted again, by this run or a later one."""
    check_can_apply(tub, sidecar)
    if not (Path(sidecar) / LEDGER_JSON).is_file():
        _from_copy(sidecar, tub.path, "--apply")              # a refusal before the lock makes a folder
    with _ledger_lock(sidecar):
        ledger = _ledger_or_copy(sidecar, tub.path, "--apply") or read_ledger(sidecar, tub.path)
        current = manifest_deleted(tub.path)
        recorded = set(ledger["deleted_by_latref"])
        ours = recorded & current
        kept = _kept_by_owner(ledger) | _undone_by_owner(ledger, tub.path, recorded - current)
        ledger["deleted_by_latref"], ledger["kept_by_owner"] = sorted(ours), sorted(kept)
        owner = current - ours
        wanted = set(int(i) for i in flagged_indexes)
        flagged = wanted - owner - kept
        stay_live = wanted & kept - current
        if stay_live:
            logger.info("%s: %d flagged record(s) stay live: the owner restored them in donkey ui after latref "
                        "soft-deleted them", tub.path.name, len(stay_live))
        added, undone = flagged - current, ours - flagged
        ledger["tub_id"] = tub_identity(tub.path)
        ledger["history"].append({"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "action": "apply",
                                  "added": len(added), "undone": len(undone), "model_id": model_id})
        if owner | flagged == current:          # nothing to change in the manifest: the ledger alone
            ledger["deleted_by_latref"] = sorted(flagged)
            write_ledger(sidecar, ledger)
        else:
            _write_change(sidecar, ledger, tub.path, current, owner | flagged, flagged)
    return len(added), len(undone)


def manifest_deleted(tub_path: Path):
    """The tub's soft-deleted _index values now (the manifest's deleted_indexes), as a set."""
    return _deleted_of(read_manifest_lines(Path(tub_path)))


def _deleted_of(lines):
    return set(int(i) for i in lines[4].get("deleted_indexes", []))


def restore(tub_path: Path, sidecar: Path):
    """Undo every latref deletion, leaving the owner's deletions untouched; returns count restored.

    No ledger in ``sidecar`` is an error: latref never applied there - or applied with another
    ``--workdir`` - and "restored 0" would hide the deletions still in place."""
    nothing = LatrefError("no latref ledger at %s: latref has soft-deleted nothing there (if --apply ran with "
                          "--workdir, pass the same --workdir to restore)" % (Path(sidecar) / LEDGER_JSON))
    if not (Path(sidecar) / LEDGER_JSON).is_file() and _from_copy(sidecar, tub_path, "restore") is None:
        raise nothing                                            # before the lock makes a sidecar folder
    with _ledger_lock(sidecar):
        ledger = _ledger_or_copy(sidecar, tub_path, "restore")
        if ledger is None:
            raise nothing
        ours = set(ledger["deleted_by_latref"])
        if not ours:
            _mark_restored(sidecar)
            return 0
        check_writable(tub_path, "restore")
        current = manifest_deleted(tub_path)
        restored = current & ours
        ledger["deleted_by_latref"] = sorted(restored)
        ledger["kept_by_owner"] = sorted(_kept_by_owner(ledger) | _undone_by_owner(ledger, tub_path, ours - current))
        ledger["history"].append({"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "action": "restore",
                                  "restored": len(restored)})
        if restored:
            _write_change(sidecar, ledger, tub_path, current, current - ours, set(), stamp=False)
        else:                                 # nothing of latref's left in the manifest: leave it as it is
            ledger["deleted_by_latref"] = []
            write_ledger(sidecar, ledger)
        _mark_restored(sidecar)
    return len(restored)


def _mark_restored(sidecar):
    """The report must not say "soft-deleted" any more."""
    if (Path(sidecar) / SUMMARY_JSON).is_file():
        with contextlib.suppress(LatrefError):
            summary = read_summary(sidecar)
            summary.update(applied=False, newly_deleted=0, undeleted=0)
            write_summary(sidecar, summary)
