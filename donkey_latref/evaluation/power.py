"""Paired comparisons of pilots over training seeds: intervals, the paired t-test, and power.

Two pilots trained with the same seed (same initial weights and batch order) on two
training sets make a pair; the training seed is the unit of replication, because the
seed spread of a behaviour-cloning pilot's CTE is far larger than the spread between the
laps one pilot drives. With ``n`` pairs and ``sd`` the spread of the per-seed differences,
a true difference ``delta`` is found by a two-sided paired t-test at level ``alpha`` with
``power`` when ``delta >= (t(1 - alpha/2, n-1) + t(power, n-1)) * sd / sqrt(n)``.
"""
import math

import numpy as np


def t_quantile(p, df):
    """Student t quantile (scipy when it is there, else the normal one with a Cornish-Fisher step)."""
    try:
        from scipy import stats
        return float(stats.t.ppf(p, df))
    except ImportError:        # pragma: no cover - scipy comes with the training extra
        from statistics import NormalDist
        z = NormalDist().inv_cdf(p)
        return z + (z ** 3 + z) / (4.0 * df)


def _t_two_sided_p(t, df):
    try:
        from scipy import stats
        return float(2 * stats.t.sf(abs(t), df))
    except ImportError:        # pragma: no cover
        from statistics import NormalDist
        return 2 * (1 - NormalDist().cdf(abs(t)))


def interval(values, level=0.95):
    """(mean, half width of the t interval); half width NaN for fewer than two values."""
    v = np.asarray(values, np.float64)
    if len(v) < 2:
        return float(v.mean()) if len(v) else float("nan"), float("nan")
    return float(v.mean()), t_quantile(0.5 + level / 2, len(v) - 1) * float(v.std(ddof=1)) / math.sqrt(len(v))


def resolvable(sd_diff, n, alpha=0.05, power=0.8):
    """The smallest true mean difference a paired two-sided t-test on ``n`` pairs finds with ``power``."""
    if n < 2:
        return float("inf")
    return (t_quantile(1 - alpha / 2, n - 1) + t_quantile(power, n - 1)) * sd_diff / math.sqrt(n)


def pairs_needed(sd_diff, delta, alpha=0.05, power=0.8, most=10000):
    """Pairs (seeds) for a paired two-sided t-test to find ``delta`` with ``power``."""
    for n in range(2, most + 1):
        if resolvable(sd_diff, n, alpha, power) <= delta:
            return n
    return most


def paired(a, b, alpha=0.05, power=0.8):
    """Compare ``a`` with ``b`` (per-seed means, same seeds in the same order): a dict with the mean
    difference a - b and its 95% interval, the relative change a/b - 1 (of the means), the paired
    t-test's p, the spread of the differences and the difference this many pairs resolve."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = a - b
    n = len(d)
    mean, half = interval(d)
    sd = float(d.std(ddof=1)) if n > 1 else float("nan")
    if n > 1 and sd > 0:
        p = _t_two_sided_p(mean / (sd / math.sqrt(n)), n - 1)
    else:
        p = float("nan")
    base = float(b.mean()) if n else float("nan")
    return {"n": n, "diff": mean, "diff_half": half, "rel": mean / base if base else float("nan"),
            "rel_half": half / base if base else float("nan"), "p": p, "sd_diff": sd,
            "resolves": resolvable(sd, n, alpha, power) if n > 1 else float("inf"),
            "resolves_rel": resolvable(sd, n, alpha, power) / base if n > 1 and base else float("inf")}
