"""The latref car template: install-template, donkey createcar, `python manage.py drive` with the real Vehicle.

Modelled on donkeycar's tests/test_template.py: a car in a temp dir, MOCK or
IMAGE_LIST camera, MOCK drive train, MAX_LOOPS.
"""
import contextlib
import filecmp
import io
import os
import shutil
import socket
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from donkey_latref.cli import onboard as cli_onboard
from donkey_latref.errors import LatrefError

REPO = Path(__file__).resolve().parents[2]
PACKAGE_TEMPLATES = REPO / "donkey_latref" / "templates"
TOP_TEMPLATES = REPO / "templates"


def test_top_level_templates_are_the_packaged_ones():
    for name in cli_onboard.TEMPLATE_FILES:
        assert (PACKAGE_TEMPLATES / name).is_file() and not (PACKAGE_TEMPLATES / name).is_symlink()
        assert filecmp.cmp(str(PACKAGE_TEMPLATES / name), str(TOP_TEMPLATES / name), shallow=False), name


def test_templates_carry_the_header_and_config_starts_at_import_os():
    for name in cli_onboard.TEMPLATE_FILES:
        assert cli_onboard.is_ours(str(PACKAGE_TEMPLATES / name))
    lines = (PACKAGE_TEMPLATES / "cfg_latref.py").read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if "import os" in line)
    assert lines[first] == "import os"                        # createcar copies from here into myconfig.py
    assert not any(line.startswith("LATREF_") for line in lines[:first])


