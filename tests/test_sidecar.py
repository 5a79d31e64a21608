"""The sidecar's versions: what latref writes says its schema, and a newer one is refused in one line
by every reader - offline, `latref restore` and donkey train's filter (which falls back on the live tags)."""
import json
import logging
import shutil
from pathlib import Path

import pytest

from donkey_latref import sidecar
from donkey_latref.errors import LatrefError
from shared_tubs import deleted_indexes, images_back, latref, trained_on

V010 = Path(__file__).resolve().parent / "data" / "v0_1_0"


@pytest.fixture
def old_tub(tmp_path):
    dst = tmp_path / "tub"
    shutil.copytree(str(V010 / "tub"), str(dst))
    return dst


def _bump(path, version):
    data = json.loads(path.read_text())
    data[sidecar.VERSION_KEY] = version
    path.write_text(json.dumps(data))


def _error_lines(err):
    return len([ln for ln in err.strip().splitlines() if not ln.startswith("INFO")])


def test_what_latref_writes_says_its_schema_version(old_tub):
    folder = old_tub / "latref"
    assert sidecar.VERSION_KEY not in sidecar.read_summary(folder)            # 0.1.0: version 1, unsaid
    sidecar.write_summary(folder, sidecar.read_summary(folder))
    sidecar.write_ledger(folder, sidecar.read_ledger_file(folder))
    for name in (sidecar.SUMMARY_JSON, sidecar.LEDGER_JSON):
        assert json.loads((folder / name).read_text())[sidecar.VERSION_KEY] == sidecar.SCHEMA_VERSION
    assert (folder / sidecar.SCORES_CSV).read_text().splitlines()[0] == ",".join(sidecar.SCORE_COLUMNS)


def test_a_newer_summary_is_refused_in_one_line_and_the_filter_falls_back(old_tub, caplog):
    folder = old_tub / "latref"
    _bump(folder / sidecar.SUMMARY_JSON, sidecar.SCHEMA_VERSION + 1)
    for read in (sidecar.read_summary, sidecar.read_scores, sidecar.read_tags):
        with pytest.raises(LatrefError, match="newer donkey-latref .sidecar version %d; this one reads up to %d"
                           % (sidecar.SCHEMA_VERSION + 1, sidecar.SCHEMA_VERSION)):
            read(folder)
    rc, _, err = latref("report", old_tub)
    assert rc == 2 and _error_lines(err) == 1 and "upgrade donkey-latref" in err, err
    with caplog.at_level(logging.WARNING):
        images_back(old_tub)
        kept = trained_on(old_tub)                 # soft-deleted records stay out; the rest has no live tag
    assert kept == set(range(120)) - deleted_indexes(old_tub)
    assert sum("newer donkey-latref" in r.getMessage() for r in caplog.records) == 1


def test_a_newer_ledger_stops_restore_in_one_line_and_changes_nothing(old_tub):
    manifest = (old_tub / "manifest.json").read_bytes()
    _bump(old_tub / "latref" / sidecar.LEDGER_JSON, sidecar.SCHEMA_VERSION + 1)
    rc, _, err = latref("restore", old_tub)
    assert rc == 2 and _error_lines(err) == 1 and "newer donkey-latref" in err, err
    assert (old_tub / "manifest.json").read_bytes() == manifest


def test_the_workdir_sidecar_is_named_after_the_tubs_real_path(tmp_path, old_tub):
    link = tmp_path / "link"
    link.symlink_to(old_tub)
    work = tmp_path / "work"
    made = sidecar.sidecar_dir(link, work)
    assert made.parent == work.resolve() and made.name.startswith("tub-") and len(made.name) == len("tub-") + 8
    assert sidecar.candidates(old_tub, work) == [str(made), str(old_tub / sidecar.FOLDER)]
    with pytest.raises(LatrefError, match="inside the tub"):
        sidecar.sidecar_dir(old_tub, old_tub / "images")
