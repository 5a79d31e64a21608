"""A human-like expert at the joystick, and the crashes such a human has.

The expert is pure pursuit on the centreline plus what makes a human record
imperfect: a reaction delay, a slowly wandering idea of "the middle",
steering jitter, now and then a late over-correction, and slowing in turns.

A crash (``start_crash``) is the bad driving the paper's wall-hit data holds:
veer out of the lane into a barrier, keep pushing and saw at the wheel for a
moment, reverse out, and swing back to the centreline. The actions recorded
during a crash are exactly those actions; the last phase (steering back to
the line) is a good demonstration of a recovery, the others are not.

A late-reacting driver (``start_lag``) is the same expert whose steering reaches
the car ``lag`` frames late (a laggy radio link, a slow human): the car drives
with, and the tub records, the steering meant for what the camera showed then.
"""
import math
from collections import deque

import numpy as np


class _OU(object):
    """Ornstein-Uhlenbeck noise: smooth random drift with std ``sigma`` and time constant ``tau``."""

    def __init__(self, rng, sigma, tau, dt):
        self.rng, self.sigma, self.a = rng, sigma, math.exp(-dt / tau)
        self.x = 0.0

    def __call__(self):
        self.x = self.a * self.x + self.sigma * math.sqrt(1 - self.a ** 2) * self.rng.standard_normal()
        return self.x


class ExpertDriver(object):
    """Drives a :class:`~donkey_latref.evaluation.sim.car.Car` round its track.

    Args:
        seed: all of the driver's randomness.
        cruise: throttle on the straights (0.4 = about 1.2 m/s).
        skill: 1 = tidy expert, larger = sloppier (scales all noise).
        dt: control period (s).
    """

    def __init__(self, seed=0, cruise=0.40, skill=1.0, dt=0.05):
        self.rng = np.random.default_rng([int(seed), 5150])
        self.cruise = float(cruise)
        self.skill = float(skill)
        self.dt = float(dt)
        self._wander = _OU(self.rng, 0.045 * skill, 4.0, dt)      # where the human thinks the middle is
        self._jitter = _OU(self.rng, 0.035 * skill, 0.3, dt)      # thumb on the stick
        self._gas = _OU(self.rng, 0.03 * skill, 1.5, dt)
        self._delay = deque([0.0] * 2, maxlen=2)                   # ~100 ms reaction time
        self._kick, self._kick_left = 0.0, 0
        self.crash = None
        self._lagged = None          # the steering still on its way to the car, during a lag stretch
        self.intended = 0.0

    # -- normal driving ---------------------------------------------------
    def pursue(self, car, offset=0.0, lookahead=None, gain=1.0):
        """Pure-pursuit steering angle ([-1, 1], donkeycar sign) towards ``offset`` m left of the centre."""
        track = car.track
        s, _, _ = track.locate(car.x, car.y)
        ld = lookahead if lookahead is not None else 0.45 + 0.30 * abs(car.v)
        tx, ty, th = track.point_at(s + ld)
        tx -= offset * math.sin(th)
        ty += offset * math.cos(th)
        dx, dy = tx - car.x, ty - car.y
        alpha = math.atan2(dy, dx) - car.yaw
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        dist = max(math.hypot(dx, dy), 1e-3)
        delta = math.atan2(2.0 * car.spec.wheelbase * math.sin(alpha), dist) * gain
        return -delta / math.radians(car.spec.max_steer_deg)

    def act(self, car):
        """(angle, throttle) for the car's current state."""
        if self.crash is not None:
            out = self.crash.act(car, self)
            if out is not None:
                return out
            self.crash = None
        # a driver who knows the car answers late looks further ahead and eases off the gas
        late = 0.0 if self._lagged is None else self.dt * (self._lagged.maxlen - 1)
        angle = self.pursue(car, offset=self._wander(),
                            lookahead=0.45 + (0.30 + late) * abs(car.v) if late else None) + self._jitter()
        if self._kick_left > 0:
            angle += self._kick
            self._kick_left -= 1
        elif self.rng.random() < self.dt / 12.0 * self.skill:    # a late, too-big correction every ~12 s
            self._kick = self.rng.choice([-1, 1]) * self.rng.uniform(0.15, 0.35) * self.skill
            self._kick_left = int(self.rng.integers(3, 8))
        self._delay.append(angle)
        angle = self._delay[0]
        s, _, _ = car.track.locate(car.x, car.y)
        k = np.abs(car.track.curvature[[int((s + d) / 0.02) % car.track.n for d in (0.3, 0.8)]]).max()
        throttle = self.cruise * (1.0 - 0.35 * min(1.0, k * 0.9)) * (1.0 - 0.3 * min(1.0, late)) + self._gas()
        self.intended = angle          # what the driver means for this frame, before any lag
        if self._lagged is not None:
            self._lagged.append(angle)
            angle = self._lagged[0]
        return float(np.clip(angle, -1, 1)), float(np.clip(throttle, -1, 1))

    # -- a late-reacting driver ---------------------------------------------
    def start_lag(self, frames):
        """From now on the steering reaches the car ``frames`` frames (1/20 s each) late."""
        lag = max(int(frames), 1)
        self._lagged = deque([self._delay[-1]] * lag, maxlen=lag + 1)

    def stop_lag(self):
        """Steering on time again (what was still on its way is dropped)."""
        self._lagged = None

    @property
    def lagging(self):
        return self._lagged is not None

    # -- crashes -----------------------------------------------------------
    def start_crash(self, target_frames=60):
        """Begin a crash into a barrier; ``act`` drives it until the car is back on the line."""
        self.crash = Crash(self.rng, target_frames, self.dt)

    @property
    def crashing(self):
        return self.crash is not None


