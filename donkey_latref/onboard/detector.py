"""AnomalyDetector: the CAE + PCC as a donkeycar part, deciding live from past frames only.

Per frame: resize + normalise (the model's frame contract), one ONNX inference
that returns the reconstruction and its PCC, then a *causal* decision from the
median of the last W scored frames (this one included), with the calibration
stored in the model - the same decision as offline (``signal``):

* ``"pcc"``: median PCC < the offline threshold;
* ``"fused"`` (latref's offline default): the median of any image signal the
  model was calibrated with (sharpness, brightness, static structure on the lens
  and its round spots, warmth and tint; ``image_signals``) is more than z robust
  sigmas off its median over the training tubs, in the direction that
  corruption moves it; plus a 1-second scale for short crashes. The PCC is
  judged too only when asked for (``signals`` naming it, or a ``threshold``):
  its calibration is read off the very frames the CAE was fitted on, which it
  reconstructs better than a new drive's (docs/car.md has the numbers).

Offline, latref smooths with a *centred* window (W/2 frames before and after);
live, the future is unknown, so the trailing median reacts about W/2 frames
later than the offline filter, and clears W/2 frames later too.
docs/car.md gives the measured agreement.

Memory keys: inputs ``cam/image_array``, ``throttle`` (the drive command of the last loop, may be
None) and ``user/mode`` (may be None: the autopilot given back after user mode forgets the lens
verdicts held while the view stood); outputs ``latref/pcc`` (this frame's
PCC, float) and ``latref/anomaly`` (bool). Either is None ("unknown") when
there is no frame yet, the frame is unusable, inference failed or gave NaN,
or fewer than ``min_frames`` frames (a full window) have been scored - a camera rule
tags from ``camera_frames`` on; the tag is also None after a hand-back until the next frame
is judged. ``run`` never raises:
donkeycar's Vehicle stops the car on any exception from a part.

numpy + opencv + onnxruntime only; Python 3.6-safe.
"""
import bisect
import collections
import logging
import math
import threading
import time
import warnings

import numpy as np

from donkey_latref.defaults import WINDOW
from donkey_latref.model_card import KIND_DETECTOR, META_SPOTS_BASELINE, META_STATIC_BASELINE
from donkey_latref.onboard.driving import CAMERA_RULES, SLOW_BELOW, LiveRules, judge_every, loop_rate_warning
from donkey_latref.onboard.image_signals import (DIRECTIONS, IMAGE_SIGNALS, LENS, LEVEL_SIGNALS, STATIC_WINDOW,
                                                 STATIC_SIGNALS, FrameSignals, decode_map, signed_z, uses_static_maps)
from donkey_latref.onboard.runner import OnboardModelError, OnnxRunner

logger = logging.getLogger(__name__)


class TrailingMedian(object):
    """Median of the last ``window`` values pushed (fewer at the start).

    A sorted copy of the window is kept beside the FIFO, so a push costs
    O(W) list moves and no numpy call (a few microseconds at W = 100).
    """

    def __init__(self, window):
        if int(window) < 1:
            raise ValueError("window must be >= 1, got %r" % (window,))
        self.window = int(window)
        self._fifo = collections.deque()
        self._sorted = []

    def push(self, value):
        value = float(value)
        if len(self._fifo) == self.window:
            old = self._fifo.popleft()
            del self._sorted[bisect.bisect_left(self._sorted, old)]
        self._fifo.append(value)
        bisect.insort(self._sorted, value)
        return self.median()

    def median(self):
        n = len(self._sorted)
        if n == 0:
            return float("nan")
        mid = n // 2
        if n % 2:
            return self._sorted[mid]
        return 0.5 * (self._sorted[mid - 1] + self._sorted[mid])

    def __len__(self):
        return len(self._fifo)

    def clear(self):
        self._fifo.clear()
        self._sorted = []


SIGNALS = ("pcc", "fused")


def _scale_signals(calibration, names, z):
    """{name: (median, sigma, direction, z)} for the signals of ``names`` that ``calibration`` has;
    a signal's own "z" replaces the scale's (`latref fit` stores one per signal; older models only
    for static structure)."""
    out = {}
    for name in names:
        if name not in calibration:
            continue
        try:
            cal = calibration[name]
            med, sigma = float(cal["median"]), float(cal["sigma"])
            zn = float(cal.get("z", z))
        except (TypeError, KeyError, ValueError, AttributeError):
            raise ValueError("calibration of %r needs a median and a sigma" % name)
        if not (math.isfinite(med) and math.isfinite(sigma) and math.isfinite(zn) and sigma > 0 and zn > 0):
            raise ValueError("calibration of %r: median, sigma and z must be finite, sigma and z > 0, got %r"
                             % (name, (med, sigma, zn)))
        out[name] = (med, sigma, DIRECTIONS[name], zn)
    return out


