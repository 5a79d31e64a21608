"""The events-file format and event-level evaluation, on hand-made cases whose answers are worked
out in the comments (each would come out differently under a wrong definition)."""
import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.events import (HEADER, Event, check_events, evaluate, events_from_mask,
                                             format_metrics, read_events, write_events)
from donkey_latref.runs import index_runs


def flags_at(indexes, *ranges):
    idx = np.asarray(indexes)
    f = np.zeros(idx.size, int)
    for a, b in ranges:
        f[(idx >= a) & (idx <= b)] = 1
    return f


IDX = np.arange(100)


# ------------------------------------------------------------------------------------ the file

def test_round_trip_keeps_every_field_and_quotes_a_comma(tmp_path):
    path = tmp_path / "ev.csv"
    evs = [Event(40, 49, "crash", "label", "into the pillar, then reverse"), Event(3, 5, "clean", "review", ""),
           Event(60, 60, "frozen", "owner", "one frame")]
    write_events(path, evs)
    text = path.read_text()
    assert text.splitlines()[0] == ",".join(HEADER)
    assert '"into the pillar, then reverse"' in text
    back = read_events(path)
    assert back == sorted(evs, key=lambda e: e.first)          # written sorted by first
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]     # no temp file left


def test_write_refuses_a_bad_event_and_keeps_the_old_file(tmp_path):
    path = tmp_path / "ev.csv"
    write_events(path, [Event(1, 2, "crash")])
    before = path.read_text()
    with pytest.raises(LatrefError, match="first 9 is after last 3"):
        write_events(path, [Event(9, 3, "crash")])
    with pytest.raises(LatrefError, match="source 'me'"):
        write_events(path, [Event(1, 3, "crash", "me")])
    assert path.read_text() == before


@pytest.mark.parametrize("body, line, message", [
    ("first,last,kind,source\n1,2,crash,label\n", 1, "header must be first,last,kind,source,note"),
    ("first,last,kind,source,note\n1,2,crash,label,\n1,x,crash,label,\n", 3, "whole _index values"),
    ("first,last,kind,source,note\n\n5,2,crash,label,\n", 3, "first 5 is after last 2"),
    ("first,last,kind,source,note\n1,2,crash,guess,\n", 2, "source 'guess' is not one of label, owner, review"),
    ("first,last,kind,source,note\n1,2,Big Crash,label,\n", 2, "not a short lower-case word"),
    ("first,last,kind,source,note\n1,2,crash,label\n", 2, "4 fields, expected 5"),
    ("first,last,kind,source,note\n-1,2,crash,label,\n", 2, "negative _index"),
])
def test_a_bad_file_is_one_line_naming_file_and_line(tmp_path, body, line, message):
    path = tmp_path / "bad.csv"
    path.write_text(body)
    with pytest.raises(LatrefError) as err:
        read_events(path)
    text = str(err.value)
    assert "\n" not in text and str(path) in text and "line %d" % line in text and message in text


