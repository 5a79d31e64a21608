#!/usr/bin/env python3
# donkey-latref-template: latref.py (the car's manage.py; `latref install-template` replaces files with this line)
"""
Drive a donkey car that tags corrupted camera frames live (donkey-latref).

Camera -> controller -> [OnnxPilot] -> AnomalyDetector -> DriveMode ->
[AnomalyGuard] -> drive train -> TubWriter (records latref/pcc, latref/anomaly,
latref/rule, latref/guard). Every latref setting is a LATREF_* key of config.py.

Usage:
    manage.py drive [--js] [--myconfig=<filename>]

Options:
    -h --help               Show this screen.
    --js                    Use a physical joystick.
    --myconfig=<filename>   Config overrides file. [default: myconfig.py]
"""
import logging
import os
import sys

from docopt import docopt

import donkeycar as dk
from donkeycar.parts.datastore import TubHandler
from donkeycar.parts.tub_v2 import TubWriter

logger = logging.getLogger("latref.manage")


class PilotCondition(object):
    """True when the autopilot is in charge (any mode but 'user')."""

    def run(self, mode):
        return mode != "user"


class DriveMode(object):
    """Choose user or pilot controls by mode (as donkeycar's templates do)."""

    def __init__(self, ai_throttle_mult=1.0):
        self.ai_throttle_mult = ai_throttle_mult

    def run(self, mode, user_angle, user_throttle, pilot_angle, pilot_throttle):
        if mode == "user":
            return user_angle, user_throttle
        angle = pilot_angle if pilot_angle is not None else 0.0
        if mode == "local_angle":
            return angle, user_throttle
        return angle, pilot_throttle * self.ai_throttle_mult if pilot_throttle is not None else 0.0


class RecordingCondition(object):
    """Record when the controller says so; under autopilot only with RECORD_DURING_AI."""

    def __init__(self, record_during_ai):
        self.record_during_ai = record_during_ai

    def run(self, mode, recording):
        if mode is not None and mode != "user":
            return bool(self.record_during_ai)
        return bool(recording)


#: the numeric LATREF_* settings: (key, int or float, lowest allowed, None allowed)
NUMERIC_SETTINGS = (("LATREF_WINDOW", int, 0, True), ("LATREF_THRESHOLD", float, -1.0, True),
                    ("LATREF_MIN_FRAMES", int, 1, True), ("LATREF_THREADS", int, 0, False),
                    ("LATREF_PILOT_FIXED_THROTTLE", float, -1.0, False), ("LATREF_GUARD_FRAMES", int, 1, False),
                    ("LATREF_GUARD_CLEAR_FRAMES", int, 1, False), ("LATREF_GUARD_MAX_THROTTLE", float, 0.0, False),
                    ("LATREF_LOOP_HZ", float, 1.0, True))
#: the highest allowed, where there is one: a throttle is -1..1 (a typo of 3 for 0.3 is full throttle)
HIGHEST = {"LATREF_PILOT_FIXED_THROTTLE": 1.0, "LATREF_GUARD_MAX_THROTTLE": 1.0}
#: the other LATREF_* settings: (key, what it must be, its test); a wrong one would fail deep inside a
#: part with a line that names no key ("expected str, bytes or os.PathLike object, not int")
KIND_SETTINGS = (
    ("LATREF_MODEL_PATH", "a path (or '' for off)", lambda v: v is None or isinstance(v, (str, os.PathLike))),
    ("LATREF_PILOT_PATH", "a path (or '' for off)", lambda v: v is None or isinstance(v, (str, os.PathLike))),
    ("LATREF_THREADED", "True or False", lambda v: v in (True, False)),      # 0 and 1 too
    ("LATREF_GUARD_STUCK", "True or False", lambda v: v in (True, False)),
    ("LATREF_DECISION", "'pcc', 'fused' or None", lambda v: v in (None, "pcc", "fused")),
    ("LATREF_SIGNALS", "None or signal names ('pcc,sharpness' or a list of them)",
     lambda v: v is None or isinstance(v, str) or (isinstance(v, (list, tuple, set, frozenset))
                                                    and all(isinstance(x, str) for x in v))),
)


