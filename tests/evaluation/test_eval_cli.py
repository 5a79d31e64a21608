"""`latref eval` and `latref events check` through the command's main(), on a real tub cut from the
office tub, scored by `latref clean` (40 frames blacked out so that something is flagged)."""
import json
import shutil

import numpy as np
import pytest

from shared_tubs import latref_main as latref      # the command's main(), in this process

from donkey_latref.events import Event, evaluate, write_events


@pytest.fixture(scope="module")
def scored(office_300, tmp_path_factory):
    from PIL import Image
    tub = tmp_path_factory.mktemp("eval") / "tub"
    shutil.copytree(office_300, tub, ignore=shutil.ignore_patterns("latref"))
    black = Image.fromarray(np.zeros((120, 160, 3), np.uint8))
    for i in range(100, 140):
        black.save(str(tub / "images" / ("%d_cam_image_array_.jpg" % i)))
    rc, out, err = latref("clean", tub, "--epochs", "1", "--window", "20", "--quiet")
    assert rc == 0, err
    return tub


def _scores(tub, workdir=None):
    from donkey_latref.sidecar import read_scores
    from donkey_latref.sidecar import sidecar_dir
    return read_scores(sidecar_dir(tub, workdir, create=False))


EVENTS = [Event(100, 139, "crash", "label", "blacked out"), Event(200, 210, "clean", "label", "a turn"),
          Event(250, 255, "feet", "owner", "")]


def test_eval_prints_what_evaluate_computes_on_the_tubs_scores(scored, tmp_path):
    ev = tmp_path / "events.csv"
    write_events(ev, EVENTS)
    s = _scores(scored)
    want = evaluate(s["_index"], (s["anomaly"] == 1).astype(int), EVENTS)
    assert want["n_frames"] == 300 and want["n_flagged"] > 0      # the black stretch is flagged at least in part
    rc, out, err = latref("eval", scored, "--events", ev, "--json")
    assert rc == 0, err
    got = json.loads(out)
    for key in ("n_frames", "n_flagged", "n_clean", "n_events", "n_caught", "false_events", "false_frames",
                "n_event_frames", "tp"):
        assert got[key] == want[key], key
    assert got["n_unscored"] == 0 and "events" not in got and set(got["per_kind"]) == {"crash", "clean", "feet"}
    rc, out, err = latref("eval", scored, "--events", ev, "--per-event")
    assert rc == 0, err
    assert "(%d of 2 caught)" % want["n_caught"] in out and "100..139" in out and "frames 300, flagged %d" \
        % want["n_flagged"] in out
    rc, out, _ = latref("eval", scored, "--events", ev, "--json", "--sources", "owner")
    assert json.loads(out)["n_events"] == 1 and set(json.loads(out)["per_kind"]) == {"feet"}


def test_eval_reads_scores_kept_in_a_workdir(scored, tmp_path):
    from donkey_latref.sidecar import sidecar_dir
    tub = tmp_path / "tub"
    shutil.copytree(scored, tub)
    work = tmp_path / "work"
    work.mkdir()
    shutil.move(str(tub / "latref"), str(sidecar_dir(tub, work, create=False)))
    ev = tmp_path / "events.csv"
    write_events(ev, EVENTS)
    rc, _, err = latref("eval", tub, "--events", ev)
    assert rc == 2 and err.count("\n") == 1 and "no scores at" in err
    rc, out, err = latref("eval", tub, "--events", ev, "--workdir", work, "--json")
    assert rc == 0, err
    assert json.loads(out)["n_flagged"] == int((_scores(tub, work)["anomaly"] == 1).sum())


def test_eval_refuses_bad_input_in_one_line(scored, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("first,last,kind,source,note\n1,2,crash,label,\n7,x,crash,label,\n")
    rc, _, err = latref("eval", scored, "--events", bad)
    assert rc == 2 and err.count("\n") == 1 and "line 3" in err and str(bad) in err
    overlap = tmp_path / "overlap.csv"
    write_events(overlap, [Event(1, 20, "crash"), Event(10, 30, "feet")])
    rc, _, err = latref("eval", scored, "--events", overlap)
    assert rc == 2 and err.count("\n") == 1 and "overlap" in err and "latref events check" in err
    rc, _, err = latref("eval", scored, scored.parent, "--events", overlap, "--events", bad, "--events", bad)
    assert rc == 2 and err.count("\n") == 1


def test_events_check_against_the_tub(scored, tmp_path):
    ev = tmp_path / "events.csv"
    write_events(ev, EVENTS + [Event(290, 400, "crash", "label"), Event(205, 215, "frozen", "review")])
    rc, out, err = latref("events", "check", ev, "--tub", scored)
    assert rc == 1, err
    assert "_index 400 is not a record of the tub" in out
    assert "clean event 200..210 overlaps frozen event 205..215" in out
    assert out.strip().splitlines()[-1].endswith("2 problem(s)")
    write_events(ev, EVENTS)
    rc, out, err = latref("events", "check", ev, "--tub", scored)
    assert rc == 0 and "3 events (clean 1, crash 1, feet 1)" in out and "0 problem(s)" in out


def test_eval_reads_a_spreadsheets_csv_and_warns_of_events_beyond_the_tub(scored, tmp_path):
    """"CSV UTF-8" from Excel or LibreOffice starts with a byte-order mark: read as any other; an
    event reaching past the tub's records is judged on the records it covers, with a warning."""
    ev = tmp_path / "events.csv"
    write_events(ev, EVENTS)
    plain = latref("eval", scored, "--events", ev, "--json")
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + ev.read_bytes())
    rc, out, err = latref("eval", scored, "--events", bom, "--json")
    assert rc == 0, err
    assert json.loads(out) == dict(json.loads(plain[1]), events_file=str(bom))
    beyond = tmp_path / "beyond.csv"
    write_events(beyond, EVENTS + [Event(290, 99999, "crash", "label")])
    rc, out, err = latref("eval", scored, "--events", beyond, "--json")
    assert rc == 0 and "_index 99999 is not a record of the tub" in err and "judged on the records" in err, err
    assert json.loads(out)["n_events"] == 3