def test_wheel_ships_the_templates(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        if (REPO / name).exists():
            shutil.copy(str(REPO / name), str(src / name))
    shutil.copytree(str(REPO / "donkey_latref"), str(src / "donkey_latref"),
                    ignore=shutil.ignore_patterns("__pycache__"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", ".",
                           "-w", str(tmp_path / "dist")], cwd=str(src), stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, universal_newlines=True, timeout=300)
    if proc.returncode != 0 and "No module named" in proc.stdout:
        pytest.skip("cannot build a wheel offline here: %s" % proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 0, proc.stdout
    wheel = next((tmp_path / "dist").glob("donkey_latref-*.whl"))
    names = zipfile.ZipFile(str(wheel)).namelist()
    for name in cli_onboard.TEMPLATE_FILES:
        assert "donkey_latref/templates/" + name in names


def test_install_template_is_idempotent_and_safe(tmp_path):
    target = tmp_path / "templates"
    target.mkdir()
    assert [a for _, a, _ in cli_onboard.install_templates(str(target))] == ["installed", "installed"]
    assert [a for _, a, _ in cli_onboard.install_templates(str(target))] == ["up to date", "up to date"]
    # an older latref install is upgraded
    old = target / "latref.py"
    old.write_text(old.read_text() + "\n# an older version\n")
    assert dict((n, a) for n, a, _ in cli_onboard.install_templates(str(target)))["latref.py"] == "upgraded"
    assert filecmp.cmp(str(old), str(PACKAGE_TEMPLATES / "latref.py"), shallow=False)
    # a file latref did not write is never replaced without --force
    (target / "cfg_latref.py").write_text("# someone's own template\n")
    with pytest.raises(LatrefError, match="was not installed by latref"):
        cli_onboard.install_templates(str(target))
    assert (target / "cfg_latref.py").read_text() == "# someone's own template\n"
    cli_onboard.install_templates(str(target), force=True)
    assert cli_onboard.is_ours(str(target / "cfg_latref.py"))
    with pytest.raises(LatrefError, match="not a folder"):
        cli_onboard.install_templates(str(tmp_path / "nope"))
    # a read-only folder (refused for root too) and a tub are never written into
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        with pytest.raises(LatrefError, match="the folder is read-only"):
            cli_onboard.install_templates(str(locked))
        assert list(locked.iterdir()) == []
        target.chmod(0o555)               # up to date in a read-only folder: nothing to write, no error
        assert [a for _, a, _ in cli_onboard.install_templates(str(target))] == ["up to date", "up to date"]
    finally:
        locked.chmod(0o755)
        target.chmod(0o755)
    tub = tmp_path / "tub"
    (tub / "images").mkdir(parents=True)
    (tub / "manifest.json").write_text('["cam/image_array"]\n')
    with pytest.raises(LatrefError, match="latref never writes a tub's own files"):
        cli_onboard.install_templates(str(tub))
    assert sorted(p.name for p in tub.iterdir()) == ["images", "manifest.json"]


def test_donkeycar_templates_folder_is_found():
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar
    assert cli_onboard.donkeycar_templates_dir() == os.path.join(os.path.dirname(donkeycar.__file__), "templates")


# -- a real car ---------------------------------------------------------------
def _run(cmd, cwd, timeout=180, env=None):
    return subprocess.run(cmd, cwd=str(cwd), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          universal_newlines=True, timeout=timeout, env=env)


def _free_port():
    with contextlib.closing(socket.socket()) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def car_template():
    """`latref install-template` into the installed donkeycar (twice: idempotent)."""
    latref = [sys.executable, "-m", "donkey_latref"]
    first = _run(latref + ["install-template"], REPO)
    assert first.returncode == 0, first.stdout
    again = _run(latref + ["install-template"], REPO)
    assert again.returncode == 0 and again.stdout.count("up to date") == 2, again.stdout
    return cli_onboard.donkeycar_templates_dir()


def _create_car(path, **overrides):
    donkey = shutil.which("donkey")
    cmd = [donkey] if donkey else [sys.executable, "-c", "from donkeycar.management.base import execute_from_command_line as e; e()"]
    proc = _run(cmd + ["createcar", "--path", str(path), "--template", "latref"], path.parent)
    assert proc.returncode == 0, proc.stdout
    myconfig = (path / "myconfig.py").read_text()
    assert "# import os" in myconfig and "# LATREF_MODEL_PATH" in myconfig
    # the loop runs faster than real time; each of its frames stands for a 20 Hz frame (a replayed tub)
    base = {"CAMERA_TYPE": "MOCK", "DRIVE_TRAIN_TYPE": "MOCK", "DRIVE_LOOP_HZ": 100, "MAX_LOOPS": 20,
            "WEB_CONTROL_PORT": _free_port(), "LATREF_LOOP_HZ": 20}
    base.update(overrides)
    with open(str(path / "myconfig.py"), "a") as f:
        f.write("\n# test overrides\n")
        for k, v in base.items():
            f.write("%s = %r\n" % (k, v))
    return path


def _drive(car, env=None):
    return _run([sys.executable, "manage.py", "drive"], car, env=env)


#: how far back a live rule's run reaches (donkey train leaves those records out too): its own length
REACH = {"frozen": 4, "unwritten": 0, "hunting": 20, "stuck": 20, "reversing": 5, "not_driving": 10}


def _left_out_by_rules(records):
    """The _index values of records with a rule, and of those a rule's run reaches back to."""
    out, before = set(), ""
    for r in records:
        if "latref/rule" not in r:              # no result: neither starts nor ends a run
            continue
        rule = r["latref/rule"]
        if rule:
            out.add(r["_index"])
            if not before:
                out |= set(range(r["_index"] - REACH[rule], r["_index"]))
        before = rule
    return out


def _records(tub_path):
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.tub_v2 import Tub
    tub = Tub(str(tub_path), read_only=True)
    try:
        return list(tub)
    finally:
        tub.close()


def test_end_to_end_drive_tags_live_and_train_filter_drops_them(car_template, tmp_path, detector_onnx, pilot_onnx,
                                                                replay_tub):
    car = _create_car(tmp_path / "mycar", CAMERA_TYPE="IMAGE_LIST",
                      PATH_MASK=str(replay_tub / "images" / "*.jpg"), MAX_LOOPS=200, DRIVE_LOOP_HZ=200,
                      LATREF_MODEL_PATH=str(detector_onnx), LATREF_PILOT_PATH=str(pilot_onnx),
                      LATREF_WINDOW=20, LATREF_MIN_FRAMES=10, LATREF_GUARD_MODE="cap", LATREF_GUARD_FRAMES=5,
                      # fitted on the first 15 s only, the model has not seen the replay's lighting: leave
                      # brightness out, as docs/car.md tells an owner whose light changed; nor its
                      # scenes: on a 20-frame median the replay's still tape lines read 4-5 calibrated
                      # sigmas of spots above those 15 s (docs/research/), so the spots stay out too
                      LATREF_SIGNALS="pcc,sharpness,static",
                      WEB_INIT_MODE="local", RECORD_DURING_AI=True)
    proc = _drive(car)
    assert proc.returncode == 0, proc.stdout[-4000:]
    assert "Traceback" not in proc.stdout, proc.stdout[-4000:]
    records = _records(car / "data")
    assert len(records) == 200
    import json
    from donkey_latref.offline.export import read_metadata
    user_meta = json.loads((car / "data" / "manifest.json").read_text().splitlines()[2])
    assert user_meta == {"latref_model_id": read_metadata(detector_onnx)["latref.model_id"]}
    pcc = [r.get("latref/pcc") for r in records]
    assert all(isinstance(p, float) for p in pcc)                    # numeric on every frame
    tags = [r.get("latref/anomaly") for r in records]
    assert tags[:9] == [None] * 9 and all(isinstance(t, bool) for t in tags[9:])
    tagged = [r["_index"] for r in records if r.get("latref/anomaly") is True]
    # ImageListCamera shows image k+1 on loop k; images 150-249 show a wall
    assert len(tagged) >= 20 and min(tagged) >= 149            # causal: never before the wall appears
    guard = [r.get("latref/guard") for r in records]
    engaged = [i for i, g in enumerate(guard) if g]
    assert engaged and min(engaged) == min(tagged) + 4           # 5 consecutive tags engage it
    assert all(abs(r["pilot/throttle"]) <= 1.0 for r in records)

    # donkey train's view: the car's config.py TRAIN_FILTER through donkeycar's TubDataset
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar as dk
        from donkeycar.pipeline.types import TubDataset
    cfg = dk.load_config(str(car / "config.py"))
    assert callable(cfg.TRAIN_FILTER)
    ds = TubDataset(cfg, [str(car / "data")])
    kept = [r.underlying["_index"] for r in ds.get_records()]
    ds.close()
    # latref/rule: the physical rule that held, "" for none, on every frame the part scored
    rules = [r.get("latref/rule") for r in records]
    assert all(isinstance(rule, str) for rule in rules), sorted(set(map(repr, rules)))
    ruled = _left_out_by_rules(records)
    assert kept == [r["_index"] for r in records if r.get("latref/anomaly") is not True and r["_index"] not in ruled]
    assert len(kept) == 200 - len(set(tagged) | ruled)


def test_a_car_standing_still_is_recorded_as_not_driving_and_kept_out_of_training(car_template, tmp_path,
                                                                                   detector_onnx, pilot_onnx,
                                                                                   replay_tub):
    """The autopilot on, its throttle scaled to 0 (AI_THROTTLE_MULT), recording during AI: the car
    stands. The part records latref/rule "not_driving" (a throttle rule: never latref/anomaly, which
    the guard acts on), and donkey train's filter, from the car's own config.py, leaves those records out."""
    car = _create_car(tmp_path / "still", CAMERA_TYPE="IMAGE_LIST", PATH_MASK=str(replay_tub / "images" / "*.jpg"),
                      MAX_LOOPS=80, DRIVE_LOOP_HZ=200, LATREF_MODEL_PATH=str(detector_onnx), LATREF_WINDOW=20,
                      LATREF_MIN_FRAMES=10, LATREF_SIGNALS="sharpness,static", LATREF_PILOT_PATH=str(pilot_onnx),
                      WEB_INIT_MODE="local", AI_THROTTLE_MULT=0.0, RECORD_DURING_AI=True)
    proc = _drive(car)
    assert proc.returncode == 0 and "Traceback" not in proc.stdout, proc.stdout[-4000:]
    records = _records(car / "data")
    rules = [r.get("latref/rule") for r in records]
    still = [r["_index"] for r in records if r.get("latref/rule") == "not_driving"]
    assert len(still) >= 40 and set(rules) <= {"", "not_driving"}, rules
    assert not any(r.get("latref/anomaly") for r in records if r["_index"] in still)
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar as dk
        from donkeycar.pipeline.types import TubDataset
    ds = TubDataset(dk.load_config(str(car / "config.py")), [str(car / "data")])
    kept = [r.underlying["_index"] for r in ds.get_records()]
    ds.close()
    assert kept == [r["_index"] for r in records if r["_index"] not in _left_out_by_rules(records)]
    assert not set(kept) & set(range(min(still) - 10, min(still)))   # the stand reaches back its half second


def test_a_car_stuck_under_autopilot_is_stopped_until_the_driver_takes_over(car_template, tmp_path, detector_onnx,
                                                                            pilot_onnx, replay_tub):
    """The camera keeps showing one view with its sensor's noise while the pilot drives: the car is
    stuck. Never tagged (latref/anomaly), it is recorded as latref/rule "stuck", the guard engages on
    it after LATREF_GUARD_FRAMES and holds to the end of the drive, through a real Vehicle."""
    import cv2
    still = tmp_path / "still"
    still.mkdir()
    frames = sorted((replay_tub / "images").glob("*.jpg"))
    first = cv2.imread(str(frames[0]))
    rng = np.random.default_rng(0)
    for k in range(140):                                       # 40 frames of driving, then the view stands
        img = cv2.imread(str(frames[k])) if k < 40 else first
        noisy = np.clip(img.astype(np.float32) + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(str(still / ("%d_cam_image_array_.jpg" % k)), noisy)
    car = _create_car(tmp_path / "car", CAMERA_TYPE="IMAGE_LIST", PATH_MASK=str(still / "*.jpg"), MAX_LOOPS=139,
                      DRIVE_LOOP_HZ=200, LATREF_MODEL_PATH=str(detector_onnx), LATREF_PILOT_PATH=str(pilot_onnx),
                      LATREF_PILOT_FIXED_THROTTLE=0.3, LATREF_WINDOW=20, LATREF_MIN_FRAMES=10,
                      LATREF_SIGNALS="sharpness", LATREF_GUARD_MODE="stop", LATREF_GUARD_FRAMES=5,
                      WEB_INIT_MODE="local", RECORD_DURING_AI=True)
    proc = _drive(car)
    assert proc.returncode == 0 and "Traceback" not in proc.stdout, proc.stdout[-4000:]
    records = _records(car / "data")
    rules = [r.get("latref/rule") for r in records]
    guard = [bool(r.get("latref/guard")) for r in records]
    stuck = [i for i, rule in enumerate(rules) if rule == "stuck"]
    assert stuck, sorted(set(map(repr, rules)))
    held = stuck[0] + 4                                        # the fifth stuck frame in a row engages it
    assert rules[stuck[0]:held + 1] == ["stuck"] * 5 and not any(guard[:held]) and all(guard[held:]), (rules, guard)
    assert not any(r.get("latref/anomaly") for r in records[held:])     # held by the rule, not by a tag
    assert "until the driver takes over" in proc.stdout


def test_detector_off_records_none_fields(car_template, tmp_path, pilot_onnx):
    car = _create_car(tmp_path / "car", LATREF_PILOT_PATH=str(pilot_onnx), WEB_INIT_MODE="local",
                      RECORD_DURING_AI=True)
    proc = _drive(car)
    assert proc.returncode == 0 and "detector off" in proc.stdout, proc.stdout[-3000:]
    records = _records(car / "data")
    assert len(records) == 20
    assert all("latref/pcc" not in r and "latref/anomaly" not in r for r in records)


def test_logging_level_and_format_apply_to_every_logger(car_template, tmp_path):
    """`import donkeycar` configures logging first: the template's LOGGING_* must still apply."""
    car = _create_car(tmp_path / "car", LOGGING_FORMAT="LVL %(levelname)s %(name)s: %(message)s")
    proc = _drive(car)
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert "LVL INFO latref.manage: latref: LATREF_MODEL_PATH is empty: detector off" in proc.stdout
    assert "LVL INFO donkeycar" in proc.stdout                       # donkeycar's own loggers too
    quiet = _create_car(tmp_path / "quiet", LOGGING_LEVEL="WARNING", LOGGING_FORMAT="LVL %(levelname)s %(message)s")
    proc = _drive(quiet)
    assert proc.returncode == 0 and "LVL INFO" not in proc.stdout and "detector off" not in proc.stdout, \
        proc.stdout[-3000:]


@pytest.mark.parametrize("overrides, message", [
    ({"LATREF_GUARD_MODE": "stop"}, "the guard needs the detector"),
    ({"LATREF_MODEL_PATH": "/nonexistent/detector.onnx"}, "does not exist"),
    ({"LATREF_MODEL_PATH": "NOT_ONNX"}, "not an ONNX model"),
    ({"LATREF_MODEL_PATH": "DETECTOR", "IMAGE_DEPTH": 1}, "was fitted on an RGB camera's tubs: set IMAGE_DEPTH = 3"),
    ({"LATREF_MODEL_PATH": "DETECTOR", "IMAGE_W": 96, "IMAGE_H": 96}, "trained on 160x120 camera frames"),
    ({"LATREF_MODEL_PATH": "PILOT"}, "not a detector model"),
    ({"LATREF_MODEL_PATH": "DETECTOR", "LATREF_GUARD_MODE": "slow"}, "guard mode must be one of cap, stop"),
])
def test_bad_settings_stop_at_start_up_with_one_line(car_template, tmp_path, detector_onnx, pilot_onnx,
                                                     overrides, message):
    names = {"DETECTOR": str(detector_onnx), "PILOT": str(pilot_onnx)}
    not_onnx = tmp_path / "notes.onnx"
    not_onnx.write_text("just some notes\n")
    names["NOT_ONNX"] = str(not_onnx)
    overrides = dict((k, names.get(v, v) if isinstance(v, str) else v) for k, v in overrides.items())
    car = _create_car(tmp_path / "car", **overrides)
    proc = _drive(car)
    assert proc.returncode != 0
    assert "latref: cannot start: " in proc.stdout and message in proc.stdout, proc.stdout[-3000:]
    assert "Traceback" not in proc.stdout


def test_a_car_without_onnxruntime_says_how_to_install_it(car_template, tmp_path, detector_onnx):
    """The base install brings no onnxruntime (a Nano takes its own wheel): forgetting it is one line."""
    blocked = tmp_path / "block" / "onnxruntime"
    blocked.mkdir(parents=True)
    (blocked / "__init__.py").write_text("raise ImportError('No module named onnxruntime (blocked for this test)')\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(blocked.parent)] + [p for p in [
        os.environ.get("PYTHONPATH")] if p]))
    car = _create_car(tmp_path / "car", LATREF_MODEL_PATH=str(detector_onnx))
    proc = _drive(car, env=env)
    assert proc.returncode != 0 and "Traceback" not in proc.stdout, proc.stdout[-3000:]
    assert "latref: cannot start: the latref parts need onnxruntime" in proc.stdout
    assert "pip install 'donkey-latref[car]'" in proc.stdout


@pytest.mark.parametrize("hz, loop_hz, window, warn_after", [(20, None, 0, 300), (80, None, 0, 1200),
                                                           (20, None, 150, 450), (20, 80, 0, 1200),
                                                           (80, 20, 0, 300)])
def test_the_template_guard_waits_for_the_detectors_first_tag_before_it_warns(detector_onnx, hz, loop_hz, window,
                                                                               warn_after):
    """The first tag comes after a full window of judged frames, every m-th loop of a fast loop (the rate
    LATREF_LOOP_HZ fixes, else DRIVE_LOOP_HZ): the guard's "no tag" warning waits three times that, at
    least 15 s at 20 Hz."""
    from donkey_latref.evaluation.guard_loop import template_config, template_module
    cfg = template_config(LATREF_MODEL_PATH=str(detector_onnx), LATREF_GUARD_MODE="stop", DRIVE_LOOP_HZ=hz,
                          LATREF_LOOP_HZ=loop_hz, LATREF_WINDOW=window, LATREF_PROVIDERS=["CPUExecutionProvider"])
    detector, _, guard = template_module().latref_parts(cfg)
    assert guard.warn_unknown_frames == warn_after
    assert guard.warn_unknown_frames >= 3 * detector.min_frames * detector.judge_every
