"""The overhead-camera CTE tool against the simulator's exact CTE, calibration, and missing cars."""
import json

import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation import cross_track as cte


@pytest.fixture(scope="module")
def sim_clip(tmp_path_factory):
    """A 10 s simulated session with its ceiling-camera video and calibration."""
    from donkey_latref.evaluation.sim.recorder import record_session
    tub = tmp_path_factory.mktemp("ovh") / "tub"
    record_session(str(tub), 200, "none", 0.0, seed=2, overhead=True)
    return tub


def test_tool_matches_the_simulators_exact_cte(sim_clip):
    v = cte.validate_on_sim(sim_clip)
    assert v["frames"] == 200
    assert v["detection_rate"] >= 0.99
    assert v["mean_abs_error_m"] <= 0.01


def test_an_orange_brown_parquet_floor_is_not_taken_for_tape(tmp_path):
    """Seed 7's floor: its planks pass the tape's colour test in dozens of pieces and in spurs on the
    tape's flanks; measured to them, the CTE read 19 mm low on average (p95 71 mm) before the
    second pass (docs/table3.md)."""
    from donkey_latref.evaluation.sim.recorder import record_session
    tub = tmp_path / "parquet"
    record_session(str(tub), 200, "none", 0.0, seed=7, overhead=True)
    v = cte.validate_on_sim(tub)
    assert v["detection_rate"] >= 0.99
    assert v["mean_abs_error_m"] <= 0.01 and v["p95_abs_error_m"] <= 0.025


def test_every_piece_of_a_dashed_tape_is_kept(sim_clip):
    """Half the loop's tape painted into dashes: every dash stays tape, however short beside the
    unbroken half (a share-of-the-largest filter once dropped them: metres of error)."""
    import cv2
    cfg = cte.CteConfig()
    video = str(sim_clip / "latref" / "overhead.mp4")
    bg = cte.background(video, cfg.background_frames)
    tape = cte.orange_mask(bg, cfg)
    ys, xs = np.nonzero(tape)
    angle = np.arctan2(ys - ys.mean(), xs - xs.mean())
    gaps = (angle > 0) & (((angle / (np.pi / 16)).astype(int) % 2) == 1)       # 8 gaps on one half
    paint = np.zeros(tape.shape, np.uint8)
    paint[ys[gaps], xs[gaps]] = 1
    paint = cv2.dilate(paint, np.ones((3, 3), np.uint8)).astype(bool)
    dashed = bg.copy()
    dashed[paint] = cv2.medianBlur(bg, 31)[paint]
    n, _, _, _ = cv2.connectedComponentsWithStats(cte.orange_mask(dashed, cfg).astype(np.uint8), connectivity=8)
    assert n - 1 >= 8
    calib = cte.Calibration.load(str(sim_clip / "latref" / "overhead_calibration.json"))
    res = cte.measure(video, calib, cfg, track_image=dashed)
    intact = cte.measure(video, calib, cfg)
    assert np.nanmean(np.abs(res.cte - intact.cte)) < 0.03


def test_a_more_vivid_orange_object_than_the_tape_is_warned_of(caplog):
    """The tape's colour is read off the largest orange piece; where that is a vivid cable round the
    room, the tape fails the second pass - and the tool says so instead of measuring to the cable."""
    import logging
    import cv2

    def rgb(h, s, v):
        return cv2.cvtColor(np.uint8([[[h, s, v]]]), cv2.COLOR_HSV2RGB)[0, 0].tolist()
    img = np.zeros((480, 640, 3), np.uint8)
    img[:] = rgb(0, 25, 130)                                                   # a grey floor
    cv2.ellipse(img, (320, 240), (230, 160), 0, 0, 360, rgb(12, 150, 200), 4)  # the tape loop
    cv2.polylines(img, [np.int32([[20, 20], [620, 30], [630, 460], [10, 470], [15, 60]])], False,
                  rgb(10, 255, 255), 6)                                        # a vivid orange cable, longer
    with caplog.at_level(logging.WARNING):
        cte.orange_mask(img, cte.CteConfig())
    assert any("is left out as less vivid than the largest" in r.getMessage() for r in caplog.records)


