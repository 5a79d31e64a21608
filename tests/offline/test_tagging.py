"""Reversible cleaning through donkeycar's own manifest, and its crash safety."""
import json
import signal
from pathlib import Path
import subprocess
import sys
import time

import numpy as np
import pytest

from shared_tubs import ROOT, import_donkeycar_tub
from donkey_latref.errors import LatrefError
from donkey_latref.offline import ledger
from donkey_latref.offline.tubs import open_tub
from donkey_latref.sidecar import read_scores, sidecar_dir, spans, write_scores


def _deleted(tub_path):
    return set(json.loads((tub_path / "manifest.json").read_text().splitlines()[4])["deleted_indexes"])


def _donkey_ui_deletes(tub_path, deleted):
    """What donkey ui does: donkeycar's own Manifest rewrites manifest.json in place (same inode)."""
    Tub = import_donkeycar_tub()
    tub = Tub(str(tub_path))
    try:
        tub.manifest.deleted_indexes = set(int(i) for i in deleted)
        tub.manifest._update_catalog_metadata(update=True)
    finally:
        tub.close()


def _donkey_live_indexes(tub_path):
    Tub = import_donkeycar_tub()
    tub = Tub(str(tub_path), read_only=True)
    try:
        return [r["_index"] for r in tub]
    finally:
        tub.close()


def test_apply_soft_deletes_and_restore_undoes_only_latref(tub_copy):
    owner = {3, 4, 50}
    _donkey_ui_deletes(tub_copy, owner)                  # the owner deleted these in donkey ui
    sc = sidecar_dir(tub_copy)
    images_before = sorted(p.name for p in (tub_copy / "images").iterdir())
    added, undone = ledger.apply_tags(open_tub(tub_copy), sc, [4, 10, 11, 12])
    assert (added, undone) == (3, 0)                          # 4 was already the owner's
    assert _deleted(tub_copy) == owner | {10, 11, 12}
    live = _donkey_live_indexes(tub_copy)                     # what donkey train / donkey ui will see
    assert len(live) == 300 - 6 and not set(live) & (owner | {10, 11, 12})
    assert ledger.restore(tub_copy, sc) == 3
    assert _deleted(tub_copy) == owner                        # the owner's deletions survive, 4 included
    assert ledger.restore(tub_copy, sc) == 0                 # idempotent
    assert sorted(p.name for p in (tub_copy / "images").iterdir()) == images_before  # nothing removed


def test_apply_again_leaves_exactly_this_runs_flags_deleted_and_never_the_owners(tub_copy):
    owner = {3, 50}
    _donkey_ui_deletes(tub_copy, owner)
    sc = sidecar_dir(tub_copy)
    assert ledger.apply_tags(open_tub(tub_copy), sc, [10, 11, 12, 13]) == (4, 0)
    # a second run with other settings calls 12 and 13 clean, and flags 20 and the owner's 3
    assert ledger.apply_tags(open_tub(tub_copy), sc, [3, 10, 11, 20]) == (1, 2)
    assert _deleted(tub_copy) == owner | {10, 11, 20}
    assert ledger.restore(tub_copy, sc) == 3
    assert _deleted(tub_copy) == owner


def test_deletions_the_owner_undid_in_donkey_ui_leave_the_ledger(tub_copy):
    sc = sidecar_dir(tub_copy)
    ledger.apply_tags(open_tub(tub_copy), sc, [10, 11, 12])
    _donkey_ui_deletes(tub_copy, {10, 11})                 # the owner restored 12 in donkey ui
    assert ledger.apply_tags(open_tub(tub_copy), sc, [10, 11]) == (0, 0)
    assert ledger.read_ledger(sc)["deleted_by_latref"] == [10, 11]    # 12 forgotten, not redone
    _donkey_ui_deletes(tub_copy, {10, 11, 12})             # ... and later deleted it himself
    assert ledger.restore(tub_copy, sc) == 2
    assert _deleted(tub_copy) == {12}                          # his deletion stays



