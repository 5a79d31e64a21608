"""The owner's own erasures as events: cups with every soft-deleted record live again, `latref clean`, then
`latref eval` against the owner's runs and the labels.

    python docs/research/scripts/owner_runs.py [--out DIR] [--threads 1]

Copies `../shared/tubs/cl3m3nt_cups_home` with every record live (`copy_subset(live_only=False)`: the
copy's `_index` is the source's, so `tests/data/events/cl3m3nt_cups_home.csv` applies as it is), runs
the default `latref clean` on it and prints `latref eval --per-event` for all events and for the owner's
runs alone (`--sources owner`). Research only (2026-12-24 log): what an owner erases is the judge of
what latref should find, and cups' owner erased 26 runs (3,042 records) that latref never scores on
the real tub.
"""
import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
CUPS = ROOT.parent / "shared" / "tubs" / "cl3m3nt_cups_home"
EVENTS = ROOT / "tests" / "data" / "events" / "cl3m3nt_cups_home.csv"


def main(argv=None):
    from donkey_latref.evaluation.tub_subset import copy_subset
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="runs/owner_runs", help="where the copy and its scores go")
    ap.add_argument("--threads", default="1", help="torch threads for the fit (0 = all cores)")
    args = ap.parse_args(argv)
    if not CUPS.is_dir():
        raise SystemExit("%s is absent" % CUPS)
    out = Path(args.out)
    tub, work = out / "cups_all", out / "work"
    if not tub.is_dir():
        print("copied %d records, all live" % copy_subset(CUPS, tub, 0, None, live_only=False), flush=True)
    latref = [sys.executable, "-m", "donkey_latref"]
    subprocess.run(latref + ["clean", str(tub), "--workdir", str(work), "--quiet", "--threads", args.threads],
                   check=True)
    for extra in ([], ["--sources", "owner"]):
        subprocess.run(latref + ["eval", str(tub), "--workdir", str(work), "--events", str(EVENTS), "--per-event"]
                       + extra, check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
