"""The parts on the car's own stack: Python 3.6, numpy 1.19, onnxruntime 1.10 (JetPack 4.6 / Jetson Nano).

Runs when such an interpreter is at hand (LATREF_PY36, or `python3.6` with numpy, onnxruntime and cv2);
set one up with
    python3.6 -m pip install numpy==1.19.5 onnxruntime==1.10.0 opencv-python-headless==4.6.0.66
(opencv-python-headless==4.1.1.26 matches JetPack 4.6's OpenCV 4.1.1 more closely; both have been run.)
CI (.ci/run) installs that stack into pyenv's Python 3.6 wherever one exists; elsewhere this test skips.
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]

SCRIPT = r'''
import json, sys
import numpy as np, onnxruntime, cv2
from donkey_latref.onboard.detector import AnomalyDetector
from donkey_latref.onboard.pilot import OnnxPilot
from donkey_latref.onboard.guard import AnomalyGuard
from donkey_latref.onboard.train_filter import latref_train_filter
frames = np.load(sys.argv[3])
det = AnomalyDetector(sys.argv[1], window=4, min_frames=2, camera_size=(160, 120, 3))
out = [det.run(None)] + [det.run(f) for f in frames]
pilot = OnnxPilot(sys.argv[2], camera_size=(160, 120, 3))
guard = AnomalyGuard(mode="stop", trigger_frames=1)
from donkey_latref.onboard import driving
grays = [cv2.cvtColor(cv2.resize(f, (64, 64), interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY) for f in frames]
torn = grays[0].copy()
torn[40:46] = 255 - grays[0][40:46]          # a stalled buffer with a few rows of another image
repeats = [driving.repeat_motion(grays[:k][-driving.RING:], grays[k]) for k in range(1, len(grays))]
cut = grays[0].copy()
cut[40:] = 128                               # a truncated scan's grey tail
unwritten = [driving.unwritten_share(g) for g in grays + [cut]]
print(json.dumps({"torn": driving.repeat_motion([grays[0]], torn), "live": repeats, "unwritten": unwritten,"python": sys.version.split()[0], "numpy": np.__version__, "ort": onnxruntime.__version__,
                  "out": out, "signals": det.last_signals, "steer": pilot.run(frames[0]), "guard": guard.run("local", 0.5, True),
                  "keep": latref_train_filter()({"_index": 0, "latref/anomaly": False}),
                  "torch": "torch" in sys.modules}))
'''


def _python36():
    candidates = [os.environ.get("LATREF_PY36"), shutil.which("python3.6")]
    candidates += sorted(str(p) for p in Path(os.path.expanduser("~/.pyenv/versions")).glob("3.6*/bin/python"))
    for exe in candidates:
        if not exe:
            continue
        probe = subprocess.run([exe, "-c", "import sys, numpy, onnxruntime, cv2; assert sys.version_info[:2] == (3, 6)"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=60)
        if probe.returncode == 0:
            return exe
    pytest.skip("no Python 3.6 with numpy, onnxruntime and cv2 here (set LATREF_PY36 or see this file's docstring)")


@pytest.mark.parametrize("weights", ["float32", "int8"])       # int8: what `latref export` writes by default
def test_parts_on_python36_numpy119_onnxruntime110(weights, model_dir, detector_onnx, pilot_onnx, real_frames,
                                                   tmp_path):
    exe = _python36()
    if weights == "int8":
        from donkey_latref.offline.export import export_model_dir
        detector_onnx = export_model_dir(model_dir, tmp_path / "detector-int8.onnx", int8=True)[1]
    frames = np.stack(real_frames[:24])         # > the 20-frame static window: spots is a number
    np.save(str(tmp_path / "frames.npy"), frames)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([exe, "-c", SCRIPT, str(detector_onnx), str(pilot_onnx), str(tmp_path / "frames.npy")],
                          cwd=str(tmp_path), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          universal_newlines=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["python"].startswith("3.6.") and not r["torch"]
    assert r["out"][0] == [None, None]                      # camera not ready
    assert r["out"][1][1] is None                           # fewer than min_frames scored
    assert all(isinstance(a, bool) for _, a in r["out"][2:])
    # the same PCC as onnxruntime here
    from donkey_latref.onboard.detector import AnomalyDetector
    here = AnomalyDetector(str(detector_onnx), window=4, min_frames=2)
    want = [here.run(f) for f in frames]
    assert np.allclose([p for p, _ in r["out"][1:]], [p for p, _ in want], atol=1e-5)
    assert [a for _, a in r["out"][1:]] == [a for _, a in want]        # the same live tags
    assert set(r["signals"]) == {"pcc", "sharpness", "brightness", "static", "warmth", "tint", "spots"}
    used = ("pcc",) + here._decision.image_signals            # the levels it does not judge it skips: NaN
    for name, value in here.last_signals.items():                       # the image signals too
        if name in used:
            assert np.isfinite(value) and r["signals"][name] == pytest.approx(value, rel=1e-5, abs=1e-6), name
        else:
            assert np.isnan(value) and np.isnan(r["signals"][name]), name
    assert all(-1 <= v <= 1 for v in r["steer"]) and r["guard"] == [0.0, True] and r["keep"] is True
    # the frozen test on numpy 1.19: a torn frame repeats, a running camera's frames do not, as here
    from donkey_latref.onboard import driving
    import cv2
    grays = [cv2.cvtColor(cv2.resize(f, (64, 64), interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY) for f in frames]
    torn = grays[0].copy()
    torn[40:46] = 255 - grays[0][40:46]
    assert driving.gray_motion(grays[0], torn) > driving.FROZEN_DIFF > r["torn"]      # by its bands, not whole
    assert r["live"] == pytest.approx([driving.repeat_motion(grays[:k][-driving.RING:], grays[k])
                                       for k in range(1, len(grays))])
    assert min(r["live"]) > driving.FROZEN_DIFF
    # the unwritten test on numpy 1.19: a running camera's frames have no row without noise, a grey tail does
    assert r["unwritten"][:-1] == [0.0] * len(grays) and r["unwritten"][-1] == pytest.approx(24 / 64.0)


def test_the_latref_command_starts_on_python36(tmp_path):
    """`latref install-template` / `export` run on the Nano: building the parser must import nothing
    Python 3.6 lacks (dataclasses) nor the simulator (a review found one import that did)."""
    exe = _python36()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    target = tmp_path / "templates"
    target.mkdir()
    proc = subprocess.run([exe, "-m", "donkey_latref", "install-template", "--target", str(target)], cwd=str(tmp_path),
                          env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, universal_newlines=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert sorted(p.name for p in target.iterdir()) == ["cfg_latref.py", "latref.py"]