def test_a_record_the_owner_undeleted_is_never_deleted_again(tub_copy):
    """A re-run with the same settings flags the same frames: the ones the owner put back in
    donkey ui stay live, on this run, the next one, and after a restore."""
    sc = sidecar_dir(tub_copy)
    ledger.apply_tags(open_tub(tub_copy), sc, [10, 11, 12])
    _donkey_ui_deletes(tub_copy, {10, 11})                 # the owner restored 12
    assert ledger.apply_tags(open_tub(tub_copy), sc, [10, 11, 12]) == (0, 0)
    assert _deleted(tub_copy) == {10, 11}
    assert ledger.apply_tags(open_tub(tub_copy), sc, [10, 11, 12, 13]) == (1, 0)
    assert _deleted(tub_copy) == {10, 11, 13}
    _donkey_ui_deletes(tub_copy, {10, 13})                 # ... and 11 too, this time
    assert ledger.restore(tub_copy, sc) == 2
    assert _deleted(tub_copy) == set()
    assert ledger.apply_tags(open_tub(tub_copy), sc, [10, 11, 12, 13]) == (2, 0)
    assert _deleted(tub_copy) == {10, 13}
    assert ledger.read_ledger(sc)["kept_by_owner"] == [11, 12]


def test_a_manifest_put_back_from_a_copy_is_not_the_owners_word(tub_copy, caplog):
    """The pre-apply manifest copied back (an rsync from the car, a backup): latref's deletions are
    gone because the file never saw them, not because the owner undid them - they are redone."""
    import logging
    sc = sidecar_dir(tub_copy)
    before = (tub_copy / "manifest.json").read_text()
    ledger.apply_tags(open_tub(tub_copy), sc, [20, 21])
    (tub_copy / "manifest.json").write_text(before)
    with caplog.at_level(logging.WARNING):
        assert ledger.apply_tags(open_tub(tub_copy), sc, [20, 21]) == (2, 0)
    assert _deleted(tub_copy) == {20, 21} and ledger.read_ledger(sc)["kept_by_owner"] == []
    assert any("not the one latref wrote" in r.getMessage() for r in caplog.records)


def test_a_lost_sidecar_folder_does_not_make_latrefs_deletions_the_owners(tub_copy, caplog):
    """The owner deletes TUB/latref/ (to free the frame cache) or copies the tub without it after an
    --apply: the manifest's own copy of latref's deletions still tells them from the owner's - restore
    undoes exactly latref's (less what the owner undeleted since), and a new --apply neither takes
    them for the owner's nor deletes the owner's undeleted record again; restored, the manifest is
    byte for byte the one before latref. A stamp without a copy (an older latref) is one clear error."""
    import logging
    import shutil
    owner = {3, 50}
    _donkey_ui_deletes(tub_copy, owner)
    before = (tub_copy / "manifest.json").read_text()
    sc = sidecar_dir(tub_copy)
    ledger.apply_tags(open_tub(tub_copy), sc, [10, 11, 12])
    _donkey_ui_deletes(tub_copy, owner | {10, 11})               # the owner undeleted 12 in donkey ui
    shutil.rmtree(str(sc))
    with caplog.at_level(logging.WARNING):
        assert ledger.apply_tags(open_tub(tub_copy), sc, [10, 11, 12, 20]) == (1, 0)   # 20 new, 12 theirs
    assert any("read from the copy its manifest carries" in r.getMessage() for r in caplog.records)
    assert _deleted(tub_copy) == owner | {10, 11, 20}
    shutil.rmtree(str(sc))
    assert ledger.restore(tub_copy, sc) == 3
    assert _deleted(tub_copy) == owner
    ledger.apply_tags(open_tub(tub_copy), sc, [30])
    ledger.restore(tub_copy, sc)
    assert (tub_copy / "manifest.json").read_text() == before
    ledger.apply_tags(open_tub(tub_copy), sc, [30])
    shutil.rmtree(str(sc))
    lines = (tub_copy / "manifest.json").read_text().splitlines()
    session = json.loads(lines[3])
    del session["latref_ledger"]                                 # as a latref before the copy wrote it
    lines[3] = json.dumps(session)
    (tub_copy / "manifest.json").write_text("\n".join(lines) + "\n")
    for run in (lambda: ledger.restore(tub_copy, sc), lambda: ledger.apply_tags(open_tub(tub_copy), sc, [30])):
        with pytest.raises(LatrefError, match="holds no copy of which; put ledger.json back"):
            run()
    assert _deleted(tub_copy) == owner | {30} and not sc.exists()      # refused before making a folder


