"""The review's decisions without a browser: a real tub copy, its scores written through the sidecar module, every
change checked in the manifest, the ledger and donkeycar's TubDataset, and against restore / --apply."""
import os
import subprocess
import sys

import numpy as np
import pytest

from shared_tubs import deleted_indexes, trained_on, import_donkeycar_tub
from donkey_latref.errors import LatrefError
from donkey_latref.events import read_events
from donkey_latref.sidecar import tub_identity
from donkey_latref.offline import ledger
from donkey_latref.sidecar import spans, write_scores, write_summary
from donkey_latref.offline.review.decisions import TubReview
from donkey_latref.offline.review.reasons import reason_text, signal_words
from donkey_latref.offline.tubs import open_tub


def flag(tub, runs, names=None):
    """Write scores.csv / summary.json for ``tub`` with ``runs`` flagged (what `latref score` writes)."""
    index = open_tub(tub)
    live = index.indexes[index.live]
    flags = np.zeros(len(live), dtype=np.int64)
    for a, b in runs:
        flags[(live >= a) & (live <= b)] = 1
    sidecar = tub / "latref"
    sidecar.mkdir(exist_ok=True)
    pcc = np.where(flags == 1, 0.4, 0.9)
    write_scores(sidecar, live, pcc, pcc, flags)
    write_summary(sidecar, {"tub": str(tub), "threshold": 0.6, "decision_config": {"signal": "pcc"},
                                    "flagged": int(flags.sum()), "flagged_spans": spans(live, flags),
                                    "flagged_by": {"spans": names or ["pcc"] * len(runs)},
                                    "tub_id": tub_identity(tub), "pcc_median": 0.9})
    return sidecar


@pytest.fixture
def flagged_tub(tub_copy):
    flag(tub_copy, [(20, 29), (60, 79), (150, 159)], ["frozen", "stuck", "some_new_rule"])
    return tub_copy


def ids(review):
    return [e["id"] for e in review.state()["events"]]


def test_words_for_every_name_and_a_fallback():
    from donkey_latref.onboard.driving import RULES
    from donkey_latref.onboard.image_signals import DIRECTIONS, LENS
    for name in list(DIRECTIONS) + list(RULES) + [LENS]:       # every name the decision can give a span
        assert not signal_words(name).startswith("decided by"), name
    assert signal_words("pcc@20") == signal_words("pcc")
    assert signal_words("some_new_rule") == "decided by some_new_rule"
    assert reason_text("frozen", 4.2, 84) == "frames repeat: the camera sends one image again and again, for 4.2 s (84 frames)"


def test_a_redecided_event_is_exactly_its_last_decision(flagged_tub):
    review = TubReview(flagged_tub)
    first, second, third = ids(review)
    assert [e["reason"].split(",")[0] for e in review.state()["events"]][2] == "decided by some_new_rule"
    review.decide(first, "delete")
    review.decide(first, "keep")                     # changed its mind: the deletion is reverted first
    assert deleted_indexes(flagged_tub) == set()
    led = ledger.read_ledger(flagged_tub / "latref", flagged_tub)
    assert set(range(20, 30)) <= set(led["kept_by_owner"])
    assert [op["op"] for op in led["review"]["undo"]] == ["keep"]
    review.undo()
    assert ledger.read_ledger(flagged_tub / "latref")["kept_by_owner"] == []
    with pytest.raises(LatrefError, match="nothing to undo"):
        review.undo()
    with pytest.raises(LatrefError, match="unknown decision"):
        review.decide(second, "maybe")


def test_edges_stay_within_neighbours_and_decided_edges_wait_for_undo(flagged_tub):
    review = TubReview(flagged_tub)
    first, second, third = ids(review)
    state = review.edges(second, 10, 200)            # grows up to its neighbours, never over them
    assert [(e["first"], e["last"]) for e in state["events"]] == [(20, 29), (30, 149), (150, 159)]
    review.decide(second, "delete")
    assert deleted_indexes(flagged_tub) == set(range(30, 150))
    with pytest.raises(LatrefError, match="undo it"):
        review.edges(second, 60, 79)
    review.undo()
    review.undo()                                    # the edges come back too
    assert [(e["first"], e["last"]) for e in review.state()["events"]][1] == (60, 79)
    assert deleted_indexes(flagged_tub) == set()


