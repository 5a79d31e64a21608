"""Timing the car's part against torch on the same frames: the harness of benchmarks/onboard_latency.py.

Frames read once from a tub, a quickly fitted detector, the same per-frame work in torch eager, and
runners timed in alternating blocks so that all see the same load on a shared machine.
"""
import time

import numpy as np


def load_frames(tub, n):
    """The first ``n`` live camera frames of a tub, uint8 RGB, decoded once (read-only)."""
    import cv2
    from donkey_latref.offline.tubs import open_tub
    index = open_tub(tub)
    paths = [index.images[i] for i in np.flatnonzero(index.live) if index.images[i]][:n]
    frames = []
    for p in paths:
        img = cv2.imread(p, cv2.IMREAD_COLOR)
        if img is not None:
            frames.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
    return frames, paths


def quick_detector(frames, epochs=2, detector=None):
    """A CAE fitted for a few epochs on ``frames`` (one gap-free stretch), calibrated as `latref fit`
    does (every signal of the default); ``detector``: an unfitted LatrefDetector of another
    architecture (default: the default's)."""
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.training import TrainConfig
    det = detector if detector is not None else LatrefDetector()
    det = LatrefDetector(cae=det.cae, train=TrainConfig(epochs=epochs, threads=1), decision_config=det.decision_config)
    return det.fit(np.stack([det.contract.resize(f) for f in frames]), progress=False)


class _TorchRunner(object):
    """Stands in for a part's ``OnnxRunner``: the same frame checks, torch eager for inference + PCC
    (``export.ScoringGraph``: the exported graph's own forward)."""

    def __init__(self, runner, graph):
        self._runner, self._graph = runner, graph

    def check_frame(self, image):
        return self._runner.check_frame(image)

    def run(self, x, names):
        import torch
        with torch.inference_mode():
            _, pcc = self._graph(torch.from_numpy(x))
            return [np.asarray([float(pcc[0])], np.float32)]


def torch_frame_fn(det, make_part):
    """The car's part with torch eager in place of onnxruntime: ``make_part()`` builds a fresh
    ``AnomalyDetector`` (its own decision, image signals and physical rules), whose runner is then
    swapped for ``det``'s torch model. Everything but the inference is the part's own code, so the
    two differ by the runtime alone. Returns its ``run``."""
    part = make_part()
    from donkey_latref.offline.export import ScoringGraph
    part._runner = _TorchRunner(part._runner, ScoringGraph.of(det).eval())
    return part.run


def percentile(values, q):
    return float(np.percentile(np.asarray(values) * 1000.0, q))


class Timings(object):
    """Per-frame wall time, CPU time of the calling thread (s) and PCC of one runner."""

    def __init__(self):
        self.times, self.cpu, self.scores = [], [], []

    def extend(self, other):
        self.times += other.times
        self.cpu += other.cpu
        self.scores += other.scores

    def median_ms(self):
        return percentile(self.times, 50)


def alternating_times(runners, frames, warmup=50, block=50):
    """One Timings per runner (frame -> (pcc, ...)), all timed on every frame of ``frames``.

    Blocks of ``block`` frames, the runners one after the other within a block and in reverse
    order every other block: all of them see the same load on a shared machine, and each keeps
    its weights in cache through a block as a car loop would. ``warmup`` frames first, untimed."""
    out = [Timings() for _ in runners]
    for f in frames[:warmup]:
        for fn in runners:
            fn(f)
    order = list(range(len(runners)))
    for b, start in enumerate(range(0, len(frames), block)):
        for i in (order if b % 2 == 0 else order[::-1]):
            fn, t = runners[i], out[i]
            for f in frames[start:start + block]:
                c0 = time.thread_time()
                t0 = time.perf_counter()
                result = fn(f)
                t.times.append(time.perf_counter() - t0)
                t.cpu.append(time.thread_time() - c0)
                t.scores.append(result[0])
    return out
