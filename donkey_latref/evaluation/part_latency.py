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


def torch_frame_fn(det, part):
    """The same per-frame work as AnomalyDetector.run (same decision), with torch eager doing inference + PCC."""
    import torch
    from donkey_latref.offline.model import batch_pcc
    from donkey_latref.onboard.detector import LiveDecision
    from donkey_latref.onboard.image_signals import FrameSignals
    model = det.model_.eval()
    contract = det.contract
    decision = LiveDecision(part.window, signal=part.signal, threshold=part.threshold,
                            calibration=part.calibration, min_frames=part.min_frames)
    signals = FrameSignals(static_baseline=det.static_baseline_, static_window=det.decision_config.static_window,
                           spots_window=det.decision_config.spots_window, spots_baseline=det.spots_baseline_)

    def run(frame):
        small, x = contract.prepare(frame)
        with torch.inference_mode():
            t = torch.from_numpy(x)
            rec, _ = model(t)
            pcc = float(batch_pcc(t, rec)[0])
        values = signals(small) if decision.image_signals else {}
        values["pcc"] = pcc
        return pcc, decision.push(values)
    return run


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
