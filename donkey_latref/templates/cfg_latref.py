# donkey-latref-template: cfg_latref.py (the car's config.py; `latref install-template` replaces files with this line)
"""
CAR CONFIG for the donkey-latref template.

Read by manage.py (`python manage.py drive`) and by `donkey train`; put your
own values in myconfig.py. Two things stay here, in config.py: TRAIN_FILTER
(a function - `donkey ui` rewrites myconfig.py as plain KEY = value lines and
would drop it) and the import it needs.

    cfg = dk.load_config(config_path='~/mycar/config.py')
"""

import os

#PATHS
CAR_PATH = PACKAGE_PATH = os.path.dirname(os.path.realpath(__file__))
DATA_PATH = os.path.join(CAR_PATH, 'data')
MODELS_PATH = os.path.join(CAR_PATH, 'models')

#VEHICLE
DRIVE_LOOP_HZ = 20
MAX_LOOPS = None

#CAMERA
CAMERA_TYPE = "PICAM"   # (PICAM|WEBCAM|CVCAM|CSIC|V4L|MOCK|IMAGE_LIST)
IMAGE_W = 160
IMAGE_H = 120
IMAGE_DEPTH = 3         # 3: RGB; 1: a grayscale camera (its latref models must be fitted on its own tubs)
CAMERA_FRAMERATE = DRIVE_LOOP_HZ
CAMERA_VFLIP = False
CAMERA_HFLIP = False
CSIC_CAM_GSTREAMER_FLIP_PARM = 0   # (0 => none , 4 => flip horizontally, 6 => flip vertically)
PATH_MASK = os.path.join(DATA_PATH, '**', 'images', '*.jpg')   # IMAGE_LIST camera: replay a tub's images

#PCA9685 (SERVO_ESC drive train)
PCA9685_I2C_ADDR = 0x40
PCA9685_I2C_BUSNUM = None

#STEERING
STEERING_CHANNEL = 1
STEERING_LEFT_PWM = 460
STEERING_RIGHT_PWM = 290

#THROTTLE
THROTTLE_CHANNEL = 0
THROTTLE_FORWARD_PWM = 500
THROTTLE_STOPPED_PWM = 370
THROTTLE_REVERSE_PWM = 220

DRIVE_TRAIN_TYPE = "SERVO_ESC"   # SERVO_ESC|MOCK

#LOGGING
HAVE_CONSOLE_LOGGING = True
LOGGING_LEVEL = 'INFO'
LOGGING_FORMAT = '%(message)s'

#JOYSTICK
USE_JOYSTICK_AS_DEFAULT = False     # when True, manage.py drive uses the joystick without --js
JOYSTICK_MAX_THROTTLE = 0.5
JOYSTICK_STEERING_SCALE = 1.0
AUTO_RECORD_ON_THROTTLE = True      # the joystick records whenever throttle is not zero
CONTROLLER_TYPE = 'xbox'            # (ps3|ps4|xbox|nimbus|wiiu|F710|rc3|pygame)
USE_NETWORKED_JS = False
NETWORK_JS_SERVER_IP = "192.168.0.1"
JOYSTICK_DEADZONE = 0.01
JOYSTICK_THROTTLE_DIR = -1.0
JOYSTICK_DEVICE_FILE = "/dev/input/js0"

#WEB CONTROL
WEB_CONTROL_PORT = int(os.getenv("WEB_CONTROL_PORT", 8887))
WEB_INIT_MODE = "user"              # user|local_angle|local ("local": the pilot drives from the start)

#DRIVING / RECORDING
AI_THROTTLE_MULT = 1.0
RECORD_DURING_AI = False            # also record under autopilot (pilot/angle, pilot/throttle too)
AUTO_CREATE_NEW_TUB = False         # a new data/tub_N_YY-MM-DD folder per drive

