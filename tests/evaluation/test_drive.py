"""Closed-loop evaluation: an ONNX pilot through OnnxPilot in the simulator; off-track counting; the bench cells."""
import json

import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation.drive import ConstantPilot, ExpertPilot, drive


@pytest.fixture(scope="module")
def tiny_pilot(tmp_path_factory):
    """A Table I pilot trained for a few epochs on 300 expert frames rendered by the simulator."""
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    import cv2
    from donkey_latref.evaluation.sim import ExpertDriver, Simulator
    from donkey_latref.offline.pilot_training import PilotConfig, PilotData, export_pilot, train_pilot
    sim = Simulator("oval", seed=0)
    drv = ExpertDriver(seed=0)
    frames, angles = [], []
    for _ in range(300):
        a, t = drv.act(sim.car)
        frames.append(cv2.resize(sim.frame, (80, 60), interpolation=cv2.INTER_AREA))
        angles.append(a)
        sim.step(a, t)
    data = PilotData(np.stack(frames), np.asarray(angles, np.float32), np.full(300, 0.3, np.float32))
    cfg = PilotConfig.paper(width=80, height=60, epochs=3, batch_size=32, lr=1e-3, val_fraction=0.0, threads=1)
    model, _ = train_pilot(data, cfg, progress=False)
    return export_pilot(model, cfg, tmp_path_factory.mktemp("pilot") / "tiny.onnx")


def test_onnx_pilot_closed_loop_metrics_are_sane(tiny_pilot):
    from donkey_latref.onboard.pilot import OnnxPilot
    res = drive(OnnxPilot(str(tiny_pilot), fixed_throttle=0.3), layout="oval", seed=0, laps=1, starts=2,
                max_lap_s=25)
    s = res.summary()
    assert s["runs"] == 2 and s["frames"] == sum(r.frames for r in res.runs) > 100
    assert 0.0 <= s["cte_mean"] < 0.6 and s["cte_std"] >= 0 and np.isfinite(s["cte_p95"])
    assert 0 <= s["laps_completed"] <= 2 and s["off_track_events"] >= 0 and s["resets"] >= 0
    assert all(r.progress_m > 1.0 for r in res.runs)          # it drives forwards
    assert res.runs[0].xy.shape == (res.runs[0].frames, 2)


def test_expert_drives_clean_laps():
    res = drive(ExpertPilot(seed=0), layout="oval", seed=0, laps=1, starts=1)
    s = res.summary()
    assert s["laps_completed"] == 1 == s["clean_laps"] and s["off_track_events"] == 0 and s["cte_mean"] < 0.08


def test_steering_zero_leaves_the_track_and_is_counted():
    res = drive(ConstantPilot(0.0, 0.35), layout="bean", seed=0, laps=1, starts=1, max_lap_s=15)
    s = res.summary()
    assert s["off_track_events"] >= 1 and s["resets"] >= 1 and s["clean_laps"] == 0
    assert s["cte_mean"] > 0.1


def test_bad_arguments():
    with pytest.raises(LatrefError):
        drive(ConstantPilot(), laps=0)
    with pytest.raises(LatrefError):
        drive(object())


def test_bench_cells_are_cached_and_tabulated(tmp_path, tiny_pilot):
    pytest.importorskip("torch")
    from donkey_latref.evaluation import bench_drive
    from donkey_latref.offline.pilot_training import PilotData
    plan = dict(bench_drive.PROFILES["tiny"], epochs=1, frames=100)
    rng = np.random.RandomState(0)
    data = PilotData(rng.randint(0, 255, (64, 60, 80, 3)).astype(np.uint8), np.zeros(64, np.float32),
                     np.zeros(64, np.float32))
    plan["laps"], plan["starts"], plan["max_lap_s"] = 1, 1, 8
    a = bench_drive.run_cell(tmp_path, "collision", "h", 0, dict(plan, throttle=0.3), data)
    b = bench_drive.run_cell(tmp_path, "collision", "h", 0, dict(plan, throttle=0.3), data)
    assert not a["cached"] and b["cached"] and a["summary"] == b["summary"]
    cell_json = tmp_path / "cells" / "collision" / "h" / "seed0" / "cell.json"
    cell_json.write_text(cell_json.read_text()[:40])                 # an interrupted write
    with pytest.raises(LatrefError, match="no finished cells"):       # --report-only skips it, with a warning
        bench_drive.run(out=str(tmp_path), profile="tiny", report_only=True)
    again = bench_drive.run_cell(tmp_path, "collision", "h", 0, dict(plan, throttle=0.3), data)
    assert not again["cached"] and again["summary"] == a["summary"]  # computed again, the same drive
    cells = [a]
    for p, mu in (("h_hat_clean", 0.10), ("h_clean", 0.06)):
        c = json.loads(json.dumps(a))
        c["spec"]["pilot"] = p
        c["summary"]["cte_mean"] = mu
        cells.append(c)
    path = bench_drive.write_table(tmp_path, cells, {}, "tiny", plan)
    text = open(path).read()
    assert "h_hat_clean (filtered by latref clean)" in text and "collision" in text and "0.060" in text
