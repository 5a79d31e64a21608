"""Tub I/O and the frame cache on real tubs, including every kind of bad frame."""
import json
import os

import cv2
import numpy as np
import pytest

from shared_tubs import CUPS, OFFICE, import_donkeycar_tub, needs_shared
from donkey_latref.contract import FrameContract
from donkey_latref.errors import LatrefError
from donkey_latref.offline.frame_cache import build_or_load
from donkey_latref.offline.tubs import open_tub, segments
from donkey_latref.sidecar import sidecar_dir


@needs_shared
def test_reads_shared_tubs_in_record_order_and_honours_owner_deletions():
    office = open_tub(OFFICE)
    assert len(office) == 14135 and office.live.all()
    assert np.array_equal(office.indexes, np.arange(14135)) and office.positions_match_indexes
    cups = open_tub(CUPS)
    assert len(cups) == 6807 and int(cups.live.sum()) == 3765  # 3,042 soft-deleted by the owner
    live = cups.indexes[cups.live]
    assert len(segments(live)) > 1  # owner deletions leave gaps the filter must not smooth across


def test_cache_is_built_once_and_rebuilt_when_a_frame_changes(tub_copy):
    contract = FrameContract()
    tub = open_tub(tub_copy)
    sc = sidecar_dir(tub_copy)
    first = build_or_load(tub, contract, sc, progress=False)
    assert not first.reused and first.frames.shape == (300, 64, 64, 3) and first.valid.all()
    assert build_or_load(open_tub(tub_copy), contract, sc, progress=False).reused
    img = tub.images[10]
    cv2.imwrite(img, np.zeros((120, 160, 3), np.uint8))
    os.utime(img, ns=(1, 1))  # a different mtime, as an edit would leave
    again = build_or_load(open_tub(tub_copy), contract, sc, progress=False)
    assert not again.reused and again.frames[10].max() == 0
    assert (sc / "cache" / "frames_64x64.u8").stat().st_size == 300 * 64 * 64 * 3  # memory-mapped file


def test_a_truncated_cache_is_decoded_again_and_a_file_in_its_place_is_a_clear_error(tub_copy, tmp_path):
    contract = FrameContract()
    sc = sidecar_dir(tub_copy)
    build_or_load(open_tub(tub_copy), contract, sc, progress=False)
    data = sc / "cache" / "frames_64x64.u8"
    with open(str(data), "r+b") as f:
        f.truncate(1000)                                      # a disk that filled up mid-write
    again = build_or_load(open_tub(tub_copy), contract, sc, progress=False)
    assert not again.reused and data.stat().st_size == 300 * 64 * 64 * 3 and again.valid.all()
    key_path = sc / "cache" / "frames_64x64.json"
    key = json.loads(key_path.read_text())
    for damaged in ({"160x120": [0]}, {"120x160x3": ["a"]}, None):      # a hand edit, a half-understood key
        key_path.write_text(json.dumps(dict(key, shapes=damaged)))
        again = build_or_load(open_tub(tub_copy), contract, sc, progress=False)
        assert not again.reused and again.valid.all() and again.source_size == (160, 120)
    other = tmp_path / "side"
    other.mkdir()
    (other / "cache").write_text("someone's notes")
    with pytest.raises(LatrefError, match="is a file"):
        build_or_load(open_tub(tub_copy), contract, other, progress=False)


def test_steering_that_is_null_or_not_a_number_is_nan_not_zero(tub_copy):
    """What donkey train's loader takes no number from (null, text - "0.5" too -, a bool) is NaN here,
    as the train filter reads it: --apply soft-deletes exactly the records the filter leaves out."""
    from donkey_latref.offline.pipeline import _without_controls
    from donkey_latref.onboard.train_filter import unloadable
    cat = tub_copy / "catalog_0.catalog"
    lines = cat.read_text().split("\n")
    odd = {3: "null", 4: '"left"', 5: '"0.5"', 6: "true"}
    for k, value in odd.items():
        rec = json.loads(lines[k])
        line = json.dumps(dict(rec, **{"user/angle": "__V__"})).replace('"__V__"', value)
        lines[k] = line
    cat.write_text("\n".join(lines))
    tub = open_tub(tub_copy)
    assert len(tub) == 300 and np.isnan(tub.angles[list(odd)]).all()
    assert np.isfinite(np.delete(tub.angles, list(odd))).all()
    records = [json.loads(line) for line in lines[:300]]
    said = [k for k, rec in enumerate(records) if unloadable(rec, tub_copy, check_image=False)]
    assert said == sorted(odd)
    assert sorted(_without_controls(tub, tub.indexes).tolist()) == [int(tub.indexes[k]) for k in sorted(odd)]


