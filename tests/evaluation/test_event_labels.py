"""The committed natural-event labels (tests/data/events/<tub>.csv, decided as
docs/research/labels.md says) are well-formed events of their real tubs."""
import hashlib

import numpy as np
import pytest

from shared_tubs import CUPS, ROOT, SHARED_TUBS, needs_shared

from donkey_latref.events import HEADER, SOURCES, check_events, read_events

EVENTS = ROOT / "tests" / "data" / "events"
FILES = sorted(EVENTS.glob("*.csv"))


def test_there_is_a_label_file_for_each_shared_tub():
    assert [p.stem for p in FILES] == ["ccloud_office_wood", "cl3m3nt_cups_home", "tlz_vinyl_blacktape",
                                       "yuki_carpet_dark"]
    for path in FILES:
        assert path.read_text().splitlines()[0] == ",".join(HEADER)
        events = read_events(path)
        assert events and all(e.source in SOURCES for e in events)
        assert check_events(events) == []


@needs_shared
@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_every_label_file_checks_against_its_tub(path):
    from donkey_latref.offline.tubs import open_tub
    tub = SHARED_TUBS / path.stem
    if not tub.is_dir():
        pytest.skip("%s is absent from ../shared/tubs" % path.stem)
    index = open_tub(tub)
    events = read_events(path)
    assert check_events(events, index.indexes) == []
    live = index.indexes[index.live]
    for e in events:
        if e.source == "owner":        # the owner's erase runs are exactly runs of soft-deleted records
            inside = index.indexes[(index.indexes >= e.first) & (index.indexes <= e.last)]
            assert set(inside.tolist()) <= index.deleted
        else:                          # a label is about frames a detector sees
            assert ((live >= e.first) & (live <= e.last)).any(), e


@needs_shared
def test_cups_frozen_label_is_the_byte_identical_run():
    from donkey_latref.offline.tubs import open_tub
    index = open_tub(CUPS)
    live = np.flatnonzero(index.live)
    digests = []
    for p in live:
        with open(index.images[p], "rb") as fh:
            digests.append(hashlib.md5(fh.read()).hexdigest())
    same = np.array([a == b for a, b in zip(digests[:-1], digests[1:])])
    edges = np.flatnonzero(np.diff(np.concatenate([[0], same.astype(int), [0]])))
    runs = [(a, b) for a, b in zip(edges[::2], edges[1::2])]     # same[a:b]: records a..b identical
    a, b = max(runs, key=lambda r: r[1] - r[0])
    first, last = int(index.indexes[live[a]]), int(index.indexes[live[b]])
    assert (first, last, b - a + 1) == (1889, 2370, 314)
    frozen = [e for e in read_events(EVENTS / "cl3m3nt_cups_home.csv") if e.kind == "frozen"]
    assert [(e.first, e.last, e.source) for e in frozen] == [(first, last, "label")]