def test_the_copy_keeps_the_owners_earlier_undeletes(tub_copy):
    """An undelete the owner made before latref's last write (kept_by_owner) is in the copy too: with
    the sidecar folder gone, a new --apply still leaves that record live."""
    import shutil
    sc = sidecar_dir(tub_copy)
    ledger.apply_tags(open_tub(tub_copy), sc, [10])
    _donkey_ui_deletes(tub_copy, set())                          # the owner undeletes 10
    ledger.apply_tags(open_tub(tub_copy), sc, [10, 20])
    assert _deleted(tub_copy) == {20}
    shutil.rmtree(str(sc))
    ledger.apply_tags(open_tub(tub_copy), sc, [10, 20, 21])
    assert _deleted(tub_copy) == {20, 21} and ledger.read_ledger(sc)["kept_by_owner"] == [10]


def test_a_ledger_alive_in_another_folder_is_not_taken_over_from_the_copy(tub_copy, tmp_path):
    """--apply with a --workdir, then restore (or --apply) without it: the copy names the ledger's
    folder, which holds the live ledger - refused, as two ledgers of one tub would each take the
    deletions for theirs and one restore could undo a deletion the owner made after the other's."""
    work = tmp_path / "work"
    ledger.apply_tags(open_tub(tub_copy), sidecar_dir(tub_copy, work), [10, 11, 12])
    own = sidecar_dir(tub_copy)
    for run in (lambda: ledger.restore(tub_copy, own), lambda: ledger.apply_tags(open_tub(tub_copy), own, [13])):
        with pytest.raises(LatrefError, match="are in the ledger at .*work.*pass the --workdir"):
            run()
    assert _deleted(tub_copy) == {10, 11, 12} and not (own / "ledger.json").exists()
    assert ledger.restore(tub_copy, sidecar_dir(tub_copy, work)) == 3


def test_a_ledger_of_another_tub_at_the_same_path_is_refused(tub_copy, tmp_path):
    """`--workdir` sidecars are keyed by the path: a new tub recorded where an old one was must
    not have the old ledger undo the new owner's deletions."""
    work = tmp_path / "work"
    sc = sidecar_dir(tub_copy, work)
    ledger.apply_tags(open_tub(tub_copy), sc, [10, 11])
    lines = (tub_copy / "manifest.json").read_text().splitlines()
    meta = json.loads(lines[3])
    meta["created_at"] = meta["created_at"] + 1000.0           # another tub, recorded later, same path
    lines[3] = json.dumps(meta)
    (tub_copy / "manifest.json").write_text("\n".join(lines) + "\n")
    before = _deleted(tub_copy)
    with pytest.raises(LatrefError, match="belongs to another tub"):
        ledger.restore(tub_copy, sc)
    with pytest.raises(LatrefError, match="belongs to another tub"):
        ledger.apply_tags(open_tub(tub_copy), sc, [12])
    assert _deleted(tub_copy) == before
    assert ledger.latref_deletions(sc, tub_copy) == set()     # scoring treats them as the owner's


def test_apply_refuses_a_workdir_while_the_tub_has_its_own_latref_deletions(tub_copy, tmp_path):
    ledger.apply_tags(open_tub(tub_copy), sidecar_dir(tub_copy), [10, 11])
    with pytest.raises(LatrefError, match="without --workdir"):
        ledger.apply_tags(open_tub(tub_copy), sidecar_dir(tub_copy, tmp_path / "work"), [12])
    assert _deleted(tub_copy) == {10, 11}


def _cut_off(monkeypatch, where):
    """Make the next apply/restore stop as a kill would: "before manifest" (after the journal write)
    or "after manifest" (before the last ledger write)."""
    if where == "before manifest":
        real = ledger.commit_file

        def commit(tmp, path):
            if Path(path).name == "manifest.json":
                raise KeyboardInterrupt
            return real(tmp, path)
        monkeypatch.setattr(ledger, "commit_file", commit)
    else:
        real, writes = ledger.write_ledger, []

        def write(folder, book):
            writes.append(folder)
            if len(writes) == 2:
                raise KeyboardInterrupt
            return real(folder, book)
        monkeypatch.setattr(ledger, "write_ledger", write)


def _interrupted_apply(monkeypatch, tub_copy, sc, flagged, where):
    with monkeypatch.context() as m:
        _cut_off(m, where)
        with pytest.raises(KeyboardInterrupt):
            ledger.apply_tags(open_tub(tub_copy), sc, flagged)


