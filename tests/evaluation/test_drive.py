"""Closed-loop evaluation: an ONNX pilot through OnnxPilot in the simulator; off-track counting; the bench cells."""
import json

import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation.drive import ConstantPilot, ExpertPilot, drive


@pytest.fixture(scope="module")
def tiny_pilot(tmp_path_factory):
    """A Table I pilot trained for a few epochs on 600 expert frames rendered by the simulator, from
    starts off the line (so the frames hold corrections), exported to ONNX."""
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    import cv2
    from donkey_latref.evaluation.sim import ExpertDriver, Simulator
    from donkey_latref.offline.pilot_training import PilotConfig, PilotData, export_pilot, train_pilot
    sim = Simulator("oval", seed=0)
    drv = ExpertDriver(seed=0)
    frames, angles = [], []
    for k, (offset, heading) in enumerate(((0.15, 0.2), (-0.15, -0.2), (0.1, -0.25), (-0.1, 0.25))):
        sim.reset(s=sim.track.length * k / 4.0, offset=offset, heading_error=heading)
        for _ in range(150):
            a, t = drv.act(sim.car)
            frames.append(cv2.resize(sim.frame, (80, 60), interpolation=cv2.INTER_AREA))
            angles.append(a)
            sim.step(a, t)
    data = PilotData(np.stack(frames), np.asarray(angles, np.float32), np.full(len(frames), 0.3, np.float32))
    cfg = PilotConfig.paper(width=80, height=60, epochs=8, batch_size=32, lr=1e-3, val_fraction=0.0, threads=1)
    model, _ = train_pilot(data, cfg, progress=False)
    return export_pilot(model, cfg, tmp_path_factory.mktemp("pilot") / "tiny.onnx")


def _drive_oval(pilot):
    """One lap of the oval from one start: a constant pilot is off the track within seconds."""
    return drive(pilot, layout="oval", seed=0, laps=1, starts=1, max_lap_s=20).summary()


@pytest.fixture(scope="module")
def constant_drives():
    """The baselines a pilot that learned anything must beat: always straight, always a little right."""
    return {angle: _drive_oval(ConstantPilot(angle, 0.3)) for angle in (0.0, 0.3)}


def drives_better(s, baselines):
    """The closed-loop check: at most half a constant pilot's mean CTE and fewer off-track events
    (the pilot's from two starts, each baseline's from one: the check is harder than it looks)."""
    for angle, base in baselines.items():
        assert s["cte_mean"] <= 0.5 * base["cte_mean"], "CTE %.3f m vs %.3f m steering %g" % (
            s["cte_mean"], base["cte_mean"], angle)
        assert s["off_track_events"] < base["off_track_events"], "%d off-track events vs %d steering %g" % (
            s["off_track_events"], base["off_track_events"], angle)


def test_a_trained_onnx_pilot_drives_far_better_than_a_constant_one(tiny_pilot, constant_drives):
    from donkey_latref.onboard.pilot import OnnxPilot
    res = drive(OnnxPilot(str(tiny_pilot), fixed_throttle=0.3), layout="oval", seed=0, laps=1, starts=2,
                max_lap_s=20)
    s = res.summary()
    assert s["runs"] == 2 and s["frames"] == sum(r.frames for r in res.runs) > 100
    assert res.runs[0].xy.shape == (res.runs[0].frames, 2) and np.isfinite(s["cte_p95"])
    assert all(r.progress_m > 1.0 for r in res.runs)          # it drives forwards
    drives_better(s, constant_drives)
    assert s["laps_completed"] >= 1


@pytest.mark.parametrize("angle", [0.0, 0.15, 0.3])
def test_the_check_fails_for_a_constant_pilot(constant_drives, angle):
    s = constant_drives[angle] if angle in constant_drives else _drive_oval(ConstantPilot(angle, 0.3))
    assert s["off_track_events"] >= 1 and s["cte_mean"] > 0.1
    with pytest.raises(AssertionError):
        drives_better(s, constant_drives)


def test_expert_drives_clean_laps():
    res = drive(ExpertPilot(seed=0), layout="oval", seed=0, laps=1, starts=1)
    s = res.summary()
    assert s["laps_completed"] == 1 == s["clean_laps"] and s["off_track_events"] == 0 and s["cte_mean"] < 0.08


def test_steering_zero_leaves_the_track_and_is_counted(constant_drives):
    s = constant_drives[0.0]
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
    twin = bench_drive.run_cell(tmp_path, "collision", "h_hat_clean", 0, dict(plan, throttle=0.3), data)
    assert twin["same_as"] == "h" and twin["summary"] == a["summary"]  # nothing flagged: h's pilot, not trained
    assert (tmp_path / "cells" / "collision" / "h_hat_clean" / "seed0" / "pilot.onnx").exists()
    cells = []
    for p, mus in (("h", (0.10, 0.12, 0.08)), ("h_hat_clean", (0.07, 0.10, 0.05)), ("h_clean", (0.06, 0.06, 0.06))):
        for seed, mu in enumerate(mus):
            c = json.loads(json.dumps(a))
            c["spec"].update(pilot=p, seed=seed)
            c["summary"]["cte_mean"] = mu
            cells.append(c)
    path = bench_drive.write_table(tmp_path, cells, {}, "tiny", plan)
    text = open(path).read()
    assert "| collision | 0.073 +- 0.063 (3) | 0.100 +- 0.050 (3) | 0.060 +- 0.000 (3) |" in text
    # filtered - all = -0.03, -0.02, -0.03 m: -27% of the all-data mean, a paired t-test p of 0.019
    row = [ln for ln in text.splitlines() if "filtered vs all data" in ln][0]
    assert "| -27% +- " in row and "| 0.02 |" in row and "| -22% |" in row      # the paper's -22%
    from donkey_latref.evaluation.power import pairs_needed, resolvable
    assert pairs_needed(0.5, 0.25) == 34 and abs(resolvable(0.5, 34) - 0.25) < 0.01
