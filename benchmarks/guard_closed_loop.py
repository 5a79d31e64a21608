"""The guard in a closed loop: the template car in the simulator, driven into a wall and round clean laps.

    python benchmarks/guard_closed_loop.py --out runs/guard   # 6 minutes on 2 cores, and 3 to fit each world
    python benchmarks/guard_closed_loop.py --out runs/guard --set LATREF_MIN_FRAMES=50

Per simulated world (``--seeds``: each its own track, room and floor) the expert records a clean
session (``--frames`` records), ``latref fit`` (``--steps``) and ``latref export`` (int8) make the
car's detector, and the template's parts (``guard_loop.drive_loop``: detector with ``latref/rule``,
DriveMode, guard) drive under the autopilot on a donkeycar Vehicle:

* **wall**: from ``--drives`` points of the track the pilot drives 10 s, then turns into the barrier
  and keeps pushing, gas on and sawing at the wheel, for 20 s; the guard in ``stop``, ``cap`` and
  ``off``. Per guard: drives the guard stopped before the wall (a false engagement: such a drive
  never reaches it), drives it engaged on at the wall, those it held on the ``stuck`` rule (throttle
  0 until the driver takes over; in ``stop`` mode a wall's tags usually stop the car first, and a
  stopped car is not driven, so it is not ``stuck``), the median loops from first contact to the
  guard, and the seconds the car pushed against the barrier (contact with a forward throttle beyond
  the motor's dead band) after its first contact, median and most.
* **lens**: from ``--drives`` start points the expert drives with the guard on (``stop``), and after
  10 s a plastic film, sharp raindrops or out-of-focus drops (the simulator's own, one draw per
  start) cover the lens for the 15 s left: the drives the guard stopped within them, and the median
  and most loops from the first covered frame to the stop (a stop before the lens is a false one).
* **clean**: from ``--drives`` start points the expert drives 40 s with the guard on (``stop``): a
  guard engaged there is a false one (it stops a car that drives well), and the loop it engaged on.

Seen: the car's ``LATREF_MIN_FRAMES`` default (a full window) was chosen partly on the clean drives
of world 3 (at half a window the guard stopped 3 of its 8); no other constant was chosen on them.
"""
import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

GUARDS = ("stop", "cap", "off")
LENSES = ("plastic", "raindrop", "softdrop")


def detector_for(seed, out, frames, steps):
    """The exported detector of a clean ``frames``-record session of world ``seed`` (made once)."""
    name = "sim%d-%d-%d" % (seed, frames, steps)
    onnx = out / (name + ".onnx")
    if onnx.is_file():
        return onnx
    tub, model = out / name, out / (name + "-model")
    for cmd in (["sim", "record", "--out", str(tub), "--frames", str(frames), "--corruption", "none",
                 "--seed", str(seed), "--overwrite"],
                ["fit", str(tub), "--out", str(model), "--steps", str(steps), "--quiet"],
                ["export", str(model), "--out", str(onnx)]):
        subprocess.run([sys.executable, "-m", "donkey_latref"] + cmd, check=True, stdout=subprocess.DEVNULL)
    return onnx


def layout_of(onnx):
    """The track layout of the session ``onnx`` was fitted on (its session.json)."""
    import json
    with open(str(onnx.with_suffix("") / "latref" / "session.json")) as f:
        return json.load(f)["layout"]


