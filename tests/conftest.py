"""Session fixtures: small real tubs cut from ../shared/tubs, a model fitted once per session."""
import shutil

import pytest

from shared_tubs import OFFICE


@pytest.fixture(scope="session")
def office_300(tmp_path_factory):
    """300 real frames of the office tub, as a fresh writable tub (read it, never write it)."""
    if not OFFICE.is_dir():
        pytest.skip("../shared/tubs is absent: real-tub tests need it")
    from donkey_latref.evaluation.tub_subset import copy_subset
    dst = tmp_path_factory.mktemp("office") / "tub300"
    copy_subset(OFFICE, dst, start=2000, count=300)
    return dst


@pytest.fixture
def read_only_office(office_300, tmp_path_factory):
    """A copy of office_300 named like the shared tub, with every write bit off (as ../shared is on
    the bench machine, but made here: the test must not depend on how the data were mounted)."""
    import os
    import stat
    dst = tmp_path_factory.mktemp("read_only") / OFFICE.name
    shutil.copytree(office_300, dst, ignore=shutil.ignore_patterns("latref"))
    paths = [dst] + sorted(dst.rglob("*"))
    modes = dict((path, path.stat().st_mode) for path in paths)
    for path in reversed(paths):                      # files before their folders
        os.chmod(path, modes[path] & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    yield dst
    for path in paths:                                # folders first: their files become reachable
        os.chmod(path, modes[path])


@pytest.fixture
def tub_copy(office_300, tmp_path):
    """A private copy of office_300 that a test may modify."""
    dst = tmp_path / "tub"
    shutil.copytree(office_300, dst, ignore=shutil.ignore_patterns("latref"))
    return dst


@pytest.fixture(scope="session")
def fitted_model(office_300, tmp_path_factory):
    """A quickly fitted model folder (2 epochs on 300 real frames)."""
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.training import TrainConfig
    work = tmp_path_factory.mktemp("fitwork")
    det, _, _ = pipeline.fit([office_300], LatrefDetector(train=TrainConfig(epochs=2, n_references=50)),
                             workdir=work, progress=False)
    return det.save(tmp_path_factory.mktemp("model") / "m")


def pytest_collection_modifyitems(config, items):
    """The `ray` tests start a local Ray instance and fit a dozen small models (minutes on 2 cores):
    they run when `-m` names them (`python -m pytest -q tests -m ray`, as .ci/run does), else skip."""
    if "ray" in (config.getoption("markexpr") or ""):
        return
    skip = pytest.mark.skip(reason="a Ray test: run with -m ray (.ci/run does)")
    for item in items:
        if item.get_closest_marker("ray"):
            item.add_marker(skip)
