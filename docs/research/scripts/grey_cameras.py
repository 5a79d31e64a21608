"""The shared tubs as a grayscale camera (donkeycar's IMAGE_DEPTH = 1) would have recorded them.

    python docs/research/scripts/grey_cameras.py copy --out /tmp/greytubs
    python benchmarks/natural_events.py --out runs/natural-grey --tubs-root /tmp/greytubs --steps 800
    python docs/research/scripts/grey_cameras.py injected --tubs /tmp/greytubs --out runs/injected-grey
    python benchmarks/injected_targets.py runs/injected-grey

``copy``: each shared tub copied with its catalogs and manifest as they are (the same ``_index``
values and deletions, so the committed labels hold), every image re-saved as donkeycar's Tub saves
a grey camera's frame (Pillow, mode L: ITU-R 601 luma, its default JPEG quality).

``injected``: ``latref bench detect --profile injected --draws 2 --methods latref --seeds 1`` on
those copies, every frame a dataset writes turned grey after its corruption (the camera sees the
film or the drops, then records one channel), so each dataset is a grey camera's tub.

Research only: no grey camera's tub is among the shared ones, and nothing here chooses a constant.
"""
import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
TUBS = ("ccloud_office_wood", "tlz_vinyl_blacktape", "cl3m3nt_cups_home", "yuki_carpet_dark")


def copy(src_root: Path, out: Path):
    from PIL import Image
    for name in TUBS:
        src, dst = src_root / name, out / name
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns("images", "latref"))
        (dst / "images").mkdir()
        for p in (src / "images").iterdir():
            with Image.open(p) as im:
                im.convert("RGB").convert("L").save(dst / "images" / p.name)
        print(name, "copied grey", flush=True)


def grey(frame):
    """donkeycar's rgb2gray weights, rounded (as Pillow's mode L is): a frame already grey keeps its levels."""
    return np.clip(np.rint(np.dot(frame[..., :3], [0.299, 0.587, 0.114])), 0, 255).astype(np.uint8)


def injected(tubs: Path, out: Path):
    from donkey_latref.cli import main
    from donkey_latref.evaluation import tub_subset
    real = tub_subset.copy_subset

    def grey_copy(src, dst, start=0, count=None, transform=None, **kw):
        def then_grey(k, frame):
            return grey(transform(k, frame) if transform is not None else frame)
        return real(src, dst, start=start, count=count, transform=then_grey, **kw)
    tub_subset.copy_subset = grey_copy           # build_dataset imports it from the module at call time
    return main(["bench", "detect", "--profile", "injected", "--draws", "2", "--methods", "latref", "--seeds", "1",
                 "--threads", "1", "--no-figures", "--tubs", str(tubs), "--out", str(out)])


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    c = sub.add_parser("copy")
    c.add_argument("--out", required=True)
    c.add_argument("--tubs-root", default=str(ROOT.parent / "shared" / "tubs"))
    i = sub.add_parser("injected")
    i.add_argument("--tubs", required=True, help="the grey copies (`copy --out`)")
    i.add_argument("--out", required=True)
    return ap.parse_args(argv)


if __name__ == "__main__":
    args = parse()
    if args.what == "copy":
        copy(Path(args.tubs_root), Path(args.out))
    else:
        sys.exit(injected(Path(args.tubs), Path(args.out)))