def check_settings(cfg):
    """Each numeric LATREF_* setting is a number of its kind within its bounds, and each other one of
    its kind (``KIND_SETTINGS``), or LatrefError naming the key: a line such as "invalid literal for
    int()" would not say which of config.py's settings is wrong."""
    from donkey_latref.errors import LatrefError
    for key, kind, lowest, none_ok in NUMERIC_SETTINGS:
        if not hasattr(cfg, key):
            continue                  # a car made by an older latref: the part's own default
        value = getattr(cfg, key)
        if value is None and none_ok:
            continue
        what = "a whole number" if kind is int else "a number"
        try:
            number = float(value) if not isinstance(value, bool) else None
        except (TypeError, ValueError):
            number = None
        if number is None or number != number or number in (float("inf"), float("-inf")) or (
                kind is int and number != int(number)):
            raise LatrefError("%s = %r in config.py is not %s%s" % (key, value, what, " (or None)" if none_ok else ""))
        if number < lowest:
            raise LatrefError("%s = %r in config.py must be at least %s" % (key, value, lowest))
        if key in HIGHEST and number > HIGHEST[key]:
            raise LatrefError("%s = %r in config.py must be at most %s" % (key, value, HIGHEST[key]))
        setattr(cfg, key, kind(number))
    for key, what, ok in KIND_SETTINGS:
        if hasattr(cfg, key) and not ok(getattr(cfg, key)):
            raise LatrefError("%s = %r in config.py is not %s" % (key, getattr(cfg, key), what))
    for key in ("LATREF_MODEL_PATH", "LATREF_PILOT_PATH"):
        if isinstance(getattr(cfg, key, None), os.PathLike):
            setattr(cfg, key, os.fspath(getattr(cfg, key)))      # a pathlib.Path in config.py: as text


def decision_setting(cfg):
    """LATREF_DECISION, or the LATREF_SIGNAL a config.py made by latref 0.1 sets (kept for one release,
    with a warning: the name read as the signal list LATREF_SIGNALS)."""
    decision = getattr(cfg, "LATREF_DECISION", None)
    old = getattr(cfg, "LATREF_SIGNAL", None)
    if old is not None:
        logger.warning("latref: LATREF_SIGNAL is now LATREF_DECISION; LATREF_SIGNAL goes in the next release")
        if decision is None:
            return old
    return decision


