"""The TRAIN_FILTER hook through donkeycar's own TubDataset (no TensorFlow)."""
import contextlib
import io
import logging
import os
import pickle

import numpy as np
import pytest

from donkey_latref.onboard import train_filter as tf
from donkey_latref.onboard.train_filter import LatrefTrainFilter, latref_train_filter

with contextlib.redirect_stdout(io.StringIO()):
    from donkeycar.config import Config
    from donkeycar.parts.tub_v2 import Tub
    from donkeycar.pipeline.types import TubDataset

N = 40
LIVE_TAGGED = set(range(10, 15))                 # latref/anomaly True
LIVE_UNKNOWN = {0, 1, 2}                          # latref/anomaly None (warm-up): key absent


def make_tub(path, live_tags=True, deleted=()):
    inputs = ["cam/image_array", "user/angle", "user/throttle", "user/mode"]
    types = ["image_array", "float", "float", "str"]
    if live_tags:
        inputs += ["latref/pcc", "latref/anomaly"]
        types += ["float", "boolean"]
    tub = Tub(str(path), inputs=inputs, types=types)
    img = np.zeros((12, 16, 3), np.uint8)
    for i in range(N):
        rec = {"cam/image_array": img, "user/angle": 0.0, "user/throttle": 0.1, "user/mode": "user"}
        if live_tags:
            rec["latref/pcc"] = None if i in LIVE_UNKNOWN else 0.9
            rec["latref/anomaly"] = None if i in LIVE_UNKNOWN else (i in LIVE_TAGGED)
        tub.write_record(rec)
    if deleted:
        tub.delete_records(list(deleted))
    tub.close()
    return path


def write_scores(folder, rows):
    os.makedirs(str(folder), exist_ok=True)
    with open(os.path.join(str(folder), "scores.csv"), "w") as f:
        f.write("_index,pcc,pcc_smoothed,anomaly\n")
        for i, a in rows:
            f.write("%d,0.5,0.5,%s\n" % (i, a))


def kept(tub_path, train_filter, **settings):
    cfg = Config()
    cfg.TRAIN_FILTER = train_filter
    for key, value in settings.items():
        setattr(cfg, key, value)
    ds = TubDataset(cfg, [str(tub_path)])
    try:
        return [r.underlying["_index"] for r in ds.get_records()]
    finally:
        ds.close()


def test_live_tags_drop_anomalous_records(tmp_path):
    tub = make_tub(tmp_path / "tub")
    assert kept(tub, latref_train_filter()) == [i for i in range(N) if i not in LIVE_TAGGED]


def _ruled_tub(path, rules, tagged=()):
    """A tub as the template records it: latref/rule per record ("" for none)."""
    inputs = ["cam/image_array", "user/angle", "user/throttle", "user/mode", "latref/pcc", "latref/anomaly",
              "latref/rule", "latref/guard"]
    types = ["image_array", "float", "float", "str", "float", "boolean", "str", "boolean"]
    tub = Tub(str(path), inputs=inputs, types=types)
    for i, rule in enumerate(rules):
        tub.write_record({"cam/image_array": np.zeros((12, 16, 3), np.uint8), "user/angle": 0.0,
                          "user/throttle": 0.3, "user/mode": "local", "latref/pcc": 0.9,
                          "latref/anomaly": i in tagged, "latref/rule": rule, "latref/guard": False})
    tub.close()
    return path


def test_a_physical_rule_the_car_recorded_keeps_its_frames_out(tmp_path):
    """latref/rule, as the template records it: a stuck view or a car not driving is only reported live
    (the guard acts on latref/anomaly), yet donkey train leaves its frames out, and those before the
    run as far back as the rule needed to name its first (a second of a stuck view: 20 records at 20
    Hz, half a second of a stand); offline scores still win."""
    rules = [""] * 40 + ["stuck"] * 5 + [""] * 12 + ["not_driving"] * 3
    tub = _ruled_tub(tmp_path / "tub", rules, tagged=(10,))
    dropped = {10} | set(range(20, 45)) | set(range(47, 60))
    assert kept(tub, latref_train_filter()) == [i for i in range(60) if i not in dropped]
    write_scores(tub / "latref", [(i, "0") for i in range(45)])            # offline: 0-44 are clean
    assert kept(tub, latref_train_filter()) == [i for i in range(60) if i < 45 or i in (45, 46)]
    assert kept(tub, latref_train_filter(live=False)) == list(range(60))


