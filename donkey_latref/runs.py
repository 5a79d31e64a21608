"""Runs of True in a boolean mask: the one helper the car's rules, the events files and the
benchmarks' ground truth all cut masks with. numpy only, Python 3.6-safe (the car imports it)."""
import numpy as np


def runs(mask):
    """[(start, end)] of the True runs of ``mask`` (end exclusive), as Python ints."""
    m = np.asarray(mask, dtype=bool).astype(np.int8)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m, [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def index_runs(indexes):
    """Runs of consecutive ``_index`` values as (first, last) pairs, e.g. a manifest's deleted_indexes."""
    idx = np.unique(np.asarray(indexes, dtype=np.int64))
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) != 1)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [idx.size - 1]])
    return [(int(idx[a]), int(idx[b])) for a, b in zip(starts, ends)]
