"""Recorded sessions are real tub v2s with ground truth that lines up; bad input is refused."""
import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation.sim.recorder import check_args, read_truth, record_session

N = 320


@contextlib.contextmanager
def _tub(path):
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.tub_v2 import Tub
    tub = Tub(str(path), read_only=True)
    try:
        yield tub
    finally:
        tub.close()


def _records(path):
    with _tub(path) as tub:
        return list(tub)


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "mixed"
    truth = record_session(out, N, "mixed", ratio=0.3, seed=4, overhead=True)
    return out, truth


def _runs(label):
    d = np.diff(np.concatenate([[0], label, [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def test_recorded_tub_opens_in_donkeycar_with_the_right_count(mixed):
    out, _ = mixed
    with _tub(out) as tub:
        records = list(tub)
        assert len(tub) == N and len(records) == N
        assert tub.manifest.inputs == ["cam/image_array", "user/angle", "user/throttle", "user/mode"]
        assert tub.manifest.types == ["image_array", "float", "float", "str"]
    r = records[5]
    assert set(r) >= {"cam/image_array", "user/angle", "user/throttle", "user/mode", "_index"}
    import cv2
    img = cv2.imread(str(Path(out) / "images" / r["cam/image_array"]))
    assert img.shape == (120, 160, 3)
    assert all(-1 <= rec["user/angle"] <= 1 and -1 <= rec["user/throttle"] <= 1 for rec in records)


def test_truth_lines_up_with_the_records(mixed):
    out, truth = mixed
    on_disk = read_truth(out)
    assert list(on_disk.columns) == ["_index", "label", "kind", "cte"]
    assert on_disk["_index"].tolist() == [r["_index"] for r in _records(out)] == list(range(N))
    assert np.array_equal(on_disk["label"].to_numpy(), truth["label"].to_numpy())
    assert set(on_disk["kind"]) <= {"clean", "collision", "plastic", "raindrop"}
    assert (on_disk["label"] == (on_disk["kind"] != "clean")).all()
    bad = on_disk["label"].to_numpy()
    assert 0.15 < bad.mean() < 0.40                                   # asked for 0.3
    for a, b in _runs(bad):                                           # contiguous stretches of one kind
        assert on_disk["kind"][a:b].nunique() == 1
    assert on_disk["cte"].abs().max() < 0.9
    session = json.loads((Path(out) / "latref" / "session.json").read_text())
    assert session["frames"] == N and session["corrupted_frames"] == int(bad.sum())


def test_collision_frames_show_the_wall_and_bad_actions(tmp_path):
    truth = record_session(tmp_path / "crash", 300, "collision", ratio=0.25, seed=2)
    tub = _records(tmp_path / "crash")
    hit = truth["label"].to_numpy() == 1
    assert hit.sum() >= 40
    throttle = np.array([r["user/throttle"] for r in tub])
    assert throttle[hit].min() < -0.3 and throttle[~hit].min() > -0.1   # reversing only in the crash
    assert truth["cte"].abs()[hit].mean() > truth["cte"].abs()[~hit].mean() + 0.2


def test_same_seed_same_tub_other_seed_other_tub(tmp_path):
    a = record_session(tmp_path / "a", 120, "raindrop", ratio=0.4, seed=7)
    b = record_session(tmp_path / "b", 120, "raindrop", ratio=0.4, seed=7)
    c = record_session(tmp_path / "c", 120, "raindrop", ratio=0.4, seed=8)
    assert a.equals(b)
    for i in (0, 60, 119):
        name = "%d_cam_image_array_.jpg" % i
        assert (tmp_path / "a" / "images" / name).read_bytes() == (tmp_path / "b" / "images" / name).read_bytes()
    assert (tmp_path / "a" / "images" / "60_cam_image_array_.jpg").read_bytes() != \
        (tmp_path / "c" / "images" / "60_cam_image_array_.jpg").read_bytes()


def test_overhead_video_and_calibration(mixed):
    out, _ = mixed
    import cv2
    cap = cv2.VideoCapture(str(Path(out) / "latref" / "overhead.mp4"))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, frame = cap.read()
    cap.release()
    assert ok and n == N and frame.shape == (480, 640, 3)
    cal = json.loads((Path(out) / "latref" / "overhead_calibration.json").read_text())
    assert np.array(cal["floor_px_to_m"]).shape == (3, 3) and cal["fps"] == 20


def test_overwrite_replaces_a_tub(tmp_path):
    record_session(tmp_path / "t", 30, "none", seed=0)
    with pytest.raises(LatrefError, match="already holds a tub"):
        record_session(tmp_path / "t", 30, "none", seed=0)
    truth = record_session(tmp_path / "t", 40, "none", seed=0, overwrite=True)
    assert len(truth) == 40 and len(_records(tmp_path / "t")) == 40 and truth["label"].sum() == 0


@pytest.mark.parametrize("kwargs, message", [
    (dict(corruption="mud"), "unknown corruption"),
    (dict(ratio=0.5), "ratio"),
    (dict(ratio=-0.1), "ratio"),
    (dict(frames=0), "frames"),
    (dict(layout="spiral"), "unknown layout"),
])
def test_bad_input_is_one_clear_error(tmp_path, kwargs, message):
    args = dict(out=tmp_path / "t", frames=10, corruption="none", ratio=0.1)
    args.update(kwargs)
    with pytest.raises(LatrefError, match=message):
        check_args(**args)
    assert not (tmp_path / "t").exists()


def test_unwritable_or_foreign_output_is_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(LatrefError, match="cannot write"):
        record_session(tmp_path / "file" / "tub", 10, "none")
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("x")
    with pytest.raises(LatrefError, match="holds no tub"):
        record_session(tmp_path / "notes", 10, "none", overwrite=True)


def test_overwrite_never_replaces_a_cars_tub_nor_writes_a_read_only_folder(tmp_path, office_300):
    """--overwrite replaces only a simulator recording: a tub from a car is data (review finding)."""
    import os
    import shutil
    car_tub = tmp_path / "car_tub"
    shutil.copytree(office_300, car_tub)
    before = sorted(p.name for p in (car_tub / "images").iterdir())
    with pytest.raises(LatrefError, match="not a simulator recording"):
        record_session(car_tub, 10, "none", overwrite=True)
    assert sorted(p.name for p in (car_tub / "images").iterdir()) == before
    locked = tmp_path / "locked"
    locked.mkdir()
    os.chmod(str(locked), 0o555)                   # no write bits: read-only even for root
    try:
        with pytest.raises(LatrefError, match="read-only"):
            record_session(locked / "t", 10, "none")
        assert not (locked / "t").exists()
    finally:
        os.chmod(str(locked), 0o755)


def test_overwrite_removes_only_what_a_recording_wrote(tmp_path):
    """A user's file beside a recording is data: --overwrite refuses instead of deleting it."""
    out = tmp_path / "t"
    record_session(out, 20, "none", seed=0)
    (out / "mynotes.txt").write_text("lap times")
    with pytest.raises(LatrefError, match=r"holds files a recording does not write \(mynotes.txt\)"):
        record_session(out, 20, "none", seed=0, overwrite=True)
    assert (out / "mynotes.txt").read_text() == "lap times" and len(_records(out)) == 20
    (out / "mynotes.txt").unlink()
    assert len(record_session(out, 30, "none", seed=0, overwrite=True)) == 30


def test_a_recording_cut_off_before_its_first_frame_is_simply_recorded_again(tmp_path):
    out = tmp_path / "t"
    (out / "latref").mkdir(parents=True)            # what an interrupted start leaves
    assert len(record_session(out, 20, "none", seed=0)) == 20
    early = tmp_path / "early"                      # ... or the overhead camera's files, before the tub
    (early / "latref").mkdir(parents=True)
    (early / "latref" / "overhead_calibration.json").write_text("{}")
    assert len(record_session(early, 20, "none", seed=0)) == 20


def test_a_recording_is_never_put_inside_a_cars_tub(tmp_path, office_300):
    import shutil
    car_tub = tmp_path / "car_tub"
    shutil.copytree(office_300, car_tub)
    before = sorted(str(p.relative_to(car_tub)) for p in car_tub.rglob("*"))
    for out in (car_tub / "sim", car_tub / "latref"):
        with pytest.raises(LatrefError, match="latref never writes a tub's own files"):
            record_session(out, 10, "none")
    assert sorted(str(p.relative_to(car_tub)) for p in car_tub.rglob("*")) == before
    with pytest.raises(LatrefError, match="--out is empty"):
        check_args("", 10, "none", 0.1)


def test_cli_record_and_errors(tmp_path, capsys):
    from donkey_latref.cli import main
    rc = main(["sim", "record", "--out", str(tmp_path / "t"), "--frames", "60", "--corruption", "plastic",
               "--ratio", "0.4", "--seed", "1", "--layout", "oval"])
    assert rc == 0 and len(read_truth(tmp_path / "t")) == 60
    assert "60 records" in capsys.readouterr().out
    for argv in (["--corruption", "mud"], ["--ratio", "0.7"], ["--frames", "0"], []):
        rc = main(["sim", "record", "--out", str(tmp_path / "t"), "--frames", "10"] + argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and err[0].startswith("latref: error: ")
