"""Hostile input and interrupted writes (issue #21): one line and exit 2 for bad input, never a raw
traceback; a write cut off at any step leaves the old state or the new one; one writer per tub."""
import contextlib
import errno
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from shared_tubs import ROOT, import_donkeycar_tub
from shared_tubs import latref as latref_process   # a process of its own: another writer, a kill, a raw path
from shared_tubs import latref_main as latref      # the command's main(), in this process

from donkey_latref.errors import LatrefError


def assert_one_line_error(rc, err, pattern):
    assert rc == 2, err
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith(("INFO", "WARNING"))]
    assert len(lines) == 1 and lines[0].startswith("latref: error:") and pattern in lines[0], err
    assert "Traceback" not in err


def tree_hashes(folder):
    """{relative path: sha1} of every file under ``folder`` (links by where they point)."""
    out = {}
    for base, _, files in os.walk(str(folder)):
        for name in files:
            path = os.path.join(base, name)
            key = os.path.relpath(path, str(folder))
            out[key] = ("link:" + os.readlink(path)) if os.path.islink(path) else \
                hashlib.sha1(open(path, "rb").read()).hexdigest()
    return out


def manifest_deleted(tub):
    lines = [ln for ln in (tub / "manifest.json").read_text().split("\n") if ln.strip()]
    return set(json.loads(lines[4]).get("deleted_indexes", []))


SCORE = ("--window", "20", "--rule", "margin", "--margin", "0.0", "--decision", "pcc", "--quiet")


def _raw(*args, env=None, timeout=300):
    """`latref ARGS` with bytes output (for paths that are not UTF-8): (rc, stdout, stderr) as text."""
    p = subprocess.run([sys.executable, "-m", "donkey_latref"] + [os.fsencode(str(a)) for a in args], cwd=str(ROOT),
                       capture_output=True, env=env, timeout=timeout)
    return p.returncode, p.stdout.decode("utf-8", "replace"), p.stderr.decode("utf-8", "replace")


# -- bad catalogs and odd files: no traceback ------------------------------------------------
def _edit_record(tub, position, **changes):
    path = tub / "catalog_0.catalog"
    lines = path.read_text().splitlines()
    record = json.loads(lines[position])
    record.update(changes)
    lines[position] = json.dumps(record)
    path.write_text("\n".join(lines) + "\n")


def test_a_catalog_image_name_that_is_a_number_is_an_unusable_frame(tub_copy, fitted_model):
    _edit_record(tub_copy, 5, **{"cam/image_array": 5})
    rc, out, err = latref("score", tub_copy, "--model", fitted_model, *SCORE)
    assert rc == 0 and "Traceback" not in err, err
    assert "1 unscored" in out
    unscored = json.loads((tub_copy / "latref" / "summary.json").read_text())["unscored"]
    assert [u["_index"] for u in unscored] == [5] and unscored[0]["reason"] == "record has no image"
    _edit_record(tub_copy, 6, _index="six")
    rc, _, err = latref("score", tub_copy, "--model", fitted_model, *SCORE)
    assert_one_line_error(rc, err, "not a whole number")


def test_a_tub_starting_at_index_1000_is_not_said_to_have_broken_lines(tub_copy, caplog):
    import logging
    from donkey_latref.offline.tubs import open_tub
    path = tub_copy / "catalog_0.catalog"
    lines = path.read_text().splitlines()
    shifted = []
    for line in lines:
        record = json.loads(line)
        record["_index"] += 1000
        shifted.append(json.dumps(record))
    path.write_text("\n".join(shifted) + "\n")
    manifest = (tub_copy / "manifest.json").read_text().split("\n")
    catalog = json.loads(manifest[4])
    catalog["current_index"] += 1000
    manifest[4] = json.dumps(catalog)
    (tub_copy / "manifest.json").write_text("\n".join(manifest))
    with caplog.at_level(logging.WARNING):
        index = open_tub(tub_copy)
    assert len(index) == 300 and index.broken_lines == 0 and int(index.indexes[0]) == 1000
    assert "could not be parsed" not in caplog.text
    shifted[7] = shifted[7][:20]                                   # one line really broken
    path.write_text("\n".join(shifted) + "\n")
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        index = open_tub(tub_copy)
    assert index.broken_lines == 1 and "1 catalog line(s) could not be parsed" in caplog.text