def test_an_apply_cut_off_before_the_manifest_never_costs_the_owner_a_deletion(tub_copy, monkeypatch):
    sc = sidecar_dir(tub_copy)
    ledger.apply_tags(open_tub(tub_copy), sc, [10, 11])
    _interrupted_apply(monkeypatch, tub_copy, sc, [10, 11, 20, 21], "before manifest")
    assert "pending" in json.loads((sc / "ledger.json").read_text())
    assert ledger.read_ledger(sc, tub_copy)["deleted_by_latref"] == [10, 11]    # the manifest says: not applied
    _donkey_ui_deletes(tub_copy, _deleted(tub_copy) | {20, 50})      # then the owner deletes 20 and 50
    assert ledger.restore(tub_copy, sc) == 2
    assert _deleted(tub_copy) == {20, 50}                            # his deletions survive


def test_an_apply_cut_off_after_the_manifest_counts_as_done(tub_copy, monkeypatch):
    sc = sidecar_dir(tub_copy)
    _interrupted_apply(monkeypatch, tub_copy, sc, [10, 11], "after manifest")
    assert _deleted(tub_copy) == {10, 11}
    _donkey_ui_deletes(tub_copy, {10, 11, 50})                       # the owner deletes 50 since
    assert ledger.restore(tub_copy, sc) == 2 and _deleted(tub_copy) == {50}


def test_an_interrupted_apply_that_gave_a_record_back_never_takes_the_owners_later_deletion(tub_copy, monkeypatch):
    """apply {10, 11}; apply {10} cut off after the manifest (11 came back); the owner then deletes
    11 himself: restore must leave his 11 (the deletions alone cannot tell; the inode does)."""
    sc = sidecar_dir(tub_copy)
    ledger.apply_tags(open_tub(tub_copy), sc, [10, 11])
    _interrupted_apply(monkeypatch, tub_copy, sc, [10], "after manifest")
    assert _deleted(tub_copy) == {10}
    _donkey_ui_deletes(tub_copy, {10, 11})
    assert ledger.restore(tub_copy, sc) == 1
    assert _deleted(tub_copy) == {11}



@pytest.mark.parametrize("where", ["before manifest", "after manifest"])
def test_what_the_owner_undeleted_after_a_cut_off_apply_stays_live(tub_copy, monkeypatch, where):
    """The journal settles which deletions are latref's; those of them the owner has put back since
    are the owner's word (kept_by_owner), on either side of the cut."""
    sc = sidecar_dir(tub_copy)
    ledger.apply_tags(open_tub(tub_copy), sc, [10, 11])
    _interrupted_apply(monkeypatch, tub_copy, sc, [10, 11, 20], where)
    undone = 20 if where == "after manifest" else 10                 # one of latref's, in the state left
    _donkey_ui_deletes(tub_copy, _deleted(tub_copy) - {undone})
    ledger.apply_tags(open_tub(tub_copy), sc, [10, 11, 20])
    assert undone not in _deleted(tub_copy) and ledger.read_ledger(sc)["kept_by_owner"] == [undone]
    assert ledger.restore(tub_copy, sc) == 2 and _deleted(tub_copy) == set()

def test_a_cut_off_apply_settles_exactly_in_a_copy_of_the_tub_too(tub_copy, monkeypatch, tmp_path):
    """The write stamp travels with the manifest: `cp -a` (a backup, rsync from the car) after a
    kill, then owner edits, still tell latref's deletions from the owner's."""
    import shutil
    sc = sidecar_dir(tub_copy)
    _interrupted_apply(monkeypatch, tub_copy, sc, [22, 24], "after manifest")
    copy = tmp_path / "copy"
    shutil.copytree(tub_copy, copy)                                    # latref/ comes along
    _donkey_ui_deletes(copy, {22})                                     # the owner restores 24 there
    assert ledger.restore(copy, sidecar_dir(copy)) == 1
    assert _deleted(copy) == set()


def test_a_damaged_journal_is_one_clear_error(tub_copy, monkeypatch):
    sc = sidecar_dir(tub_copy)
    _interrupted_apply(monkeypatch, tub_copy, sc, [10], "before manifest")
    book = json.loads((sc / "ledger.json").read_text())
    del book["pending"]["ours_before"]
    (sc / "ledger.json").write_text(json.dumps(book))
    with pytest.raises(LatrefError, match="is damaged"):
        ledger.restore(tub_copy, sc)