def _break_frames(tub):
    imgs = tub.images
    os.remove(imgs[1])                                        # missing
    open(imgs[2], "wb").close()                               # zero-byte
    data = open(imgs[3], "rb").read()
    open(imgs[3], "wb").write(data[: len(data) // 2])         # truncated
    cv2.imwrite(imgs[4], np.full((120, 160), 128, np.uint8))  # a grey JPEG in an RGB camera's tub
    cv2.imwrite(imgs[5], np.zeros((60, 80, 3), np.uint8))     # another camera's size
    open(imgs[6], "wb").write(cv2.imencode(".png", np.full((120, 160, 3), 999, np.uint16))[1].tobytes())  # 16-bit
    # images OpenCV makes BGR of while donkey train's loader (Pillow) hands the model other channels
    from PIL import Image
    rgb = cv2.cvtColor(cv2.imread(imgs[0]), cv2.COLOR_BGR2RGB)
    Image.fromarray(rgb).convert("RGBA").save(imgs[7], format="PNG")     # alpha (a .jpg name, as a tool writes it)
    Image.fromarray(rgb).convert("CMYK").save(imgs[8], format="JPEG")    # a print shop's CMYK JPEG
    Image.fromarray(rgb).convert("P").save(imgs[9], format="PNG")        # a palette


def test_bad_frames_are_skipped_and_reported_unscored(tub_copy, caplog):
    tub = open_tub(tub_copy)
    _break_frames(tub)
    cache = build_or_load(tub, FrameContract(), sidecar_dir(tub_copy), progress=False)
    assert cache.valid.tolist()[:11] == [True] + [False] * 9 + [True]
    reasons = [cache.problems[i] for i in range(1, 10)]
    assert "missing" in reasons[0] and "zero-byte" in reasons[1] and "truncated" in reasons[2]
    assert reasons[3] == "a grey frame, the tub's camera is RGB" and "80x60" in reasons[4] and "uint16" in reasons[5]
    assert [r.split(" image")[0] for r in reasons[6:]] == ["a RGBA", "a CMYK", "a P"]
    assert "skipped" in caplog.text


def test_a_jpeg_with_bytes_after_its_end_is_a_frame_as_for_donkey_train(tub_copy):
    """A camera tool that pads its JPEGs (a trailer after the end-of-image marker): Pillow loads them,
    so latref scores them too - the frame cache and the train filter read an image by one rule."""
    from donkey_latref.onboard.train_filter import image_unloadable
    tub = open_tub(tub_copy)
    img = tub.images[2]
    with open(img, "ab") as f:
        f.write(b"\0" * 300)
    assert image_unloadable(img) is None
    cache = build_or_load(tub, FrameContract(), sidecar_dir(tub_copy), progress=False)
    assert cache.valid.all()


def test_broken_catalog_line_is_skipped_not_fatal(tub_copy):
    cat = tub_copy / "catalog_0.catalog"
    lines = cat.read_text().split("\n")
    lines[7] = "{this is not json" + " " * (len(lines[7]) - 16)
    cat.write_text("\n".join(lines))
    tub = open_tub(tub_copy)
    assert len(tub) == 299 and tub.broken_lines == 1 and 7 not in tub.indexes.tolist()


def test_not_a_tub_empty_and_all_deleted_give_one_line_errors(tmp_path, tub_copy):
    with pytest.raises(LatrefError, match="does not exist"):
        open_tub(tmp_path / "nope")
    (tmp_path / "plain").mkdir()
    with pytest.raises(LatrefError, match="not a tub"):
        open_tub(tmp_path / "plain")
    Tub = import_donkeycar_tub()
    Tub(str(tmp_path / "empty"), inputs=["cam/image_array"], types=["image_array"]).close()
    with pytest.raises(LatrefError, match="empty"):
        open_tub(tmp_path / "empty")
    m = tub_copy / "manifest.json"
    lines = m.read_text().splitlines()
    meta = json.loads(lines[4])
    meta["deleted_indexes"] = list(range(300))
    lines[4] = json.dumps(meta)
    m.write_text("\n".join(lines) + "\n")
    from donkey_latref.offline.pipeline import load_tubs
    with pytest.raises(LatrefError, match="all 300 records are deleted"):
        load_tubs([tub_copy], FrameContract(), progress=False)


def test_damaged_manifest_is_a_clear_error(tub_copy):
    (tub_copy / "manifest.json").write_text('["cam/image_array"]\n')
    with pytest.raises(LatrefError, match="manifest.json is damaged"):
        open_tub(tub_copy)


def test_read_only_tub_needs_a_workdir(tub_copy, tmp_path):
    os.chmod(tub_copy, 0o555)  # even root must not write into a tub without write bits
    try:
        with pytest.raises(LatrefError, match="--workdir"):
            sidecar_dir(tub_copy)
    finally:
        os.chmod(tub_copy, 0o755)


def test_shared_read_only_tub_scores_into_a_workdir(read_only_office, tmp_path):
    with pytest.raises(LatrefError, match="read-only"):
        sidecar_dir(read_only_office)
    sc = sidecar_dir(read_only_office, workdir=tmp_path)
    assert sc.parent == tmp_path and sc.name.startswith("ccloud_office_wood-")
    assert not (read_only_office / "latref").exists()


def test_a_short_tub_is_refused_before_training_and_other_cameras_are_warned_of(tub_copy, tmp_path, caplog,
                                                                                  monkeypatch):
    """fit refuses a tub shorter than the window before minutes of training; tubs of another aspect
    ratio than the model's camera are named (the car refuses such a camera)."""
    import logging
    from donkey_latref.evaluation.tub_subset import copy_subset
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.thresholds import DecisionConfig
    from donkey_latref.offline.training import TrainConfig
    short = tmp_path / "short"
    copy_subset(tub_copy, short, start=0, count=15)
    wide = tmp_path / "wide"
    copy_subset(tub_copy, wide, start=0, count=60, transform=lambda k, f: cv2.resize(f, (320, 180)))

    def no_training(*args, **kwargs):
        raise AssertionError("trained before refusing the short tub")
    monkeypatch.setattr(LatrefDetector, "fit", no_training)
    with pytest.raises(LatrefError, match="fewer than the filter window 20"):
        pipeline.fit([tub_copy, short], LatrefDetector(decision_config=DecisionConfig(window=20)), progress=False)
    monkeypatch.undo()
    det = LatrefDetector(train=TrainConfig(epochs=1, n_references=20), decision_config=DecisionConfig(window=20))
    with caplog.at_level(logging.WARNING):
        det, _, _ = pipeline.fit([tub_copy, wide], det, progress=False)
    assert det.source_size_ == "160x120"
    assert any("wide: its camera frames are 320x180, another aspect ratio" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        pipeline.score([wide], det, progress=False)
    assert any("wide: its camera frames are 320x180" in r.getMessage() and "fitted on" in r.getMessage()
               for r in caplog.records)


def test_a_tub_with_no_usable_frame_says_why(tub_copy, tmp_path):
    from donkey_latref.evaluation.tub_subset import copy_subset
    from donkey_latref.offline import pipeline
    empty = tmp_path / "empty"
    copy_subset(tub_copy, empty, start=0, count=20)
    for image in (empty / "images").iterdir():
        open(str(image), "wb").close()                        # a full disk's zero-byte images
    with pytest.raises(LatrefError, match=r"none of its live frames could be decoded \(zero-byte image\)"):
        pipeline.load_tubs([empty], FrameContract(), None, progress=False)
