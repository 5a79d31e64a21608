"""Offline image signals over whole tubs: the same numbers as the car's part, segment by segment."""
import cv2
import numpy as np

from donkey_latref.contract import FrameContract
from donkey_latref.offline.features import image_signals, static_baseline, static_baselines
from donkey_latref.onboard.image_signals import FrameSignals
from shared_tubs import OFFICE, needs_shared


def _frames(n):
    c = FrameContract()
    paths = sorted((OFFICE / "images").glob("*.jpg"), key=lambda p: int(p.name.split("_")[0]))[:n]
    return np.stack([c.resize(cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB)) for p in paths])


@needs_shared
def test_each_gap_free_segment_restarts_the_static_structure_memory_as_the_car_does():
    frames = _frames(120)
    positions = np.arange(len(frames))
    segs = [slice(0, 70), slice(70, 120)]                    # a cut in time (deleted records) after frame 69
    window = 20
    base = static_baseline(frames, positions, segs, window)
    got = image_signals(frames, positions, segs, base, window, centred=False)
    for seg in segs:                                         # a fresh part per segment, frame by frame
        part = FrameSignals(static_baseline=base, static_window=window)
        want = [part(f) for f in frames[seg]]
        for name in ("sharpness", "brightness", "static", "warmth", "tint", "spots"):
            np.testing.assert_allclose(got[name][seg], [w[name] for w in want], rtol=1e-6)
        spots = got["spots"][seg]
        assert np.isnan(spots[:window - 1]).all() and np.isfinite(spots[window - 1:]).all()   # full window only
    centred = image_signals(frames, positions, segs, base, window)
    for name in ("static", "spots"):                                                 # both read the static map
        np.testing.assert_array_equal(centred[name][:60], got[name][10:70])          # value moves to the centre
        assert np.all(centred[name][60:70] == got[name][69])                         # segment end keeps its last
    no_spots = image_signals(frames, positions, segs, base, window, spots=False)
    assert np.isnan(no_spots["spots"]).all()
    np.testing.assert_array_equal(no_spots["static"], centred["static"])
    skipped = image_signals(frames, positions, segs, base, window, static=False)
    assert np.isnan(skipped["static"]).all()
    np.testing.assert_array_equal(skipped["sharpness"], got["sharpness"])


@needs_shared
def test_the_spots_own_window_has_its_own_baseline_and_centre():
    """static_baselines fits both maps in one pass (each equal to a pass of its own); the spots of a
    10-frame map are centred by 5 frames, the static signal by 10, each as the car computes it."""
    frames = _frames(120)
    positions, segs = np.arange(len(frames)), [slice(0, 70), slice(70, 120)]
    base20, base10 = static_baselines(frames, positions, segs, 20, 10)
    np.testing.assert_array_equal(base20, static_baseline(frames, positions, segs, 20))
    np.testing.assert_array_equal(base10, static_baseline(frames, positions, segs, 10))
    assert static_baselines(frames, positions, segs, 20, 20)[1] is None      # one window: one map
    trailing = image_signals(frames, positions, segs, base20, 20, centred=False, spots_window=10,
                             spots_baseline=base10)
    for seg in segs:
        part = FrameSignals(static_baseline=base20, static_window=20, spots_window=10, spots_baseline=base10)
        want = [part(f)["spots"] for f in frames[seg]]
        np.testing.assert_allclose(trailing["spots"][seg], want, rtol=1e-6)
        assert np.isnan(trailing["spots"][seg][:9]).all() and np.isfinite(trailing["spots"][seg][9:]).all()
    centred = image_signals(frames, positions, segs, base20, 20, spots_window=10, spots_baseline=base10)
    np.testing.assert_array_equal(centred["spots"][:65], trailing["spots"][5:70])
    np.testing.assert_array_equal(centred["static"][:60], trailing["static"][10:70])
