"""Recorded sessions are real tub v2s with ground truth that lines up; bad input is refused."""
import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation.sim.recorder import check_args, read_truth, record_session
from donkey_latref.runs import runs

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
    assert list(on_disk.columns) == ["_index", "label", "kind", "cte", "phase"]
    assert on_disk["_index"].tolist() == [r["_index"] for r in _records(out)] == list(range(N))
    assert np.array_equal(on_disk["label"].to_numpy(), truth["label"].to_numpy())
    assert set(on_disk["kind"]) <= {"clean", "collision", "plastic", "raindrop"}
    assert (on_disk["label"] == (on_disk["kind"] != "clean")).all()
    bad = on_disk["label"].to_numpy()
    assert 0.15 < bad.mean() < 0.40                                   # asked for 0.3
    for a, b in runs(bad):                                           # contiguous stretches of one kind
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


@pytest.fixture(scope="module")
def crashes(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "crashes"
    truth = record_session(out, 700, "collision", ratio=0.25, seed=0, layout="bean")
    return out, truth


def test_a_crash_is_labelled_by_phase_veer_to_reverse_bad_recovery_clean(crashes):
    """Behaviour cloning's view of a wall hit: the veer towards the wall (still in the lane at first),
    the push and the reverse carry actions a pilot must not learn; the steer back is a good recovery."""
    out, truth = crashes
    on_disk = read_truth(out)
    assert list(on_disk.columns) == ["_index", "label", "kind", "cte", "phase"]
    phase, label, cte = on_disk["phase"].to_numpy(), on_disk["label"].to_numpy(), on_disk["cte"].abs().to_numpy()
    assert set(phase) == {"clean", "veer", "push", "reverse", "recover"}
    assert (label == np.isin(phase, ["veer", "push", "reverse"])).all()
    assert (on_disk["kind"] == np.where(label == 1, "collision", "clean")).all()
    angles = np.array([r["user/angle"] for r in _records(out)])
    throttle = np.array([r["user/throttle"] for r in _records(out)])
    for a, b in runs(np.isin(phase, ["veer", "push", "reverse", "recover"]).astype(int)):
        seq = [p for i, p in enumerate(phase[a:b]) if i == 0 or p != phase[a + i - 1]]
        assert seq[0] == "veer" and seq[-1] == "recover"
        veer = np.flatnonzero(phase[a:b] == "veer") + a
        assert (cte[veer] < 0.35).sum() >= 3 and label[veer].all()    # labelled while still in the lane
        rec = np.flatnonzero(phase[a:b] == "recover") + a
        assert len(rec) >= 5 and label[rec].sum() == 0 and (throttle[rec] > 0).all()
        assert cte[rec[-1]] < cte[rec[0]]                               # it steers back to the line
    assert throttle[phase == "reverse"].max() < 0 and throttle[phase == "clean"].min() > -0.1
    assert abs(angles[phase == "push"]).mean() > abs(angles[phase == "clean"]).mean()


def test_a_frozen_camera_repeats_one_image_while_the_expert_steers_on(tmp_path):
    truth = record_session(tmp_path / "f", 400, "frozen", ratio=0.3, seed=1, layout="oval")
    bad = truth["label"].to_numpy()
    (a, b), = runs(bad)
    assert 20 <= b - a <= 200 and set(truth["kind"][a:b]) == {"frozen"} and (truth["phase"][a:b] == "frozen").all()
    blobs = [(tmp_path / "f" / "images" / ("%d_cam_image_array_.jpg" % k)).read_bytes() for k in range(a - 1, b + 1)]
    assert len(set(blobs[1:-1])) == 1 and blobs[0] not in blobs[1:-1] and blobs[-1] not in blobs[1:-1]
    recs = _records(tmp_path / "f")
    angles = np.array([r["user/angle"] for r in recs[a:b]])
    assert angles.std() > 0.01 and truth["cte"][a:b].diff().abs().max() > 0      # the car drives on
    assert np.array([r["user/throttle"] for r in recs[a:b]]).min() > 0.1


def test_a_late_driver_steers_for_what_the_camera_showed_earlier(tmp_path):
    """During a lag stretch the recorded steering is the expert's of 0.3-1 s earlier: it matches the
    angle the expert would give for an older frame better than for this one."""
    from donkey_latref.evaluation.sim.recorder import LAG_FRAMES
    truth = record_session(tmp_path / "l", 600, "lag", ratio=0.3, seed=2, layout="bean")
    (a, b), = runs(truth["label"].to_numpy())
    assert 60 <= b - a <= 200 and set(truth["kind"][a:b]) == {"lag"}
    session = json.loads((tmp_path / "l" / "latref" / "session.json").read_text())
    assert session["stretches"][0]["kind"] == "lag"
    cte = truth["cte"].to_numpy()
    assert abs(cte[a:b]).max() < 0.35 and abs(cte[b:]).mean() < 0.1      # sloppier, but it stays in the lane
    assert LAG_FRAMES == (6, 20)


@pytest.mark.parametrize("lag", [6, 20])
def test_lagged_steering_is_what_the_driver_meant_lag_frames_earlier(lag):
    from donkey_latref.evaluation.sim import ExpertDriver, Simulator
    sim = Simulator("bean", seed=0)
    driver = ExpertDriver(seed=0)
    meant, sent = [], []
    for k in range(200):
        if k == 40:
            driver.start_lag(lag)
        if k == 160:
            driver.stop_lag()
        angle, throttle = driver.act(sim.car)
        meant.append(driver.intended)
        sent.append(angle)
        sim.step(angle, throttle, render=False)
        assert abs(sim.cte) < 0.35
    meant, sent = np.clip(meant, -1, 1), np.array(sent)
    assert np.allclose(sent[:40], meant[:40]) and np.allclose(sent[160:], meant[160:])
    assert np.allclose(sent[40 + lag:160], meant[40:160 - lag])              # lag frames late
    assert not np.allclose(sent[40 + lag:160], meant[40 + lag:160])