def _parse_signals(signals, pcc=False):
    """None -> every known image signal, and the PCC when ``pcc`` (a threshold asked for it);
    "pcc,static" or a list -> those, checked (the PCC when named or ``pcc``)."""
    if signals is None:
        return tuple(n for n in DIRECTIONS if n != "pcc" or pcc)
    names = [n.strip() for n in signals.split(",")] if isinstance(signals, str) else [str(n) for n in signals]
    names = [n for n in names if n]
    unknown = [n for n in names if n not in DIRECTIONS]
    if unknown:
        raise ValueError("unknown signal(s) %s; choose from %s" % (", ".join(unknown), ", ".join(DIRECTIONS)))
    return tuple(n for n in DIRECTIONS if n in names or (n == "pcc" and pcc))


def _lens_calibration(cal, names):
    """(signal names, median, sigma, z) of the summed lens evidence, or None: absent (a model fitted before
    it, or ``--lens-z 0``), or one of its signals is not judged by this decision (``LATREF_SIGNALS``:
    the sum needs all of them). A damaged one fails here, at start-up."""
    if not cal:
        return None
    try:
        signals = cal["signals"]
        if isinstance(signals, str) or any(n not in IMAGE_SIGNALS for n in signals) or len(signals) < 2:
            raise ValueError("signals must be a list of two or more image signals, got %r" % (signals,))
        lens = (tuple(str(n) for n in signals), float(cal["median"]), float(cal["sigma"]), float(cal["z"]))
    except (TypeError, KeyError, ValueError) as exc:
        raise ValueError("calibration %r: the summed lens evidence needs signals, median, sigma and z (%s)"
                         % (LENS, exc))
    if not all(math.isfinite(v) for v in lens[1:]) or not (lens[2] > 0 and lens[3] > 0):
        raise ValueError("calibration %r: median, sigma and z must be finite, sigma and z > 0, got %r"
                         % (LENS, lens[1:]))
    missing = [n for n in lens[0] if n not in names]
    if missing:
        logger.info("latref: the summed lens evidence is off: this decision does not judge %s", ", ".join(missing))
        return None
    return lens


class _Scale(object):
    """Trailing medians of several signals, each judged as a robust z against its calibration.

    A signal that may not be judged on a frame (static structure while the view stands) keeps the
    verdict it last gave: a lens does not clear because the car slowed or stopped, and the guard,
    which stops the car on that verdict, would otherwise release it and drive on blind until the view
    had moved long enough to judge the lens again."""

    def __init__(self, window, signals, pcc_threshold=None, lens=None):
        self.signals = signals                        # {name: (median, sigma, direction, z)}
        self.medians = dict((name, TrailingMedian(window)) for name in signals)
        self.pcc_threshold = pcc_threshold            # a fixed threshold on the median PCC replaces its z
        self.lens = lens                              # (names, median, sigma, z) of the summed lens evidence
        self._held = {}                               # {name or LENS: its verdict on the last frame it was judged}

    def push(self, values, unjudged=()):
        """Add one frame's values; True when any signal's trailing median is more than z sigmas off.

        Non-finite values (a signal the frame could not give) are skipped, as offline; the signals
        in ``unjudged`` are pushed and give the verdict they gave when last judged (none yet: clear)."""
        bad = False
        zs = {}
        for name, (med, sigma, direction, z) in self.signals.items():
            value = values.get(name)
            trailing = self.medians[name]
            if value is not None and math.isfinite(value):
                trailing.push(value)
            m = trailing.median()
            if name in unjudged:
                bad = bad or self._held.get(name, False)
                continue
            if name != "pcc" or self.pcc_threshold is None:
                zs[name] = signed_z(m, med, sigma, direction)
                verdict = math.isfinite(m) and zs[name] < -z
            else:
                verdict = m < self.pcc_threshold
            self._held[name] = verdict
            bad = bad or verdict
        if self.lens is not None:
            names, med, sigma, z = self.lens
            parts = [zs.get(name, float("nan")) for name in names]
            if all(math.isfinite(v) for v in parts):      # every lens signal judged on this frame
                self._held[LENS] = signed_z(sum(parts), med, sigma, "low") < -z
                bad = bad or self._held[LENS]
            elif any(name in unjudged for name in names):
                bad = bad or self._held.get(LENS, False)
        return bad

    def clear(self):
        for m in self.medians.values():
            m.clear()
        self.forget_held()

    def forget_held(self):
        """Drop the verdicts kept for signals that cannot be judged; the trailing medians stay."""
        self._held = {}


