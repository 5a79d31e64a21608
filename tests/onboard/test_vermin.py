"""Python 3.6 (Jetson Nano, JetPack 4.6) compatibility of what runs on the car, checked by vermin."""
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

# exactly the modules the car imports: parts, the ONNX runner, the frame contract, PCC, the filter hook
# and the sidecar files it reads
CAR_MODULES = ["donkey_latref/__init__.py", "donkey_latref/errors.py", "donkey_latref/contract.py",
               "donkey_latref/fsutil.py", "donkey_latref/sidecar.py", "donkey_latref/model_card.py",
               "donkey_latref/defaults.py", "donkey_latref/runs.py",
               "donkey_latref/onboard/__init__.py", "donkey_latref/onboard/pcc.py",
               "donkey_latref/onboard/runner.py", "donkey_latref/onboard/detector.py",
               "donkey_latref/onboard/image_signals.py", "donkey_latref/onboard/driving.py",
               "donkey_latref/onboard/pilot.py", "donkey_latref/onboard/guard.py",
               "donkey_latref/onboard/train_filter.py"]
# what else runs on the car: its manage.py / config.py, and the `latref` command (`install-template`;
# `latref --help` imports every room's argument parser) - every template and CLI file, by glob
CAR_SCRIPTS = sorted(str(p.relative_to(REPO)) for p in (REPO / "donkey_latref" / "templates").glob("*.py")) + \
    sorted(str(p.relative_to(REPO)) for p in (REPO / "donkey_latref" / "cli").glob("*.py")) + \
    ["donkey_latref/__main__.py"]


def vermin(paths):
    exe = shutil.which("vermin")
    cmd = [exe] if exe else [sys.executable, "-m", "vermin"]
    return subprocess.run(cmd + ["-t=3.6-", "--no-tips", "--violations", "--eval-annotations", "--no-make-paths-absolute"]
                          + [str(p) for p in paths], cwd=str(REPO), stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, universal_newlines=True, timeout=120)


@pytest.fixture(scope="module", autouse=True)
def _have_vermin():
    pytest.importorskip("vermin", reason="vermin comes with the `test` extra: pip install -e .[test]")


def test_every_onboard_module_is_listed():
    listed = set(CAR_MODULES)
    for path in sorted((REPO / "donkey_latref" / "onboard").glob("*.py")):
        assert str(path.relative_to(REPO)) in listed, "add %s to the vermin check" % path.name


def test_car_modules_are_python_3_6():
    proc = vermin(CAR_MODULES)
    assert proc.returncode == 0, proc.stdout


def test_car_scripts_are_python_3_6():
    assert "donkey_latref/templates/latref.py" in CAR_SCRIPTS and "donkey_latref/cli/core.py" in CAR_SCRIPTS
    proc = vermin(CAR_SCRIPTS)
    assert proc.returncode == 0, proc.stdout


def test_the_check_fails_on_newer_python(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from dataclasses import dataclass\nif (n := 3):\n    print(f'{n=}')\n")
    proc = vermin([bad])
    assert proc.returncode != 0, proc.stdout