def test_a_rule_reaches_back_from_where_its_run_starts_and_no_further():
    """Each run of a rule reaches back its own length (a frozen camera 4 repeats, a stand 10 frames),
    from its first record; a record without a result (None) neither starts nor ends a run."""
    assert (tf.live_reach("stuck"), tf.live_reach("not_driving"), tf.live_reach("frozen"), tf.live_reach("")) == \
        (20, 10, 4, 0)
    records = [(i, "") for i in range(30)] + [(30, "frozen"), (31, "frozen"), (32, None), (33, "not_driving")]
    assert tf.live_reached(records) == frozenset(range(26, 30))              # 33 goes on 31's run
    records += [(34, ""), (35, None), (36, "stuck")]
    assert tf.live_reached(records) == frozenset(range(26, 30)) | frozenset(range(16, 36))


def test_offline_scores_win_and_unreadable_records_are_dropped(tmp_path):
    tub = make_tub(tmp_path / "tub")
    # offline: 10-11 normal (live said anomalous), 20-21 anomalous, 12 and 25 unreadable (an empty
    # cell, -1: latref could not decode the frame, donkey train would crash on it); >= 30 not listed
    rows = [(i, "1" if i in (20, 21) else ("" if i == 12 else ("-1" if i == 25 else "0"))) for i in range(30)]
    write_scores(tub / "latref", rows)
    # live tags (10-14) are all inside the scored range, so only the offline 20-21 and 12, 25 go
    assert kept(tub, latref_train_filter()) == [i for i in range(N) if i not in (12, 20, 21, 25)]
    write_scores(tub / "latref", [(i, "0") for i in range(12)])          # now 12-14 are only tagged live
    os.utime(str(tub / "latref" / "scores.csv"), ns=(1, 10 ** 18))
    assert kept(tub, latref_train_filter()) == [i for i in range(N) if i not in (12, 13, 14)]



def test_records_the_owner_undeleted_after_an_apply_are_trained_on(tmp_path):
    """latref --apply soft-deletes 20-21; the owner puts 21 back in donkey ui: donkey train keeps 21
    (the ledger's kept_by_owner), although scores.csv still tags it."""
    from donkey_latref.offline import ledger
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.sidecar import sidecar_dir
    tub = make_tub(tmp_path / "tub", live_tags=False)
    write_scores(tub / "latref", [(i, "1" if i in (20, 21) else "0") for i in range(N)])
    ledger.apply_tags(open_tub(tub), sidecar_dir(tub), [20, 21])
    assert kept(tub, latref_train_filter()) == [i for i in range(N) if i not in (20, 21)]
    t = Tub(str(tub))
    t.restore_records([21])                       # what donkey ui's "undelete" does
    t.close()
    assert kept(tub, latref_train_filter()) == [i for i in range(N) if i != 20]     # before latref runs again
    ledger.apply_tags(open_tub(tub), sidecar_dir(tub), [20, 21])          # a re-run flags it again
    assert ledger.read_ledger(sidecar_dir(tub))["kept_by_owner"] == [21]
    assert kept(tub, latref_train_filter()) == [i for i in range(N) if i != 20]
    work = tmp_path / "work"                      # scores re-made under a --workdir, the ledger in the tub
    write_scores(sidecar_dir(tub, work), [(i, "1" if i in (20, 21) else "0") for i in range(N)])
    assert kept(tub, latref_train_filter(workdir=str(work))) == [i for i in range(N) if i != 20]

