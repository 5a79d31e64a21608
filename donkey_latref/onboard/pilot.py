"""OnnxPilot: an ONNX steering (and optional throttle) model as a donkeycar autopilot part.

The model comes from ``latref train-pilot`` (or any exporter that writes the
same metadata): one float32 Nx3xHxW input under the latref frame contract, an
``angle`` output and optionally a ``throttle`` output, each of shape (N,) or
(N, 1), in [-1, 1]. A steering-only model drives at ``fixed_throttle``.

Memory keys: input ``cam/image_array``; outputs ``pilot/angle``,
``pilot/throttle`` (None when there is no usable frame - donkeycar's DriveMode
then steers straight and stops). ``run`` never raises.

numpy + opencv + onnxruntime only; Python 3.6-safe.
"""
import logging

import numpy as np

from donkey_latref.model_card import KIND_PILOT
from donkey_latref.onboard.runner import OnboardModelError, OnnxRunner

logger = logging.getLogger(__name__)


class OnnxPilot(object):
    """donkeycar part: steering (+ throttle) from one camera frame.

    Args:
        model_path: pilot .onnx from ``latref train-pilot``.
        providers, threads: onnxruntime execution providers and intra-op threads.
        camera_size: (IMAGE_W, IMAGE_H, IMAGE_DEPTH), checked at start-up.
        fixed_throttle: throttle for a steering-only model.
    """

    def __init__(self, model_path, providers=None, threads=1, camera_size=None, fixed_throttle=0.0):
        self._runner = OnnxRunner(model_path, kind=KIND_PILOT, providers=providers, threads=threads,
                                  camera_size=camera_size, warmup=True)
        self.contract = self._runner.contract
        names = self._runner.output_names
        if "angle" not in names:
            raise OnboardModelError("%s has no 'angle' output (outputs: %s)" % (model_path, names))
        self._angle_pos = names.index("angle")
        self._throttle_pos = names.index("throttle") if "throttle" in names else None
        self.fixed_throttle = float(fixed_throttle)
        if self._throttle_pos is None:
            logger.info("latref: %s steers only; throttle fixed at %.2f", model_path, self.fixed_throttle)
        self._warned = set()

    def run(self, image):
        """image: uint8 HxWx3 RGB (HxW for a grayscale camera's pilot) -> (pilot/angle, pilot/throttle),
        None when unusable."""
        try:
            if image is None:
                self._warn_once("none", "latref: pilot has no camera frame yet; outputs None")
                return None, None
            image = self._runner.check_frame(image)      # a grayscale camera's frame as R = G = B
            out = self._runner.run(self.contract.preprocess(image))
            angle = float(np.ravel(out[self._angle_pos])[0])
            if self._throttle_pos is None:
                throttle = self.fixed_throttle
            else:
                throttle = float(np.ravel(out[self._throttle_pos])[0])
            if not (np.isfinite(angle) and np.isfinite(throttle)):
                self._warn_once("nan", "latref: pilot returned a non-finite value; outputs None for such frames")
                return None, None
            return float(np.clip(angle, -1.0, 1.0)), float(np.clip(throttle, -1.0, 1.0))
        except Exception as exc:  # never stop the car from inside the loop
            self._warn_once("%s: %s" % (type(exc).__name__, exc),
                            "latref: pilot got no result for a frame (%s: %s); outputs None for such frames"
                            % (type(exc).__name__, exc))
            return None, None

    def shutdown(self):
        pass

    def _warn_once(self, key, message):
        if key not in self._warned and len(self._warned) < 32:
            self._warned.add(key)
            logger.warning(message)
