"""The CAE's latent at 256 (Table I, the default) against 128 (the paper's Section VI): car latency, and the PCC on walls.

    python docs/research/scripts/latent_size.py                                  # latency table (about 2 minutes)
    python docs/research/scripts/latent_size.py --walls /tmp/latref-bench/quick  # + PCC AUROC at 10 epochs (about 15 min)
    python docs/research/scripts/latent_size.py --grid /tmp/latref-bench/quick   # + the quick grid at 128 (about 35 min)

Most of the float32 part's inference is its two fully connected layers (4096 x latent weights each,
memory-bound: docs/research/), so a 128 latent halves their bytes. Latency: the default part and
the PCC-only part for each latent, and torch eager for each, one thread, all eight runners in
alternating blocks of 50 frames over the same real frames in one run (throwaway 1-epoch fits:
latency does not depend on the weights). ``--walls OUT``: the default refitted at its own 10 epochs
on the grid's wall-hit datasets (``latref bench detect --out OUT`` built them), 3 seeds per latent,
and the raw PCC's AUROC - what the smaller latent costs the reconstruction score where the
image signals do not decide. ``--grid OUT``: the default's cells of the quick grid (6 draws x 3
seeds of office, tlz, sim and cups) again with a 128 latent, under ``OUT/latent128`` (its ``data``
a link to ``OUT/data``: the same datasets, and the default's cells under OUT untouched, which the
re-deciding scripts read), then recall / precision pooled per dataset beside the default's cells.
"""
import argparse
import contextlib
import dataclasses
import io
import logging
import sys
import tempfile
from pathlib import Path

import numpy as np

LATENTS = (256, 128)
RUNNERS = ("part", "torch", "pcc part", "pcc torch")


def latency(frames, block=50, warmup=50):
    """{latent: {runner: median ms}} of the eight runners, alternating blocks in one pass."""
    from donkey_latref.evaluation import part_latency as ol
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.export import export_detector
    from donkey_latref.offline.model import CAEConfig
    from donkey_latref.onboard.detector import AnomalyDetector
    runs = {}
    tmp = tempfile.mkdtemp()
    camera = (frames[0].shape[1], frames[0].shape[0], 3)
    for latent in LATENTS:
        fitted = ol.quick_detector(frames[:200], epochs=1, detector=LatrefDetector(cae=CAEConfig(latent_dim=latent)))
        path = str(export_detector(fitted, Path(tmp) / ("latent%d.onnx" % latent)))
        part = AnomalyDetector(path, threads=1, camera_size=camera)
        pcc_part = AnomalyDetector(path, threads=1, camera_size=camera, decision="pcc")
        runs[latent] = {"part": part.run,
                        "torch": ol.torch_frame_fn(fitted, lambda: AnomalyDetector(path, threads=1, camera_size=camera)),
                        "pcc part": pcc_part.run,
                        "pcc torch": ol.torch_frame_fn(fitted, lambda: AnomalyDetector(path, threads=1, camera_size=camera,
                                                                                      decision="pcc"))}
    order = [(latent, r) for latent in LATENTS for r in RUNNERS]
    got = ol.alternating_times([runs[latent][r] for latent, r in order], frames, warmup=warmup, block=block)
    medians = dict(zip(order, (t.median_ms() for t in got)))
    return {latent: {r: medians[(latent, r)] for r in RUNNERS} for latent in LATENTS}


def wall_aurocs(out, names=("office-wallhit", "tlz-wallhit"), seeds=(0, 1, 2)):
    """{(dataset, latent): [PCC AUROC per seed]} of the default at its own epochs."""
    from donkey_latref.evaluation import detect_datasets as dd
    from donkey_latref.evaluation import metrics
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.model import CAEConfig
    got = {}
    for name in names:
        ds = dd.build_dataset(name, dd.PROFILES["quick"], Path(out), dd.default_tubs_root())
        for latent in LATENTS:
            for seed in seeds:
                det = LatrefDetector(cae=CAEConfig(latent_dim=latent))
                det.train = dataclasses.replace(det.train, seed=seed)
                _, _, results = pipeline.fit([ds.tub], det, workdir=None, progress=False)
                res = results[0]
                m = metrics.detection(ds.truth[res.indexes], res.anomaly == 1, res.pcc, res.smoothed)
                got.setdefault((name, latent), []).append((m["auroc"], m["recall"], m["precision"]))
    return got


