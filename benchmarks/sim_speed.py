"""How fast the simulator renders and records, on one core; and how well its expert drives.

    python benchmarks/sim_speed.py [--frames 2000] [--threads 1] [--laps 3]

Prints a table of frames per second for each stage: the forward camera alone,
camera + sensor + car + driver (one closed-loop step), the lens corruptions,
the overhead video, and whole recordings through donkeycar's Tub (JPEG and
catalog writes included). "wall" is elapsed time; "cpu" is this process's CPU
time, which is what to read on a machine shared with other jobs. OpenCV is
held to ``--threads`` threads (1 = one core, the target: >= 500 frames/s).
The second table drives the expert ``--laps`` laps of every layout (seeds
0-2) and gives its exact cross-track error (what an IL pilot is compared with).
"""
import argparse
import contextlib
import io
import logging
import os
import shutil
import tempfile
import time


def timed(fn, n):
    """(wall s, cpu s) for ``n`` calls of fn(i)."""
    w0, c0 = time.perf_counter(), time.process_time()
    for i in range(n):
        fn(i)
    return time.perf_counter() - w0, time.process_time() - c0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads (default 1: one core)")
    ap.add_argument("--layout", default="bean")
    ap.add_argument("--laps", type=int, default=3, help="expert laps per layout and seed (0: skip)")
    args = ap.parse_args()
    import cv2
    cv2.setNumThreads(args.threads)
    with contextlib.redirect_stdout(io.StringIO()):
        __import__("donkeycar")           # prints its banner on import: get it out of the way
    logging.getLogger("donkeycar").setLevel(logging.WARNING)
    from donkey_latref.evaluation.corruptions import PlasticFilm, Raindrops
    from donkey_latref.evaluation.sim import ExpertDriver, Simulator, World
    from donkey_latref.evaluation.sim.overhead import OverheadCamera
    from donkey_latref.evaluation.sim.recorder import record_session

    n = args.frames
    rows = []
    w0, c0 = time.perf_counter(), time.process_time()
    world = World(args.layout, seed=0)
    rows.append(("build the world (textures, atlas)", 1, time.perf_counter() - w0, time.process_time() - c0))
    sim = Simulator(world=world, seed=0)
    driver = ExpertDriver(seed=0)
    poses = []
    for _ in range(n):                        # a real drive, so the views are the ones recorded
        sim.step(*driver.act(sim.car), render=False)
        poses.append(sim.pose)
    cam = sim.camera
    rows.append(("forward camera render", n) + timed(lambda i: cam.render(poses[i].x, poses[i].y, poses[i].yaw), n))
    sim.reset()
    driver = ExpertDriver(seed=0)
    rows.append(("closed-loop step: driver + car + render + sensor", n)
                + timed(lambda i: sim.step(*driver.act(sim.car)), n))
    rows.append(("closed-loop step without the camera", n)
                + timed(lambda i: sim.step(*driver.act(sim.car), render=False), n))
    frame = sim.render()
    film, rain = PlasticFilm(0.6, seed=1), Raindrops(seed=1)
    m = max(n // 4, 50)
    rows.append(("plastic film on a frame", m) + timed(lambda i: film.apply(frame, i), m))
    rows.append(("raindrops on a frame", m) + timed(lambda i: rain.apply(frame, i), m))
    over = OverheadCamera(world)
    tmp = tempfile.mkdtemp(prefix="sim_speed_")
    try:
        over.open(os.path.join(tmp, "o.mp4"))
        rows.append(("overhead video frame (640x480 mp4v)", m) + timed(lambda i: over.write(poses[i], sim.car.spec), m))
        over.close()
        for corruption in ("none", "mixed"):
            out = os.path.join(tmp, corruption)
            w0, c0 = time.perf_counter(), time.process_time()
            record_session(out, n, corruption, seed=0, layout=args.layout)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            rows.append(("record a tub, corruption=%s (incl. world build)" % corruption, n, wall, cpu))
            rows.append(("  the same, world build subtracted (steady state)", n,
                         wall - rows[0][2], cpu - rows[0][3]))
            shutil.rmtree(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print("sim speed: %d frames, 160x120, layout %s, OpenCV threads %d, load avg %.1f"
          % (n, args.layout, args.threads, os.getloadavg()[0]))
    print()
    print("| stage | n | wall s | frames/s (wall) | frames/s (cpu) |")
    print("|---|---|---|---|---|")
    for name, count, wall, cpu in rows:
        if count == 1:
            print("| %s | - | %.2f | - | - (%.2f s cpu) |" % (name, wall, cpu))
        else:
            print("| %s | %d | %.2f | %.0f | %.0f |" % (name, count, wall, count / wall, count / max(cpu, 1e-9)))
    if args.laps > 0:
        expert_table(args.laps)


def expert_table(laps):
    """|CTE| of the expert over ``laps`` laps of each layout, seeds 0-2 (no camera needed)."""
    import numpy as np
    from donkey_latref.evaluation.sim import LAYOUTS, ExpertDriver, Simulator
    print()
    print("expert driver, %d laps per layout and seed (seeds 0-2), |CTE| in metres (lane half-width 0.35):" % laps)
    print()
    print("| layout | track m | mean speed m/s | mean abs CTE | p95 | max | wall contacts |")
    print("|---|---|---|---|---|---|---|")
    for layout in LAYOUTS:
        ctes, contacts, length, speed = [], 0, [], []
        for seed in range(3):
            sim, driver = Simulator(layout, seed=seed), ExpertDriver(seed=seed)
            while sim.info["lap"] < laps:
                _, _, cte = sim.step(*driver.act(sim.car), render=False)
                ctes.append(abs(cte))
                contacts += sim.info["wall_contact"]
            length.append(sim.track.length)
            speed.append(sim.info["progress_m"] / sim.time_s)
        c = np.array(ctes)
        print("| %s | %.1f | %.2f | %.3f | %.3f | %.3f | %d |" % (
            layout, np.mean(length), np.mean(speed), c.mean(), np.percentile(c, 95), c.max(), contacts))


if __name__ == "__main__":
    main()