def test_tub_paths_of_any_bytes_and_unicode_under_the_c_locale(tub_copy, fitted_model, tmp_path):
    """A tub folder named with non-UTF-8 bytes, and one with a Unicode name scored under LC_ALL=C
    PYTHONUTF8=0 (an ASCII file-system encoding): scored, no UnicodeEncodeError."""
    raw = tmp_path / os.fsdecode(b"tub-\xff\xfe")
    shutil.copytree(str(tub_copy), str(raw))
    rc, out, err = _raw("score", raw, "--model", fitted_model, *SCORE)
    assert rc == 0 and "Traceback" not in err, err
    assert (raw / "latref" / "scores.csv").is_file()
    uni = tmp_path / "tüb-ü"
    shutil.copytree(str(tub_copy), str(uni))
    env = dict(os.environ, LC_ALL="C", LANG="C", PYTHONUTF8="0")
    rc, out, err = _raw("score", uni, "--model", fitted_model, *SCORE, "--apply", env=env)
    assert rc == 0 and "Traceback" not in err, err
    assert len((uni / "latref" / "scores.csv").read_text().splitlines()) == 301


def test_a_fifo_named_like_an_image_is_skipped_not_waited_on(tub_copy, fitted_model):
    from donkey_latref.offline.tubs import open_tub
    image = open_tub(tub_copy).images[12]
    os.unlink(image)
    os.mkfifo(image)
    started = time.time()
    rc, out, err = latref("score", tub_copy, "--model", fitted_model, *SCORE)
    assert rc == 0 and "1 unscored" in out, err
    assert time.time() - started < 120
    unscored = json.loads((tub_copy / "latref" / "summary.json").read_text())["unscored"]
    assert unscored[0]["_index"] == 12 and "pipe" in unscored[0]["reason"]


def test_fit_on_a_one_frame_tub_is_one_line(office_300, tmp_path):
    from donkey_latref.evaluation.tub_subset import copy_subset
    one = tmp_path / "one"
    copy_subset(office_300, one, start=0, count=1)
    rc, _, err = latref("fit", one, "--out", tmp_path / "m", "--window", "1", "--epochs", "1", "--quiet")
    assert_one_line_error(rc, err, "need at least 2 usable frames")
    assert not (tmp_path / "m" / "model.pt").exists()


def test_a_stereo_cars_tub_without_cam_image_array_is_one_line_naming_its_images(office_300, tmp_path):
    """A stereo car records cam/image_array_a and _b; donkey train and latref read cam/image_array."""
    import cv2
    from donkey_latref.offline.tubs import open_tub
    Tub = import_donkeycar_tub()
    src = open_tub(office_300)
    frame = cv2.cvtColor(cv2.imread(src.images[0]), cv2.COLOR_BGR2RGB)
    stereo = tmp_path / "stereo"
    tub = Tub(str(stereo), inputs=["cam/image_array_a", "cam/image_array_b", "user/angle", "user/throttle"],
              types=["image_array", "image_array", "float", "float"])
    for _ in range(120):
        tub.write_record({"cam/image_array_a": frame, "cam/image_array_b": frame[:, ::-1].copy(),
                          "user/angle": 0.0, "user/throttle": 0.3})
    tub.close()
    before = tree_hashes(stereo)
    rc, _, err = latref("clean", stereo, "--steps", "1", "--quiet")
    assert_one_line_error(rc, err, "records no cam/image_array, the camera latref and donkey train read (its images: "
                                   "cam/image_array_a, cam/image_array_b)")
    assert tree_hashes(stereo) == before


def test_a_folder_of_tubs_is_one_line_that_says_to_pass_them(tub_copy, tmp_path):
    """donkeycar's data/ folder holds the tubs; given for them, it says how to pass them."""
    import shutil
    data = tmp_path / "data"
    data.mkdir()
    shutil.copytree(str(tub_copy), str(data / "tub_1"))
    (data / "notes").mkdir()
    rc, _, err = latref("clean", data, "--steps", "1", "--quiet")
    assert_one_line_error(rc, err, "data is a folder of 1 tub(s) (tub_1), not a tub; pass them: %s/*" % data)
    rc, _, err = latref("clean", data / "notes", "--steps", "1", "--quiet")
    assert_one_line_error(rc, err, "is not a tub (no manifest.json)")


