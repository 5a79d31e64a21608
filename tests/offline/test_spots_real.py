"""The round-spots signal on a real tub: a faint shower of drops that the static-structure maximum misses."""
import numpy as np

from shared_tubs import OFFICE, needs_shared


@needs_shared
def test_round_spots_catch_a_faint_shower_the_static_maximum_misses():
    """One of the detection grid's missed stretches (office-raindrop-d4, 4.9% of the frame changed):
    19 small drops, none of them the frame's most static structure; together they are many round spots."""
    import cv2
    from donkey_latref.contract import FrameContract
    from donkey_latref.evaluation.corruptions import Raindrops
    from donkey_latref.offline.features import image_signals, static_baselines
    from donkey_latref.offline.thresholds import DecisionConfig, centred_median, robust_z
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
    cfg = DecisionConfig()                                           # the default: spots off their own 10 frames
    baseline, spots_baseline = static_baselines(frames, positions, segment, cfg.static_window, cfg.spots_window)
    signals = image_signals(frames, positions, segment, baseline, cfg.static_window, spots_window=cfg.spots_window,
                            spots_baseline=spots_baseline)
    z = {name: -robust_z(centred_median(signals[name], cfg.window), 0.0, "high") for name in ("static", "spots")}
    inside, clean = slice(a + 20, b - 20), np.r_[0:a - 60, b + 60:n]
    print("stretch z: static %.1f, spots %.1f; clean max %.1f / %.1f" % (
        np.median(z["static"][inside]), np.median(z["spots"][inside]), z["static"][clean].max(), z["spots"][clean].max()))
    assert z["static"][inside].max() < cfg.static_z                 # the maximum never crosses its z here
    assert z["spots"][inside].min() > cfg.spots_z                   # the spots do, on every frame
    assert z["spots"][clean].max() < 2.0                            # and stay calm on the clean frames around


@needs_shared
def test_the_static_median_holds_its_last_full_window_where_a_tub_is_cut():
    """The office tub cut at live frame 10,680 (the end of a detection-grid subset): the static structure
    rises naturally over its last two seconds. The shrinking median there sees them as half its window and
    flags 27 clean frames; held at the last full window (the default), it flags none."""
    import cv2
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.features import image_signals, static_baseline
    from donkey_latref.offline.thresholds import DecisionConfig, fused_terms, smooth_segments
    from donkey_latref.offline.tubs import open_tub
    index = open_tub(OFFICE)
    live = np.flatnonzero(index.live)
    contract = FrameContract()
    frames = np.stack([contract.resize(cv2.cvtColor(cv2.imread(index.images[i]), cv2.COLOR_BGR2RGB))
                       for i in live[9680:10680]])
    positions, segment = np.arange(len(frames)), [slice(0, len(frames))]
    static = image_signals(frames, positions, segment, static_baseline(frames, positions, segment), spots=False)
    cfg = DecisionConfig()
    assert cfg.hold_edges == ("static",)
    terms = {hold: fused_terms({"static": smooth_segments(static["static"], segment, cfg.window, hold=hold)},
                               cfg)["static"] for hold in (False, True)}
    assert (terms[False][-50:] < -cfg.z).sum() > 10 and not (terms[False][:-50] < -cfg.z).any()
    assert not (terms[True] < -cfg.z).any()
    np.testing.assert_array_equal(terms[True][50:-49], terms[False][50:-49])    # inside: the same median
