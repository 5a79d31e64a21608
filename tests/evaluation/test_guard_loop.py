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
                      world=world)


@pytest.fixture(scope="module")
def unguarded(sim_detector, world):
    return _into_the_wall(sim_detector, world, "off").summary()


def test_without_a_guard_the_pilot_pushes_against_the_wall(unguarded):
    assert 150 < unguarded["first_contact"] < 200
    assert unguarded["first_guarded"] == -1 and unguarded["pushing_s"] > 10.0     # of the 14 s after contact


def test_the_guard_stops_a_car_pinned_on_a_wall_and_holds_it(sim_detector, world, unguarded):
    """cap: the wall's tags cap the throttle, the capped throttle still pushes, the view stands while
    driven, and the stuck rule holds the car at throttle 0 (held: only the driver frees it). stop: the
    wall's tags stop it."""
    cap = _into_the_wall(sim_detector, world, "cap")
    s = cap.summary()
    assert s["first_contact"] == unguarded["first_contact"]          # the same drive up to the wall
    assert not s["guarded_before_contact"] and s["first_guarded"] > s["first_contact"]
    assert cap.held and "stuck" in cap.rule[s["first_guarded"]:]
    assert s["pushing_s"] < unguarded["pushing_s"] / 2
    stop = _into_the_wall(sim_detector, world, "stop")
    t = stop.summary()
    assert not t["guarded_before_contact"] and stop.anomaly[t["first_guarded"]] is True   # a tag engaged it
    assert t["pushing_s"] < unguarded["pushing_s"] / 3


def test_the_guard_stops_a_car_whose_lens_is_covered_in_plastic(sim_detector, world):
    """A film put on the lens mid-drive: the drive loop's own frames through it stop the car soon after
    (the 1-s scale of the image signals); before it, the car drives untouched."""
    from donkey_latref.evaluation.corruptions import random_lens
    logging.getLogger("donkeycar").setLevel(logging.WARNING)
    start = int(world.track.length * (SEED % 7) / 7.0)
    res = drive_loop(sim_detector, layout=LAYOUT, seed=SEED, frames=300, guard="stop", start=start, world=world,
                     lens=random_lens("plastic", 0), lens_at=150)
    s = res.summary()
    assert s["first_guarded"] == s["first_guarded_on_lens"] and 150 <= s["first_guarded"] < 190
    assert (res.throttle[s["first_guarded"]:] == 0).all() and res.speed[-1] < 0.05     # it stays stopped
    assert (res.throttle[:150] > 0.06).mean() > 0.9                                    # and drove before


def test_taking_over_wiping_the_lens_and_giving_back_lets_the_car_drive_on(sim_detector, world):
    """The film stops the car; the driver takes over (user mode: the guard lets go), drives 10 s by
    hand and gives the autopilot back. Wiped meanwhile, the car drives on; still dirty, it stops again."""
    import numpy as np
    from donkey_latref.evaluation.corruptions import random_lens
    logging.getLogger("donkeycar").setLevel(logging.WARNING)
    start = int(world.track.length * (SEED % 7) / 7.0)
    runs = {}
    for wiped in (True, False):
        runs[wiped] = drive_loop(sim_detector, layout=LAYOUT, seed=SEED, frames=700, guard="stop", start=start,
                                 world=world, lens=random_lens("plastic", 0), lens_at=150,
                                 lens_off_at=250 if wiped else None, modes=[(250, "user"), (450, "local")])
    for res in runs.values():
        assert res.guard[150:250].any() and not res.guard[250:450].any()     # stopped; the driver has it
        assert (res.speed[300:450] > 0.2).all()                               # and drives by hand
    assert not runs[True].guard[450:].any() and (runs[True].speed[500:] > 0.2).all()
    assert runs[False].guard[450:].any() and np.median(runs[False].speed[500:]) < 0.05
