"""An export over the owner's detector is all or nothing (issue #21): a full disk at any write, a kill -9
at any moment or Ctrl-C leaves the old detector or the new one - and the car part loads it."""
import errno
import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from donkey_latref.errors import LatrefError

REPO = Path(__file__).resolve().parents[2]


def sha(path):
    return hashlib.sha1(Path(path).read_bytes()).hexdigest()


def _stamp(path):
    """What a rename over ``path`` or a write to it changes, read in microseconds (a hash takes milliseconds)."""
    st = os.stat(str(path))
    return st.st_ino, st.st_size, st.st_mtime_ns


def loads_on_the_car(path):
    from donkey_latref.onboard.detector import AnomalyDetector
    AnomalyDetector(str(path), signal="pcc")
    return True


@pytest.fixture(scope="module")
def old_and_new(model_dir, tmp_path_factory):
    """An older detector the owner has (exported at another threshold) and the bytes a new export writes."""
    from donkey_latref.offline.export import export_model_dir
    folder = tmp_path_factory.mktemp("versions")
    _, old = export_model_dir(model_dir, folder / "old.onnx", threshold=0.5)
    _, new = export_model_dir(model_dir, folder / "new.onnx")
    return old, new


def leftovers(folder):
    return [p.name for p in Path(folder).iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("int8", [False, True])
def test_export_on_a_full_disk_at_every_write_keeps_the_old_detector(model_dir, old_and_new, tmp_path, monkeypatch,
                                                                      int8):
    from donkey_latref.offline.export import export_model_dir
    old, _ = old_and_new
    out = tmp_path / "detector.onnx"
    real = os.write
    n, failures = 1, 0
    while True:
        out.write_bytes(old.read_bytes())
        calls = [0]

        def write(fd, data, calls=calls, n=n):
            calls[0] += 1
            if calls[0] >= n:
                raise OSError(errno.ENOSPC, "No space left on device")
            return real(fd, data)
        monkeypatch.setattr(os, "write", write)
        try:
            export_model_dir(model_dir, out, int8=int8)
        except LatrefError as exc:
            assert "No space left on device" in str(exc)
            failures += 1
            assert sha(out) == sha(old)
        else:
            monkeypatch.setattr(os, "write", real)
            assert sha(out) != sha(old)
            break
        finally:
            monkeypatch.setattr(os, "write", real)
        assert leftovers(tmp_path) == []
        n += 1
    assert failures >= (2 if int8 else 8)        # every 1 MiB write of the model was cut once
    assert leftovers(tmp_path) == [] and loads_on_the_car(out)


def test_export_through_a_link_replaces_the_file_it_points_to(model_dir, old_and_new, tmp_path):
    from donkey_latref.offline.export import export_model_dir
    old, _ = old_and_new
    target = tmp_path / "detector-v2.onnx"
    target.write_bytes(old.read_bytes())
    link = tmp_path / "detector.onnx"
    os.symlink(target.name, str(link))
    export_model_dir(model_dir, link)
    assert os.path.islink(str(link)) and sha(target) != sha(old) and loads_on_the_car(link)


def _export_cmd(model_dir, out):
    return [sys.executable, "-m", "donkey_latref", "export", str(model_dir), "--out", str(out)]


@pytest.mark.slow
def test_ten_kills_during_export_leave_the_old_detector_or_the_new(model_dir, old_and_new, tmp_path):
    """kill -9 as soon as the export starts writing beside --out (the quantizer's first file, or the
    final one) and at moments after: --out is always the owner's old detector or the new one, the car
    part loads it, and the next export succeeds over it and sweeps what the killed ones left. Ten
    kills: each of the five moments twice,
    one of them a Ctrl-C (each kill is a fresh interpreter importing torch, about 3 s). The command
    writes its default, int8 weights: the quantizer's own temporary files are in the path too."""
    from donkey_latref.offline.export import export_model_dir
    old, _ = old_and_new
    _, new = export_model_dir(model_dir, tmp_path / "int8" / "new.onnx", int8=True)
    out = tmp_path / "detector.onnx"
    out.write_bytes(old.read_bytes())
    seen = {"old": 0, "new": 0}
    for k in range(10):
        proc = subprocess.Popen(_export_cmd(model_dir, out), cwd=str(REPO), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL,        # Ctrl-C acts as at a terminal (not ignored, as under `&`)
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        deadline = time.time() + 120
        # every other kill at the quantizer's first file (its float copy), the rest at the final one: its
        # write and rename take under 2 ms on a fast disk, so those kills often land after the rename
        first = ".detector.onnx.%s%d-" % ("float.onnx." if k % 2 else "", proc.pid)
        before = _stamp(out)
        while time.time() < deadline and proc.poll() is None:
            if any(n.startswith(first) for n in os.listdir(str(tmp_path))) or _stamp(out) != before:
                break
            time.sleep(0)          # no pause, and no hashing in the loop (a hash takes milliseconds)
        time.sleep(0.004 * (k % 5))            # just as it starts writing, and a little later
        if k % 7 == 6:
            proc.send_signal(signal.SIGINT)    # Ctrl-C
        else:
            proc.kill()                        # kill -9
        proc.wait(timeout=60)
        digest = sha(out)
        assert digest in (sha(old), sha(new)), "kill %d left a third file" % k
        seen["old" if digest == sha(old) else "new"] += 1
        assert loads_on_the_car(out)
        out.write_bytes(old.read_bytes())
    assert seen["old"] > 0, seen
    p = subprocess.run(_export_cmd(model_dir, out), cwd=str(REPO), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert sha(out) == sha(new) and leftovers(tmp_path) == []


def test_a_nan_threshold_is_refused_by_the_car_part(detector_onnx):
    from donkey_latref.onboard.detector import AnomalyDetector
    from donkey_latref.onboard.runner import OnboardModelError
    for bad in (float("nan"), float("inf"), 1.5, "0.4"):
        with pytest.raises(OnboardModelError, match="not a PCC"):
            AnomalyDetector(str(detector_onnx), threshold=bad, signal="pcc")
    assert AnomalyDetector(str(detector_onnx), threshold=0.4, signal="pcc")
