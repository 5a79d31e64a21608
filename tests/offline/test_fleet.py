"""`latref clean|fit|score --engine ray` and `clean --per-tub` on simulator tubs: a local Ray instance
(2 CPUs, no dashboard) writes the bytes the local engine writes, a killed worker is retried to the
same result, a damaged tub fails alone; and without Ray, `--engine ray` is one line.

The Ray tests carry the ``ray`` marker: they skip unless `-m ray` is given (tests/conftest.py;
.ci/run runs them)."""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from donkey_latref.sidecar import FOLDER, LEDGER_JSON, MODEL_DIR, SCORES_CSV, SIGNALS_CSV, SUMMARY_JSON

REPO = Path(__file__).resolve().parents[2]
FRAMES = (240, 240, 400)      # three short sessions, the last one longer (the stratified sample's case)
FAST = ["--steps", "40", "--threads", "1", "--seed", "3", "--references", "50", "--quiet"]


@pytest.fixture(scope="module")
def sim_tubs(tmp_path_factory):
    """Three simulated sessions with crashes, film and drops on the lens (read them, never write them)."""
    from donkey_latref.evaluation.sim.recorder import record_session
    root = tmp_path_factory.mktemp("fleet_tubs")
    for i, n in enumerate(FRAMES):
        record_session(root / ("car%d" % i), n, "mixed", ratio=0.15, seed=11 + i)
    return [root / ("car%d" % i) for i in range(len(FRAMES))]


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    import logging
    ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    yield ray
    ray.shutdown()


def copies(tubs, dst):
    """Fresh writable copies of ``tubs`` under ``dst`` (same names: the sidecars then compare)."""
    dst.mkdir(parents=True)
    return [Path(shutil.copytree(t, dst / t.name)) for t in tubs]


def latref(*args):
    """`latref ARGS` in this process (so --engine ray joins the module's Ray instance): exit code."""
    from donkey_latref.cli import main
    return main([str(a) for a in args])


def manifest_bytes(tub):
    """The manifest with latref's write stamp (a fresh random id at each --apply) blanked."""
    return re.sub(rb'"latref_write": "[0-9a-f]+"', b'"latref_write": "-"', (Path(tub) / "manifest.json").read_bytes())


def outputs(tub):
    """What a run leaves that must match byte for byte, and the summary without its timing and paths."""
    side = Path(tub) / FOLDER
    out = {name: (side / name).read_bytes() for name in (SCORES_CSV, SIGNALS_CSV) if (side / name).exists()}
    out["manifest"] = manifest_bytes(tub)
    summary = json.loads((side / SUMMARY_JSON).read_text())
    for key in ("seconds", "tub", "model_dir"):
        summary.pop(key)
    out["summary"] = summary
    if (side / LEDGER_JSON).exists():
        out["deleted_by_latref"] = json.loads((side / LEDGER_JSON).read_text())["deleted_by_latref"]
    return out


def assert_same(local, remote):
    for a, b in zip(local, remote):
        assert outputs(a) == outputs(b), a.name


def soft_deleted(tub):
    return json.loads((Path(tub) / "manifest.json").read_text().splitlines()[4])["deleted_indexes"]


@pytest.fixture(scope="module")
def per_tub_local(sim_tubs, tmp_path_factory):
    """`latref clean --per-tub --apply` on the local engine: the reference the Ray runs must match."""
    tubs = copies(sim_tubs, tmp_path_factory.mktemp("per_tub") / "local")
    assert latref("clean", *tubs, "--per-tub", "--apply", *FAST) == 0
    return tubs


@pytest.mark.ray
def test_default_mode_on_ray_writes_the_local_bytes(ray_local, sim_tubs, tmp_path, capsys):
    """One model on all three tubs: decoded one task each, fitted and scored on one worker, applied here."""
    local = copies(sim_tubs, tmp_path / "local")
    remote = copies(sim_tubs, tmp_path / "ray")
    assert latref("clean", *local, "--apply", *FAST) == 0
    assert latref("clean", *remote, "--apply", "--engine", "ray", *FAST) == 0
    assert_same(local, remote)
    assert all(soft_deleted(t) for t in remote)             # something was flagged and soft-deleted
    out = capsys.readouterr().out
    assert "fitting one model on 3 tub(s), on one worker" in out
    assert all(re.search(r"\[\d/3\] %s: \d+/\d+ live frames flagged" % t.name, out) for t in remote)
    assert all("%s: --apply: " % t.name in out for t in remote)