class LiveDecision(object):
    """The causal decision: trailing medians of the last ``window`` frames against the model's calibration.

    Args:
        window: W, frames in the trailing median.
        signal: "pcc" or "fused" (see the module docstring).
        threshold: "pcc": the threshold on the median PCC (required). "fused": a number
            judges the median PCC against it too (None: the PCC is judged, against its
            calibration, only when ``signals`` names it).
        calibration: "fused": {"z": z, "pcc": {"median", "sigma"}, and any of
            the image signals ("sharpness", "static", "spots", ...) the same way; optionally "short":
            {"window", "z", and the same per signal} and "lens": {"signals", "median", "sigma", "z"}
            (their oriented z summed, judged on the long scale)} - what ``latref fit`` stores.
        min_frames: frames pushed before the first decision (until then None).

    ``push(values)`` takes one frame's {"pcc": ..., "sharpness": ..., ...}.
    """

    def __init__(self, window, signal="pcc", threshold=None, calibration=None, min_frames=1, signals=None):
        if signal not in SIGNALS:
            raise ValueError("signal must be one of %s, got %r" % (", ".join(SIGNALS), signal))
        self.signal = signal
        self.window = int(window)
        self.min_frames = int(min_frames)
        self.pushed = 0            # frames pushed, a camera rule's (its values left out) included
        self._short = None
        if signal == "fused":
            wanted = _parse_signals(signals, pcc=threshold is not None)
            try:
                self.z = float(calibration["z"])
                every = _scale_signals(calibration, DIRECTIONS, self.z)   # a damaged card fails, judged or not
                names = dict((n, v) for n, v in every.items() if n in wanted)
            except (TypeError, KeyError, ValueError) as exc:
                raise ValueError("the fused signal needs a calibration with z and per-signal medians and sigmas (%s)"
                                 % exc)
            if "pcc" in wanted and "pcc" not in names:
                raise ValueError("the fused signal was asked to judge the PCC, but the calibration has none")
            if not set(names) - {"pcc"}:
                raise ValueError("the fused signal needs a calibration with z and at least one image signal of "
                                 "%s (it has %s)" % (", ".join(wanted), ", ".join(sorted(set(calibration) & set(DIRECTIONS)))))
            self.threshold = None                     # the PCC not judged
            if "pcc" in names:
                pcc_med, pcc_sigma, _, pcc_z = names["pcc"]
                self.threshold = float(threshold) if threshold is not None else pcc_med - pcc_z * pcc_sigma
            self._long = _Scale(self.window, names, None if threshold is None else self.threshold,
                                _lens_calibration(calibration.get(LENS), names))
            short = calibration.get("short")
            if short:
                try:
                    every = _scale_signals(short, DIRECTIONS, float(short["z"]))   # checked, judged or not
                    self._short = _Scale(int(short["window"]), dict((n, v) for n, v in every.items() if n in wanted))
                except (TypeError, KeyError, ValueError) as exc:
                    raise ValueError("the short scale of the calibration needs window, z and signals (%s)" % exc)
        else:
            if threshold is None:
                raise ValueError("the pcc signal needs a threshold")
            self.threshold = float(threshold)
            if not math.isfinite(self.threshold):
                raise ValueError("the pcc signal needs a finite threshold, got %r" % (threshold,))
            self.z = None
            self._long = _Scale(self.window, {"pcc": (0.0, 1.0, "low", 1.0)}, self.threshold)
        self.names = tuple(n for n in DIRECTIONS if n in self._long.signals)

    @property
    def image_signals(self):
        """The image signals this decision needs besides the PCC."""
        return tuple(n for n in self.names if n != "pcc")

    def push(self, values, unjudged=()):
        """Add one scored frame's signals; returns the decision (bool) or None before ``min_frames``.
        ``unjudged``: signals that cannot be judged on this frame (static structure while the view
        stands): they give the verdict they gave when last judged."""
        bad = self._long.push(values, unjudged)
        if self._short is not None:
            bad = self._short.push(values, unjudged) or bad
        self.pushed += 1
        if len(self) < self.min_frames:      # too few values in the medians (a camera rule's frames add none)
            return None
        return bool(bad)

    def median(self, name="pcc"):
        return self._long.medians[name].median() if name in self._long.medians else float("nan")

    def z_of(self, name):
        """The z signal ``name`` must cross on the long scale (its own, from the calibration)."""
        return self._long.signals[name][3]

    def __len__(self):
        """Values in the long scale's medians of its first judged signal (the PCC's, else the
        sharpness's): every readable frame gives those two; static structure and spots give none
        until they have a baseline, so a decision on those alone waits for it."""
        return len(self._long.medians[self.names[0]])

    def clear(self):
        self._long.clear()
        if self._short is not None:
            self._short.clear()
        self.pushed = 0

    def forget_held(self):
        """Forget the verdicts the lens signals keep while they cannot be judged (an owner stepped in)."""
        self._long.forget_held()
        if self._short is not None:
            self._short.forget_held()


