"""Runs of True in a boolean mask: the one helper the car's rules, the events files and the
benchmarks' ground truth all cut masks with. numpy only, Python 3.6-safe (the car imports it)."""
import numpy as np


def runs(mask):
    """[(start, end)] of the True runs of ``mask`` (end exclusive), as Python ints."""
    m = np.asarray(mask, dtype=bool).astype(np.int8)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m, [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))
