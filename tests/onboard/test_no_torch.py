"""The onboard parts import and run with torch made unimportable (as on a car without it)."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

ONBOARD_MODULES = ["donkey_latref", "donkey_latref.contract", "donkey_latref.errors", "donkey_latref.model_card",
                   "donkey_latref.sidecar", "donkey_latref.defaults", "donkey_latref.onboard",
                   "donkey_latref.onboard.pcc", "donkey_latref.onboard.runner", "donkey_latref.onboard.detector",
                   "donkey_latref.onboard.pilot", "donkey_latref.onboard.guard",
                   "donkey_latref.onboard.train_filter"]

SCRIPT = r'''
import importlib, importlib.abc, json, sys

class Blocker(importlib.abc.MetaPathFinder):
    BLOCKED = ("torch", "torchvision", "tensorflow", "onnx", "ray")   # onnx and ray are training-side too
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in self.BLOCKED:
            raise ImportError("blocked for this test: " + name)
        return None

sys.meta_path.insert(0, Blocker())
for name in MODULES:
    importlib.import_module(name)
import numpy as np
from donkey_latref.onboard.detector import AnomalyDetector
from donkey_latref.onboard.pilot import OnnxPilot
from donkey_latref.onboard.train_filter import latref_train_filter
frame = np.zeros((120, 160, 3), np.uint8)
frame[60:] = 200
det = AnomalyDetector(DETECTOR, window=3, min_frames=1, camera_size=(160, 120, 3))
out = [det.run(frame) for _ in range(3)] + [det.run(None)]
pilot = OnnxPilot(PILOT, camera_size=(160, 120, 3))
steer = pilot.run(frame)
keep = latref_train_filter()({"_index": 0, "latref/anomaly": True})
heavy = sorted(m for m in sys.modules if m.split(".")[0] in Blocker.BLOCKED)
print(json.dumps({"out": out, "steer": steer, "keep": keep, "heavy": heavy}))
'''


def test_onboard_parts_run_without_torch(detector_onnx, pilot_onnx):
    code = ("MODULES = %r\nDETECTOR = %r\nPILOT = %r\n" % (ONBOARD_MODULES, str(detector_onnx), str(pilot_onnx))
            + SCRIPT)
    proc = subprocess.run([sys.executable, "-c", code], cwd=str(REPO), stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, universal_newlines=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["heavy"] == []                      # torch never loaded (nor tried to sneak in)
    assert all(isinstance(p, float) for p, _ in result["out"][:3]) and result["out"][3] == [None, None]
    assert all(isinstance(v, float) for v in result["steer"])
    assert result["keep"] is False


def test_the_blocker_really_blocks():
    code = SCRIPT.split("sys.meta_path.insert(0, Blocker())")[0] + "sys.meta_path.insert(0, Blocker())\nimport torch\n"
    proc = subprocess.run([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          universal_newlines=True, timeout=60)
    assert proc.returncode != 0 and "blocked for this test: torch" in proc.stderr


def test_a_training_command_on_a_car_without_torch_is_one_line(tmp_path):
    """`latref export` in a car's venv (no torch): one line that says where it runs, no traceback."""
    code = r'''
import importlib.abc, sys
class Absent(importlib.abc.MetaPathFinder):          # as if torch were not installed at all
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "torch":
            raise ModuleNotFoundError("No module named %r" % name, name=name)
        return None
sys.meta_path.insert(0, Absent())
from donkey_latref.cli import main
sys.exit(main(sys.argv[1:]))
'''
    proc = subprocess.run([sys.executable, "-c", code, "export", str(tmp_path), "--out", str(tmp_path / "d.onnx")],
                          cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.PIPE, universal_newlines=True,
                          timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "`latref export` needs torch" in lines[0] and "training machine" in lines[0]


def test_a_missing_submodule_of_an_installed_package_keeps_its_traceback():
    """Only an absent package is the car-has-no-torch case; a typo or a too-old package is a bug."""
    import argparse
    import pytest
    from donkey_latref.cli import dispatch

    def handler(args):
        import matplotlib.no_such_module  # noqa: F401
    with pytest.raises(ModuleNotFoundError):
        dispatch(argparse.ArgumentParser(), argparse.Namespace(handler=handler, command="report"))


MISSING = r'''
import importlib.abc, sys

class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == BLOCKED:
            raise ImportError("No module named %s (blocked for this test)" % name)
        return None

sys.meta_path.insert(0, Blocker())
from donkey_latref.onboard.detector import AnomalyDetector
from donkey_latref.onboard.pilot import OnnxPilot
from donkey_latref.onboard.runner import OnboardModelError
for part, path in ((AnomalyDetector, DETECTOR), (OnnxPilot, PILOT)):
    try:
        part(path)
    except OnboardModelError as exc:
        print(str(exc))
'''


@pytest.mark.parametrize("module, how", [("onnxruntime", "pip install 'donkey-latref[car]'"),
                                         ("cv2", "python3-opencv")])
def test_a_part_without_its_runtime_says_how_to_get_it(detector_onnx, pilot_onnx, module, how):
    code = "BLOCKED = %r\nDETECTOR = %r\nPILOT = %r\n" % (module, str(detector_onnx), str(pilot_onnx)) + MISSING
    proc = subprocess.run([sys.executable, "-c", code], cwd=str(REPO), stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, universal_newlines=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 2                                     # the detector and the pilot, one line each
    for line in lines:
        assert line.startswith("the latref parts need %s, which does not import" % module) and how in line


def test_the_command_line_parser_needs_neither_opencv_nor_the_simulator():
    """Every `latref` command builds the whole parser: on a base install (numpy only) `install-template`
    must start, so no subcommand's module may import cv2 or the simulator at parse time."""
    code = ("import importlib.abc, sys\n"
            "class Blocker(importlib.abc.MetaPathFinder):\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] in ('cv2', 'torch', 'onnx', 'onnxruntime', 'ray') or name.startswith('donkey_latref.evaluation'):\n"
            "            raise ImportError('blocked for this test: ' + name)\n"
            "sys.meta_path.insert(0, Blocker())\n"
            "from donkey_latref.cli import build_parser\n"
            "build_parser().parse_args(['install-template', '--help'])\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          universal_newlines=True, timeout=60)
    assert proc.returncode == 0 and "usage: latref install-template" in proc.stdout, proc.stderr[-3000:]


def test_the_demos_corruption_choices_are_the_simulators():
    from donkey_latref.cli.sim import DEMO_CORRUPTIONS
    from donkey_latref.evaluation.sim.schedule import CORRUPTIONS
    assert tuple(DEMO_CORRUPTIONS) == tuple(CORRUPTIONS)