def latref_parts(cfg):
    """Build the latref parts from cfg; any bad setting stops here, before the car moves."""
    from donkey_latref.errors import LatrefError
    camera_size = (cfg.IMAGE_W, cfg.IMAGE_H, cfg.IMAGE_DEPTH)
    detector = pilot = guard = None
    try:
        check_settings(cfg)
        if cfg.LATREF_MODEL_PATH:
            from donkey_latref.onboard.detector import AnomalyDetector
            detector = AnomalyDetector(os.path.expanduser(cfg.LATREF_MODEL_PATH), window=cfg.LATREF_WINDOW or None,
                                       threshold=cfg.LATREF_THRESHOLD, decision=decision_setting(cfg),
                                       signals=getattr(cfg, "LATREF_SIGNALS", None),  # a car made by latref <= 0.1
                                       min_frames=cfg.LATREF_MIN_FRAMES,
                                       providers=cfg.LATREF_PROVIDERS, threads=cfg.LATREF_THREADS,
                                       camera_size=camera_size,
                                       loop_hz=getattr(cfg, "LATREF_LOOP_HZ", None) or "auto",  # None: measured
                                       report_rule=True)
            from donkey_latref.onboard.driving import loop_rate_warning
            rate_line = loop_rate_warning(getattr(cfg, "DRIVE_LOOP_HZ", None))
            if rate_line:
                logger.warning(rate_line)
        else:
            logger.info("latref: LATREF_MODEL_PATH is empty: detector off, latref fields recorded as None")
        if cfg.LATREF_PILOT_PATH:
            from donkey_latref.onboard.pilot import OnnxPilot
            pilot = OnnxPilot(os.path.expanduser(cfg.LATREF_PILOT_PATH), providers=cfg.LATREF_PROVIDERS,
                              threads=cfg.LATREF_THREADS, camera_size=camera_size,
                              fixed_throttle=cfg.LATREF_PILOT_FIXED_THROTTLE)
        if cfg.LATREF_GUARD_MODE not in (None, "", "off"):
            if detector is None:
                raise LatrefError("LATREF_GUARD_MODE = %r but LATREF_MODEL_PATH is empty: the guard needs the "
                                  "detector; set LATREF_MODEL_PATH or LATREF_GUARD_MODE = 'off'"
                                  % cfg.LATREF_GUARD_MODE)
            from donkey_latref.onboard.guard import AnomalyGuard
            from donkey_latref.onboard.driving import judge_every
            # the detector's first tag comes after min_frames judged frames, every m-th loop of a fast one:
            # the rate LATREF_LOOP_HZ fixes, else the one the car is asked to keep (the part measures it)
            rate = getattr(cfg, "LATREF_LOOP_HZ", None) or getattr(cfg, "DRIVE_LOOP_HZ", None)
            first_tag = detector.min_frames * judge_every(rate)
            guard = AnomalyGuard(mode=cfg.LATREF_GUARD_MODE, trigger_frames=cfg.LATREF_GUARD_FRAMES,
                                 clear_frames=cfg.LATREF_GUARD_CLEAR_FRAMES,
                                 max_throttle=cfg.LATREF_GUARD_MAX_THROTTLE,
                                 hold_stuck=getattr(cfg, "LATREF_GUARD_STUCK", True),   # a car made by latref <= 0.1
                                 warn_unknown_frames=max(300, 3 * first_tag))
    except (LatrefError, ValueError, TypeError) as exc:   # bad model or bad LATREF_* value: one line, no car
        sys.exit("latref: cannot start: %s" % exc)
    return detector, pilot, guard


def add_camera(car, cfg):
    if cfg.CAMERA_TYPE == "PICAM":
        from donkeycar.parts.camera import PiCamera
        cam = PiCamera(image_w=cfg.IMAGE_W, image_h=cfg.IMAGE_H, image_d=cfg.IMAGE_DEPTH,
                       vflip=cfg.CAMERA_VFLIP, hflip=cfg.CAMERA_HFLIP)
    elif cfg.CAMERA_TYPE == "WEBCAM":
        from donkeycar.parts.camera import Webcam
        cam = Webcam(image_w=cfg.IMAGE_W, image_h=cfg.IMAGE_H, image_d=cfg.IMAGE_DEPTH)
    elif cfg.CAMERA_TYPE == "CVCAM":
        from donkeycar.parts.cv import CvCam
        cam = CvCam(image_w=cfg.IMAGE_W, image_h=cfg.IMAGE_H, image_d=cfg.IMAGE_DEPTH)
    elif cfg.CAMERA_TYPE == "CSIC":
        from donkeycar.parts.camera import CSICamera
        cam = CSICamera(image_w=cfg.IMAGE_W, image_h=cfg.IMAGE_H, image_d=cfg.IMAGE_DEPTH,
                        framerate=cfg.CAMERA_FRAMERATE, gstreamer_flip=cfg.CSIC_CAM_GSTREAMER_FLIP_PARM)
    elif cfg.CAMERA_TYPE == "V4L":
        from donkeycar.parts.camera import V4LCamera
        cam = V4LCamera(image_w=cfg.IMAGE_W, image_h=cfg.IMAGE_H, image_d=cfg.IMAGE_DEPTH,
                        framerate=cfg.CAMERA_FRAMERATE)
    elif cfg.CAMERA_TYPE == "MOCK":
        from donkeycar.parts.camera import MockCamera
        cam = MockCamera(image_w=cfg.IMAGE_W, image_h=cfg.IMAGE_H, image_d=cfg.IMAGE_DEPTH)
    elif cfg.CAMERA_TYPE == "IMAGE_LIST":
        from donkeycar.parts.camera import ImageListCamera
        cam = ImageListCamera(path_mask=cfg.PATH_MASK)
    else:
        sys.exit("latref: cannot start: unknown CAMERA_TYPE %r "
                 "(PICAM|WEBCAM|CVCAM|CSIC|V4L|MOCK|IMAGE_LIST)" % cfg.CAMERA_TYPE)
    car.add(cam, outputs=["cam/image_array"], threaded=True)