#TRAINING (donkey train, on the training machine)
DEFAULT_AI_FRAMEWORK = 'tensorflow'
DEFAULT_MODEL_TYPE = 'linear'
CREATE_TF_LITE = True
CREATE_TENSOR_RT = False
SAVE_MODEL_AS_H5 = False
BATCH_SIZE = 128
TRAIN_TEST_SPLIT = 0.8
MAX_EPOCHS = 100
SHOW_PLOT = True
VERBOSE_TRAIN = True
USE_EARLY_STOP = True
EARLY_STOP_PATIENCE = 5
MIN_DELTA = .0005
PRINT_MODEL_SUMMARY = True
OPTIMIZER = None
LEARNING_RATE = 0.001
LEARNING_RATE_DECAY = 0.0
CACHE_IMAGES = True
PRUNE_CNN = False
FREEZE_LAYERS = False
NUM_LAST_LAYERS_TO_TRAIN = 7
MODEL_CATEGORICAL_MAX_THROTTLE_RANGE = 0.8
SEQUENCE_LENGTH = 3
AUGMENTATIONS = []
TRANSFORMATIONS = []
AUG_BRIGHTNESS_RANGE = 0.2
AUG_BLUR_RANGE = (0, 3)
ROI_CROP_TOP = 45
ROI_CROP_BOTTOM = 0
ROI_CROP_RIGHT = 0
ROI_CROP_LEFT = 0

#LATREF - live anomaly tags (donkey-latref)
LATREF_MODEL_PATH = ""              # detector .onnx from `latref export`; "" = detector off (latref fields None)
LATREF_PILOT_PATH = ""              # pilot .onnx from `latref train-pilot`; "" = no autopilot
LATREF_PROVIDERS = ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]  # tried in order; or (name, {options})
LATREF_THREADS = 1                  # onnxruntime intra-op threads per model
LATREF_THREADED = False             # True: detector runs in its own thread (slow boards); tags may lag a frame
LATREF_WINDOW = 0                   # trailing median window in frames; 0 = the model's own (`latref fit --window`)
LATREF_DECISION = None              # "pcc" | "fused" (image signals; the PCC when named); None = the model's own
LATREF_SIGNALS = None               # fused: e.g. "sharpness,static,spots" to leave out brightness and colour when the
                                    # car's light differs from the training tubs'; None = every image signal the model was
                                    # calibrated with; name "pcc" to judge the PCC too (it tags new drives: docs/car.md)
LATREF_THRESHOLD = None             # threshold on the median PCC; None = from the model (a number judges the PCC too)
LATREF_MIN_FRAMES = None            # frames scored before the first tag; None = the window (camera rules: window // 2)
LATREF_LOOP_HZ = None               # the rate frames reach the detector; None = measured (from 30 Hz every m-th is judged)
LATREF_PILOT_FIXED_THROTTLE = 0.0   # throttle of a steering-only pilot model
LATREF_GUARD_MODE = "off"           # under autopilot, while the view is anomalous: cap|stop|off (needs the detector)
LATREF_GUARD_FRAMES = 5             # consecutive anomalous frames that engage the guard
LATREF_GUARD_CLEAR_FRAMES = 10      # consecutive normal frames that release it
LATREF_GUARD_MAX_THROTTLE = 0.1     # |throttle| limit while engaged (mode cap)
LATREF_GUARD_STUCK = True           # with the guard on, in local mode, after 2 s of driving: a car stuck (view
                                    # standing while driven) is held at throttle 0 until you take the throttle
LATREF_WORKDIR = None               # where `latref score --workdir` keeps scores of read-only tubs

# donkey train: drop records latref tagged (offline scores.csv first, else the live tag), and keep
# applying a TRAIN_FILTER you defined above this line. Stays in config.py (see the top of this file).
from donkey_latref.onboard.train_filter import latref_train_filter  # noqa: E402
TRAIN_FILTER = latref_train_filter(user_filter=globals().get("TRAIN_FILTER"), workdir=LATREF_WORKDIR)