def test_a_workdir_inside_a_tub_is_refused(tub_copy, fitted_model):
    before = tree_hashes(tub_copy)
    for inside in (tub_copy, tub_copy / "images" / "work"):
        rc, _, err = latref("score", tub_copy, "--model", fitted_model, "--workdir", inside, *SCORE)
        assert_one_line_error(rc, err, "--workdir")
    assert tree_hashes(tub_copy) == before and not (tub_copy / "images" / "work").exists()


def test_sim_record_refuses_an_endless_session(tmp_path):
    started = time.time()
    rc, _, err = latref("sim", "record", "--out", tmp_path / "sim", "--frames", "100000000000000000000")
    assert_one_line_error(rc, err, "more than a session of 1000000 records")
    rc, _, err = latref("sim", "record", "--out", tmp_path / "sim", "--frames", "1e20")
    assert rc == 2 and "invalid int value" in err and "Traceback" not in err, err
    assert time.time() - started < 60 and not (tmp_path / "sim").exists()


def test_a_nan_threshold_is_refused_wherever_a_detector_is_built(fitted_model, tmp_path):
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.export import export_detector
    det = LatrefDetector.load(fitted_model)
    with pytest.raises(LatrefError, match="not a PCC"):
        export_detector(det, tmp_path / "d.onnx", threshold=float("nan"))
    assert not (tmp_path / "d.onnx").exists()
    bad = tmp_path / "bad"
    shutil.copytree(str(fitted_model), str(bad))
    cfg = json.loads((bad / "config.json").read_text())
    cfg["threshold"] = float("nan")
    (bad / "config.json").write_text(json.dumps(cfg))         # json writes NaN, which json reads back
    with pytest.raises(LatrefError, match="threshold nan is not a number"):
        LatrefDetector.load(bad)
    rc, _, err = latref("export", fitted_model, "--out", tmp_path / "d.onnx", "--threshold", "nan")
    assert rc == 2 and "finite" in err and "Traceback" not in err, err


def test_train_pilot_counts_records_without_finite_controls(tub_copy):
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.pilot_training import load_pilot_data
    _edit_record(tub_copy, 3, **{"user/angle": None})
    _edit_record(tub_copy, 4, **{"user/throttle": "fast"})
    _edit_record(tub_copy, 9, **{"user/angle": float("inf")})
    data = load_pilot_data([tub_copy], FrameContract(width=32, height=32), progress=False)
    t = data.per_tub[0]
    assert t["no_controls"] == 3 and t["used"] == 297 == len(data.frames)
    assert t["used"] + t["deleted"] + t["tagged_dropped"] + t["unusable"] + t["no_controls"] == t["records"] == 300


def test_train_pilot_leaves_out_what_the_car_tagged_or_ruled_live(tub_copy):
    """latref train-pilot reads the car's live keys as donkey train's filter does: latref/anomaly
    True and a rule in latref/rule both keep a record out; "" and False keep it."""
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.pilot_training import load_pilot_data
    _edit_record(tub_copy, 3, **{"latref/anomaly": True})
    _edit_record(tub_copy, 4, **{"latref/rule": "stuck", "latref/anomaly": False})
    _edit_record(tub_copy, 5, **{"latref/rule": "", "latref/anomaly": False})
    data = load_pilot_data([tub_copy], FrameContract(width=32, height=32), progress=False)
    assert data.per_tub[0]["tagged_dropped"] == 2 and data.per_tub[0]["used"] == 298


# -- links and manifests: keep what is not ours ----------------------------------------------------
def test_a_linked_sidecar_is_never_written_through(tub_copy, fitted_model, tmp_path):
    rc, _, err = latref("score", tub_copy, "--model", fitted_model, *SCORE)
    assert rc == 0, err
    other = tmp_path / "other"
    shutil.copytree(str(tub_copy), str(other), ignore=shutil.ignore_patterns("latref"))
    os.symlink(str(tub_copy / "latref"), str(other / "latref"))
    before, manifest = tree_hashes(tub_copy), (other / "manifest.json").read_bytes()
    for command in (("score", other, "--model", fitted_model, *SCORE, "--apply"), ("restore", other),
                    ("report", other)):
        rc, _, err = latref(*command)
        assert_one_line_error(rc, err, "is a link")
    assert tree_hashes(tub_copy) == before and (other / "manifest.json").read_bytes() == manifest