def test_a_tape_loop_with_a_stretch_too_dull_to_find_is_warned_of(caplog):
    """A stretch duller than the colour test's contrast never reaches the second pass; the loop the
    tool finds is then open, and it says so instead of measuring across the gap in silence."""
    import logging
    import cv2

    def rgb(h, s, v):
        return cv2.cvtColor(np.uint8([[[h, s, v]]]), cv2.COLOR_HSV2RGB)[0, 0].tolist()
    img = np.zeros((480, 640, 3), np.uint8)
    img[:] = rgb(0, 25, 130)                                                   # a grey floor
    cv2.ellipse(img, (320, 240), (230, 160), 0, 0, 360, rgb(12, 150, 200), 4)  # the tape loop
    cfg = cte.CteConfig()
    with caplog.at_level(logging.WARNING):
        cte.centre_line_px(img, cfg)
    assert not any("not a closed loop" in r.getMessage() for r in caplog.records)
    for centre, axes in (((520, 240), (230, 160)), ((320, 240), (35, 25))):   # off the frame's edge; a far loop
        other = np.zeros_like(img)
        other[:] = rgb(0, 25, 130)
        cv2.ellipse(other, centre, axes, 0, 0, 360, rgb(12, 150, 200), 3)
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            cte.centre_line_px(other, cfg)
        assert not any("not a closed loop" in r.getMessage() for r in caplog.records), centre
    cv2.ellipse(img, (320, 240), (230, 160), 0, 200, 260, rgb(12, 30, 140), 6)   # a faded stretch
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        cte.centre_line_px(img, cfg)
    assert any("not a closed loop" in r.getMessage() for r in caplog.records)


