"""Pearson correlation of a frame and its reconstruction (paper eq. 8), numpy only.

The exported ONNX graph computes the same quantity; this is the reference
used offline on numpy arrays and in tests. Python 3.6-safe.
"""
import numpy as np

EPS = 1e-8


def pcc(x, x_rec, weights=None):
    """Per-sample PCC between two batches of equal shape (N, ...); ``weights`` (the shape of one
    sample, summing to 1), when given, weigh each pixel (``offline.model.batch_pcc``).

    A constant image (zero variance) has no defined correlation: it gets 0,
    which the detector treats as "badly reconstructed" (a frozen grey frame
    is an anomaly, not a perfect frame).
    """
    a = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    b = np.asarray(x_rec, dtype=np.float64).reshape(len(x_rec), -1)
    if weights is None:
        a = a - a.mean(axis=1, keepdims=True)
        b = b - b.mean(axis=1, keepdims=True)
    else:
        w = np.asarray(weights, dtype=np.float64).reshape(1, -1)
        a = (a - (a * w).sum(axis=1, keepdims=True)) * np.sqrt(w)
        b = (b - (b * w).sum(axis=1, keepdims=True)) * np.sqrt(w)
    num = (a * b).sum(axis=1)
    out = num / np.sqrt((a * a).sum(axis=1) * (b * b).sum(axis=1) + EPS * EPS)
    return out.astype(np.float32)