def test_a_full_apply_and_restore_leave_the_manifest_byte_for_byte(tub_copy):
    before = (tub_copy / "manifest.json").read_text()
    sc = sidecar_dir(tub_copy)
    ledger.apply_tags(open_tub(tub_copy), sc, [])
    assert (tub_copy / "manifest.json").read_text() == before          # nothing to change: not rewritten
    ledger.apply_tags(open_tub(tub_copy), sc, [3, 4])
    assert ledger.WRITE_KEY in (tub_copy / "manifest.json").read_text()
    ledger.restore(tub_copy, sc)
    assert (tub_copy / "manifest.json").read_text() == before


def test_a_ledger_from_before_tub_ids_older_than_the_tub_is_another_tubs(tub_copy, tmp_path):
    sc = sidecar_dir(tub_copy, tmp_path / "work")
    sc.mkdir(parents=True, exist_ok=True)
    (sc / "ledger.json").write_text(json.dumps({"deleted_by_latref": [10], "history": [
        {"time": "2001-01-01T00:00:00", "action": "apply", "added": 1}]}))
    _donkey_ui_deletes(tub_copy, {10})                            # the new owner's own deletion
    with pytest.raises(LatrefError, match="belongs to another tub"):
        ledger.restore(tub_copy, sc)
    assert _deleted(tub_copy) == {10}


def test_apply_refuses_tubs_whose_index_does_not_match_position(tub_copy):
    # A tub whose catalogs start at _index 100: donkeycar 5.3 would delete by running position.
    for cat in sorted(tub_copy.glob("catalog_*.catalog")):
        rows = [json.loads(x) for x in cat.read_text().splitlines() if x]
        for r in rows:
            r["_index"] += 100
        cat.write_text("".join(json.dumps(r) + "\n" for r in rows))
    tub = open_tub(tub_copy)
    assert not tub.positions_match_indexes
    before = (tub_copy / "manifest.json").read_text()
    with pytest.raises(LatrefError, match="would skip the wrong records"):
        ledger.apply_tags(tub, sidecar_dir(tub_copy), [150])
    assert (tub_copy / "manifest.json").read_text() == before


KILL_LOOP = r"""
import sys
from pathlib import Path
from donkey_latref.offline import ledger
from donkey_latref.offline.tubs import open_tub
from donkey_latref.sidecar import sidecar_dir
tub_path = Path(sys.argv[1]); sc = sidecar_dir(tub_path)
flagged = [list(range(0, 300, 2)), list(range(0, 300, 3))]
print("ready", flush=True)
while True:                    # apply, apply other flags (some undone, some added), restore
    ledger.apply_tags(open_tub(tub_path), sc, flagged[0])
    ledger.apply_tags(open_tub(tub_path), sc, flagged[1])
    ledger.restore(tub_path, sc)
"""