def test_cli_writes_csv_summary_plot(sim_clip, tmp_path, capsys):
    from donkey_latref.cli import main
    out = tmp_path / "out"
    assert main(["cte", str(sim_clip / "latref" / "overhead.mp4"), "--calib",
                 str(sim_clip / "latref" / "overhead_calibration.json"), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == 200 and s["found"] >= 198 and 0 < s["cte_mean_m"] < 0.2
    assert (out / "trajectory.png").stat().st_size > 1000
    assert len((out / "cte.csv").read_text().splitlines()) == 201


def test_calibrate_from_points_gives_the_same_mapping(sim_clip, tmp_path):
    import cv2
    from donkey_latref.cli import main
    c = json.loads((sim_clip / "latref" / "overhead_calibration.json").read_text())
    m2p = np.array(c["floor_m_to_px"])
    floor = [(-2.0, -1.5), (2.0, -1.5), (2.0, 1.5), (-2.0, 1.5), (0.0, 0.4)]
    pts = []
    for x, y in floor:
        q = m2p @ [x, y, 1.0]
        pts.append("%.4f,%.4f=%g,%g" % (q[0] / q[2], q[1] / q[2], x, y))
    cap = cv2.VideoCapture(str(sim_clip / "latref" / "overhead.mp4"))
    ok, frame = cap.read()
    cap.release()
    cv2.imwrite(str(tmp_path / "f.png"), frame)
    R, t = np.array(c["R"]), np.array(c["t"])
    cam = -R.T @ t
    out = tmp_path / "cal.json"
    assert main(["cte", "calibrate", str(tmp_path / "f.png"), "--points", *pts, "--camera=%f,%f,%f" % tuple(cam),
                 "--marker-height", "0.12", "--out", str(out)]) == 0
    ours = cte.Calibration.load(out)
    sims = cte.Calibration.load(sim_clip / "latref" / "overhead_calibration.json")
    px = np.array([[100.0, 100.0], [320.0, 240.0], [500.0, 400.0]])
    assert np.abs(ours.marker_to_floor(px) - sims.marker_to_floor(px)).max() < 1e-3


def test_frames_without_the_car_are_reported_not_guessed(sim_clip, tmp_path):
    import cv2
    calib = cte.Calibration.load(sim_clip / "latref" / "overhead_calibration.json")
    bg = cte.background(str(sim_clip / "latref" / "overhead.mp4"))
    cap = cv2.VideoCapture(str(sim_clip / "latref" / "overhead.mp4"))
    path = str(tmp_path / "gap.avi")
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (bg.shape[1], bg.shape[0]))
    for k in range(20):
        ok, f = cap.read()
        w.write(cv2.cvtColor(bg, cv2.COLOR_RGB2BGR) if 5 <= k < 10 else f)   # frames 5-9: no car
    w.release()
    cap.release()
    res = cte.measure(path, calib, track_image=bg)
    s = res.summary()
    assert s["missing_frames"] == [5, 6, 7, 8, 9] and s["found"] == 15
    assert np.isnan(res.cte[5:10]).all() and np.isfinite(res.cte[:5]).all()


def test_bad_input():
    with pytest.raises(LatrefError):
        cte.calibrate([(0, 0), (1, 0), (0, 1)], [(0, 0), (1, 0), (0, 1)], (640, 480))
    with pytest.raises(LatrefError):
        cte.parse_point_pair("1,2,3")
    with pytest.raises(LatrefError):
        cte.calibrate([(0, 0), (1, 0), (0, 1), (1, 1)], [(0, 0), (1, 0), (0, 1), (1, 1)], (640, 480),
                      marker_height_m=0.1)
    from donkey_latref.cli import main
    assert main(["cte", "/nonexistent.mp4", "--calib", "/nonexistent.json"]) == 2


@pytest.mark.parametrize("change, message", [
    ({"marker_height_m": "abc"}, "cannot read calibration"),
    ({"image_size": [640]}, "image_size must be"),
    ({"image_size": "ab"}, "cannot read calibration"),
    ({"camera_position_m": [1, 2]}, "cannot read calibration"),
    ({"camera_position_m": [1, 1, 0]}, "z > 0"),
    ({"camera_position_m": [1, 1, float("inf")]}, "three finite numbers"),
    ({"floor_px_to_m": [[0] * 3] * 3}, "not an invertible finite homography"),
    ({"floor_px_to_m": [[float("nan")] * 3] * 3}, "not an invertible finite homography"),
    ({"marker_height_m": 50.0}, "not below the camera"),
    ({"marker_height_m": -5.0}, "a finite height >= 0"),
])
def test_a_damaged_calibration_is_one_line(sim_clip, tmp_path, change, message):
    cal = json.loads((sim_clip / "latref" / "overhead_calibration.json").read_text())
    cal.pop("R", None) if "camera_position_m" in change else None
    cal.update(change)
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(cal))
    with pytest.raises(LatrefError, match=message):
        cte.Calibration.load(path)


def test_a_marker_height_that_cannot_be_is_refused_before_the_video_is_read(sim_clip, tmp_path, capsys):
    from donkey_latref.cli import main
    video, calib = sim_clip / "latref" / "overhead.mp4", sim_clip / "latref" / "overhead_calibration.json"
    assert main(["cte", str(video), "--calib", str(calib), "--marker-height", "50", "--out", str(tmp_path / "o")]) == 2
    assert "not below the camera" in capsys.readouterr().err
    assert main(["cte", str(video), "--calib", str(calib), "--orange-lo", "300,-5,999",
                 "--out", str(tmp_path / "o")]) == 2
    assert "H 0-180, S and V 0-255" in capsys.readouterr().err
    assert main(["cte", str(video), "--calib", str(calib), "--camera=1,1,2", "--out", str(tmp_path / "o")]) == 2
    assert "measuring reads them from --calib" in capsys.readouterr().err