@pytest.mark.ray
def test_per_tub_on_ray_writes_the_local_bytes(ray_local, per_tub_local, sim_tubs, tmp_path):
    remote = copies(sim_tubs, tmp_path / "ray")
    assert latref("clean", *remote, "--per-tub", "--apply", "--engine", "ray", *FAST) == 0
    assert_same(per_tub_local, remote)
    models = {json.loads((t / FOLDER / MODEL_DIR / "config.json").read_text())["model_id"] for t in remote}
    assert len(models) == 3                                  # each tub its own model


def _running_task(name):
    """The pid of a Ray worker process now running the task ``name`` (its process title), or None."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open("/proc/%s/cmdline" % entry, "rb") as fh:
                cmd = fh.read()
        except OSError:
            continue
        if cmd.startswith(b"ray::" + name.encode()):
            return int(entry)
    return None


@pytest.mark.ray
def test_a_worker_killed_mid_run_is_retried_to_the_same_result(ray_local, per_tub_local, sim_tubs, tmp_path):
    remote = copies(sim_tubs, tmp_path / "ray")
    rc = {}
    run = threading.Thread(target=lambda: rc.setdefault("rc", latref(
        "clean", *remote, "--per-tub", "--apply", "--engine", "ray", *FAST)))
    run.start()
    killed, deadline = None, time.time() + 300
    while killed is None and run.is_alive() and time.time() < deadline:
        pid = _running_task("latref-clean_tub_task")
        if pid is not None:
            time.sleep(1.0)                                  # mid-task: decoding or training
            if _running_task("latref-clean_tub_task") == pid:
                os.kill(pid, signal.SIGKILL)
                killed = pid
        time.sleep(0.05)
    run.join(600)
    assert killed is not None, "no worker was seen running a tub"
    assert rc.get("rc") == 0
    assert_same(per_tub_local, remote)


@pytest.mark.ray
def test_a_damaged_tub_fails_alone(ray_local, per_tub_local, sim_tubs, tmp_path, capsys):
    remote = copies(sim_tubs, tmp_path / "ray")
    broken = remote[1] / "manifest.json"
    broken.write_text(broken.read_text()[:40])               # cut off mid-line, as by a full disk
    before = broken.read_bytes()
    assert latref("clean", *remote, "--per-tub", "--engine", "ray", *FAST) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("latref: error:")]
    assert len(err) == 2 and err[0].startswith("latref: error: car1: ") and "manifest" in err[0], err
    assert "Traceback" not in "\n".join(err) and "1 of 3 tub(s) failed" in err[1]
    assert broken.read_bytes() == before and not (remote[1] / FOLDER / SCORES_CSV).exists()
    for local, ok in ((per_tub_local[0], remote[0]), (per_tub_local[2], remote[2])):
        assert (local / FOLDER / SCORES_CSV).read_bytes() == (ok / FOLDER / SCORES_CSV).read_bytes()


@pytest.mark.ray
def test_a_fleet_model_scores_on_ray_as_it_does_here(ray_local, sim_tubs, tmp_path):
    """`fit --per-tub-sample` on Ray gives the local fit's model; `score --engine ray` (an actor per
    worker) writes the local scores."""
    tubs = copies(sim_tubs, tmp_path / "tubs")
    work_l, work_r = tmp_path / "work_local", tmp_path / "work_ray"
    sample = ["--per-tub-sample", "150"]
    assert latref("fit", *tubs, "--out", tmp_path / "m_local", "--workdir", work_l, *sample, *FAST) == 0
    assert latref("fit", *tubs, "--out", tmp_path / "m_ray", "--workdir", work_r, "--engine", "ray",
                  *sample, *FAST) == 0
    cfg_l, cfg_r = (json.loads((tmp_path / m / "config.json").read_text()) for m in ("m_local", "m_ray"))
    assert cfg_l["model_id"] == cfg_r["model_id"] and cfg_l["threshold"] == cfg_r["threshold"]
    assert cfg_l["calibration"] == cfg_r["calibration"] and cfg_r["train"]["per_tub_sample"] == 150
    model = tmp_path / "m_local"
    assert latref("score", *tubs, "--model", model, "--workdir", work_l, "--quiet") == 0
    assert latref("score", *tubs, "--model", model, "--workdir", work_r, "--engine", "ray", "--quiet") == 0
    for a, b in zip(sorted(work_l.iterdir()), sorted(work_r.iterdir())):
        assert a.name == b.name and (a / SCORES_CSV).read_bytes() == (b / SCORES_CSV).read_bytes()


@pytest.mark.ray
def test_storage_the_workers_do_not_see_is_one_line(ray_local, sim_tubs, tmp_path):
    """/proc/self is each process's own: a worker finds another file at the path this process stats."""
    from donkey_latref.errors import LatrefError
    from donkey_latref.offline.fleet import RayEngine
    engine = RayEngine(1)
    engine.check_storage(sim_tubs, [tmp_path / "work"])        # the same files and a writable folder: fine
    assert not list((tmp_path / "work").iterdir())              # its marker file is gone again
    with pytest.raises(LatrefError) as exc:
        engine.check_storage(sim_tubs, files=["/proc/self/stat"])
    assert "/proc/self/stat is missing or another file there" in str(exc.value)
    assert "storage every Ray worker sees" in str(exc.value) and "\n" not in str(exc.value)


