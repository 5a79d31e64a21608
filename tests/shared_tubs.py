"""Paths to the real tubs in ../shared and small helpers that tests in every room share.

A plain module (not conftest.py): each test room has its own conftest, and
``from conftest import`` would pick whichever was imported first.
"""
import contextlib
import io
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_TUBS = ROOT.parent / "shared" / "tubs"
OFFICE = SHARED_TUBS / "ccloud_office_wood"
CUPS = SHARED_TUBS / "cl3m3nt_cups_home"
VINYL = SHARED_TUBS / "tlz_vinyl_blacktape"

needs_shared = pytest.mark.skipif(not OFFICE.is_dir(), reason="../shared/tubs is absent: real-tub tests need it")


def import_donkeycar_tub():
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.tub_v2 import Tub
    return Tub


def latref(*args, cwd=None):
    """Run the real `latref` command; returns (exit code, stdout, stderr)."""
    p = subprocess.run([sys.executable, "-m", "donkey_latref", *map(str, args)], cwd=cwd or ROOT,
                       capture_output=True, text=True, timeout=600)
    return p.returncode, p.stdout, p.stderr


def load_script(path):
    """A script (benchmarks/NAME.py, docs/research/scripts/NAME.py) as a module: they are scripts, not a
    package, and import nothing but the package."""
    import importlib.util
    path = ROOT / path
    spec = importlib.util.spec_from_file_location(path.stem, str(path))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def deleted_indexes(tub):
    """The manifest's deleted_indexes of a tub, as a set."""
    import json
    return set(json.loads((Path(tub) / "manifest.json").read_text().splitlines()[4])["deleted_indexes"])


def trained_on(tub):
    """The _index values donkey train would train on: donkeycar's TubDataset with latref's filter."""
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.config import Config
        from donkeycar.pipeline.types import TubDataset
    from donkey_latref.onboard.train_filter import latref_train_filter
    cfg = Config()
    cfg.TRAIN_FILTER = latref_train_filter()
    return set(int(r.underlying["_index"]) for r in TubDataset(cfg, [str(tub)]).get_records())
