"""A bad numeric LATREF_* setting stops the car at start-up with one line naming the key (issue #21)."""
import contextlib
import importlib.util
import io
from types import SimpleNamespace

import pytest

from donkey_latref.errors import LatrefError


@pytest.fixture(scope="module")
def template():
    """The car template (manage.py) as a module: what `donkey createcar --template latref` copies."""
    import donkey_latref
    from pathlib import Path
    path = Path(donkey_latref.__file__).parent / "templates" / "latref.py"
    spec = importlib.util.spec_from_file_location("latref_manage", str(path))
    module = importlib.util.module_from_spec(spec)
    with contextlib.redirect_stdout(io.StringIO()):       # donkeycar's banner
        spec.loader.exec_module(module)
    return module


def _cfg(**overrides):
    base = dict(IMAGE_W=160, IMAGE_H=120, IMAGE_DEPTH=3, LATREF_MODEL_PATH="", LATREF_PILOT_PATH="",
                LATREF_PROVIDERS=["CPUExecutionProvider"], LATREF_THREADS=1, LATREF_WINDOW=0, LATREF_DECISION=None,
                LATREF_THRESHOLD=None, LATREF_MIN_FRAMES=None, LATREF_PILOT_FIXED_THROTTLE=0.0,
                LATREF_GUARD_MODE="off", LATREF_GUARD_FRAMES=5, LATREF_GUARD_CLEAR_FRAMES=10,
                LATREF_GUARD_MAX_THROTTLE=0.1)
    base.update(overrides)
    return SimpleNamespace(**base)


@pytest.mark.parametrize("key,value,message", [
    ("LATREF_WINDOW", "abc", "LATREF_WINDOW = 'abc' in config.py is not a whole number"),
    ("LATREF_WINDOW", 2.5, "LATREF_WINDOW = 2.5 in config.py is not a whole number"),
    ("LATREF_THRESHOLD", float("nan"), "LATREF_THRESHOLD = nan in config.py is not a number"),
    ("LATREF_THRESHOLD", "high", "LATREF_THRESHOLD = 'high'"),
    ("LATREF_MIN_FRAMES", 0, "LATREF_MIN_FRAMES = 0 in config.py must be at least 1"),
    ("LATREF_THREADS", None, "LATREF_THREADS = None in config.py is not a whole number"),
    ("LATREF_GUARD_FRAMES", True, "LATREF_GUARD_FRAMES = True"),
    ("LATREF_GUARD_MAX_THROTTLE", "0.1x", "LATREF_GUARD_MAX_THROTTLE = '0.1x'"),
    ("LATREF_GUARD_MAX_THROTTLE", 5, "LATREF_GUARD_MAX_THROTTLE = 5 in config.py must be at most 1.0"),
    ("LATREF_PILOT_FIXED_THROTTLE", 3, "LATREF_PILOT_FIXED_THROTTLE = 3 in config.py must be at most 1.0"),
    ("LATREF_MODEL_PATH", 5, "LATREF_MODEL_PATH = 5 in config.py is not a path"),
    ("LATREF_THREADED", "no", "LATREF_THREADED = 'no' in config.py is not True or False"),
    ("LATREF_DECISION", "PCC", "LATREF_DECISION = 'PCC' in config.py is not 'pcc', 'fused' or None"),
    ("LATREF_SIGNALS", 5, "LATREF_SIGNALS = 5 in config.py is not None or signal names"),
])
def test_a_bad_numeric_setting_names_its_key(template, key, value, message):
    with pytest.raises(LatrefError) as caught:
        template.check_settings(_cfg(**{key: value}))
    assert message in str(caught.value)
    with pytest.raises(SystemExit) as stopped:                # the car stops before any part is built
        template.latref_parts(_cfg(**{key: value}))
    assert str(stopped.value).startswith("latref: cannot start: ") and key in str(stopped.value)