def test_the_stratified_sample_takes_at_most_n_of_each_tub(tmp_path):
    from donkey_latref.contract import FrameContract
    from donkey_latref.evaluation.sim.recorder import record_session
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.tub_frames import per_tub_positions, training_frames
    paths = [tmp_path / "short", tmp_path / "long"]
    for path, n, seed in zip(paths, (60, 180), (1, 2)):
        record_session(path, n, "none", 0.0, seed=seed)
    tubs = pipeline.load_tubs(paths, FrameContract(width=32, height=32), tmp_path / "work", progress=False)
    draws = per_tub_positions(tubs, 50, seed=3)
    assert [len(d) for d in draws] == [50, 50]                 # the long tub no more than the short one
    for tub, d in zip(tubs, draws):
        assert set(d) <= set(tub.usable) and list(d) == sorted(d)
    assert all((a == b).all() for a, b in zip(draws, per_tub_positions(tubs, 50, seed=3)))
    assert all((a != b).any() for a, b in zip(draws, per_tub_positions(tubs, 50, seed=4)))
    whole = per_tub_positions(tubs, 100, seed=3)               # a tub shorter than N gives all it has
    assert (whole[0] == tubs[0].usable).all() and len(whole[1]) == 100
    frames = training_frames(tubs, 50, seed=3)
    assert len(frames) == 100 and (frames[50:] == tubs[1].cache.frames[draws[1]]).all()


def test_engine_ray_without_ray_says_how_to_install_it(tmp_path):
    code = ("import importlib.abc, sys\n"
            "class Absent(importlib.abc.MetaPathFinder):\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] == 'ray':\n"
            "            raise ModuleNotFoundError('No module named %r' % name, name=name)\n"
            "sys.meta_path.insert(0, Absent())\n"
            "from donkey_latref.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")
    for argv in (["clean", str(tmp_path), "--engine", "ray"], ["score", str(tmp_path), "--model", str(tmp_path),
                                                               "--engine", "ray"]):
        proc = subprocess.run([sys.executable, "-c", code] + argv, cwd=str(REPO), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, universal_newlines=True, timeout=120)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, proc.stderr
        assert 'pip install "donkey-latref[fleet]"' in lines[0] and "--engine ray needs Ray" in lines[0]


@pytest.mark.ray
def test_a_local_instance_runs_its_workers_at_latrefs_priority():
    """Ray renices its workers by 15 by default: beside other work they would starve (docs/fleet.md)."""
    pytest.importorskip("ray")
    code = ("import os, ray\n"
            "from donkey_latref.offline.fleet import init_ray\n"
            "init_ray(ray, num_cpus=1)\n"
            "print(os.nice(0), ray.get(ray.remote(lambda: os.nice(0)).remote()))\n")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("RAY_ADDRESS", None)
    env.pop("RAY_worker_niceness", None)
    proc = subprocess.run(["nice", "-n", "3", sys.executable, "-c", code], cwd=str(REPO), env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, universal_newlines=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    driver, worker = proc.stdout.split()[-2:]
    assert worker == driver