def add_controller(car, cfg, use_joystick):
    if use_joystick or cfg.USE_JOYSTICK_AS_DEFAULT:
        from donkeycar.parts.controller import get_js_controller
        ctr = get_js_controller(cfg)
        if cfg.USE_NETWORKED_JS:
            from donkeycar.parts.controller import JoyStickSub
            network_js = JoyStickSub(cfg.NETWORK_JS_SERVER_IP)
            car.add(network_js, threaded=True)
            ctr.js = network_js
    else:
        from donkeycar.parts.controller import LocalWebController
        ctr = LocalWebController(port=cfg.WEB_CONTROL_PORT, mode=cfg.WEB_INIT_MODE)
    car.add(ctr, inputs=["cam/image_array"], outputs=["user/angle", "user/throttle", "user/mode", "recording"],
            threaded=True)


def add_drivetrain(car, cfg):
    if cfg.DRIVE_TRAIN_TYPE == "MOCK":
        return
    if cfg.DRIVE_TRAIN_TYPE != "SERVO_ESC":
        sys.exit("latref: cannot start: DRIVE_TRAIN_TYPE %r is not in this small template (SERVO_ESC|MOCK); "
                 "add the parts of donkeycar's complete template you need" % cfg.DRIVE_TRAIN_TYPE)
    from donkeycar.parts.actuator import PCA9685, PWMSteering, PWMThrottle
    steering = PWMSteering(controller=PCA9685(cfg.STEERING_CHANNEL, cfg.PCA9685_I2C_ADDR,
                                              busnum=cfg.PCA9685_I2C_BUSNUM),
                           left_pulse=cfg.STEERING_LEFT_PWM, right_pulse=cfg.STEERING_RIGHT_PWM)
    throttle = PWMThrottle(controller=PCA9685(cfg.THROTTLE_CHANNEL, cfg.PCA9685_I2C_ADDR,
                                              busnum=cfg.PCA9685_I2C_BUSNUM),
                           max_pulse=cfg.THROTTLE_FORWARD_PWM, zero_pulse=cfg.THROTTLE_STOPPED_PWM,
                           min_pulse=cfg.THROTTLE_REVERSE_PWM)
    car.add(steering, inputs=["angle"])
    car.add(throttle, inputs=["throttle"])


def add_decision(car, cfg, detector, pilot, guard):
    """Between the controller and the drive train: pilot, detector, DriveMode and guard, in this order
    (the simulator's closed loop, donkey_latref.evaluation.guard_loop, drives these same parts)."""
    car.add(PilotCondition(), inputs=["user/mode"], outputs=["run_pilot"])
    if pilot is not None:
        car.add(pilot, inputs=["cam/image_array"], outputs=["pilot/angle", "pilot/throttle"],
                run_condition="run_pilot")
    if detector is not None:
        # "throttle" here is the last loop's drive command (DriveMode runs after the detector): what
        # moved the car, user or pilot - the physical rules (stuck, reversing, not driving) read it;
        # "user/mode": the autopilot given back after user mode forgets the lens verdicts held meanwhile
        # "latref/rule": the physical rule that held (stuck, not driving, ...), recorded for donkey train's
        # filter; the guard holds a stuck car on it, and acts on latref/anomaly otherwise
        car.add(detector, inputs=["cam/image_array", "throttle", "user/mode"],
                outputs=["latref/pcc", "latref/anomaly", "latref/rule"], threaded=bool(cfg.LATREF_THREADED))
    car.add(DriveMode(cfg.AI_THROTTLE_MULT),
            inputs=["user/mode", "user/angle", "user/throttle", "pilot/angle", "pilot/throttle"],
            outputs=["angle", "throttle"])
    if guard is not None:
        # "latref/rule": a car stuck under autopilot holds the guard until the driver takes over
        car.add(guard, inputs=["user/mode", "throttle", "latref/anomaly", "latref/rule"],
                outputs=["throttle", "latref/guard"])