def veer_into_barrier(driver, car, side, veer_angle):
    """A crash's veer: (angle, throttle) pursuing a line beyond the barrier on ``side`` (-1 right,
    +1 left), leaning ``veer_angle`` into it."""
    steer_to_wall = -side * veer_angle                                # angle < 0 turns left
    a = driver.pursue(car, offset=side * (car.track.barrier_offset + 0.3), lookahead=0.6)
    return float(np.clip(a + 0.3 * steer_to_wall, -1, 1)), 0.42


def push_on(rng, frame, saw):
    """At the barrier with the gas on, sawing at the wheel (a new wheel on every 6th ``frame``):
    (saw, angle, throttle)."""
    if frame % 6 == 1:
        saw = float(rng.uniform(-1, 1))
    return saw, float(np.clip(saw, -1, 1)), float(rng.uniform(0.25, 0.55))


class Crash(object):
    """One crash episode: veer -> hit and push -> reverse -> recover.

    ``phase`` tells where it is (``PHASES``); ``frames`` counts its frames and
    ``bad_frames`` those of veer, push and reverse - what the recorder labels as
    the wall hit (the recovery is a good demonstration). The push lasts until
    ``bad_frames`` leaves just enough of ``target_frames`` to back out.
    """

    PHASES = ("veer", "push", "reverse", "recover")
    BAD_PHASES = ("veer", "push", "reverse")

    MAX_OUT = 88       # frames out of the lane; with the way back a crash is over within ~5 s

    def __init__(self, rng, target_frames, dt):
        self.rng = rng
        self.side = float(rng.choice([-1.0, 1.0]))                # -1 = right barrier, +1 = left
        self.phase = "veer"
        self.frames = 0
        self.out_frames = 0          # frames since the car first left the lane
        self.bad_frames = 0          # frames of veer, push and reverse
        self._in_phase = 0
        self.target = min(max(int(target_frames), 30), self.MAX_OUT)
        self.reverse_frames = int(rng.integers(14, 30))
        self.veer_angle = rng.uniform(0.45, 0.9)
        self._saw = 0.0

    def _next(self, phase):
        self.phase, self._in_phase = phase, 0

    def act(self, car, driver):
        """(angle, throttle), or None when the episode is over."""
        self.frames += 1
        self._in_phase += 1
        track = car.track
        _, cte, th = track.locate(car.x, car.y)
        if self.out_frames or car.contact or abs(cte) > track.half_width:
            self.out_frames += 1
        out = self._act(car, driver, track, cte, th)
        if out is not None and self.phase in self.BAD_PHASES:
            self.bad_frames += 1
        return out

    def _act(self, car, driver, track, cte, th):
        steer_to_wall = -self.side * self.veer_angle                 # angle < 0 turns left
        if self.phase == "veer":
            if car.contact:
                self._next("push")
            elif self._in_phase > 60:                               # never reached it: give up
                self._next("recover")
            else:
                return veer_into_barrier(driver, car, self.side, self.veer_angle)
        if self.phase == "push":
            # leave time to back out, but push for at least 0.4 s
            if self.bad_frames >= self.target - self.reverse_frames and self._in_phase >= 8:
                self._next("reverse")
            else:                                                  # stuck: gas on, sawing at the wheel
                self._saw, angle, throttle = push_on(self.rng, self._in_phase, self._saw)
                return angle, throttle
        if self.phase == "reverse":
            heading_err = (car.yaw - th + math.pi) % (2 * math.pi) - math.pi
            if self._in_phase > self.reverse_frames or self.out_frames >= self.MAX_OUT - 6 or (
                    abs(cte) < track.half_width - 0.1 and abs(heading_err) < 0.5 and self._in_phase > 6):
                self._next("recover")
            else:   # reversing with the wheel towards the wall swings the nose away from it
                return float(np.clip(steer_to_wall * 1.1, -1, 1)), -0.55
        if self.phase == "recover":
            heading_err = (car.yaw - th + math.pi) % (2 * math.pi) - math.pi
            if abs(cte) < 0.10 and abs(heading_err) < 0.25:
                return None
            if self._in_phase > 45:
                return None
            return float(np.clip(driver.pursue(car, lookahead=0.5, gain=1.3), -1, 1)), 0.35
        return None