def test_apply_and_restore_keep_a_manifest_line_latref_does_not_know(tub_copy, fitted_model):
    extra = json.dumps({"another_tool": {"reviewed": [1, 2, 3]}})
    with open(str(tub_copy / "manifest.json"), "a") as fh:
        fh.write(extra + "\n")
    before = (tub_copy / "manifest.json").read_bytes()
    rc, out, err = latref("score", tub_copy, "--model", fitted_model, *SCORE, "--apply")
    assert rc == 0 and manifest_deleted(tub_copy), err
    lines = [ln for ln in (tub_copy / "manifest.json").read_text().split("\n") if ln.strip()]
    assert len(lines) == 6 and lines[5] == extra
    rc, out, err = latref("restore", tub_copy)
    assert rc == 0, err
    assert (tub_copy / "manifest.json").read_bytes() == before


# -- one writer at a time ------------------------------------------------------------------------
def test_a_second_writer_of_a_tub_or_a_model_folder_is_refused_in_one_line(tub_copy, fitted_model, tmp_path):
    from donkey_latref.fsutil import writer_lock
    from donkey_latref.offline.ledger import one_writer
    before = tree_hashes(tub_copy)
    with one_writer([tub_copy]):                 # this process is another latref writing the tub
        for command in (("clean", tub_copy, "--apply", "--epochs", "1", "--quiet"),
                        ("score", tub_copy, "--model", fitted_model, *SCORE, "--apply"), ("restore", tub_copy)):
            rc, _, err = latref_process(*command)
            assert_one_line_error(rc, err, "is being written by another latref process (pid %d)" % os.getpid())
    assert tree_hashes(tub_copy) == before
    model = tmp_path / "model"
    shutil.copytree(str(fitted_model), str(model))
    saved = tree_hashes(model)
    with writer_lock(model):
        rc, _, err = latref_process("fit", tub_copy, "--out", model, "--epochs", "1", "--quiet")
        assert_one_line_error(rc, err, "is being written by another latref process")
    assert tree_hashes(model) == saved


