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
YUKI = SHARED_TUBS / "yuki_carpet_dark"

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


def latref_main(*args, cwd=None):
    """`latref ARGS` run in this process through the command's own main(), as the console script runs
    it: (exit code, stdout, stderr) with the same parser, handlers, one-line errors, log lines and
    warnings on stderr as `latref`, without a fresh interpreter importing torch for every call. Tests
    that need a process of their own (a kill, a signal, a closed pipe, another environment) use
    `latref`."""
    import logging
    import os
    import warnings
    from donkey_latref import cli
    out, err = io.StringIO(), io.StringIO()
    root = logging.getLogger()
    handler = logging.StreamHandler(err)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    levels = {name: logging.getLogger(name).level for name in (None, "donkeycar", "PIL", "matplotlib")}
    here = os.getcwd()
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if {"-v", "--verbose"} & set(map(str, args)) else logging.INFO)

    def show(message, category, filename, lineno, file=None, line=None):
        err.write(warnings.formatwarning(message, category, filename, lineno, line))
    try:
        os.chdir(str(cwd or ROOT))
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), warnings.catch_warnings():
            warnings.resetwarnings()                       # a fresh interpreter's filters: deprecations hidden
            for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
                warnings.simplefilter("ignore", category)
            warnings.showwarning = show
            try:
                rc = cli.main([str(a) for a in args])
            except SystemExit as exc:                      # argparse: --help, --version, a bad option
                rc = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    finally:
        os.chdir(here)
        root.removeHandler(handler)
        for name, level in levels.items():
            logging.getLogger(name).setLevel(level)
    return rc, out.getvalue(), err.getvalue()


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


def images_back(tub):
    """The 0.1.0 fixture (tests/data/v0_1_0) keeps its first 12 images only, to stay small: put a copy of
    the first in place of each missing one, so that donkey train's filter, which reads every kept
    record's image, sees the tub whole."""
    import json
    import shutil
    first = None
    for path in sorted(Path(tub).glob("catalog_*.catalog")):
        for line in path.read_text().splitlines():
            if line.strip():
                image = Path(tub) / "images" / json.loads(line)["cam/image_array"]
                first = first or image
                if not image.exists():
                    shutil.copy(str(first), str(image))


def trained_on(tub):
    """The _index values donkey train would train on: donkeycar's TubDataset with latref's filter."""
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.config import Config
        from donkeycar.pipeline.types import TubDataset
    from donkey_latref.onboard.train_filter import latref_train_filter
    cfg = Config()
    cfg.TRAIN_FILTER = latref_train_filter()
    return set(int(r.underlying["_index"]) for r in TubDataset(cfg, [str(tub)]).get_records())