def test_missing_and_empty_files_are_one_line(tmp_path):
    with pytest.raises(LatrefError, match="cannot read events file"):
        read_events(tmp_path / "nope.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(LatrefError, match="is empty"):
        read_events(tmp_path / "empty.csv")
    (tmp_path / "head.csv").write_text("first,last,kind,source,note\n")
    assert read_events(tmp_path / "head.csv") == []


def test_check_events_finds_each_problem():
    evs = [Event(10, 20, "crash", "label"), Event(15, 25, "feet", "label"),       # same source: overlap
           Event(12, 18, "crash", "owner"),                                       # owner repeats a label: fine
           Event(30, 40, "clean", "label"), Event(38, 45, "frozen", "review"),    # clean vs non-clean
           Event(50, 49, "crash", "label"), Event(60, 70, "crash", "nobody")]
    problems = check_events(evs)
    assert any("10..20 crash and 15..25 feet (label) overlap" in p for p in problems)
    assert not any("owner" in p and "overlap" in p for p in problems)
    assert any("clean event 30..40 overlaps frozen event 38..45" in p for p in problems)
    assert any("first 50 is after last 49" in p for p in problems)
    assert any("'nobody'" in p for p in problems)
    assert len(problems) == 4
    tub = [i for i in range(100) if i != 25]
    assert check_events([Event(20, 25, "crash"), Event(0, 99, "x", "owner")], tub) == \
        ["event 20..25 crash: _index 25 is not a record of the tub"]
    assert check_events([Event(1, 3, "crash")], tub) == []


def test_runs_of_indexes_and_of_a_mask():
    assert index_runs([7, 3, 4, 5, 9, 10]) == [(3, 5), (7, 7), (9, 10)]
    idx = np.array([0, 1, 2, 10, 11, 12])            # 3..9 deleted: positions 2 and 3 are neighbours
    assert events_from_mask(idx, [0, 1, 1, 1, 0, 1], "frozen", "label", "n") == \
        [Event(1, 10, "frozen", "label", "n"), Event(12, 12, "frozen", "label", "n")]


# ----------------------------------------------------------------------------------- evaluation

def test_caught_means_at_least_half_flagged():
    ev = [Event(40, 49, "crash")]                     # 10 frames
    assert evaluate(IDX, flags_at(IDX, (40, 44)), ev)["n_caught"] == 1        # 5 of 10
    assert evaluate(IDX, flags_at(IDX, (40, 43)), ev)["n_caught"] == 0        # 4 of 10
    assert evaluate(IDX, flags_at(IDX, (40, 41), (45, 47)), ev)["event_recall"] == 1.0   # 5 in two runs


def test_one_long_run_over_an_event_pays_for_its_frames_outside():
    # event 40..49, margin 10: clean frames are 0..29 and 60..99 -> 70.
    # the run 35..65 catches the event; 35..39 and 50..59 are in the margin, 60..65 (6 frames) are false.
    r = evaluate(IDX, flags_at(IDX, (35, 65)), [Event(40, 49, "crash")], margin=10)
    assert r["n_clean"] == 70
    assert r["false_frames"] == 6 and r["false_frames_per_10k"] == pytest.approx(6 / 70 * 1e4)
    assert r["false_events"] == 0                     # the run touches the event
    assert r["event_recall"] == 1.0
    assert (r["boundary_start"], r["boundary_end"], r["boundary_error"]) == (5.0, 16.0, 10.5)
    assert r["frame_recall"] == 1.0 and r["frame_precision"] == pytest.approx(10 / 31)
    # flag everything: recall 1 but every clean frame is false
    r = evaluate(IDX, np.ones(100, int), [Event(40, 49, "crash")])
    assert r["false_frames"] == 70 and r["false_events"] == 0 and r["false_frames_per_10k"] == 1e4


def test_false_events_are_runs_clear_of_every_event_and_its_margin():
    # runs: 5..7 (false), 20..22 (false), 52..55 (inside 40..49's margin: not false), 90 (false)
    f = flags_at(IDX, (5, 7), (20, 22), (52, 55), (90, 90))
    r = evaluate(IDX, f, [Event(40, 49, "crash")], margin=10)
    assert r["false_events"] == 3 and r["false_runs"] == [(5, 7), (20, 22), (90, 90)]
    assert r["false_events_per_10k"] == pytest.approx(3 / 70 * 1e4)
    assert r["false_frames"] == 7                     # 3 + 3 + 1; 52..55 are in the margin
    assert r["event_recall"] == 0.0 and r["frame_recall"] == 0.0 and r["frame_precision"] == 0.0
    r0 = evaluate(IDX, f, [Event(40, 49, "crash")], margin=0)      # no margin: 52..55 is a false event too
    assert r0["false_events"] == 4 and r0["n_clean"] == 90 and r0["false_frames"] == 11


def test_clean_events_are_clean_frames_and_are_reported_per_kind():
    evs = [Event(40, 49, "crash"), Event(80, 89, "clean", "label", "bright wall")]
    r = evaluate(IDX, flags_at(IDX, (40, 49), (85, 86)), evs, margin=10)
    assert r["n_clean"] == 70                        # the clean event does not shrink the clean frames
    assert r["false_events"] == 1 and r["false_frames"] == 2
    assert r["n_events"] == 1 and r["event_recall"] == 1.0       # a clean event is not an event to catch
    assert r["per_kind"]["clean"] == {"n_events": 1, "n_frames": 10, "n_flagged": 2, "n_touched": 1,
                                      "false_frames_per_10k": 2000.0}


def test_per_kind_sources_and_events_without_live_frames():
    idx = np.array([i for i in range(100) if not 50 <= i <= 59])     # 50..59 soft-deleted
    evs = [Event(10, 19, "crash"), Event(30, 33, "crash"), Event(70, 79, "frozen"),
           Event(50, 59, "crash", "owner", "erased run"), Event(62, 65, "off_track", "owner")]
    f = flags_at(idx, (10, 19), (70, 74))
    r = evaluate(idx, f, evs, margin=2)
    assert r["n_absent"] == 1                        # the erased run has no live frame
    assert r["n_events"] == 4 and r["n_caught"] == 2
    assert r["per_kind"]["crash"]["n_events"] == 2 and r["per_kind"]["crash"]["event_recall"] == 0.5
    assert r["per_kind"]["crash"]["frame_recall"] == pytest.approx(10 / 14)
    assert r["per_kind"]["frozen"]["event_recall"] == 1.0 and r["per_kind"]["frozen"]["boundary_end"] == 5.0
    assert r["per_kind"]["off_track"]["n_caught"] == 0
    labels = evaluate(idx, f, evs, margin=2, sources=["label"])
    assert labels["n_events"] == 3 and labels["n_absent"] == 0 and "off_track" not in labels["per_kind"]
    # flags across the deleted gap are one run (consecutive live positions 49 and 60)
    g = flags_at(idx, (48, 49), (60, 61))
    assert evaluate(idx, g, [], margin=0)["false_events"] == 1


def test_boundary_error_uses_the_runs_overlapping_the_event():
    # event 20..39; runs 15..24 and 30..42 overlap it; 60..61 is elsewhere. start |15-20|, end |42-39|
    r = evaluate(IDX, flags_at(IDX, (15, 24), (30, 42), (60, 61)), [Event(20, 39, "crash")], margin=0)
    assert r["events"][0]["start_error"] == 5 and r["events"][0]["end_error"] == 3
    assert r["boundary_error"] == 4.0 and r["false_events"] == 1


def test_order_of_the_input_does_not_matter_and_bad_input_is_refused():
    rng = np.random.RandomState(0)
    f = flags_at(IDX, (35, 65), (5, 7))
    perm = rng.permutation(100)
    a = evaluate(IDX, f, [Event(40, 49, "crash")])
    b = evaluate(IDX[perm], f[perm], [Event(40, 49, "crash")])
    assert {k: v for k, v in a.items()} == {k: v for k, v in b.items()}
    with pytest.raises(LatrefError, match="differ in length"):
        evaluate(IDX, f[:50], [])
    with pytest.raises(LatrefError, match="0 or 1"):
        evaluate(IDX, f * 2, [])
    with pytest.raises(LatrefError, match="same _index twice"):
        evaluate(np.zeros(100, int), f, [])


def test_no_events_gives_nan_recall_and_the_table_prints():
    r = evaluate(IDX, flags_at(IDX, (5, 7)), [])
    assert np.isnan(r["event_recall"]) and np.isnan(r["frame_recall"]) and r["false_events"] == 1
    assert r["false_frames_per_10k"] == 300.0
    text = format_metrics(evaluate(IDX, flags_at(IDX, (40, 49)), [Event(40, 49, "crash"), Event(80, 89, "clean")]))
    assert "event recall 1.000 (1 of 1 caught)" in text and "crash" in text and "clean events touched" in text
