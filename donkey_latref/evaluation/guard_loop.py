"""The car's guard in a closed loop: the template's parts on a donkeycar Vehicle, in the simulator.

The guard acts on the throttle the detector's rules read (its stuck hold most of all), so only a loop
in which the guard's throttle moves the car shows what it does: whether it stops a car pinned on a
wall or driving with a covered lens, how soon, and whether it ever stops a car that drives well. Here the template's own ``latref_parts`` (detector with
``latref/rule``, guard) and ``DriveMode`` run on a real ``Vehicle`` between a simulated camera and a
simulated drive train, in the template's order and on its memory keys, under the autopilot (mode
``local``).

    res = drive_loop("detector.onnx", seed=3, frames=600, wall_at=200)   # a pilot that drives into a wall
    res.summary()    # first contact, first held frame, frames pushing against the wall, holds

The pilot cheats (it reads the simulated car): the expert for ``wall_at`` frames, then it turns into
the barrier and keeps pushing with the gas on, sawing at the wheel, as a pilot does that never learnt
a wall. ``wall_at=None`` drives the expert all the way: any hold is a false one, unless ``lens`` is
put on the camera (film, drops) from loop ``lens_at``: the guard should stop the car soon after.
"""
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from donkey_latref.errors import LatrefError

TEMPLATES = Path(__file__).resolve().parent.parent / "templates"


def template_module():
    """The car template ``latref.py`` as a module (what ``donkey createcar --template latref`` copies)."""
    import importlib
    return importlib.import_module("donkey_latref.templates.latref")


def template_config(**overrides):
    """The template's ``cfg_latref.py`` as donkeycar loads it, with ``overrides`` (LATREF_* keys)."""
    from donkeycar.config import Config
    cfg = Config()
    cfg.from_pyfile(str(TEMPLATES / "cfg_latref.py"))
    for key, value in overrides.items():
        setattr(cfg, key, value)
    return cfg


class Controller(object):
    """The web controller: ``user/mode`` from ``modes`` ([(from_loop, mode), ...], "local" before the
    first), and the user's controls: the expert's hands on the car in user mode, nothing otherwise."""

    def __init__(self, sim, modes=None, seed=0):
        from donkey_latref.evaluation.sim.driver import ExpertDriver
        self.sim = sim
        self.modes = sorted(modes or [])
        self.driver = ExpertDriver(seed=seed + 1)
        self.loops = 0

    def run(self):
        loop, self.loops = self.loops, self.loops + 1          # 0-based, as the drive train's log
        mode = "local"
        for first, m in self.modes:
            if loop >= first:
                mode = m
        if mode == "user":
            angle, throttle = self.driver.act(self.sim.car)
            return mode, angle, throttle
        return mode, 0.0, 0.0


class SimCamera(object):
    """``cam/image_array``: the simulator's current frame."""

    def __init__(self, sim):
        self.sim = sim

    def run(self):
        return self.sim.frame


class WallPilot(object):
    """The expert, then (from frame ``wall_at``) into the barrier and pushing on with the gas on."""

    def __init__(self, sim, seed=0, wall_at=None):
        from donkey_latref.evaluation.sim.driver import ExpertDriver
        self.sim, self.wall_at = sim, wall_at
        self.driver = ExpertDriver(seed=seed)
        self.rng = np.random.default_rng([int(seed), 4242])
        self.side = float(self.rng.choice([-1.0, 1.0]))
        self.frames = 0
        self.touched = False
        self._saw = 0.0

    def run(self, image):
        from donkey_latref.evaluation.sim.driver import push_on, veer_into_barrier
        self.frames += 1
        car = self.sim.car
        if self.wall_at is None or self.frames <= self.wall_at:
            return self.driver.act(car)
        self.touched = self.touched or car.contact
        if not self.touched:                             # turn at the barrier, as the recorder's crash veers
            return veer_into_barrier(self.driver, car, self.side, 0.7)
        self._saw, angle, throttle = push_on(self.rng, self.frames, self._saw)   # and push, as it does
        return angle, throttle


class SimDrivetrain(object):
    """The drive train: steps the simulator with the loop's (angle, throttle) and keeps the log; puts
    ``lens`` (a corruption with ``apply(frame, t)``) on the camera from loop ``lens_at`` on."""

    def __init__(self, sim, lens=None, lens_at=None, lens_off_at=None):
        self.sim = sim
        self.lens, self.lens_at, self.lens_off_at = lens, lens_at, lens_off_at
        self.log = []

    def run(self, angle, throttle, rule, guard, anomaly):
        angle = 0.0 if angle is None else float(angle)
        throttle = 0.0 if throttle is None else float(throttle)
        if self.lens is not None and len(self.log) + 1 == self.lens_at:
            self.sim.set_lens(self.lens)              # the next frame is the first one through it
        if self.lens_off_at is not None and len(self.log) + 1 == self.lens_off_at:
            self.sim.set_lens(None)                   # wiped clean
        self.sim.step(angle, throttle)
        self.log.append((throttle, bool(self.sim.car.contact), float(self.sim.car.v), rule or "", bool(guard),
                         anomaly))


