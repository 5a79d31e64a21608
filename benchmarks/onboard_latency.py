"""Per-frame latency of the car's detector: AnomalyDetector.run (onnxruntime) vs the same model in torch eager.

One run, same frames, same model, one thread each, in alternating blocks of
50 frames so both see the same load on a shared machine while each keeps its
weights in cache as a car loop would. Each timing covers what the
car does per frame: resize + normalise (the frame contract) + inference +
PCC + image signals + physical rules + the trailing-median decision (the rules are also
timed alone, and the frozen test's repeat within them); the
torch side is the very same part with its onnxruntime runner swapped for
torch eager. The part runs the file `latref export` writes by default (int8 fully connected
weights, ``defaults.EXPORT_WEIGHTS``). Wall-clock time, and beside it the CPU
time of the calling thread (what the work costs when other processes share
the cores). A second pass of its own times the same part deciding on
the PCC alone (``decision="pcc"``: resize + normalise +
inference + PCC) against torch doing the same (JSON key ``pcc_signal``),
and a third the part on the ``latref export --weights float32`` file of the same
model (every weight as trained; JSON key ``float32``). The JSON gives how far the
default file's PCC is from torch's (pass --model for a trained one: the 2-epoch
fit hardly uses its FC layers) and how many frames the float32 file's PCC
matches torch's within 1e-5.
The part's resident memory is measured in a fresh subprocess that never
imports torch. ``--repeat N`` times the three comparisons N times over (the
shared machine's load drifts between passes more than within one): the
numbers are then pooled over all passes, and the JSON lists each pass's
medians (``passes``) and how many passes met both targets
(``passes_meeting_targets``: median <= 1.0 ms and >= 2x torch's).

    python benchmarks/onboard_latency.py                 # a table
    python benchmarks/onboard_latency.py --json          # one JSON object
    python benchmarks/onboard_latency.py --repeat 5      # five passes, pooled, and the passes meeting the targets
    python benchmarks/onboard_latency.py --model runs/cae --frames 2000

Without --model it fits a throwaway CAE (2 epochs; latency does not depend on
the weights) on frames it reads from ../shared/tubs - nothing is written there.
"""
import argparse
import contextlib
import io
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from donkey_latref.evaluation.part_latency import (Timings, alternating_times, load_frames, percentile,
                                                  quick_detector, torch_frame_fn)

REPO = Path(__file__).resolve().parents[1]
DEFAULT_TUB = REPO.parent / "shared" / "tubs" / "ccloud_office_wood"

TARGET_MS, TARGET_SPEEDUP = 1.0, 2.0   # the car's targets: median ms per frame, and times faster than torch eager

RSS_SCRIPT = r'''
import json, sys
import numpy as np, cv2
frames = [cv2.cvtColor(cv2.imread(p), cv2.COLOR_BGR2RGB) for p in json.loads(sys.argv[2])]
def rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
before = rss_mb()
from donkey_latref.onboard.detector import AnomalyDetector
det = AnomalyDetector(sys.argv[1], threads=1)
for f in frames:
    det.run(f)
print(json.dumps({"before_mb": before, "after_mb": rss_mb(), "torch_loaded": "torch" in sys.modules}))
'''


def count_flops(cae_model, contract):
    """Multiply-accumulates of one forward pass (conv, transposed conv, linear), x2 = FLOPs; + PCC."""
    import torch
    from torch import nn
    macs = []

    def hook(module, inputs, output):
        x = inputs[0]
        if isinstance(module, nn.Conv2d):
            k = module.kernel_size[0] * module.kernel_size[1]
            macs.append(output.shape[2] * output.shape[3] * module.out_channels * module.in_channels * k)
        elif isinstance(module, nn.ConvTranspose2d):
            k = module.kernel_size[0] * module.kernel_size[1]
            macs.append(x.shape[2] * x.shape[3] * module.in_channels * module.out_channels * k)
        elif isinstance(module, nn.Linear):
            macs.append(module.in_features * module.out_features)
    handles = [m.register_forward_hook(hook) for m in cae_model.modules()
               if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear))]
    with torch.no_grad():
        cae_model(torch.zeros(1, 3, contract.height, contract.width))
    for h in handles:
        h.remove()
    pixels = 3 * contract.height * contract.width
    return 2 * sum(macs) + 8 * pixels       # PCC: means, centring, products, norms: ~8 flops per value