def test_switches(tmp_path):
    tub = make_tub(tmp_path / "tub")
    write_scores(tub / "latref", [(i, "1" if i == 30 else "0") for i in range(N)])
    assert kept(tub, latref_train_filter(offline=False)) == [i for i in range(N) if i not in LIVE_TAGGED]
    assert kept(tub, latref_train_filter(live=False)) == [i for i in range(N) if i != 30]


def test_composes_with_a_user_filter(tmp_path):
    tub = make_tub(tmp_path / "tub")
    def even(record):
        return record.underlying["_index"] % 2 == 0
    assert kept(tub, latref_train_filter(user_filter=even)) == [i for i in range(N) if i % 2 == 0
                                                               and i not in LIVE_TAGGED]
    f = latref_train_filter(user_filter=even)
    assert latref_train_filter(user_filter=f) is f             # config.py loaded twice: no nesting
    with pytest.raises(TypeError):
        latref_train_filter(user_filter="not callable")


def test_tub_without_latref_fields_keeps_everything(tmp_path, caplog):
    tub = make_tub(tmp_path / "other", live_tags=False)
    with caplog.at_level(logging.WARNING):
        assert kept(tub, latref_train_filter()) == list(range(N))
    assert sum("no latref tag and no offline score" in r.message for r in caplog.records) == 1


def test_soft_deleted_records_stay_out(tmp_path):
    tub = make_tub(tmp_path / "tub", deleted=(30, 31))
    assert kept(tub, latref_train_filter()) == [i for i in range(N) if i not in LIVE_TAGGED | {30, 31}]


def test_damaged_scores_fall_back_to_live_tags(tmp_path, caplog):
    tub = make_tub(tmp_path / "tub")
    os.makedirs(str(tub / "latref"))
    (tub / "latref" / "scores.csv").write_text("index,score\n1,2\n")
    with caplog.at_level(logging.WARNING):
        assert kept(tub, latref_train_filter()) == [i for i in range(N) if i not in LIVE_TAGGED]
    assert sum("ignoring" in r.message for r in caplog.records) == 1


def test_scores_are_read_once_per_tub_and_again_when_changed(tmp_path, monkeypatch):
    tub = make_tub(tmp_path / "tub")
    write_scores(tub / "latref", [(i, "0") for i in range(N)])
    reads = []
    real = tf.sidecar.read_tags
    monkeypatch.setattr(tf.sidecar, "read_tags", lambda p: reads.append(p) or real(p))
    f = latref_train_filter()
    assert len(kept(tub, f)) == N
    assert len(reads) == 1
    write_scores(tub / "latref", [(i, "1" if i < 5 else "0") for i in range(N)])
    os.utime(str(tub / "latref" / "scores.csv"), ns=(1, 10 ** 18))
    assert kept(tub, f) == list(range(5, N))
    assert len(reads) == 2


def test_workdir_scores(tmp_path):
    from donkey_latref.sidecar import sidecar_dir
    tub = make_tub(tmp_path / "tub")
    work = tmp_path / "work"
    folder = sidecar_dir(tub, work)                       # what `latref score --workdir` uses
    write_scores(folder, [(i, "1" if i == 3 else "0") for i in range(N)])
    assert kept(tub, latref_train_filter(workdir=str(work))) == [i for i in range(N) if i != 3]


def test_workdir_set_in_myconfig_reaches_the_filter(tmp_path):
    """donkeycar reads myconfig.py after config.py built the filter: the filter reads
    LATREF_WORKDIR off the config donkey train runs with (TubRecord.config)."""
    from donkey_latref.sidecar import sidecar_dir
    tub = make_tub(tmp_path / "tub")
    work = tmp_path / "work"
    write_scores(sidecar_dir(tub, work), [(i, "1" if i == 7 else "0") for i in range(N)])
    built_in_config_py = latref_train_filter(workdir=None)          # config.py's LATREF_WORKDIR = None
    assert kept(tub, built_in_config_py, LATREF_WORKDIR=str(work)) == [i for i in range(N) if i != 7]
    assert 7 in kept(tub, latref_train_filter(workdir=None), LATREF_WORKDIR=None)     # live tags only