def pooled_cells(out):
    """{dataset (draws pooled): (mean recall, mean precision, cells)} of the newest default (``latref``)
    cell per dataset and seed under ``out`` (older configs and ``latref-central`` left out)."""
    import re
    from donkey_latref.evaluation import bench_detect as bd
    names = sorted(p.name for p in (Path(out) / "cells").iterdir() if p.is_dir())
    rows = {}
    for cell in bd.finished_cells(out, names, ["latref"], 3):
        v = cell["variants"]["latref"]
        rows.setdefault(re.sub(r"-d\d+$", "", cell["dataset"]), []).append((v["recall"], v["precision"]))
    return {k: tuple(np.mean(v, axis=0)) + (len(v),) for k, v in sorted(rows.items())}


def grid_at(out, latent, draws=6, seeds=3):
    """The quick grid's default cells with ``latent``, in OUT/latent<N> sharing OUT's datasets."""
    import os
    from donkey_latref.evaluation import bench_detect as bd
    out = Path(out).expanduser().resolve()
    other = out / ("latent%d" % latent)
    other.mkdir(parents=True, exist_ok=True)
    link = other / "data"
    if link.is_symlink() and not link.exists():      # a dangling link from a moved OUT
        link.unlink()
    if not link.exists():
        os.symlink(str(out / "data"), str(link))
    original = bd.make_detector

    def make_detector(method, epochs, seed):
        det = original(method, epochs, seed)
        if method in ("latref", "latref-central"):
            det.cae = dataclasses.replace(det.cae, latent_dim=latent)
        return det
    bd.make_detector = make_detector
    try:
        bd.run(profile="quick", out=other, methods=["latref"], datasets=["office", "tlz", "sim", "cups"],
               seeds=seeds, draws=draws, figures=False)
    finally:
        bd.make_detector = original
    return other


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000, help="real frames to time")
    ap.add_argument("--walls", default=None, metavar="OUT", help="also refit the grid's wall-hit datasets under OUT")
    ap.add_argument("--grid", default=None, metavar="OUT", help="also run the quick grid's default cells at 128 beside OUT's")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401  (banner)
    import torch
    torch.set_num_threads(1)
    from donkey_latref.evaluation import part_latency as ol
    from donkey_latref.evaluation.detect_datasets import default_tubs_root
    frames, _ = ol.load_frames(str(default_tubs_root() / "ccloud_office_wood"), args.frames)
    ms = latency(frames)
    print("| latent | default part ms | torch ms | speed-up | PCC-only part ms | torch ms | speed-up |")
    print("|---|---|---|---|---|---|---|")
    for latent in LATENTS:
        m = ms[latent]
        print("| %d | %.3f | %.3f | %.2fx | %.3f | %.3f | %.2fx |" % (
            latent, m["part"], m["torch"], m["torch"] / m["part"], m["pcc part"], m["pcc torch"],
            m["pcc torch"] / m["pcc part"]))
    if args.walls:
        print()
        print("| dataset | latent | PCC AUROC per seed | mean | fused recall / precision (mean) |")
        print("|---|---|---|---|---|")
        for (name, latent), rows in wall_aurocs(args.walls).items():
            a = np.array(rows)
            print("| %s | %d | %s | %.3f | %.3f / %.3f |" % (name, latent, " / ".join("%.3f" % v for v in a[:, 0]),
                                                             a[:, 0].mean(), a[:, 1].mean(), a[:, 2].mean()))
    if args.grid:
        other = grid_at(args.grid, LATENTS[1])
        base, small = pooled_cells(args.grid), pooled_cells(other)
        print()
        print("| dataset (draws x seeds pooled) | latent %d recall / precision | latent %d | cells |" % LATENTS)
        print("|---|---|---|---|")
        for name in base:
            if name in small:
                print("| %s | %.3f / %.3f | %.3f / %.3f | %d / %d |" % ((name,) + base[name][:2] + small[name][:2]
                                                                  + (base[name][2], small[name][2])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