def parse_settings(items):
    """KEY=VALUE pairs (VALUE a Python literal where it reads as one) -> dict."""
    import ast
    settings = {}
    for item in items or ():
        key, _, value = item.partition("=")
        try:
            settings[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            settings[key] = value
    return settings


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="folder for the sessions and detectors")
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 6, 9, 12], help="simulated worlds (their layouts: oval, hairpin, S-bends, bean)")
    ap.add_argument("--frames", type=int, default=4000, help="records of each clean session fitted on")
    ap.add_argument("--steps", type=int, default=800, help="CAE training updates")
    ap.add_argument("--drives", type=int, default=8, help="start points per world, for each kind of drive")
    ap.add_argument("--set", dest="settings", action="append", metavar="KEY=VALUE",
                    help="a config key for the car (LATREF_MIN_FRAMES=50); repeatable")
    args = ap.parse_args(argv)
    import logging
    logging.basicConfig(level=logging.ERROR)
    from donkey_latref.evaluation.corruptions import random_lens
    from donkey_latref.evaluation.guard_loop import drive_loop
    from donkey_latref.evaluation.sim.world import World
    settings = parse_settings(args.settings)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    wall_rows, lens_rows, clean_rows = [], [], []
    for seed in args.seeds:
        onnx = detector_for(seed, out, args.frames, args.steps)
        layout = layout_of(onnx)
        world = World(layout, seed)
        length = world.track.length
        points = [length * (k + 0.5) / args.drives for k in range(args.drives)]
        for guard in GUARDS:
            res = [drive_loop(onnx, layout=layout, seed=seed, frames=600, wall_at=200, guard=guard, start=s,
                              world=world, settings=settings).summary() for s in points]
            early = sum(1 for r in res if r["guarded_before_contact"])
            touched = [r for r in res if r["first_contact"] >= 0 and not r["guarded_before_contact"]]
            engaged = [r for r in touched if r["first_guarded_on_wall"] >= 0]
            reach = [r["first_guarded_on_wall"] - r["first_contact"] for r in engaged]
            push = [r["pushing_s"] for r in touched]
            wall_rows.append((seed, layout, guard, len(res), early, len(touched), len(engaged),
                              sum(1 for r in engaged if r["held"]),
                              int(np.median(reach)) if reach else -1,
                              float(np.median(push)) if push else float("nan"), max(push) if push else float("nan")))
        for kind in LENSES:
            res = [drive_loop(onnx, layout=layout, seed=seed, frames=500, guard="stop", start=s, world=world,
                              settings=settings, lens=random_lens(kind, 1000 * seed + k), lens_at=200).summary()
                   for k, s in enumerate(points)]
            early = sum(1 for r in res if 0 <= r["first_guarded"] < r["lens_at"])
            late = [r["first_guarded_on_lens"] - r["lens_at"] for r in res
                    if r["first_guarded_on_lens"] >= 0 and not 0 <= r["first_guarded"] < r["lens_at"]]
            lens_rows.append((seed, layout, kind, len(res), early, len(late),
                              int(np.median(late)) if late else -1, max(late) if late else -1))
        res = [drive_loop(onnx, layout=layout, seed=seed, frames=800, wall_at=None, guard="stop", start=s,
                          world=world, settings=settings).summary() for s in points]
        false = [r["first_guarded"] for r in res if r["first_guarded"] >= 0]
        clean_rows.append((seed, layout, len(res), len(false), sorted(false)))
        sys.stderr.write("world %d done (%.0f s)\n" % (seed, time.time() - t0))
    print("Settings: %s" % (settings or "the template's defaults"))
    print()
    print("| world | guard | wall drives | stopped before the wall (false) | reached the wall | guard engaged there | held on `stuck` | loops contact -> guard (median) | s pushing (median) | s pushing (most) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for seed, layout, guard, n, early, touched, engaged, held, reach, med, most in wall_rows:
        print("| %d (%s) | %s | %d | %d | %d | %d | %d | %s | %.1f | %.1f |" % (
            seed, layout, guard, n, early, touched, engaged, held, reach if reach >= 0 else "-", med, most))
    print()
    print("| world | on the lens | drives | stopped before it (false) | stopped within 15 s | loops to the stop (median) | (most) |")
    print("|---|---|---|---|---|---|---|")
    for seed, layout, kind, n, early, stopped, med, most in lens_rows:
        print("| %d (%s) | %s | %d | %d | %d | %s | %s |" % (seed, layout, kind, n, early, stopped,
                                                      med if med >= 0 else "-", most if most >= 0 else "-"))
    print()
    print("| world | clean drives (40 s) | guard engaged (false) | loop it engaged on |")
    print("|---|---|---|---|")
    for seed, layout, n, nfalse, loops in clean_rows:
        print("| %d (%s) | %d | %d | %s |" % (seed, layout, n, nfalse, ", ".join(map(str, loops)) or "-"))
    print()
    print("%.0f s" % (time.time() - t0))
    return 0


if __name__ == "__main__":
    sys.exit(main())