def test_workdir_scores_of_an_older_tub_at_the_same_path_are_ignored(tmp_path, caplog):
    import json
    from donkey_latref.sidecar import sidecar_dir
    tub = make_tub(tmp_path / "tub")
    work = tmp_path / "work"
    folder = sidecar_dir(tub, work)
    write_scores(folder, [(i, "1") for i in range(N)])          # an older tub's: everything flagged
    (folder / "summary.json").write_text(json.dumps({"tub_id": "123.0"}))
    with caplog.at_level(logging.WARNING):
        assert kept(tub, latref_train_filter(workdir=str(work))) == [i for i in range(N) if i not in LIVE_TAGGED]
    assert "scored another tub" in caplog.text
    write_scores(tub / "latref", [(i, "1" if i == 30 else "0") for i in range(N)])   # the tub's own scores
    assert kept(tub, latref_train_filter(workdir=str(work))) == [i for i in range(N) if i != 30]


def test_one_filter_notices_a_new_tub_recorded_at_the_same_path(tmp_path):
    """donkey ui keeps one filter for a session: its cache must not outlive the tub it read."""
    import json
    from donkey_latref.sidecar import sidecar_dir
    from donkey_latref.sidecar import tub_identity
    tub = make_tub(tmp_path / "tub")
    work = tmp_path / "work"
    folder = sidecar_dir(tub, work)
    write_scores(folder, [(i, "1" if i == 30 else "0") for i in range(N)])
    (folder / "summary.json").write_text(json.dumps({"tub_id": tub_identity(tub)}))
    f = latref_train_filter(workdir=str(work))
    assert 30 not in kept(tub, f)
    lines = (tub / "manifest.json").read_text().splitlines()
    meta = json.loads(lines[3])
    meta["created_at"] += 1000.0                                      # another tub now lives here
    lines[3] = json.dumps(meta)
    (tub / "manifest.json").write_text("\n".join(lines) + "\n")
    assert 30 in kept(tub, f)                                         # the old tub's tags no longer apply


def test_plain_dicts_and_pickling():
    f = latref_train_filter()
    assert f({"_index": 1, "latref/anomaly": True}) is False
    assert f({"_index": 1, "latref/anomaly": "false"}) is True
    assert f({"_index": 1}) is True
    g = pickle.loads(pickle.dumps(f))
    assert isinstance(g, LatrefTrainFilter) and g({"latref/anomaly": True}) is False


def test_a_manifest_put_back_from_a_copy_keeps_latrefs_tags(tmp_path):
    """The pre-apply manifest copied back over the tub (an rsync from the car): its records are live
    again because the file never saw latref's deletions - donkey train still drops the tagged ones."""
    from donkey_latref.offline import ledger
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.sidecar import sidecar_dir
    tub = make_tub(tmp_path / "tub", live_tags=False)
    write_scores(tub / "latref", [(i, "1" if i in (20, 21) else "0") for i in range(N)])
    before = (tub / "manifest.json").read_text()
    ledger.apply_tags(open_tub(tub), sidecar_dir(tub), [20, 21])
    (tub / "manifest.json").write_text(before)
    assert kept(tub, latref_train_filter()) == [i for i in range(N) if i not in (20, 21)]


@pytest.mark.parametrize("damage", ["\x00" * 200000 + "\n", "\x00\x00\n"])
def test_a_damaged_scores_csv_is_passed_over_with_one_warning(tmp_path, caplog, damage):
    """A block of zeros from a power loss (a field over csv's limit; NUL bytes, which Python < 3.11
    refuses): donkey train goes on with the live tags, and says once that it ignored the file."""
    tub = make_tub(tmp_path / "tub")
    write_scores(tub / "latref", [(i, 1) for i in range(N)])
    with open(str(tub / "latref" / "scores.csv"), "a") as f:
        f.write(damage)
    with caplog.at_level(logging.WARNING):
        assert kept(tub, latref_train_filter()) == [i for i in range(N) if i not in LIVE_TAGGED]
    assert sum("ignoring" in r.getMessage() and "damaged" in r.getMessage() for r in caplog.records) == 1