def test_added_events_cannot_overlap_and_undo_removes_them(flagged_tub):
    review = TubReview(flagged_tub)
    with pytest.raises(LatrefError, match="overlaps event 20-29"):
        review.add(25, 40)
    state = review.add(250, 240)                     # either order
    added = state["selected"]
    assert [(e["first"], e["last"], e["source"]) for e in state["events"]][-1] == (240, 250, "owner")
    review.decide(added, "delete")
    assert read_events(flagged_tub / "latref" / "review_events.csv")[0][:4] == (240, 250, "missed", "review")
    review.undo()
    review.undo()
    assert len(review.state()["events"]) == 3 and deleted_indexes(flagged_tub) == set()
    assert read_events(flagged_tub / "latref" / "review_events.csv") == []
    with pytest.raises(LatrefError, match="holds no record"):
        review.add(5000, 6000)


def test_the_owners_own_deletions_are_never_touched(flagged_tub):
    """Deleted in donkey ui inside an event before the review: a delete + undo, or a keep, leaves them."""
    Tub = import_donkeycar_tub()
    tub = Tub(str(flagged_tub))
    tub.delete_records([62, 63, 64])
    tub.close()
    flag(flagged_tub, [(20, 29), (60, 79), (150, 159)])     # scored again: 60-79 is 60-61 and 65-79 now
    sidecar = flagged_tub / "latref"
    latrefs = set(range(20, 30)) | {60, 61} | set(range(65, 80))
    ledger.apply_tags(open_tub(flagged_tub), sidecar, sorted(latrefs))
    owner = {62, 63, 64}
    assert deleted_indexes(flagged_tub) == latrefs | owner
    review = TubReview(flagged_tub)
    assert [(e["first"], e["last"]) for e in review.state()["events"]] == [(20, 29), (60, 61), (65, 79), (150, 159)]
    first, _, third, _ = ids(review)
    review.edges(third, 50, 79)                      # over the owner's deletions, up to its neighbour
    assert [(e["first"], e["last"]) for e in review.state()["events"]][2] == (62, 79)
    review.decide(third, "keep")                     # latref's deletions back, the owner's stay
    assert deleted_indexes(flagged_tub) == set(range(20, 30)) | {60, 61} | owner
    review.undo()
    review.decide(third, "delete")
    review.undo()
    assert deleted_indexes(flagged_tub) == latrefs | owner
    assert set(ledger.read_ledger(sidecar)["deleted_by_latref"]) == latrefs
    review.decide(first, "delete")
    review.decide(third, "keep")
    assert ledger.restore(flagged_tub, sidecar) == 2        # only 60-61 is still latref's
    assert deleted_indexes(flagged_tub) == set(range(20, 30)) | owner
    ledger.apply_tags(open_tub(flagged_tub), sidecar, sorted(latrefs))
    assert deleted_indexes(flagged_tub) == set(range(20, 30)) | {60, 61} | owner
    assert trained_on(flagged_tub) == (set(range(300)) - set(range(20, 30)) - {60, 61} - owner
                                        - set(range(150, 160)))


def test_a_new_score_keeps_the_owners_word_and_drops_stale_undecided_runs(flagged_tub):
    review = TubReview(flagged_tub)
    first, second, third = ids(review)
    review.decide(first, "delete")
    review.edges(third, 148, 161)
    flag(flagged_tub, [(20, 29), (100, 109), (155, 170)])       # scored again: other runs
    again = TubReview(flagged_tub)
    events = [(e["first"], e["last"], e["decision"]) for e in again.state()["events"]]
    # the deleted event and the moved one stay; the untouched 60-79 is gone; 100-109 is new; 155-170
    # overlaps the event the owner moved and is that event
    assert events == [(20, 29, "delete"), (100, 109, None), (148, 161, None)]


def test_decisions_are_refused_on_a_read_only_tub_and_while_the_manifest_is_held(flagged_tub):
    review = TubReview(flagged_tub)
    first = ids(review)[0]
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; f = open(sys.argv[1], 'r+'); "
                               "print('open', flush=True); time.sleep(60)", str(flagged_tub / "manifest.json")],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "open"
        with pytest.raises(LatrefError, match="open for writing in another program"):
            review.decide(first, "keep")
    finally:
        holder.kill()
        holder.wait()
    assert "review" not in ledger.read_ledger(flagged_tub / "latref")
    mode = os.stat(flagged_tub / "manifest.json").st_mode
    os.chmod(flagged_tub / "manifest.json", 0o444)
    try:
        with pytest.raises(LatrefError, match="read-only; cannot record review decisions"):
            review.decide(first, "delete")
        review.edges(first, 19, 29)                  # the review's own notes still go to the ledger
    finally:
        os.chmod(flagged_tub / "manifest.json", mode)
    assert deleted_indexes(flagged_tub) == set()


def test_an_unscored_tub_is_one_line(tub_copy):
    with pytest.raises(LatrefError, match="no scores at"):
        TubReview(tub_copy)
