"""What `pip install donkey-latref` pulls where: a car keeps its own OpenCV and never gets torch."""
import tomllib
from pathlib import Path

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def _project():
    return tomllib.loads(PYPROJECT.read_text())["project"]


def _names(requirements):
    return {r.split(";")[0].split("=")[0].split("<")[0].split(">")[0].strip() for r in requirements}


def test_the_base_install_is_numpy_only():
    """No OpenCV (it would sit in JetPack's / donkeycar's cv2 folder beside theirs), no onnxruntime
    (a Nano may carry NVIDIA's onnxruntime-gpu), no torch, no donkeycar 5.x."""
    assert _names(_project()["dependencies"]) == {"numpy"}
    assert "<2" in _project()["dependencies"][0]          # donkeycar 5.3 needs numpy < 2


def test_the_extras_give_each_machine_what_it_needs():
    extras = _project()["optional-dependencies"]
    assert _names(extras["car"]) == {"onnxruntime"}
    assert _names(extras["opencv"]) == {"opencv-python-headless"}
    train = _names(extras["train"])
    assert {"opencv-python-headless", "onnxruntime", "donkeycar", "torch", "onnx"} <= train
    torch = [r for r in extras["train"] if r.startswith("torch")][0]
    assert "==" in torch                                  # a pinned CPU wheel, never an open range (CUDA build)
    assert _project()["requires-python"] == ">=3.6"


def test_ray_is_an_extra_of_the_training_machine_alone():
    """`[fleet]` brings a pinned Ray (driver and workers must match); no other extra pulls it."""
    extras = _project()["optional-dependencies"]
    assert _names(extras["fleet"]) == {"ray"} and "==" in extras["fleet"][0]
    assert all("ray" not in _names(reqs) for name, reqs in extras.items() if name != "fleet")