def drive(cfg, use_joystick=False):
    logger.info("PID: %d", os.getpid())
    detector, pilot, guard = latref_parts(cfg)   # first: a bad model stops here, before any thread starts
    car = dk.vehicle.Vehicle()
    add_camera(car, cfg)
    add_controller(car, cfg, use_joystick)
    add_decision(car, cfg, detector, pilot, guard)
    add_drivetrain(car, cfg)

    car.add(RecordingCondition(cfg.RECORD_DURING_AI), inputs=["user/mode", "recording"], outputs=["recording"])
    inputs = ["cam/image_array", "user/angle", "user/throttle", "user/mode",
              "latref/pcc", "latref/anomaly", "latref/rule", "latref/guard"]
    types = ["image_array", "float", "float", "str", "float", "boolean", "str", "boolean"]
    if cfg.RECORD_DURING_AI:
        inputs += ["pilot/angle", "pilot/throttle"]
        types += ["float", "float"]
    tub_path = TubHandler(path=cfg.DATA_PATH).create_tub_path() if cfg.AUTO_CREATE_NEW_TUB else cfg.DATA_PATH
    check_tub_fields(tub_path, inputs, types)
    metadata = ["latref_model_id:%s" % detector.model_id] if detector is not None and detector.model_id else []
    tub_writer = TubWriter(base_path=tub_path, inputs=inputs, types=types, metadata=metadata)
    car.add(tub_writer, inputs=inputs, outputs=["tub/num_records"], run_condition="recording")

    car.start(rate_hz=cfg.DRIVE_LOOP_HZ, max_loop_count=cfg.MAX_LOOPS)


def check_tub_fields(tub_path, inputs, types):
    """Stop in one line where ``tub_path`` already holds a tub recorded with other fields (a stock
    car's tub, or one recorded with RECORD_DURING_AI the other way): donkeycar would refuse to append
    to it with an AssertionError and a traceback."""
    import json
    manifest = os.path.join(os.path.expanduser(str(tub_path)), "manifest.json")
    if not os.path.isfile(manifest):
        return
    try:
        with open(manifest) as f:
            stored_inputs, stored_types = json.loads(f.readline()), json.loads(f.readline())
    except (OSError, ValueError):
        return                            # donkeycar's own reading decides what a damaged manifest means
    if stored_inputs != list(inputs) or stored_types != list(types):
        extra = [k for k in inputs if k not in stored_inputs]
        sys.exit("latref: cannot start: %s holds a tub recorded with other fields (%s); set AUTO_CREATE_NEW_TUB = "
                 "True or move that tub away" % (tub_path, "this car adds " + ", ".join(extra) if extra else
                                                 "its fields: " + ", ".join(stored_inputs)))


def setup_logging(cfg):
    """LOGGING_LEVEL and LOGGING_FORMAT for every logger. ``import donkeycar`` has already
    configured the root logger, so ``logging.basicConfig`` would do nothing (and its
    ``force=`` needs Python 3.8; a Nano has 3.6): set the root's level and its handlers' format."""
    root = logging.getLogger()
    if not root.handlers:
        logging.basicConfig()
    root.setLevel(getattr(logging, str(cfg.LOGGING_LEVEL).upper(), logging.INFO))
    for handler in root.handlers:
        handler.setFormatter(logging.Formatter(cfg.LOGGING_FORMAT))


if __name__ == "__main__":
    args = docopt(__doc__)
    cfg = dk.load_config(myconfig=args["--myconfig"])
    setup_logging(cfg)
    if args["drive"]:
        drive(cfg, use_joystick=args["--js"])