@dataclass
class LoopResult:
    """One closed-loop drive, a row per loop: what reached the motor and what the car did."""
    wall_at: object
    throttle: np.ndarray = field(repr=False)     # the throttle the drive train got
    contact: np.ndarray = field(repr=False)      # the car touches a barrier
    speed: np.ndarray = field(repr=False)        # m/s
    rule: list = field(repr=False)               # latref/rule per loop ("" none)
    guard: np.ndarray = field(repr=False)        # latref/guard per loop
    anomaly: list = field(repr=False)            # latref/anomaly per loop (None: no tag yet)
    lens_at: object = None                       # the first loop whose frame came through the lens corruption
    held: bool = False                           # the guard ended holding the car on the stuck rule
    deadband: float = 0.06                       # the simulated motor's: a throttle below it does not push

    def summary(self):
        """First contact, first guarded loop (overall, and from the first contact on), whether the guard
        engaged before any contact, and the loops pushing against the wall (contact, forward throttle
        beyond the motor's dead band) after the first contact; -1 where none."""
        n = len(self.throttle)
        touch = np.flatnonzero(self.contact)
        first_contact = int(touch[0]) if len(touch) else -1
        guarded = np.flatnonzero(self.guard)
        pushing = self.contact & (self.throttle > self.deadband)
        after = pushing[first_contact:] if first_contact >= 0 else pushing[:0]
        stuck = np.flatnonzero([r == "stuck" for r in self.rule])
        on_wall = guarded[guarded >= first_contact] if first_contact >= 0 else guarded[:0]
        lensed = guarded[guarded >= self.lens_at] if self.lens_at is not None else guarded[:0]
        return {"loops": n, "wall_at": self.wall_at, "first_contact": first_contact, "lens_at": self.lens_at,
                "first_guarded_on_lens": int(lensed[0]) if len(lensed) else -1,
                "first_stuck": int(stuck[0]) if len(stuck) else -1,
                "first_guarded": int(guarded[0]) if len(guarded) else -1, "held": self.held,
                # a guard engaged before the car touched anything stopped a car that drove well
                "guarded_before_contact": bool(len(guarded) and (first_contact < 0 or guarded[0] < first_contact)),
                "first_guarded_on_wall": int(on_wall[0]) if len(on_wall) else -1,
                "guarded_loops": int(self.guard.sum()),
                "pushing_loops": int(after.sum()),
                "pushing_s": float(after.sum()) / 20.0}


def drive_loop(model_path, layout="bean", seed=0, frames=600, wall_at=None, guard="stop", start=None,
               world=None, settings=None, lens=None, lens_at=None, lens_off_at=None, modes=None):
    """Drive ``frames`` loops of the template car (detector + DriveMode + guard) in the simulator.

    Args:
        model_path: the detector .onnx from ``latref export`` (fitted on a tub of this track).
        layout, seed: the simulated world, and the pilot's noise.
        frames: loops to run (20 per simulated second).
        wall_at: the autopilot loop (the pilot runs in no other) from which the pilot drives into the
            barrier (None: the expert throughout).
        guard: ``LATREF_GUARD_MODE`` ("stop", "cap" or "off": no guard, the pilot pushes on).
        start: arc length (m) the car starts at (default: a seventh of the track per seed).
        world: an already built simulator World.
        settings: other config keys ({"LATREF_MIN_FRAMES": 50, ...}), as a car's myconfig.py sets them.
        lens, lens_at: a lens corruption (``corruptions.random_lens("plastic", seed)``, ...) on the
            camera from loop ``lens_at`` on (wiped off at loop ``lens_off_at``, where given).
        modes: [(from_loop, user/mode), ...]: the driver taking over ("user": the expert drives by
            hand) and giving the autopilot back ("local"); "local" throughout by default.
    Returns:
        A :class:`LoopResult`.
    """
    import donkeycar as dk
    from donkey_latref.evaluation.sim.simulator import Simulator
    if int(frames) < 1:
        raise LatrefError("frames must be >= 1, got %r" % (frames,))
    if (lens is None) != (lens_at is None) or (lens_at is not None and int(lens_at) < 1):
        raise LatrefError("lens and lens_at (a loop >= 1) go together")
    manage = template_module()
    keys = {"LATREF_GUARD_MODE": guard, "LATREF_LOOP_HZ": 20, "LATREF_PROVIDERS": ["CPUExecutionProvider"]}
    keys.update(settings or {})
    keys["LATREF_MODEL_PATH"], keys["LATREF_PILOT_PATH"] = str(model_path), ""   # the pilot is the script's
    cfg = template_config(**keys)
    detector, _, guard_part = manage.latref_parts(cfg)
    sim = Simulator(layout=layout, seed=seed, world=world)
    sim.reset(s=sim.track.length * (seed % 7) / 7.0 if start is None else float(start))
    drivetrain = SimDrivetrain(sim, lens, None if lens_at is None else int(lens_at), lens_off_at)
    car = dk.vehicle.Vehicle()
    car.add(Controller(sim, modes, seed), outputs=["user/mode", "user/angle", "user/throttle"])
    car.add(SimCamera(sim), outputs=["cam/image_array"])
    manage.add_decision(car, cfg, detector, WallPilot(sim, seed=seed, wall_at=wall_at), guard_part)
    car.add(drivetrain, inputs=["angle", "throttle", "latref/rule", "latref/guard", "latref/anomaly"])
    car.start(rate_hz=10000, max_loop_count=int(frames))
    if len(drivetrain.log) != int(frames):    # Vehicle.start prints a part's error and stops the loop
        raise LatrefError("the closed loop stopped after %d of %d loops (a part failed; see the traceback "
                          "above)" % (len(drivetrain.log), frames))
    if detector.failures:                     # the part never raises: it gives no result instead
        raise LatrefError("the detector gave no result on %d of %d loops" % (detector.failures, frames))
    throttle, contact, speed, rule, guarded, anomaly = zip(*drivetrain.log)
    return LoopResult(wall_at=wall_at, throttle=np.asarray(throttle), contact=np.asarray(contact),
                      speed=np.asarray(speed), rule=list(rule), guard=np.asarray(guarded), anomaly=list(anomaly),
                      lens_at=drivetrain.lens_at, held=bool(guard_part is not None and guard_part.held),
                      deadband=sim.car.spec.deadband)

