"""How fast is `latref clean`? Cache build, training (real data path vs random tensors), scoring,
and the wall time of `latref clean` on the whole 14,135-frame office tub at default settings.

    python benchmarks/clean_speed.py            # full run (about 5 minutes on 2 cores)
    python benchmarks/clean_speed.py --quick    # 2,000 frames, no full clean

Prints a markdown table. Ratios are measured side by side in one run.
"""
import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
OFFICE = ROOT.parent / "shared" / "tubs" / "ccloud_office_wood"


def time_cache(tmp):
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.frame_cache import build_or_load
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.sidecar import sidecar_dir
    tub = open_tub(OFFICE)
    sc = sidecar_dir(OFFICE, workdir=tmp)
    t0 = time.perf_counter()
    cache = build_or_load(tub, FrameContract(), sc, progress=False)
    built = time.perf_counter() - t0
    t0 = time.perf_counter()
    build_or_load(open_tub(OFFICE), FrameContract(), sc, progress=False)
    reused = time.perf_counter() - t0
    return cache, built, reused


def time_training(frames, steps, batch=256):
    """Same model, same steps: real uint8 frames through the training data path vs ready float tensors."""
    from donkey_latref.offline.model import CAE, CAEConfig
    from donkey_latref.offline.training import epsilon, to_batch, nearest_reference

    def run(get_batch):
        torch.manual_seed(0)
        model = CAE(CAEConfig())
        opt = torch.optim.Adam(model.parameters(), lr=5e-4)
        refs = torch.rand(200, 256)
        t0 = time.perf_counter()
        for s in range(steps):
            x = get_batch(s)
            rec, h = model(x)
            near = refs[nearest_reference(h.detach(), refs)]
            loss = epsilon(rec, x, "l2") + epsilon(h, near, "l2")
            opt.zero_grad()
            loss.backward()
            opt.step()
        return time.perf_counter() - t0

    rng = np.random.RandomState(0)
    perm = rng.permutation(len(frames))
    n_b = len(frames) // batch
    real = lambda s: to_batch(frames, perm[(s % n_b) * batch:(s % n_b + 1) * batch])  # noqa: E731
    fake_t = torch.rand(8, batch, 3, 64, 64)
    fake = lambda s: fake_t[s % 8]  # noqa: E731
    t_fake1 = run(fake)
    t_real = run(real)
    t_fake2 = run(fake)
    t_fake = min(t_fake1, t_fake2)
    return steps * batch / t_real, steps * batch / t_fake, t_real / t_fake - 1


def time_scoring(frames):
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.training import TrainConfig
    det = LatrefDetector(train=TrainConfig(epochs=1))
    det.fit(frames[:512], progress=False)
    t0 = time.perf_counter()
    det.score_samples(frames)
    return len(frames) / (time.perf_counter() - t0)


def time_clean(tmp):
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "donkey_latref", "clean", str(OFFICE), "--workdir", str(tmp), "--quiet"],
                       cwd=ROOT, capture_output=True, text=True)
    if p.returncode:
        raise SystemExit(p.stderr)
    wall = time.perf_counter() - t0
    summary = json.loads(next(Path(tmp).glob("ccloud_office_wood-*/summary.json")).read_text())
    return wall, summary


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if not OFFICE.is_dir():
        raise SystemExit("needs ../shared/tubs/ccloud_office_wood")
    res = {"torch_threads": torch.get_num_threads()}
    with tempfile.TemporaryDirectory() as tmp:
        cache, built, reused = time_cache(Path(tmp) / "cache")
        frames = np.asarray(cache.frames[: 2000 if args.quick else len(cache.frames)])
        res["frames"] = len(cache.frames)
        res["cache_build_fps"] = len(cache.frames) / built
        res["cache_reuse_s"] = reused
        real, fake, overhead = time_training(frames, steps=10 if args.quick else 30)
        res.update(train_fps_real=real, train_fps_random=fake, data_path_overhead=overhead)
        res["score_fps"] = time_scoring(frames)
        if not args.quick:
            wall, summary = time_clean(Path(tmp) / "clean")
            res.update(clean_wall_s=wall, clean_flagged=summary["flagged"], clean_live=summary["live"])
    if args.json:
        print(json.dumps(res))
        return
    rows = [("frames in tub", "%d" % res["frames"]),
            ("cache build (decode + resize, 1st run)", "%.0f frames/s" % res["cache_build_fps"]),
            ("cache reuse (unchanged tub)", "%.2f s" % res["cache_reuse_s"]),
            ("training, real data path", "%.0f frames/s" % res["train_fps_real"]),
            ("training, random tensors (same model)", "%.0f frames/s" % res["train_fps_random"]),
            ("data path overhead (target <= 10%)", "%+.1f%%" % (100 * res["data_path_overhead"])),
            ("scoring", "%.0f frames/s" % res["score_fps"])]
    if "clean_wall_s" in res:
        rows.append(("`latref clean` whole tub, defaults (target <= 300 s)", "%.0f s (%d of %d flagged)"
                     % (res["clean_wall_s"], res["clean_flagged"], res["clean_live"])))
    print("| measure | value |\n|---|---|")
    for k, v in rows:
        print("| %s | %s |" % (k, v))


if __name__ == "__main__":
    main()
