"""The round-spots signal on a real tub: a faint shower of drops that the still-structure maximum misses."""
import numpy as np

from shared_tubs import OFFICE, needs_shared


@needs_shared
def test_round_spots_catch_a_faint_shower_the_still_maximum_misses():
    """One of the detection grid's missed stretches (office-raindrop-d4, 4.9% of the frame changed):
    19 small drops, none of them the frame's most still structure; together they are many round spots."""
    import cv2
    from donkey_latref.contract import FrameContract
    from donkey_latref.evaluation.corruptions import Raindrops
    from donkey_latref.offline.features import image_signals, static_baseline
    from donkey_latref.offline.thresholds import ThresholdConfig, centred_median, robust_z
    from donkey_latref.offline.tubs import open_tub
    index = open_tub(OFFICE)
    live = np.flatnonzero(index.live)
    start, n, a, b = 12180, 700, 320, 430
    lens = Raindrops(count=19, radius_min=0.0205297, radius_max=0.101745, speed=0.171326, seed=7030001)
    contract = FrameContract()
    frames = []
    for k, i in enumerate(live[start:start + n]):
        f = cv2.cvtColor(cv2.imread(index.images[i]), cv2.COLOR_BGR2RGB)
        frames.append(contract.resize(lens.apply(f, k - a) if a <= k < b else f))
    frames = np.stack(frames)
    positions, segment = np.arange(n), [slice(0, n)]
    signals = image_signals(frames, positions, segment, static_baseline(frames, positions, segment))
    cfg = ThresholdConfig()
    z = {name: -robust_z(centred_median(signals[name], cfg.window), 0.0, "high") for name in ("static", "spots")}
    inside, clean = slice(a + 20, b - 20), np.r_[0:a - 60, b + 60:n]
    print("stretch z: static %.1f, spots %.1f; clean max %.1f / %.1f" % (
        np.median(z["static"][inside]), np.median(z["spots"][inside]), z["static"][clean].max(), z["spots"][clean].max()))
    assert z["static"][inside].max() < cfg.static_z                 # the maximum never crosses its z here
    assert z["spots"][inside].min() > cfg.spots_z                   # the spots do, on every frame
    assert z["spots"][clean].max() < 2.0                            # and stay calm on the clean frames around