def test_a_record_donkey_train_could_not_load_is_never_handed_on(tmp_path, caplog):
    """Through donkeycar's own TubDataset: records whose image is empty, truncated, missing or not RGB
    (appended after scoring, a tub only the car tagged, scores written before latref read the
    image's mode, the owner's own deletions undone), records without a number for the steering or
    the throttle (donkeycar leaves a None out) are left out, each reason said once; so is a frame
    the owner undeleted after latref's --apply that no loader reads, while one latref called
    anomalous or unusable but that loads is the owner's word; the rest is as the tags say."""
    from PIL import Image
    from donkey_latref.offline import ledger
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.sidecar import sidecar_dir
    tub = make_tub(tmp_path / "tub")
    t = Tub(str(tub), inputs=["cam/image_array", "user/angle", "user/throttle", "user/mode", "latref/pcc",
                              "latref/anomaly"], types=["image_array", "float", "float", "str", "float", "boolean"])
    for k in range(3):                                 # the drive's first loops: no controller output yet
        t.write_record({"cam/image_array": np.zeros((12, 16, 3), np.uint8), "user/angle": None if k else 0.1,
                        "user/throttle": 0.2 if k == 2 else None, "user/mode": "user", "latref/pcc": 0.9,
                        "latref/anomaly": False})
    t.close()
    images = {r["_index"]: str(tub / "images" / r["cam/image_array"]) for r in Tub(str(tub))}
    open(images[30], "wb").close()                                        # empty
    data = open(images[31], "rb").read()
    open(images[31], "wb").write(data[:len(data) // 2])                   # truncated
    Image.open(images[32]).convert("RGBA").save(images[32], format="PNG")  # alpha, under its .jpg name
    os.remove(images[33])                                                 # missing
    Image.open(images[5]).convert("CMYK").save(images[5], format="JPEG")   # only the car tagged it: no scores
    with caplog.at_level(logging.WARNING):
        got = kept(tub, latref_train_filter())
    bad = {5, 30, 31, 32, 33, 40, 41, 42}
    assert got == [i for i in range(N + 3) if i not in LIVE_TAGGED | bad]
    said = [r.getMessage() for r in caplog.records if "could not load" in r.getMessage()]
    assert len(said) == 7 and all(str(tub) in m for m in said)
    for why in ("a CMYK image", "an empty image", "a truncated JPEG", "a RGBA image", "a missing image",
                "no number for user/throttle", "no number for user/angle"):
        assert sum(why in m for m in said) == 1, why
    # scores.csv lists 0-29 (19, 20 unusable: -1, 21 anomalous, 5 clean as an older latref tagged a CMYK
    # frame); --apply deletes 19-21, the owner undeletes them in donkey ui: 19 (another camera size,
    # which donkeycar resizes) and 21 are the owner's word; 20, whose image is empty, no loader reads
    open(images[20], "wb").close()
    Image.fromarray(np.zeros((24, 32, 3), np.uint8)).save(images[19], format="JPEG")
    write_scores(tub / "latref", [(i, "-1" if i in (19, 20) else ("1" if i == 21 else "0")) for i in range(30)])
    ledger.apply_tags(open_tub(tub), sidecar_dir(tub), [19, 20, 21])
    t = Tub(str(tub))
    t.restore_records([19, 20, 21])
    t.close()
    got = kept(tub, latref_train_filter())
    assert 19 in got and 21 in got and 20 not in got and 5 not in got
    assert not set(got) & bad


def test_unloadable_reads_what_donkey_trains_loader_would(tmp_path):
    img = tmp_path / "images"
    img.mkdir()
    Image = pytest.importorskip("PIL.Image")
    Image.fromarray(np.zeros((12, 16, 3), np.uint8)).save(str(img / "ok.jpg"))
    Image.fromarray(np.zeros((12, 16), np.uint8)).save(str(img / "grey.jpg"))
    rec = {"cam/image_array": "ok.jpg", "user/angle": 0, "user/throttle": 0.5}
    assert tf.unloadable(rec, tmp_path) is None
    assert tf.unloadable(dict(rec, **{"cam/image_array": "grey.jpg"}), tmp_path) == "a L image, not RGB"
    assert tf.unloadable(dict(rec, **{"cam/image_array": "grey.jpg"}), tmp_path, depth=1) is None  # a grey model
    for bad in (None, "fast", "0.5", float("nan"), float("inf"), True, 10 ** 400):
        assert tf.unloadable(dict(rec, **{"user/angle": bad}), tmp_path) == "no number for user/angle"
    assert tf.unloadable(dict(rec, **{"user/angle": np.float32(0.25), "user/throttle": np.int64(0)}), tmp_path) is None
    data = (img / "ok.jpg").read_bytes()
    (img / "trailer.jpg").write_bytes(data + b"\0" * 200)                 # bytes after the end: Pillow loads it
    assert tf.unloadable(dict(rec, **{"cam/image_array": "trailer.jpg"}), tmp_path) is None
    Image.fromarray(np.zeros((12, 16, 3), np.uint8)).save(str(img / "ok.png"))
    assert tf.unloadable(dict(rec, **{"cam/image_array": "ok.png"}), tmp_path) is None
    (img / "cut.png").write_bytes((img / "ok.png").read_bytes()[:-20])     # Pillow's load() would fail
    assert tf.unloadable(dict(rec, **{"cam/image_array": "cut.png"}), tmp_path) == "a truncated PNG"
    assert tf.unloadable(dict(rec, **{"cam/image_array": "a\0b.jpg"}), tmp_path) == "a missing image file"
    os.mkfifo(str(img / "pipe.jpg"))
    assert tf.unloadable(dict(rec, **{"cam/image_array": "pipe.jpg"}), tmp_path) == "a missing image file"
    assert tf.unloadable({"cam/image_array": "x.jpg", "user/angle": 0.0, "user/throttle": 0.0}, tmp_path,
                         check_image=False) is None
    (img / "junk.jpg").write_bytes(b"not an image at all")
    assert tf.unloadable(dict(rec, **{"cam/image_array": "junk.jpg"}), tmp_path) == "an image Pillow cannot open"


def test_a_cut_jpeg_whose_header_holds_an_end_marker_is_still_cut(tub_copy, tmp_path):
    """A camera tool's comment or an EXIF thumbnail (a JPEG of its own) can hold the bytes FF D9 before
    the picture's data: a real frame carrying one and cut short on the card is still truncated for
    the filter and for donkeycar's own loader, through TubDataset; the whole frame with bytes padded
    after its end is trained on, and so is one with a stray FF 00 before its headers (decoders skip it)."""
    from donkeycar.utils import load_image_sized
    tub = make_tub(tmp_path / "small", live_tags=False)
    images = {r["_index"]: str(tub / "images" / r["cam/image_array"]) for r in Tub(str(tub))}
    frame = sorted((tub_copy / "images").iterdir())[0].read_bytes()            # a real camera frame
    comment = b"\xff\xfe\x00\x08ab\xff\xd9cd"                                   # COM segment: "ab FF D9 cd"
    marked = frame[:2] + comment + frame[2:]
    open(images[7], "wb").write(marked[:len(marked) - 300])                     # cut short
    open(images[8], "wb").write(marked + b"\0" * 300)                           # whole, padded after its end
    open(images[9], "wb").write(frame[:2] + b"\xff\x00" + frame[2:] + b"\0" * 100)   # a byte pair decoders skip
    assert tf.image_unloadable(images[7]) == "a truncated JPEG"
    assert tf.image_unloadable(images[8]) is None and tf.image_unloadable(images[9]) is None
    with pytest.raises(Exception):
        load_image_sized(images[7], 160, 120, 3)
    assert load_image_sized(images[8], 160, 120, 3).shape == (120, 160, 3)
    assert load_image_sized(images[9], 160, 120, 3).shape == (120, 160, 3)
    assert kept(tub, latref_train_filter()) == [i for i in range(N) if i != 7]