def test_manifest_survives_kill_at_any_moment(tub_copy):
    """SIGKILL a process that applies and restores in a loop; the tub must always open intact."""
    owner = {7}
    _donkey_ui_deletes(tub_copy, owner)
    flagged = [set(range(0, 300, 2)) - owner, set(range(0, 300, 3)) - owner]
    rng = np.random.RandomState(0)
    for trial in range(12):
        proc = subprocess.Popen([sys.executable, "-c", KILL_LOOP, str(tub_copy)], cwd=str(ROOT),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(rng.uniform(0.02, 0.4))
        assert proc.poll() is None, proc.stderr.read().decode()   # still writing when killed: not a crash
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deleted = _deleted(tub_copy)                          # parses: never a torn manifest
        assert deleted in (owner, owner | flagged[0], owner | flagged[1])
        assert len(_donkey_live_indexes(tub_copy)) == 300 - len(deleted)
        book = ledger.read_ledger(sidecar_dir(tub_copy), tub_copy)         # settled against the manifest
        assert set(book["deleted_by_latref"]) == deleted - owner            # exactly latref's deletions
    ledger.restore(tub_copy, sidecar_dir(tub_copy))
    assert _deleted(tub_copy) == owner


def test_scores_csv_roundtrip_keeps_unscored_frames_apart(tmp_path):
    idx = np.array([0, 1, 2, 5])
    write_scores(tmp_path, idx, [0.9, np.nan, 0.5, 0.8], [0.9, 0.9, 0.6, 0.8], [0, -1, 1, 0])
    text = (tmp_path / "scores.csv").read_text().splitlines()
    assert text[0] == "_index,pcc,pcc_smoothed,anomaly" and text[2] == "1,,0.900000,"
    back = read_scores(tmp_path)
    assert back["anomaly"].tolist() == [0, -1, 1, 0] and back["_index"].tolist() == [0, 1, 2, 5]
    assert spans([0, 1, 2, 3, 7, 8], [1, 1, 0, 1, 1, 1]) == [[0, 1], [3, 3], [7, 8]]


def test_a_second_clean_scores_latrefs_deletions_but_never_trains_on_them(tub_copy):
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline import pipeline
    _donkey_ui_deletes(tub_copy, {5})                              # the owner's
    ledger.apply_tags(open_tub(tub_copy), sidecar_dir(tub_copy), [10, 11, 12])
    tub = pipeline.load_tubs([tub_copy], FrameContract(), progress=False)[0]
    live = set(tub.index.indexes[tub.index.live].tolist())
    assert {10, 11, 12} <= live and 5 not in live                        # scored again; the owner's stay out
    trained = set(tub.index.indexes[tub.usable].tolist())
    assert not trained & {5, 10, 11, 12} and len(trained) == 296
    from donkey_latref.offline.tub_frames import training_frames
    assert len(training_frames([tub])) == 296


HOLD_OPEN = r"""
import contextlib, io, sys, time
with contextlib.redirect_stdout(io.StringIO()):
    from donkeycar.parts.tub_v2 import Tub
tub = Tub(sys.argv[1])          # what donkey ui does while it shows the tub
print("open", flush=True)
time.sleep(60)
"""


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs Linux /proc to see open files")
def test_apply_refuses_while_donkey_ui_has_the_tub_open(tub_copy):
    """donkey ui rewrites the manifest in place from its open file: a manifest latref replaced under
    it would take the owner's next edit into a deleted file (review finding)."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD_OPEN, str(tub_copy)], cwd=str(ROOT),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == b"open"
        before = (tub_copy / "manifest.json").read_text()
        with pytest.raises(LatrefError, match="open for writing in another program"):
            ledger.apply_tags(open_tub(tub_copy), sidecar_dir(tub_copy), [10])
        assert (tub_copy / "manifest.json").read_text() == before
    finally:
        proc.kill()
        proc.wait()
    assert ledger.apply_tags(open_tub(tub_copy), sidecar_dir(tub_copy), [10]) == (1, 0)


def test_a_restore_cut_off_on_a_manifest_from_before_stamps_never_costs_the_owner(tub_copy, monkeypatch):
    """A tub latref applied before write stamps existed: the restore stamps it, so a kill after its
    manifest write and an owner's later deletion are still told apart (review finding)."""
    sc = sidecar_dir(tub_copy)
    ledger.apply_tags(open_tub(tub_copy), sc, [10, 11])
    lines = (tub_copy / "manifest.json").read_text().splitlines()
    session = json.loads(lines[3])
    session.pop(ledger.WRITE_KEY)                                 # as an older latref left it
    lines[3] = json.dumps(session)
    (tub_copy / "manifest.json").write_text("\n".join(lines) + "\n")
    with monkeypatch.context() as m:
        _cut_off(m, "after manifest")
        with pytest.raises(KeyboardInterrupt):
            ledger.restore(tub_copy, sc)
    assert _deleted(tub_copy) == set()
    _donkey_ui_deletes(tub_copy, {10})                             # the owner deletes 10 himself
    assert ledger.restore(tub_copy, sc) == 0
    assert _deleted(tub_copy) == {10}


def test_no_lock_file_possible_is_a_warning_not_a_failure(tub_copy, monkeypatch, caplog):
    """A lock file root left behind, a read-only or lock-less (NFS) sidecar: restore still works."""
    import logging
    import os
    sc = sidecar_dir(tub_copy)
    ledger.apply_tags(open_tub(tub_copy), sc, [10])
    real_open = os.open

    def refuse_lock(path, *a, **k):
        if str(path).endswith(".ledger.lock"):
            raise PermissionError(13, "Permission denied")
        return real_open(path, *a, **k)
    monkeypatch.setattr(ledger.os, "open", refuse_lock)
    with caplog.at_level(logging.WARNING):
        assert ledger.restore(tub_copy, sc) == 1
    assert "without the lock" in caplog.text
