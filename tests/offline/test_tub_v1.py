"""`latref convert-v1`: a tub written by donkeycar's own v1 Tub (donkeycar.parts.datastore), copied
into a tub v2 that keeps its images' bytes, its record times, the owner's exclusions and the gaps of
records removed from it; the source is only read."""
import contextlib
import io
import json

import numpy as np
import pytest

from shared_tubs import latref_main as latref
from test_reliability import assert_one_line_error, tree_hashes

N = 150
REMOVED, EXCLUDED, BROKEN, NO_IMAGE = 50, 90, 120, 130     # v1 record numbers (they start at 1)


@pytest.fixture
def v1_tub(office_300, tmp_path):
    import cv2
    from donkey_latref.offline.tubs import open_tub
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.datastore import Tub as TubV1
    src = open_tub(office_300)
    path = tmp_path / "tub_v1"
    with contextlib.redirect_stdout(io.StringIO()):
        tub = TubV1(str(path), inputs=["cam/image_array", "user/angle", "user/throttle", "user/mode"],
                    types=["image_array", "float", "float", "str"])
    for k in range(N):
        frame = cv2.cvtColor(cv2.imread(src.images[k]), cv2.COLOR_BGR2RGB)
        tub.put_record({"cam/image_array": frame, "user/angle": float(src.angles[k]),
                        "user/throttle": float(src.throttles[k]), "user/mode": "user"})
    tub.remove_record(REMOVED)                    # `manage.py check --fix`: a record gone, a gap left
    tub.exclude_index(EXCLUDED)                   # `donkey tubclean`: excluded, kept on disk
    tub.write_exclude()
    (path / ("record_%d.json" % BROKEN)).write_text('{"cam/image_array": "12')      # a write cut off
    record = json.loads((path / ("record_%d.json" % NO_IMAGE)).read_text())
    (path / record["cam/image_array"]).unlink()
    return path


def test_a_v1_tub_is_copied_whole_and_read_by_latref_and_donkeycar(v1_tub, tmp_path):
    from donkey_latref.offline.tubs import open_tub, segments
    before = tree_hashes(v1_tub)
    rc, out, err = latref("clean", v1_tub, "--steps", "1", "--quiet")
    assert_one_line_error(rc, err, "is a tub v1 (donkeycar 3: record_N.json files); copy it into a tub v2 first: "
                                   "latref convert-v1")
    rc, out, err = latref("convert-v1", v1_tub, "--out", tmp_path / "v2")
    assert rc == 0, err
    assert "%d records copied into the tub v2" % (N - 2) in out              # less the removed and the cut one
    assert "1 excluded by the owner, soft-deleted; 1 cut(s) where records are missing or their times jump; " \
           "1 unreadable record file(s) skipped; 1 image file(s) missing" in out
    assert tree_hashes(v1_tub) == before                                  # the source is only read
    meta = json.loads((v1_tub / "meta.json").read_text())
    index = open_tub(tmp_path / "v2")
    live = index.live
    assert int(live.sum()) == N - 1 - 2                                   # less the excluded and the broken
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.tub_v2 import Tub
    reader = Tub(str(tmp_path / "v2"), read_only=True)
    records = [r for r in reader]                                         # donkeycar's reader: the live ones
    reader.close()
    assert len(records) == int(live.sum())
    v1_numbers = [n for n in range(1, N + 1) if n not in (REMOVED, EXCLUDED, BROKEN)]
    for record, number in zip(records, v1_numbers):
        old = json.loads((v1_tub / ("record_%d.json" % number)).read_text())
        assert record["user/angle"] == old["user/angle"] and record["user/throttle"] == old["user/throttle"]
        assert record["_timestamp_ms"] == int(round(meta["start"] * 1000 + old["milliseconds"]))
        if number != NO_IMAGE:
            assert (tmp_path / "v2" / "images" / record["cam/image_array"]).read_bytes() == \
                (v1_tub / old["cam/image_array"]).read_bytes()                # the same JPEG, never re-encoded
    # the removed record cuts the drive (a placeholder, soft-deleted); so do the excluded and the broken one
    assert len(segments(index.indexes[live])) == 4
    rc, out, err = latref("clean", tmp_path / "v2", "--steps", "2", "--window", "20", "--quiet")
    assert rc == 0, err
    assert "1 unscored" in out                                           # the record whose image is gone