def measure_rss(onnx_path, frame_paths):
    proc = subprocess.run([sys.executable, "-c", RSS_SCRIPT, str(onnx_path), json.dumps(frame_paths[:200])],
                          cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.PIPE, universal_newlines=True,
                          timeout=300)
    if proc.returncode != 0:
        raise RuntimeError("RSS subprocess failed: %s" % proc.stderr[-2000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def rule_times(part, det, frames):
    """Median microseconds a frame of the part's physical rules (``LiveRules.push`` on the gray frame at
    model size, as the part calls it) and, timed apart, of the frozen test's ``repeat_motion``, over the
    real ``frames`` (a running camera: no frame repeats, so each costs the ring's four differences and
    their band sums) at a constant throttle. A tight loop with warm caches: inside the part, between
    inferences, they may cost a little more."""
    import cv2
    from donkey_latref.onboard import driving
    calibration = (part.calibration or {}).get("driving")
    rules = driving.LiveRules(calibration, part.window) if calibration else None
    grays = [cv2.cvtColor(det.contract.resize(f), cv2.COLOR_RGB2GRAY) for f in frames]
    push, repeat, earlier = [], [], []
    for g in grays:
        t0 = time.perf_counter()
        driving.repeat_motion(earlier, g)
        repeat.append(time.perf_counter() - t0)
        earlier = driving.remember(earlier, g)
        if rules is not None:
            t0 = time.perf_counter()
            rules.push(g, 0.4)
            push.append(time.perf_counter() - t0)
    us = lambda xs: float(np.median(xs)) * 1e6 if xs else float("nan")   # noqa: E731
    return us(push), us(repeat)


def meets_targets(part_ms, torch_ms):
    """Whether a part's median meets both targets against torch's median."""
    return part_ms <= TARGET_MS and torch_ms >= TARGET_SPEEDUP * part_ms


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tub", default=str(DEFAULT_TUB), help="real tub to read frames from (read-only)")
    ap.add_argument("--frames", type=int, default=1000, help="frames to time (default 1000)")
    ap.add_argument("--model", default=None, metavar="MODEL_DIR", help="a fitted model folder (default: quick fit)")
    ap.add_argument("--warmup", type=int, default=50, help="untimed frames per runtime first")
    ap.add_argument("--block", type=int, default=50,
                    help="frames per block; blocks alternate between the two runtimes (same load, warm caches)")
    ap.add_argument("--repeat", type=_at_least_one, default=1, metavar="N",
                    help="timed passes over the frames (pooled; each pass's medians are listed, and how many "
                         "passes met the targets)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)

    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401  (banner)
    import torch
    torch.set_num_threads(1)
    with contextlib.suppress(RuntimeError):
        torch.set_num_interop_threads(1)
    from donkey_latref import defaults
    from donkey_latref.offline.export import export_detector
    from donkey_latref.onboard.detector import AnomalyDetector

    frames, paths = load_frames(args.tub, args.frames)
    if len(frames) < args.frames:
        sys.exit("%s has only %d readable frames, %d asked" % (args.tub, len(frames), args.frames))
    if args.model:
        from donkey_latref.offline.estimator import LatrefDetector
        det = LatrefDetector.load(args.model)
        model_source = str(args.model)
    else:
        det = quick_detector(frames[:300])
        model_source = "quick fit (2 epochs, 300 frames of %s)" % Path(args.tub).name
    with tempfile.TemporaryDirectory() as tmp:
        int8 = defaults.EXPORT_WEIGHTS == "int8"
        onnx_path = export_detector(det, Path(tmp) / "detector.onnx", int8=int8)      # what `latref export` writes
        float_path = export_detector(det, Path(tmp) / "detector-float32.onnx")
        camera = (frames[0].shape[1], frames[0].shape[0], 3)
        def make_part(path=onnx_path, **kw):
            return AnomalyDetector(str(path), threads=1, camera_size=camera, **kw)
        part = make_part()
        torch_run = torch_frame_fn(det, make_part)
        # resize + normalise + inference + PCC: the same part deciding on the PCC alone
        pcc_part = make_part(decision="pcc")
        torch_pcc_run = torch_frame_fn(det, lambda: make_part(decision="pcc"))
        part32 = make_part(float_path)
        comparisons = {"default": (part.run, torch_run), "pcc": (pcc_part.run, torch_pcc_run),
                       "float32": (part32.run, torch_run)}
        timings = {k: (Timings(), Timings()) for k in comparisons}
        passes = []                      # per pass: {comparison: (part median ms, torch median ms)}
        for _ in range(args.repeat):     # a pass: the three two-way comparisons, one after the other
            medians = {}
            for name, pair in comparisons.items():
                got = alternating_times(pair, frames, args.warmup, args.block)
                medians[name] = tuple(t.median_ms() for t in got)
                for pooled, t in zip(timings[name], got):
                    pooled.extend(t)
            passes.append(medians)
        (ort, torch_d), (pcc_ort, pcc_torch), (f32, f32_torch) = [timings[k] for k in ("default", "pcc", "float32")]
        ort_t, ort_cpu, p_ort, torch_t, torch_cpu, p_torch = (ort.times, ort.cpu, ort.scores, torch_d.times,
                                                              torch_d.cpu, torch_d.scores)
        pcc_ort_t, pcc_torch_t, f32_t, p_f32, f32_torch_t = (pcc_ort.times, pcc_torch.times, f32.times,
                                                             f32.scores, f32_torch.times)
        diff = np.abs(np.asarray(p_ort, float) - np.asarray(p_torch, float))
        agree = int(np.sum(np.abs(np.asarray(p_f32) - np.asarray(f32_torch.scores)) < 1e-5))
        # inference alone, for the Nano estimate
        x = det.contract.preprocess(frames[0])
        infer, infer_torch, infer32 = [], [], []
        from donkey_latref.offline.export import ScoringGraph
        graph = ScoringGraph.of(det).eval()       # the exported graph's own forward, its pixel weights too
        xt = torch.from_numpy(x)
        for _ in range(500):
            t0 = time.perf_counter()
            part._runner.run(x, ["pcc"])
            infer.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            with torch.inference_mode():
                graph(xt)
            infer_torch.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            part32._runner.run(x, ["pcc"])
            infer32.append(time.perf_counter() - t0)
        rules_us, repeat_us = rule_times(part, det, frames)
        rss = measure_rss(onnx_path, paths)
    flops = count_flops(det.model_, det.contract)
    result = {
        "frames": len(frames), "tub": Path(args.tub).name, "model": model_source, "model_id": det.model_id,
        "input": "%dx%d camera -> %dx%d model" % (frames[0].shape[1], frames[0].shape[0], det.contract.width,
                                                  det.contract.height),
        "ort_ms_median": percentile(ort_t, 50), "ort_ms_p99": percentile(ort_t, 99),
        "torch_ms_median": percentile(torch_t, 50), "torch_ms_p99": percentile(torch_t, 99),
        "speedup_median": percentile(torch_t, 50) / percentile(ort_t, 50),
        "ort_cpu_ms_median": percentile(ort_cpu, 50), "torch_cpu_ms_median": percentile(torch_cpu, 50),
        "speedup_cpu_median": percentile(torch_cpu, 50) / percentile(ort_cpu, 50),
        "ort_infer_only_ms_median": percentile(infer, 50),
        "torch_infer_only_ms_median": percentile(infer_torch, 50),
        "speedup_infer_only": percentile(infer_torch, 50) / percentile(infer, 50),
        "weights": defaults.EXPORT_WEIGHTS,
        "pcc_max_abs_diff": float(diff.max()), "pcc_mean_abs_diff": float(diff.mean()),
        "pcc_agree_1e-5": agree / float(len(p_f32)),
        "repeat": args.repeat, "targets": {"ms_median": TARGET_MS, "speedup": TARGET_SPEEDUP},
        "passes": [{k: {"ort_ms_median": o, "torch_ms_median": t, "speedup_median": t / o} for k, (o, t) in m.items()}
                   for m in passes],
        "passes_meeting_targets": {k: sum(meets_targets(*m[k]) for m in passes) for k in comparisons},
        "pcc_signal": {"ort_ms_median": percentile(pcc_ort_t, 50), "ort_ms_p99": percentile(pcc_ort_t, 99),
                       "torch_ms_median": percentile(pcc_torch_t, 50),
                       "speedup_median": percentile(pcc_torch_t, 50) / percentile(pcc_ort_t, 50)},
        "float32": {"ort_ms_median": percentile(f32_t, 50), "ort_ms_p99": percentile(f32_t, 99),
                    "torch_ms_median": percentile(f32_torch_t, 50),
                    "speedup_median": percentile(f32_torch_t, 50) / percentile(f32_t, 50),
                    "infer_only_ms_median": percentile(infer32, 50)},
        "rules_us_median": rules_us, "repeat_us_median": repeat_us,
        "rss_added_mb": rss["after_mb"] - rss["before_mb"], "rss_part_process_torch_loaded": rss["torch_loaded"],
        "model_mflops": flops / 1e6,
        "achieved_gflops_ort_1thread": flops / (percentile(infer, 50) / 1000.0) / 1e9,
        "signal": part.signal, "threads": 1, "providers": part.providers, "onnxruntime": _version("onnxruntime"),
        "torch": torch.__version__, "cpu": _cpu(), "python": platform.python_version(),
        "load_avg_1min": os.getloadavg()[0],
    }
    if args.json:
        print(json.dumps(result, sort_keys=True))
        return 0
    print("AnomalyDetector.run per frame (resize + normalise + inference + PCC + %s decision), 1 thread, "
          "%d real frames of %s, %s; %s weights (what `latref export` writes)"
          % (part.signal, result["frames"], result["tub"], result["input"], result["weights"]))
    print("%-22s %10s %10s" % ("", "median ms", "p99 ms"))
    print("%-22s %10.3f %10.3f" % ("onnxruntime (part)", result["ort_ms_median"], result["ort_ms_p99"]))
    print("%-22s %10.3f %10.3f" % ("torch eager", result["torch_ms_median"], result["torch_ms_p99"]))
    print("%-22s %10.3f %10.3f   (CPU time of the calling thread, median)" % (
        "CPU ms ort / torch", result["ort_cpu_ms_median"], result["torch_cpu_ms_median"]))
    print("%-22s %10.3f %10.3f   (the part deciding on the PCC alone: resize + normalise + inference + PCC)" % (
        "ort / torch, pcc", result["pcc_signal"]["ort_ms_median"], result["pcc_signal"]["torch_ms_median"]))
    print("speed-up deciding on the PCC alone %.2fx" % result["pcc_signal"]["speedup_median"])
    f = result["float32"]
    print("%-22s %10.3f %10.3f   (the part on the --weights float32 export; torch %.3f ms: %.2fx; its PCC "
          "within 1e-5 of torch on %.0f%% of frames)" % ("onnxruntime, float32", f["ort_ms_median"], f["ort_ms_p99"],
                                                         f["torch_ms_median"], f["speedup_median"],
                                                         100 * result["pcc_agree_1e-5"]))
    print("the default file's PCC within %.1e of torch's (mean %.1e)" % (result["pcc_max_abs_diff"],
                                                                       result["pcc_mean_abs_diff"]))
    print("inference + PCC alone: onnxruntime %.3f ms, torch %.3f ms (%.2fx)" % (
        result["ort_infer_only_ms_median"], result["torch_infer_only_ms_median"], result["speedup_infer_only"]))
    print("speed-up %.2fx; inference alone %.3f ms; model %.1f MFLOPs (%.1f GFLOP/s achieved); "
          "part RSS +%.1f MB; load avg %.2f; %s"
          % (result["speedup_median"], result["ort_infer_only_ms_median"], result["model_mflops"],
             result["achieved_gflops_ort_1thread"], result["rss_added_mb"], result["load_avg_1min"], result["cpu"]))
    print("the physical rules alone: %.1f us a frame (of it the frozen test's repeat: %.1f us)" % (
        result["rules_us_median"], result["repeat_us_median"]))
    print("passes meeting both targets (median <= %.1f ms, >= %.0fx torch): %s" % (
        TARGET_MS, TARGET_SPEEDUP, ", ".join("%s %d of %d" % (k, v, args.repeat)
                                            for k, v in result["passes_meeting_targets"].items())))
    if args.repeat > 1:
        print("per pass, part / torch median ms: " + "; ".join(
            ", ".join("%s %.3f / %.3f" % (k, v["ort_ms_median"], v["torch_ms_median"]) for k, v in m.items())
            for m in result["passes"]))
    return 0


def _at_least_one(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError("%r: at least one pass" % text)
    return value


def _version(name):
    try:
        return __import__(name).__version__
    except Exception:
        return None


def _cpu():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


if __name__ == "__main__":
    sys.exit(main())
