"""CleanVision 0.3.7 (the label-free image-issue finder a user would try first) on a tub's JPEGs,
and the cheap per-frame image statistics the benchmark shows beside it.

* ``run_cleanvision(paths)`` -> DataFrame of CleanVision's issues at its defaults
  (every default issue type, default thresholds), one row per image, in order.
* Three readings of it (see docs/research/2026-12-19-detection-grid.md):
  ``any``   flagged = any issue it reports, duplicates included (the defaults as a user sees them);
  ``props`` flagged = any per-image property issue (dark, light, blurry, low information, ...), i.e.
            without the (near-)duplicate sets that consecutive video frames always form;
  ``best``  the one ``*_score`` column with the highest AUROC for this dataset (an *oracle* choice
            that uses the labels, so it flatters CleanVision), median-filtered and thresholded with the
            same label-free rule as the detector.
* ``frame_statistics(paths)``: Laplacian variance (sharpness), contrast (gray sd) and brightness
  (gray mean) of every full-size frame.
"""
import contextlib
import io
import logging

import cv2
import numpy as np

from donkey_latref.errors import LatrefError

logger = logging.getLogger(__name__)

DUPLICATE_ISSUES = ("exact_duplicates", "near_duplicates")


def run_cleanvision(paths, n_jobs=1):
    try:
        from cleanvision import Imagelab
    except ImportError:
        raise LatrefError("cleanvision is not installed: pip install 'donkey-latref[bench]'")
    paths = [str(p) for p in paths]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        lab = Imagelab(filepaths=paths, verbose=False)
        lab.find_issues(n_jobs=n_jobs, verbose=False)
    issues = lab.issues
    return issues.reindex(paths)


def issue_columns(issues):
    return [c for c in issues.columns if c.startswith("is_") and c.endswith("_issue")]


def score_columns(issues):
    return [c for c in issues.columns if c.endswith("_score")]


def readings(issues):
    """Boolean flags of the ``any`` and ``props`` readings and the per-issue counts."""
    cols = issue_columns(issues)
    flags = issues[cols].fillna(False).astype(bool)
    prop_cols = [c for c in cols if c[3:-6] not in DUPLICATE_ISSUES]
    counts = {c[3:-6]: int(flags[c].sum()) for c in cols}
    return flags.any(axis=1).to_numpy(), flags[prop_cols].any(axis=1).to_numpy(), counts


def frame_statistics(paths):
    """dict name -> per-frame array: laplacian_var, contrast, brightness (full-size gray frame)."""
    lap, con, bri = [], [], []
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            lap.append(np.nan), con.append(np.nan), bri.append(np.nan)
            continue
        lap.append(float(cv2.Laplacian(img, cv2.CV_64F).var()))
        con.append(float(img.std()))
        bri.append(float(img.mean()))
    return {"laplacian_var": np.asarray(lap), "contrast": np.asarray(con), "brightness": np.asarray(bri)}