def test_good_settings_pass_and_numbers_in_text_are_taken(template):
    from pathlib import Path
    cfg = _cfg(LATREF_WINDOW="50", LATREF_THRESHOLD="0.4", LATREF_GUARD_FRAMES=3.0, LATREF_THREADED=1,
               LATREF_MODEL_PATH=Path("~/models/detector.onnx"), LATREF_SIGNALS=("pcc", "sharpness"),
               LATREF_PILOT_FIXED_THROTTLE=-0.3)
    template.check_settings(cfg)
    assert (cfg.LATREF_WINDOW, cfg.LATREF_THRESHOLD, cfg.LATREF_GUARD_FRAMES) == (50, 0.4, 3)
    assert cfg.LATREF_MODEL_PATH == "~/models/detector.onnx"            # a pathlib.Path, taken as text
    template.check_settings(_cfg(LATREF_SIGNALS={"pcc"}, LATREF_THREADED=False))
    assert template.latref_parts(_cfg()) == (None, None, None)      # detector off: nothing to build


@pytest.mark.parametrize("settings,decision,warned", [
    ({"LATREF_DECISION": "pcc"}, "pcc", False),
    ({"LATREF_SIGNAL": "pcc"}, "pcc", True),                        # a config.py made by latref 0.1
    ({"LATREF_DECISION": "fused", "LATREF_SIGNAL": "pcc"}, "fused", True),
    ({}, "fused", False),                                           # neither: the model's own decision
])
def test_the_decision_key_and_its_old_name_reach_the_part(template, detector_onnx, caplog, settings, decision,
                                                           warned):
    cfg = _cfg(LATREF_MODEL_PATH=str(detector_onnx), **settings)
    if "LATREF_DECISION" not in settings:
        del cfg.LATREF_DECISION
    detector, _, _ = template.latref_parts(cfg)
    assert detector.signal == decision
    assert ("LATREF_SIGNAL is now LATREF_DECISION" in caplog.text) == warned


@pytest.mark.parametrize("loop_hz,every", [(None, 1), (20, 1), (25, 1), (40, 2), (60, 3)])
def test_the_loops_rate_reaches_the_part(template, detector_onnx, loop_hz, every):
    detector, _, _ = template.latref_parts(_cfg(LATREF_MODEL_PATH=str(detector_onnx), LATREF_LOOP_HZ=loop_hz))
    assert detector.judge_every == every          # a fast loop is judged at 20 Hz; None: measured as it runs


@pytest.mark.parametrize("hz,warned", [(20, False), (25, False), (40, False), (10, True)])
def test_a_slow_drive_loop_is_named_at_start_up(template, detector_onnx, caplog, hz, warned):
    detector, _, _ = template.latref_parts(_cfg(LATREF_MODEL_PATH=str(detector_onnx), DRIVE_LOOP_HZ=hz))
    assert detector is not None                                     # a warning, never a car that will not start
    assert ("DRIVE_LOOP_HZ = %g: the live rules count frames at 20 Hz" % hz in caplog.text) == warned


def test_a_bad_loop_rate_names_its_key(template):
    with pytest.raises(LatrefError, match="LATREF_LOOP_HZ = 0 in config.py must be at least 1"):
        template.check_settings(_cfg(LATREF_LOOP_HZ=0))


def test_a_tub_recorded_with_other_fields_stops_the_car_in_one_line(template, tmp_path):
    """AUTO_CREATE_NEW_TUB = False and data/ holds a stock car's tub (no latref fields) or one recorded
    with RECORD_DURING_AI the other way: one line, not donkeycar's AssertionError and its traceback."""
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.tub_v2 import Tub
    inputs = ["cam/image_array", "user/angle", "user/throttle", "user/mode", "latref/pcc", "latref/anomaly",
              "latref/guard"]
    types = ["image_array", "float", "float", "str", "float", "boolean", "boolean"]
    template.check_tub_fields(tmp_path / "none", inputs, types)               # no tub yet: donkeycar makes it
    Tub(str(tmp_path / "same"), inputs=inputs, types=types).close()
    template.check_tub_fields(tmp_path / "same", inputs, types)
    Tub(str(tmp_path / "stock"), inputs=inputs[:4], types=types[:4]).close()
    with pytest.raises(SystemExit) as stopped:
        template.check_tub_fields(tmp_path / "stock", inputs, types)
    assert str(stopped.value).startswith("latref: cannot start: ") and "AUTO_CREATE_NEW_TUB = True" in \
        str(stopped.value) and "latref/pcc" in str(stopped.value)
