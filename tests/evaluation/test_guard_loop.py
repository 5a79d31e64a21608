"""The guard in a closed loop: the template's parts on a donkeycar Vehicle, the simulator's car pinned
on a wall by a pilot that pushes on. Needs torch (the detector is fitted on a recorded session)."""
import logging
import subprocess
import sys

import pytest

from donkey_latref.evaluation.guard_loop import drive_loop

SEED, LAYOUT = 3, "oval"


@pytest.fixture(scope="module")
def sim_detector(tmp_path_factory):
    """A detector fitted briefly on a clean 1,200-record session of one simulated world."""
    pytest.importorskip("torch")
    out = tmp_path_factory.mktemp("guard_loop")
    tub, model, onnx = out / "sim", out / "model", out / "detector.onnx"
    for cmd in (["sim", "record", "--out", str(tub), "--frames", "1200", "--corruption", "none", "--seed",
                 str(SEED), "--layout", LAYOUT],
                ["fit", str(tub), "--out", str(model), "--steps", "100", "--quiet", "--threads", "1"],
                ["export", str(model), "--out", str(onnx)]):
        subprocess.run([sys.executable, "-m", "donkey_latref"] + cmd, check=True, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
    return onnx


@pytest.fixture(scope="module")
def world():
    from donkey_latref.evaluation.sim.world import World
    return World(LAYOUT, SEED)


def _into_the_wall(onnx, world, guard):
    logging.getLogger("donkeycar").setLevel(logging.WARNING)
    start = int(world.track.length * (SEED % 7) / 7.0)          # where the recorded session started
    return drive_loop(onnx, layout=LAYOUT, seed=SEED, frames=450, wall_at=150, guard=guard, start=start,
                      world=world).summary()


def test_without_a_guard_the_pilot_pushes_against_the_wall(sim_detector, world):
    off = _into_the_wall(sim_detector, world, "off")
    assert 150 < off["first_contact"] < 200
    assert off["first_guarded"] == -1 and off["pushing_s"] > 10.0      # of the 14 s left after contact


def test_the_guard_stops_a_car_pinned_on_a_wall_and_holds_it(sim_detector, world):
    """cap: the capped throttle still pushes, the view stands while driven, and the stuck rule holds the
    car at throttle 0 (it stays held: only the driver frees it); stop: the wall's tags stop it sooner."""
    off = _into_the_wall(sim_detector, world, "off")
    cap = _into_the_wall(sim_detector, world, "cap")
    assert cap["first_contact"] == off["first_contact"]              # the same drive up to the wall
    assert cap["first_guarded"] > cap["first_contact"] and cap["held"]
    assert cap["pushing_s"] < off["pushing_s"] / 2
    stop = _into_the_wall(sim_detector, world, "stop")
    assert stop["first_guarded"] > stop["first_contact"] and stop["pushing_s"] < off["pushing_s"] / 3
