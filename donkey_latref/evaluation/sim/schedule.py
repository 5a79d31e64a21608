"""When the corruptions happen in a recorded session.

Corrupted frames come in contiguous stretches, as on a real car: a film or a
shower stays on the lens for a while (here 120-360 frames, 6-18 s), a wall
hit is a short crash of 2-5 s (40-100 frames), a frozen camera lasts 1-10 s
(20-200 frames), a late-reacting driver 3-10 s (60-200 frames). ``ratio`` is the corrupted
share of all frames (the paper's 10:1 normal:abnormal is ratio = 1/11).
"""
from dataclasses import dataclass, asdict

import numpy as np

CORRUPTIONS = ("none", "collision", "plastic", "raindrop", "frozen", "lag", "mixed")
#: what ``mixed`` mixes: the paper's three
KINDS = ("collision", "plastic", "raindrop")
PAPER_RATIO = 1.0 / 11.0
LENGTHS = {"collision": (40, 100), "plastic": (120, 360), "raindrop": (120, 360), "frozen": (20, 200),
           "lag": (60, 200)}
LEAD_IN = 60      # frames of clean driving before anything happens (the car gets up to speed)
MIN_GAP = 40      # clean frames between two stretches


@dataclass
class Stretch:
    """One corrupted stretch: frames [start, start + length) of ``kind``; ``seed`` draws its look."""
    start: int
    length: int
    kind: str
    seed: int

    @property
    def end(self):
        return self.start + self.length

    def to_dict(self):
        return asdict(self)


def _lengths(rng, kind, budget):
    """Stretch lengths of one kind that add up to ``budget`` frames (all in LENGTHS unless the budget is smaller)."""
    lo, hi = LENGTHS[kind]
    out = []
    left = budget
    while left > hi:
        n = int(rng.integers(lo, hi + 1))
        if left - n < lo:            # leave enough for a last stretch of at least ``lo``
            n = left - lo
        out.append(n)
        left -= n
    if left > 0:
        out.append(left)
    return out


def plan(frames, corruption, ratio, seed):
    """The corrupted stretches of a session, in time order (a list of :class:`Stretch`)."""
    if corruption not in CORRUPTIONS:
        raise ValueError("unknown corruption %r" % corruption)
    budget = int(round(frames * ratio))
    if corruption == "none" or budget == 0:
        return []
    rng = np.random.default_rng([int(seed), 777])
    kinds = KINDS if corruption == "mixed" else (corruption,)
    shares = np.full(len(kinds), budget // len(kinds))
    shares[: budget - shares.sum()] += 1
    items = []
    for kind, share in zip(kinds, shares):
        items += [(n, kind) for n in _lengths(rng, kind, int(share)) if n > 0]
    order = rng.permutation(len(items))
    items = [items[i] for i in order]
    clean = frames - budget
    k = len(items)
    lead, gap = LEAD_IN, MIN_GAP
    if clean < lead + gap * k:                       # short sessions: shrink the fixed gaps to fit
        scale = clean / float(lead + gap * k)
        lead, gap = int(lead * scale), int(gap * scale)
    slack = clean - lead - gap * k
    extra = np.floor(rng.dirichlet(np.ones(k + 1)) * slack).astype(int) if slack > 0 else np.zeros(k + 1, int)
    out = []
    t = lead + int(extra[0])
    for i, (n, kind) in enumerate(items):
        out.append(Stretch(start=int(t), length=int(n), kind=kind, seed=int(rng.integers(0, 2 ** 31 - 1))))
        t += n + gap + int(extra[i + 1])
    return out
