"""`latref demo`'s simulator session cleaned with the default decision and without its PCC term.

    python docs/research/scripts/demo_without_pcc.py [--out DIR]

Records the demo's 6,000 mixed-corruption frames (seed 0), cleans them twice (the second time with
`pcc_z` and `short_pcc_z` 1e6, so the PCC decides nothing) and prints the demo's table for each.
Research only (2026-12-24 log): what the autoencoder adds to the default.
"""
import argparse
import shutil
from pathlib import Path


def main():
    import pandas as pd
    from donkey_latref.evaluation.sim.demo import _table, evaluate, read_scores
    from donkey_latref.evaluation.sim.recorder import read_truth, record_session
    from donkey_latref.evaluation.sim.schedule import PAPER_RATIO
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.thresholds import DecisionConfig
    from donkey_latref.offline.training import TrainConfig
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="runs/demo-without-pcc")
    args = ap.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)
    tub = str(Path(args.out) / "sim_tub")
    record_session(tub, 6000, "mixed", PAPER_RATIO, 0, overwrite=True)
    for label, cfg in (("default", DecisionConfig()), ("without the PCC", DecisionConfig(pcc_z=1e6, short_pcc_z=1e6))):
        det = LatrefDetector(train=TrainConfig(epochs=16, batch_size=256, seed=0), decision_config=cfg)
        _, results = pipeline.clean([tub], det, progress=False)
        print(label)
        print(_table(evaluate(pd.DataFrame(read_scores(results[0].sidecar)), read_truth(tub))), flush=True)


if __name__ == "__main__":
    main()
