"""Which reconstruction score should stand beside the image signals? The issue's list, measured.

    python docs/research/scripts/score_choice.py --out /tmp/latref-bench/quick [--epochs 10] [--seeds 3]

On every dataset of a finished `latref bench detect --draws N` run (real tubs and the simulator's
sessions; run that first, it builds them), fits the default CAE for ``--epochs`` (the default's own
10, not the quick profile's 4-5) per seed and scores every frame with each variant of
``donkey_latref.evaluation.reconstruction_scores``: the global PCC (paper eq. 8), MSE, patch-wise PCC (4x4
and 8x8 tiles, their mean or minimum), gradient correlation, SSIM (mean, lowest tile), latent rarity
(distance to the nearest latent of another lap), plus "none" (the image signals alone) and the PCC
averaged over the seeds (an ensemble). Prints per dataset (draws and seeds pooled, mean +- sd):
the AUROC of the raw score, and recall / precision of the default fused decision with that score in
the PCC's place. Scores are cached under OUT/score_variants/ (resumable); about 25 s per fit here.
"""
import argparse
import contextlib
import io
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from donkey_latref.evaluation.redecide import signals_current, spots_window_now  # the image signals' cache version

ENSEMBLE = "pcc, mean of the seeds"


def fit_and_score(ds, epochs, seed, bd):
    from donkey_latref.evaluation.reconstruction_scores import score_frames
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.tub_frames import training_frames
    det = bd.make_detector("latref", epochs, seed)
    det, tubs, _ = pipeline.fit([ds.tub], det, workdir=None, progress=False)
    frames = np.asarray(training_frames(tubs))
    if len(frames) != len(ds.truth[tubs[0].usable]):     # the truth of the frames scored (live, readable)
        raise SystemExit("%s: %d frames but %d labels" % (ds.name, len(frames), len(ds.truth[tubs[0].usable])))
    return score_frames(det, frames)


def image_signals_of(out, name, ds, bd):
    """{truth, indexes, every image signal} of a grid dataset: the cache of ``latref bench redecide`` when it has them all."""
    cache = out / "data" / name / "redecide_signals.npz"
    if cache.is_file():
        signals = {k: v for k, v in np.load(cache).items() if k != "pcc"}
        if signals_current(signals):
            return signals
    usable, indexes, raw = bd.tub_image_signals(ds.tub)      # the CAE-free signals: no refit needed
    return dict(raw, truth=ds.truth[usable], indexes=indexes, spots_window=spots_window_now())


def dataset_scores(out, name, epochs, seed, bd):
    from donkey_latref.evaluation import detect_datasets as dd
    cache = out / "score_variants" / ("%s-e%d-s%d.npz" % (name, epochs, seed))
    profile = json.loads((out / "data" / name / "dataset.json").read_text()).get("profile", "quick")
    if cache.is_file():
        data = dict(np.load(cache))
        if signals_current(data):
            return data
        # scored before a signal joined or changed: new image signals, the CAE's scores kept
        ds = dd.build_dataset(name, dd.PROFILES[profile], out, dd.default_tubs_root())
        data.update(image_signals_of(out, name, ds, bd))
        np.savez(cache, **data)
        return data
    cache.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    ds = dd.build_dataset(name, dd.PROFILES[profile], out, dd.default_tubs_root())
    scores = fit_and_score(ds, epochs, seed, bd)
    signals = image_signals_of(out, name, ds, bd)
    n = len(signals["truth"])
    np.savez(cache, **signals, **{"score:" + k: v[:n] for k, v in scores.items()})
    print("  %s seed %d: %.0f s" % (name, seed, time.time() - t0), file=sys.stderr, flush=True)
    return dict(np.load(cache))