def test_two_clean_apply_at_once_leave_a_model_that_loads(tub_copy):
    """Started together: the one that comes second is refused (or, on a fast machine, runs after);
    never a model folder of two fits, never wrong deletions."""
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.ledger import latref_deletions
    cmd = [sys.executable, "-m", "donkey_latref", "clean", str(tub_copy), "--apply", "--epochs", "1", "--size", "32",
           "--window", "20", "--quiet"]
    procs = [subprocess.Popen(cmd, cwd=str(ROOT), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    results = [(p.wait(timeout=600), p.stderr.read()) for p in procs]
    for p in procs:
        p.stdout.close()
        p.stderr.close()
    codes = sorted(rc for rc, _ in results)
    assert codes[0] == 0 and codes[1] in (0, 2), results
    for rc, err in results:
        assert "Traceback" not in err, err
        if rc == 2:
            assert_one_line_error(rc, err, "is being written by another latref process")
    model = LatrefDetector.load(tub_copy / "latref" / "model")
    summary = json.loads((tub_copy / "latref" / "summary.json").read_text())
    assert summary["model_id"] == model.model_id
    assert latref_deletions(tub_copy / "latref", tub_copy) == manifest_deleted(tub_copy)
    assert not list((tub_copy / "latref" / "model").glob(".*.partial"))


# -- a full disk at every step ---------------------------------------------------------------------
@contextlib.contextmanager
def disk_full_at(monkeypatch, n):
    """os.write fails with ENOSPC from its ``n``-th call on (1-based), as a disk filling up does."""
    calls = [0]
    real = os.write

    def write(fd, data):
        calls[0] += 1
        if calls[0] >= n:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data)
    with monkeypatch.context() as m:
        m.setattr(os, "write", write)
        yield calls


def test_fit_save_on_a_full_disk_at_every_write_keeps_the_old_model(monkeypatch, tmp_path):
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.training import TrainConfig
    rng = np.random.RandomState(0)
    frames = rng.randint(0, 255, (20, 64, 64, 3)).astype(np.uint8)
    from donkey_latref.offline.thresholds import DecisionConfig
    fit = lambda seed: LatrefDetector(train=TrainConfig(epochs=1, batch_size=16, n_references=4, seed=seed),  # noqa
                                      decision_config=DecisionConfig(signal="pcc", window=10)).fit(frames, progress=False)
    old, new = fit(0), fit(1)
    old.static_baseline_ = np.full((64, 64), 0.25, np.float32)
    new.static_baseline_ = np.full((64, 64), 0.75, np.float32)
    n = 1
    while True:
        folder = tmp_path / ("m%d" % n)
        old.save(folder)
        with disk_full_at(monkeypatch, n):
            try:
                new.save(folder)
            except LatrefError as exc:
                assert "No space left on device" in str(exc)
                failed = True
            else:
                failed = False
        back = LatrefDetector.load(folder)
        assert back.model_id == (old if failed else new).model_id
        assert not [p.name for p in folder.iterdir() if p.name.startswith(".") and "partial" in p.name]
        if not failed:
            break
        n += 1
    assert n > 9                    # the weights alone take several 1 MiB writes: each one was cut


def test_apply_on_a_full_disk_at_every_write_leaves_the_old_state_or_the_new(monkeypatch, tub_copy, fitted_model,
                                                                             tmp_path):
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.ledger import latref_deletions
    from donkey_latref.offline.thresholds import DecisionConfig
    det = LatrefDetector.load(fitted_model)
    det.decision_config = DecisionConfig(**dict(det.decision_config.to_dict(), window=20, rule="margin", margin=0.0,
                                            signal="pcc"))
    reference = tmp_path / "reference"
    shutil.copytree(str(tub_copy), str(reference))
    flagged = set(pipeline.score([reference], det, apply=True, progress=False)[0].flagged.tolist())
    assert flagged
    n, outcomes = 1, []
    while True:
        tub = tmp_path / ("tub%d" % n)
        shutil.copytree(str(tub_copy), str(tub))
        pipeline.score([tub], det, progress=False)      # the cache and first tags, before the disk fills
        before = tree_hashes(tub)
        with disk_full_at(monkeypatch, n):
            try:
                pipeline.score([tub], det, apply=True, progress=False)
            except LatrefError as exc:
                assert "No space left on device" in str(exc)
                failed = True
            else:
                failed = False
        deleted = manifest_deleted(tub)
        assert deleted in (set(), flagged)
        assert latref_deletions(tub / "latref", tub) == deleted
        assert not [p for p in tree_hashes(tub) if p.endswith(".latref-tmp")]
        if deleted == set():
            changed = {k for k, v in tree_hashes(tub).items() if before.get(k) != v}
            assert changed <= {"latref/scores.csv", "latref/signals.csv", "latref/summary.json",
                               "latref/ledger.json", "latref/.ledger.lock"}, changed
        outcomes.append(bool(deleted))
        if not failed:
            break
        n += 1
    assert outcomes[-1] and n > 3


def _mount_tmpfs(folder, size):
    if os.geteuid() != 0 or not shutil.which("mount"):
        pytest.skip("a real full disk needs root to mount a tmpfs")
    folder.mkdir(parents=True, exist_ok=True)
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=%d" % size, "tmpfs", str(folder)], capture_output=True)
    if p.returncode != 0:
        pytest.skip("cannot mount a tmpfs here: %s" % p.stderr.decode(errors="replace").strip())


def test_fit_onto_a_really_full_disk_is_one_line_and_keeps_the_old_model(tub_copy, fitted_model, tmp_path):
    from donkey_latref.offline.estimator import LatrefDetector
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, 12 * 1024 * 1024)             # the old model (8.6 MB) and not a second one
    try:
        shutil.copytree(str(fitted_model), str(disk / "m"))
        old = tree_hashes(disk / "m")
        rc, _, err = latref("fit", tub_copy, "--out", disk / "m", "--epochs", "1", "--workdir", tmp_path / "w",
                            "--quiet")
        assert_one_line_error(rc, err, "No space left on device")
        assert tree_hashes(disk / "m") == old
        assert LatrefDetector.load(disk / "m").model_id == LatrefDetector.load(fitted_model).model_id
    finally:
        subprocess.run(["umount", str(disk)], check=False)