def test_an_erase_of_the_last_records_and_a_nan_are_no_consecutive_frames_nor_a_crash(office_300, tmp_path):
    """donkeycar 3's erase numbers what it records next from where the erased records began (and
    leaves the last of them): the record times show where the drive was cut."""
    import time
    import cv2
    from donkey_latref.offline.tubs import open_tub, segments
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.datastore import Tub as TubV1
    frame = cv2.cvtColor(cv2.imread(open_tub(office_300).images[0]), cv2.COLOR_BGR2RGB)
    path = tmp_path / "erased"
    with contextlib.redirect_stdout(io.StringIO()):
        tub = TubV1(str(path), inputs=["cam/image_array", "user/angle", "user/throttle"],
                    types=["image_array", "float", "float"])
    for k in range(40):
        tub.put_record({"cam/image_array": frame, "user/angle": float("nan") if k == 3 else 0.0,
                        "user/throttle": 0.3})
    tub.erase_last_n_records(10)
    time.sleep(1.1)                                   # the seconds the owner erased
    for _ in range(5):
        tub.put_record({"cam/image_array": frame, "user/angle": 0.0, "user/throttle": 0.3})
    rc, out, err = latref("convert-v1", path, "--out", tmp_path / "v2")
    assert rc == 0 and "Traceback" not in err, err
    index = open_tub(tmp_path / "v2")
    # 1-29, then 30-34 re-recorded after the erase, then 40 left by it: three stretches
    assert [s.stop - s.start for s in segments(index.indexes[index.live])] == [29, 5, 1]
    assert np.isnan(index.angles[index.live][3]) and np.isfinite(index.throttles[index.live][3])


def test_convert_v1_never_writes_over_a_folder_and_leaves_no_half_tub(v1_tub, tmp_path, monkeypatch):
    import shutil
    taken = tmp_path / "taken"
    taken.mkdir()
    rc, _, err = latref("convert-v1", v1_tub, "--out", taken)
    assert_one_line_error(rc, err, "exists; give a new folder")
    rc, _, err = latref("convert-v1", tmp_path / "nowhere", "--out", tmp_path / "x")
    assert_one_line_error(rc, err, "does not exist")
    before = tree_hashes(v1_tub)
    rc, _, err = latref("convert-v1", v1_tub, "--out", v1_tub / "v2")
    assert_one_line_error(rc, err, "is inside the tub it copies")
    assert tree_hashes(v1_tub) == before
    real = shutil.copyfileobj
    calls = []

    def full_disk(*args, **kw):
        calls.append(1)
        if len(calls) == 40:
            raise OSError(28, "No space left on device")
        return real(*args, **kw)
    monkeypatch.setattr(shutil, "copyfileobj", full_disk)
    rc, _, err = latref("convert-v1", v1_tub, "--out", tmp_path / "cut")
    monkeypatch.undo()
    assert rc == 2 and "No space left on device" in err and len(calls) == 40
    assert not (tmp_path / "cut").exists() and not list(tmp_path.glob(".cut*"))
    assert tree_hashes(v1_tub) == before
    (v1_tub / "meta.json").write_text(json.dumps({"inputs": ["cam/image_array"], "types": []}))
    rc, _, err = latref("convert-v1", v1_tub, "--out", tmp_path / "y")
    assert_one_line_error(rc, err, "meta.json is damaged")
    assert np.all([not p.exists() for p in (tmp_path / "y", tmp_path / "x")])
