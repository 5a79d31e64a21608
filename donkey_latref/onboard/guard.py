"""AnomalyGuard: slow down or stop the autopilot while the detector says the view is obstructed.

A pilot that drives on a frame it has never seen (a wall close-up, plastic
over the lens, raindrops) steers at random. Under autopilot, once the detector
has tagged ``trigger_frames`` consecutive frames anomalous, the guard caps the
throttle to +-``max_throttle`` (mode "cap") or sets it to 0 (mode "stop"),
until ``clear_frames`` consecutive frames are tagged normal again. An unknown
tag (None: no frame, detector failure, warm-up) neither triggers nor clears:
the guard keeps its state. In user mode the guard is off and resets. While
engaged, a throttle that is not a finite number (NaN, a string from a
misbehaving part) becomes 0: the guard never lets through what it cannot cap
(None, no throttle at all, is passed on as it came).

A car stuck against a wall under autopilot shows its view standing while it is driven: the
detector records ``latref/rule`` "stuck" but does not tag it (the guard changes the throttle that
rule reads). With ``hold_stuck``, in mode ``local`` (the pilot has the throttle), once the car has
driven (``ARM_FRAMES`` frames in a row without any rule), ``trigger_frames`` consecutive stuck
frames hold the guard: throttle 0 in either mode until the driver takes the throttle (user or
``local_angle`` mode). Released, the car would push again, and the rule, which needs a driven
throttle, cannot say it is free. A car held at the start line, one on a bench
stand, or one slow to set off is stuck before it has moved: never held.

Memory keys: inputs ``user/mode``, ``throttle``, ``latref/anomaly`` and, optionally, ``latref/rule``;
outputs ``throttle``, ``latref/guard`` (True while engaged).

Python 3.6-safe; no numpy needed.
"""
import logging

logger = logging.getLogger(__name__)

MODES = ("cap", "stop")
#: the physical rules (``latref/rule``) that hold the guard until the driver takes over
HOLDING_RULES = ("stuck",)
#: frames in a row without any rule, under the autopilot, before a hold may arm: two seconds at 20 Hz.
#: The detector reports no rule while it counts towards one (a still view's first second), so a car
#: on a bench stand or held at the start line shows about 25 rule-free frames before "stuck".
ARM_FRAMES = 40


def _finite(value):
    """``value`` as a finite float, None when it is not one (bools are not throttles)."""
    if isinstance(value, bool):
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if number == number and abs(number) != float("inf") else None