def evaluate(d, score, cfg):
    """(AUROC of the raw score, recall, precision of the fused decision with it as the PCC)."""
    from sklearn.metrics import roc_auc_score
    from donkey_latref.offline.thresholds import decide
    from donkey_latref.offline.tubs import segments
    truth = d["truth"].astype(bool)
    auroc = roc_auc_score(truth, -np.nan_to_num(score)) if np.ptp(score) > 0 else 0.5
    raw = {"pcc": score}
    raw.update({k: d[k] for k in cfg.image_signals})
    flags = decide(raw, segments(d["indexes"]), cfg)["anomaly"] == 1
    tp = int((flags & truth).sum())
    return auroc, tp / max(int(truth.sum()), 1), tp / max(int(flags.sum()), 1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="the --out folder of a finished `latref bench detect` run")
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--datasets", nargs="*", help="dataset names (default: every one built under --out but cups)")
    ap.add_argument("--z", type=float, default=None,
                    help="the z every score is judged at in the PCC's place (default: the default's pcc_z, 7)")
    ap.add_argument("--pcc-z", type=float, nargs="*", default=[5.0],
                    help="extra rows: the global PCC at these z's (default 5; the plain row is pcc_z 7)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE[,KEY=VALUE]",
                    help="extra rows: the global PCC under another decision setting, as in latref bench redecide "
                         "(e.g. signals=pcc,sharpness,brightness,static)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    with contextlib.redirect_stdout(io.StringIO()):
        import donkeycar  # noqa: F401  (banner)
    from donkey_latref.evaluation import bench_detect as bd
    from donkey_latref.evaluation import detect_datasets as dd
    out = Path(args.out).expanduser().resolve()
    names = args.datasets or [n for n in dd.dataset_names(draws=64)
                              if (out / "data" / n / "dataset.json").is_file() and not n.startswith("cups")]
    if not names:
        sys.exit("no datasets under %s; run `latref bench detect --out %s --draws 6` first" % (out, out))
    import dataclasses
    cfg = bd.default_decision_config()
    if args.z is not None:
        cfg = dataclasses.replace(cfg, pcc_z=args.z)
    stricter = {"pcc, pcc_z %g" % z: dataclasses.replace(cfg, pcc_z=z) for z in args.pcc_z if z != cfg.pcc_z}
    from donkey_latref.evaluation.redecide import parse_setting
    for text in args.set:
        setting = parse_setting(text)
        stricter["pcc, %s" % json.dumps(setting)] = dataclasses.replace(cfg, **setting)
    rows = {}        # variant -> base dataset -> [(auroc, R, P)]
    for name in names:
        runs = [dataset_scores(out, name, args.epochs, s, bd) for s in range(args.seeds)]
        variants = [k[len("score:"):] for k in runs[0] if k.startswith("score:")]
        for d in runs:
            for v in variants + ["none"]:
                score = d["score:" + v] if v != "none" else np.zeros(len(d["truth"]))
                rows.setdefault(v, {}).setdefault(dd.base_name(name), []).append(evaluate(d, score, cfg))
            for label, c in stricter.items():
                rows.setdefault(label, {}).setdefault(dd.base_name(name), []).append(evaluate(d, d["score:pcc"], c))
        if len(runs) > 1:
            mean = np.mean([d["score:pcc"] for d in runs], axis=0)
            rows.setdefault(ENSEMBLE, {}).setdefault(dd.base_name(name), []).append(evaluate(runs[0], mean, cfg))
    bases = list(dict.fromkeys(dd.base_name(n) for n in names))
    print("Raw AUROC · recall / precision of the default fused decision with the score in the PCC's place")
    print("(each score at z %g / %g on the 1-s scale; %d epochs, %d seeds; mean over draws and seeds, +- sd of "
          "the recall)\n" % (cfg.pcc_z, cfg.short_z_for("pcc"), args.epochs, args.seeds))
    print("| score | " + " | ".join("%s (%d)" % (b, len(rows["pcc"][b])) for b in bases) + " |")
    print("|---|" + "---|" * len(bases))
    for v, per in rows.items():
        cells = []
        for b in bases:
            a = np.asarray(per[b], float)
            cells.append("%.2f · %.3f ± %.3f / %.3f" % (a[:, 0].mean(), a[:, 1].mean(), a[:, 1].std(), a[:, 2].mean()))
        print("| %s | %s |" % (v, " | ".join(cells)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