def causal_tags(signals, window, threshold=None, min_frames=1, signal="pcc", calibration=None, judged=None):
    """Live tags for a whole sequence, as AnomalyDetector gives them frame by frame.

    ``signals``: {"pcc": array, and the image signals the decision uses}. Frames with a
    NaN PCC are skipped (unknown) exactly as the part skips unusable frames. ``judged``: the
    part's ``LATREF_SIGNALS`` ("pcc,sharpness", None: its default).
    Returns (trailing median PCC, tags) with tags 1 / 0, and -1 for unknown; the median PCC is
    given whether or not the decision judges it, as the part reports it either way.
    """
    decision = LiveDecision(window, signal=signal, threshold=threshold, calibration=calibration,
                            min_frames=min_frames, signals=judged)
    arrays = dict((k, np.asarray(v, dtype=np.float64)) for k, v in signals.items())
    pcc = arrays["pcc"]
    trailing = TrailingMedian(window)
    smoothed = np.full(len(pcc), np.nan)
    tags = np.full(len(pcc), -1, dtype=np.int64)
    for i in range(len(pcc)):
        if not np.isfinite(pcc[i]):
            continue
        tag = decision.push(dict((k, float(v[i])) for k, v in arrays.items()))
        trailing.push(float(pcc[i]))
        smoothed[i] = trailing.median()
        if tag is not None:
            tags[i] = int(tag)
    return smoothed, tags


#: (latref/pcc, latref/anomaly, latref/rule) of a frame without a result: unknown, all three
NO_RESULT = (None, None, None)

#: loop intervals the part measures its drive loop's rate over (``AnomalyDetector(loop_hz="auto")``)
LOOP_SAMPLES = 40
#: a measured rate this close (relative) to where the thinning changes keeps the thinning it has
LOOP_BAND = 0.1