class AnomalyGuard(object):
    """donkeycar part: throttle limiter driven by ``latref/anomaly``.

    Args:
        mode: "cap" (limit |throttle| to ``max_throttle``) or "stop" (throttle 0).
        trigger_frames: K consecutive anomalous frames that engage the guard.
        clear_frames: consecutive normal frames that release it (default K).
        max_throttle: the cap in mode "cap".
        warn_unknown_frames: warn once when the autopilot has run this many
            frames without a single tag (a guard without a working detector): 15 s at 20 Hz, three
            of the detector's windows, so a healthy one's first tag (a full window; twice that many
            loops on a 40 Hz loop judged every other frame) and a camera's warm-up do not warn. The
            template passes three times the loops to the detector's first tag where that is more
            (a faster loop, a longer window).
        hold_stuck: in mode ``local``, once the car has driven (``ARM_FRAMES``), ``trigger_frames``
            consecutive frames of a rule in ``HOLDING_RULES`` hold it at throttle 0 until the driver
            has the throttle (user or ``local_angle`` mode; the rule arrives as a fourth input;
            without it nothing changes).
    """

    def __init__(self, mode="cap", trigger_frames=5, clear_frames=None, max_throttle=0.1,
                 warn_unknown_frames=300, hold_stuck=True):
        if mode not in MODES:
            raise ValueError("guard mode must be one of %s, got %r" % (", ".join(MODES), mode))
        if int(trigger_frames) < 1:
            raise ValueError("guard trigger_frames must be >= 1, got %r" % (trigger_frames,))
        if clear_frames is not None and int(clear_frames) < 1:
            raise ValueError("guard clear_frames must be >= 1 (or None: trigger_frames), got %r" % (clear_frames,))
        cap = _finite(max_throttle)
        if cap is None or not 0.0 <= cap <= 1.0:
            raise ValueError("guard max_throttle must be a number in 0..1, got %r" % (max_throttle,))
        self.mode = mode
        self.trigger_frames = int(trigger_frames)
        self.clear_frames = int(clear_frames) if clear_frames is not None else self.trigger_frames
        self.max_throttle = cap
        self.warn_unknown_frames = int(warn_unknown_frames)
        self.hold_stuck = bool(hold_stuck)
        self.held = False          # engaged by a holding rule: only user mode releases it
        self._stuck = 0
        self._moved = 0            # frames in a row without a rule in mode local
        self._armed = False        # the car has driven (ARM_FRAMES of them) since the autopilot was given
        self.engaged = False
        self._bad = 0
        self._good = 0
        self._unknown = 0
        self._warned = False
        self._said = set()
        self.engagements = 0

    def run(self, mode, throttle, anomaly, rule=None):
        """(user/mode, throttle, latref/anomaly[, latref/rule]) -> (throttle, latref/guard)."""
        try:
            return self._run(mode, throttle, anomaly, rule)
        except Exception as exc:  # never kill the drive loop: engaged, stop; else pass the throttle through
            self._say_once(type(exc).__name__, "guard error (%s); %s" % (
                exc, "throttle 0" if self.engaged else "throttle passed through"))
            return (0.0, True) if self.engaged else (throttle, None)

    def _hold(self, mode, rule):
        """Count the frames of a holding rule in a row; hold at ``trigger_frames``, once the car has
        driven. None (no result) neither counts nor breaks the run; a mode other than local starts over."""
        if mode != "local":
            self._stuck = self._moved = 0
            self._armed = False
            return
        if rule is None or not self.hold_stuck:
            return
        self._moved = self._moved + 1 if not rule else 0
        self._armed = self._armed or self._moved >= ARM_FRAMES
        self._stuck = self._stuck + 1 if rule in HOLDING_RULES else 0
        if self._stuck >= self.trigger_frames and self._armed:
            self.held = True
            if not self.engaged:
                self.engagements += 1
            self.engaged = True
            logger.warning("latref: the car has been %s for %d frames under autopilot: guard holding the car "
                           "(throttle 0) until the driver takes over", rule, self._stuck)

    @staticmethod
    def _holding(throttle):
        """A held car's outputs: throttle 0 in either mode (None, no throttle at all, stays None)."""
        return (0.0 if throttle is not None else None), True

    def _run(self, mode, throttle, anomaly, rule=None):
        if self.held:
            if mode in (None, "local"):                               # only the driver frees a held car
                return self._holding(throttle)
            logger.info("latref: the driver has the throttle (%s): guard released the car it held", mode)
            self._reset()
        if mode is None or mode == "user":
            self._reset()
            return throttle, False
        self._hold(mode, rule)
        if self.held:
            return self._holding(throttle)
        if anomaly is None:
            self._unknown += 1
            if self._unknown >= self.warn_unknown_frames and not self._warned:
                self._warned = True
                logger.warning("latref: guard has had no detector tag for %d autopilot frames; it cannot act "
                               "(is LATREF_MODEL_PATH set and the detector working?)", self._unknown)
        elif anomaly:
            self._unknown = 0
            self._bad += 1
            self._good = 0
            if not self.engaged and self._bad >= self.trigger_frames:
                self.engaged = True
                self.engagements += 1
                logger.warning("latref: camera view anomalous for %d frames under autopilot: guard engaged (%s)",
                               self._bad, self.mode)
        else:
            self._unknown = 0
            self._good += 1
            self._bad = 0
            if self.engaged and self._good >= self.clear_frames:
                self.engaged = False
                logger.info("latref: camera view clear for %d frames: guard released", self._good)
        if not self.engaged or throttle is None:
            return throttle, self.engaged
        if self.mode == "stop":
            return 0.0, True
        value = _finite(throttle)
        if value is None:                 # NaN, a string, a list: nothing to cap, so nothing goes through
            self._say_once(type(throttle).__name__, "guard engaged with a throttle of %r, not a number: throttle 0"
                           % (throttle,))
            return 0.0, True
        return max(-self.max_throttle, min(self.max_throttle, value)), True

    def _say_once(self, kind, message):
        """Warn once per kind (a value's type, an error's class): a part that sends a new string each
        frame must not log every frame, nor grow the set."""
        if kind not in self._said:
            self._said.add(kind)
            logger.warning("latref: %s", message)

    def _reset(self):
        self.engaged = self.held = False
        self._bad = self._good = self._unknown = self._stuck = self._moved = 0
        self._armed = False

    def shutdown(self):
        if self.engagements:
            logger.info("latref: guard engaged %d time(s) this drive", self.engagements)
