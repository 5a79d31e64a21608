"""Training speed of the paper's Table I controller (and the small pilot), and what 100 epochs cost.

    python benchmarks/pilot_speed.py [--threads 1] [--batches 6] [--sizes 160x120 80x60]

Prints a markdown table, one row per architecture and input size: forward+backward+Adam frames/s on this CPU
(``--threads`` torch threads; wall time and this process's CPU time, which is what
to read on a shared machine), FLOPs per frame counted from the layer shapes, the
onboard latency of the exported ONNX pilot through ``OnnxPilot`` (1 thread,
p50/p95 ms: the same measure benchmarks/onboard_latency.py gives the detector),
and the paper's setting - 17,600 frames x 100 epochs - on this CPU (measured rate)
vs a GPU estimated from FLOPs (training ~ 3 x forward FLOPs, at an assumed
sustained 25% of an A100's 19.5 TFLOP/s fp32 and of a 2080 Ti's 13.4).
"""
import argparse
import os
import tempfile
import time

PAPER_FRAMES, PAPER_EPOCHS = 17600, 100
GPUS = {"A100 (19.5 TFLOP/s fp32)": 19.5e12, "RTX 2080 Ti (13.4 TFLOP/s fp32)": 13.4e12}
GPU_EFFICIENCY = 0.25


def forward_flops(model, shape):
    """Multiply-adds x 2 of conv and linear layers for one frame of ``shape`` (C, H, W)."""
    import torch
    flops = [0]

    def hook(mod, inp, out):
        if isinstance(mod, torch.nn.Conv2d):
            k = mod.kernel_size[0] * mod.kernel_size[1] * mod.in_channels // mod.groups
            flops[0] += 2 * k * out[0].numel()
        elif isinstance(mod, torch.nn.Linear):
            flops[0] += 2 * mod.in_features * mod.out_features

    hs = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))]
    model.eval()
    with torch.no_grad():
        model(torch.zeros((1,) + shape))
    for h in hs:
        h.remove()
    return flops[0]


def train_rate(model, shape, batch, batches, lr):
    import torch
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    x = torch.rand((batch,) + shape)
    n_out = model(x[:2]).shape[1]
    y = torch.rand(batch, n_out) * 2 - 1

    def step():
        loss = torch.nn.functional.mse_loss(model(x), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step()                                  # warm-up
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(batches):
        step()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return batch * batches / wall, batch * batches / cpu


def onboard_latency(model, cfg, n=300):
    import numpy as np
    from donkey_latref.offline.pilot_training import export_pilot
    from donkey_latref.onboard.pilot import OnnxPilot
    with tempfile.TemporaryDirectory() as d:
        path = export_pilot(model.eval(), cfg, os.path.join(d, "p.onnx"))
        pilot = OnnxPilot(str(path), threads=1, fixed_throttle=0.3)
        frame = np.random.RandomState(0).randint(0, 255, (120, 160, 3)).astype(np.uint8)
        for _ in range(20):
            pilot.run(frame)
        ts = []
        for _ in range(n):
            t0 = time.perf_counter()
            pilot.run(frame)
            ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.percentile(ts, 50)), float(np.percentile(ts, 95))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--batches", type=int, default=6, help="timed training batches per row")
    ap.add_argument("--sizes", nargs="+", default=["160x120", "80x60"], metavar="WxH")
    args = ap.parse_args(argv)
    import torch
    torch.set_num_threads(args.threads)
    from donkey_latref.offline.pilot_training import PilotConfig, build_model
    rows = []
    for size in args.sizes:
        w, h = (int(a) for a in size.split("x"))
        for arch in ("paper", "small"):
            cfg = (PilotConfig.paper(width=w, height=h) if arch == "paper"
                   else PilotConfig(width=w, height=h, throttle=False))
            batch = min(cfg.batch_size, 128)       # the rate per frame barely depends on the batch on a CPU
            model = build_model(cfg)
            fl = forward_flops(model, (3, h, w))
            fps_wall, fps_cpu = train_rate(model, (3, h, w), batch, args.batches, cfg.lr)
            p50, p95 = onboard_latency(model, cfg)
            rows.append((arch, size, sum(p.numel() for p in model.parameters()), fl, batch, fps_wall, fps_cpu, p50, p95))
    print("threads=%d (torch %s)" % (args.threads, torch.__version__))
    print("| arch | input | params | fwd MFLOP/frame | batch | train frames/s (wall) | (per CPU-s) | "
          "OnnxPilot p50 / p95 ms | paper 100 epochs x 17,600 frames: 1 core of this CPU | " +
          " | ".join(GPUS) + " |")
    print("|---|---|---|---|---|---|---|---|---|" + "---|" * len(GPUS))
    for arch, size, params, fl, batch, fw, fc, p50, p95 in rows:
        total = PAPER_FRAMES * PAPER_EPOCHS
        cpu_h = total / fc / 3600.0      # one uncontended core: the per-CPU-second rate
        gpu = ["%.0f s (FLOP bound)" % (3 * fl * total / (peak * GPU_EFFICIENCY)) for peak in GPUS.values()]
        print("| %s | %s | %d | %.1f | %d | %.0f | %.0f | %.2f / %.2f | %.1f h | %s |"
              % (arch, size, params, fl / 1e6, batch, fw, fc, p50, p95, cpu_h, " | ".join(gpu)))
    print("GPU rows are FLOP estimates at %d%% of peak; at these sizes a GPU is usually limited by data loading "
          "(decoding + copying ~1.8 M frames), so expect minutes, not seconds." % int(GPU_EFFICIENCY * 100))


if __name__ == "__main__":
    main()