class AnomalyDetector(object):
    """donkeycar part: flags frames the autoencoder cannot reconstruct (or that lost their sharpness).

    Args:
        model_path: detector .onnx from ``latref export``.
        window: trailing median window W in frames; None = the model's offline window.
        threshold: threshold on the median PCC; None = from the model (its offline
            threshold; for the fused signal its calibration, when ``signals`` names the PCC).
            For the fused signal a number also puts the PCC in the decision.
        decision: "pcc" or "fused"; None = the model's offline decision.
        signal: the old name of ``decision`` (latref 0.1), kept for one release with a DeprecationWarning.
        signals: fused: the signals to judge ("pcc,sharpness,static" or a list);
            None = every image signal the model was calibrated with, not the PCC (its
            calibration is read off the frames the CAE was fitted on: a new drive
            reconstructs worse, docs/car.md).
        min_frames: frames scored before the image signals decide (until then latref/anomaly
            is None); None = W, a full window: the calibration's spread is that of
            full-window medians, and a median of a drive's first W/2 frames, a few seconds
            of one stretch of the track, strays further (it tagged 5 of 46 fresh starts on a
            clean tub; docs/car.md). The camera rules tag from frame min(min_frames, W // 2).
        providers, threads: onnxruntime execution providers and intra-op threads.
        camera_size: (IMAGE_W, IMAGE_H, IMAGE_DEPTH) so a mismatching model is
            refused at start-up.
        poll_s: how long the run_threaded worker sleeps when no new frame came.
        max_lag: run_threaded mode: a result more than this many loop frames older than
            the newest frame is not served (None instead, one warning): a stalled
            inference must not stamp an old tag on every record.
        loop_hz: the drive loop's rate; from 30 Hz the part judges every m-th frame, m =
            round(loop_hz / 20), and repeats its result between, so the rules and medians count
            frames 1/20 s apart as offline. "auto" = the rate the loop runs at, measured (the
            median of the last ``LOOP_SAMPLES`` intervals between calls: a loop that cannot keep
            ``DRIVE_LOOP_HZ`` is judged at the rate it keeps; what the template passes). None =
            every frame is judged (frames replayed faster than they were recorded).
        report_rule: a third output, ``latref/rule``: the physical rule that held on the frame
            ("" for none, and for a model without rules; None when unknown). The template records
            it so that ``donkey train`` leaves out a throttle rule's frames too, and its guard
            holds a stuck car on it (off: the two outputs a car made with an earlier template wires).

    run(image, throttle=None) -> (pcc, anomaly[, rule]). ``throttle``: the throttle that drove the car
    (the template feeds the drive loop's ``throttle``). The model's physical rules
    (``onboard.driving``) run live: a frozen camera, a frame part of which the camera never wrote and a
    light that hunts (``driving.CAMERA_RULES``) set ``latref/anomaly``; the throttle rules
    (stuck, reversing, not driving) are only reported (``last_rule``, ``latref/rule``) because the
    guard, which acts on ``latref/anomaly``, changes the very throttle they read - the train filter
    and the offline scores judge them for ``donkey train``. The throttle also tells the static-structure signals when the car moves; without
    it a frame is judged as in a tub without throttle. In ``run_threaded`` mode the inference runs
    in ``update()``'s thread and the loop gets the latest finished result, so a
    slow board never stalls the drive loop (the result may then be a frame
    or two old, never more than ``max_lag``). Every frame handed over counts, the same
    array again included: a frozen camera is scored every time, as in ``run``.
    """

    def __init__(self, model_path, window=None, threshold=None, decision=None, min_frames=None, providers=None,
                 threads=1, camera_size=None, poll_s=0.002, signals=None, max_lag=10, signal=None, loop_hz=None,
                 report_rule=False):
        if signal is not None:
            warnings.warn("AnomalyDetector(signal=) is now decision= (LATREF_DECISION); signal= goes in the next "
                          "release", DeprecationWarning, stacklevel=2)
            decision = decision or signal
        if threshold is not None and not (isinstance(threshold, (int, float)) and -1.0 <= threshold <= 1.0):
            raise OnboardModelError("threshold %r is not a PCC: a number in [-1, 1] (LATREF_THRESHOLD)" % (threshold,))
        self._runner = OnnxRunner(model_path, kind=KIND_DETECTOR, providers=providers, threads=threads,
                                  camera_size=camera_size, warmup=True)
        self.contract = self._runner.contract
        if "pcc" not in self._runner.output_names:
            raise OnboardModelError("%s has no 'pcc' output (outputs: %s); export it with `latref export`"
                                    % (model_path, self._runner.output_names))
        card = self._runner.card
        self.signal = decision or card.decision or "pcc"
        self.calibration = card.calibration
        if threshold is None and self.signal == "pcc":
            threshold = card.threshold
            if threshold is None or not np.isfinite(threshold):
                raise OnboardModelError("%s has no offline threshold; pass threshold= (LATREF_THRESHOLD) or "
                                        "re-export a model fitted with `latref fit`" % model_path)
        if self.signal == "fused" and not self.calibration:
            raise OnboardModelError("%s: the fused signal needs the calibration the model was exported with; "
                                    "re-export it, or use decision='pcc' (LATREF_DECISION)" % model_path)
        self.window = int(window) if window else int(card.window or WINDOW)
        if self.window < 1:
            raise OnboardModelError("window must be >= 1, got %d" % self.window)
        self.min_frames = int(min_frames) if min_frames is not None else self.window
        if self.min_frames > self.window:      # the trailing window never holds more: it would never decide
            logger.warning("latref: min_frames %d is more than the %d-frame window (LATREF_MIN_FRAMES > "
                           "LATREF_WINDOW); deciding after %d frames", self.min_frames, self.window, self.window)
            self.min_frames = self.window
        #: frames handed over before a camera rule (a frozen camera, ...) tags: it needs no median
        self.camera_frames = max(1, min(self.min_frames, self.window // 2))
        try:
            self._decision = LiveDecision(self.window, signal=self.signal, threshold=threshold,
                                          calibration=self.calibration, min_frames=self.min_frames, signals=signals)
        except ValueError as exc:
            raise OnboardModelError("%s: %s" % (model_path, exc))
        self.threshold = self._decision.threshold
        self._signals = self._frame_signals(model_path, card) if self._decision.image_signals else None
        driving = (self.calibration or {}).get("driving") if self.signal == "fused" else None
        try:
            self._rules = LiveRules(driving, self.window) if driving else None
        except (TypeError, ValueError, KeyError) as exc:
            raise OnboardModelError("%s: unreadable physical rules in its calibration (%s); re-export it"
                                    % (model_path, exc))
        self._measure_loop = loop_hz == "auto"
        self.judge_every = judge_every(loop_hz)
        self._loops = 0            # loop calls since the last reset: the judged ones are every judge_every-th
        self.report_rule = bool(report_rule)   # run gives latref/rule as a third output
        self._last = NO_RESULT     # the last judged frame's result, served between judged frames
        self._intervals = collections.deque(maxlen=LOOP_SAMPLES)   # seconds between loop calls
        self._last_call = None
        self.last_rule = ""        # the physical rule that held on the last frame ("" for none)
        self.model_id = self._runner.model_id
        self.providers = self._runner.providers
        self._warned = set()
        self.frames = 0            # frames scored
        self.failures = 0          # frames that gave no result
        self.last_ms = None        # last per-frame time (preprocess + inference + decision)
        self.last_signals = {}     # the last frame's image signals
        # threaded mode
        self._poll_s = float(poll_s)
        self._lock = threading.Lock()
        self.max_lag = max(1, int(max_lag))   # a result is always at least one loop frame old
        self._pending = None       # (loop frame number, image) the worker has not scored yet
        self._submitted = 0        # frames handed over by run_threaded
        self._result = NO_RESULT
        self._result_frame = 0     # the loop frame number the result belongs to
        self._worker = False       # update() is running (run_threaded mode)
        self._reset_asked = False  # reset() while the worker runs: it clears the state itself
        self._mode = None          # the last user/mode seen (None: not wired, or not yet)
        self._forget_asked = False  # the autopilot was given back: the worker forgets the held verdicts
        self._reset_frame = 0      # results of frames handed over before the last reset() or hand-back are dropped
        self._on = True
        logger.info("latref: AnomalyDetector %s signal, window %d, %s%s, decides after %d frames (camera "
                    "rules after %d)",
                    self.signal, self.window, "PCC threshold %.4f" % self.threshold if self.threshold is not None
                    else "the PCC reported, not judged",
                    ", beyond %s sigma" % ", ".join("%s %g" % (n, self._decision.z_of(n))
                                                    for n in self._decision.image_signals)
                    if self._decision.image_signals else "", self.min_frames, self.camera_frames)
        if self.judge_every > 1:
            logger.info("latref: a %g Hz drive loop (LATREF_LOOP_HZ): judging every %d frames (the rules count "
                        "20 Hz frames)", float(loop_hz), self.judge_every)

    def _frame_signals(self, model_path, card):
        """The image-signal extractor, with the static-structure baselines the model was fitted with.

        The spots have a static window and baseline of their own when the export carries one
        (``latref.spots_baseline``); models exported before read them off the static map."""
        wanted = self._decision.image_signals
        use_static = uses_static_maps(wanted)
        baseline = spots_baseline = spots_window = None
        static_window = STATIC_WINDOW
        if use_static:
            try:
                cal = self.calibration
                spots_window = int(cal["spots"]["window"]) if "spots" in wanted else None
                own = spots_window is not None and bool(card.spots_baseline)
                static_window = int(cal["static"]["window"]) if "static" in cal else (
                    STATIC_WINDOW if own or spots_window is None else spots_window)
                baseline = decode_map(card.static_baseline or "")
                spots_baseline = decode_map(card.spots_baseline) if own else None
            except (ValueError, KeyError, TypeError):
                raise OnboardModelError("%s: its calibration uses the static-structure signals but the model has no "
                                        "readable %s / static windows; re-export it" % (model_path, META_STATIC_BASELINE))
            if spots_window is not None and not own and spots_window != static_window:
                raise OnboardModelError("%s: its spots are calibrated on a %d-frame static map of their own but the "
                                        "model has no %s; re-export it, or leave spots out of LATREF_SIGNALS"
                                        % (model_path, spots_window, META_SPOTS_BASELINE))
            for name, m in ((META_STATIC_BASELINE, baseline), (META_SPOTS_BASELINE, spots_baseline)):
                if m is not None and m.shape != (self.contract.height, self.contract.width):
                    raise OnboardModelError("%s: %s is %dx%d, the model input %dx%d; re-export it"
                                            % ((model_path, name) + m.shape + (self.contract.height,
                                                                               self.contract.width)))
        try:
            return FrameSignals(static_baseline=baseline, static_window=static_window, static=use_static,
                                spots="spots" in wanted, spots_window=spots_window, spots_baseline=spots_baseline,
                                levels=any(n in wanted for n in LEVEL_SIGNALS))
        except ValueError as exc:
            raise OnboardModelError("%s: %s" % (model_path, exc))

    # -- the part --------------------------------------------------------
    def run(self, image, throttle=None, mode=None):
        """image: uint8 HxWx3 RGB or a grayscale camera's HxW (``cam/image_array``), throttle: the drive
        loop's ``throttle`` (None: unknown), mode: ``user/mode`` (None: not wired) -> (latref/pcc, latref/anomaly[,
        latref/rule]). A fast loop (``loop_hz``) gets the last judged frame's result between judged frames."""
        if self._handed_back(mode):
            self._decision.forget_held()
            self._last = (self._last[0], None, None)      # a tag from before is not served again
        if not self._judged_loop():
            return self._outputs(self._last)
        self._last = self._run_one(image, throttle)
        return self._outputs(self._last)

    def _outputs(self, result):
        """(pcc, anomaly, rule) -> the part's outputs: the rule only with ``report_rule``."""
        return result if self.report_rule else result[:2]

    def _handed_back(self, mode):
        """Note ``user/mode``; True when the autopilot is given back after user mode. The owner has
        stepped in (and may have cleaned the lens): the lens verdicts held while the view stood are
        forgotten, so a guard that stopped the car on them lets it go, and the lens is judged afresh
        once the view has moved. A held verdict otherwise keeps a stopped car stopped for good."""
        back = self._mode == "user" and mode is not None and mode != "user"
        if mode is not None:
            self._mode = mode
        return back

    def _judged_loop(self):
        """Count this loop call, re-measure the loop's rate now and then (``loop_hz`` "auto"), and
        say whether this frame is judged (every ``judge_every``-th since the last reset)."""
        now = time.perf_counter()
        if self._last_call is not None:
            self._intervals.append(now - self._last_call)
        self._last_call = now
        self._loops += 1
        if self._measure_loop and len(self._intervals) >= LOOP_SAMPLES // 4 and self._loops % 10 == 1:
            middle = sorted(self._intervals)[len(self._intervals) // 2]
            rate = 1.0 / middle if middle > 0 else float("nan")
            every = judge_every(rate)
            # a rate within LOOP_BAND of where m changes keeps the m it has: a 30 Hz loop never flips
            if every != self.judge_every and judge_every(rate * (1 - LOOP_BAND)) == judge_every(rate * (1 + LOOP_BAND)):
                logger.info("latref: the drive loop runs at %.0f Hz: judging every %d frame(s) (the rules "
                            "count 20 Hz frames)", rate, every)
                self.judge_every = every
            if len(self._intervals) == LOOP_SAMPLES and rate < SLOW_BELOW * (1 - LOOP_BAND):
                self._warn_once("slow loop", loop_rate_warning(rate, measured=True))    # a loop that fell behind
        return (self._loops - 1) % self.judge_every == 0

    def _run_one(self, image, throttle=None):
        """``run`` on this frame: never raises."""
        try:
            return self._score(image, throttle)
        except Exception as exc:  # never stop the car: unknown for this frame
            self.failures += 1
            self._warn_once("%s: %s" % (type(exc).__name__, exc),
                            "latref: detector got no result for a frame (%s: %s); outputs None for such frames"
                            % (type(exc).__name__, exc))
            return NO_RESULT

    def run_threaded(self, image=None, throttle=None, mode=None):
        """Hand the newest frame (and ``user/mode``, as ``run``) to the worker; return the latest
        finished result, or unknown (None for every output) when it is more than ``max_lag`` frames
        old (inference stalled or far slower than the loop)."""
        with self._lock:
            if self._handed_back(mode):
                self._forget_asked = True
                # a tag from before (or from a frame the worker is scoring now) is not served again
                self._result, self._reset_frame = (self._result[0], None, None), self._submitted
                self._pending = None                       # nor scored: it is dropped anyway
            self._submitted += 1           # every loop counts: a camera giving None ages the result too
            if self._judged_loop() and image is not None:
                self._pending = (self._submitted, image, throttle)
            result, lag = self._result, self._submitted - self._result_frame
        if lag > self.max_lag + self.judge_every - 1 and self._result_frame:     # a thinned loop's result
            #                                                                  is judge_every - 1 loops older
            self._warn_once("lag", "latref: the detector's last result is %d frames old (inference stalled, "
                                   "no camera frames, or slower than the loop); outputs None until it catches up"
                            % lag)
            return self._outputs(NO_RESULT)
        return self._outputs(result)

    def update(self):
        """Worker loop for run_threaded mode (started by the Vehicle)."""
        with self._lock:
            self._worker = True
        try:
            while self._on:
                with self._lock:
                    pending, self._pending = self._pending, None
                    if self._reset_asked:      # only this thread touches the decision while it runs
                        self._reset_asked = False
                        self._clear_state()
                    if self._forget_asked:
                        self._forget_asked = False
                        self._decision.forget_held()
                if pending is None:
                    time.sleep(self._poll_s)
                    continue
                number, image, throttle = pending
                result = self._run_one(image, throttle)
                with self._lock:
                    if number > self._reset_frame:
                        self._result, self._result_frame = result, number
        finally:                           # stopped (shutdown): a reset asked meanwhile still applies
            with self._lock:
                self._worker = False
                if self._reset_asked:
                    self._reset_asked = False
                    self._clear_state()

    def shutdown(self):
        """Stop the worker (run_threaded mode); donkeycar never restarts a part, nor does this one."""
        self._on = False
        logger.info("latref: AnomalyDetector scored %d frames, %d without result", self.frames, self.failures)

    # -- the maths ---------------------------------------------------------
    def score(self, image):
        """This frame's signals {"pcc", and the image signals the decision uses}, or None when unusable.

        May raise."""
        return self._measure(image)[0]

    def _measure(self, image):
        """(signals, the frame at model size) of ``score``; (None, None) when unusable."""
        if image is None:
            self._warn_once("none", "latref: no camera frame yet (camera warming up); outputs None")
            return None, None
        image = self._runner.check_frame(image)          # a grayscale camera's frame as R = G = B
        small, x = self.contract.prepare(image)
        pcc = float(self._runner.run(x, ["pcc"])[0][0])
        if not np.isfinite(pcc):
            self._warn_once("nan", "latref: the model returned a non-finite PCC; outputs None for such frames")
            return None, None
        values = self._signals(small) if self._signals is not None else {}
        values["pcc"] = pcc
        return values, small

    def _score(self, image, throttle=None):
        t0 = time.perf_counter()
        values, small = self._measure(image)
        if values is None:
            self.failures += 1
            self.last_rule = ""
            return NO_RESULT
        rule, judged = "", True
        if self._rules is not None:
            import cv2
            try:
                throttle = float(throttle) if throttle is not None else None
            except (TypeError, ValueError):
                throttle = None        # a controller that sends something else: the throttle rules wait
            # the image signals took this frame's gray image already: the rules read the same one
            gray = self._signals.last_gray if self._signals is not None else cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
            rule, judged = self._rules.push(gray, throttle)
        self.last_rule = rule
        # a frozen camera's repeats, a frame part of which the camera never wrote, a light that hunts: no view
        # of the road as it is, kept out of the trailing medians (as offline), so the car does not judge the views after them against them
        camera = rule in CAMERA_RULES
        pushed = dict.fromkeys(values, float("nan")) if camera else values
        anomaly = self._decision.push(pushed, () if judged else STATIC_SIGNALS)
        if camera and self._decision.pushed >= self.camera_frames:
            # only the rules that read no throttle join latref/anomaly: the guard acts on that key and
            # changes the throttle the other rules read (a zeroed throttle is "not driving" - a latch)
            anomaly = True
        self.frames += 1
        self.last_signals = values
        self.last_ms = (time.perf_counter() - t0) * 1000.0
        return values["pcc"], anomaly, rule

    def reset(self):
        """Forget past frames (e.g. when a new tub starts). In run_threaded mode the worker clears
        its state before the next frame, and no result or frame from before is served again."""
        with self._lock:
            self._pending = None
            self._result, self._result_frame = NO_RESULT, 0     # 0: no result yet, nothing to age
            self._reset_frame = self._submitted
            self._loops, self._last = 0, NO_RESULT
            self.last_rule = ""
            if self._worker:
                self._reset_asked = True
            else:
                self._clear_state()

    def _clear_state(self):
        self._decision.clear()
        if self._rules is not None:
            self._rules.clear()
        if self._signals is not None:
            self._signals.clear()

    def _warn_once(self, key, message):
        if key not in self._warned and len(self._warned) < 32:
            self._warned.add(key)
            logger.warning(message)
