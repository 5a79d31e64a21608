"""The image signals beside the PCC: what each one reacts to, exactness of the running sums, the metadata codec."""
import cv2
import numpy as np
import pytest

from donkey_latref.contract import FrameContract
from donkey_latref.onboard.image_signals import (FrameSignals, StaticStructure, decode_map, encode_map,
                                                 frame_sharpness)


def _drive(real_frames, n=60):
    """Frames at model size in driving order (the real tub's first seconds)."""
    c = FrameContract()
    return [c.resize(f) for f in real_frames[:n]]


def _ratio_maps(frames, window=20):
    s = StaticStructure(window)
    out = []
    for f in frames:
        gray = cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)
        out.append(s.push(cv2.Laplacian(gray, cv2.CV_32F)))
    return out


def test_running_sums_equal_a_recomputation_from_scratch(real_frames):
    frames = _drive(real_frames, 64) * 4             # 256 frames: the ring wraps many times
    window = 20
    last = _ratio_maps(frames, window)[-1]
    gray = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames[-window:]]).astype(np.float64)
    lap = np.stack([np.abs(cv2.Laplacian(g.astype(np.uint8), cv2.CV_32F)) for g in gray]).astype(np.float64)
    expect = np.abs(cv2.Laplacian(gray.mean(0).astype(np.float32), cv2.CV_32F)) / (lap.mean(0) + 2.0)
    np.testing.assert_allclose(last, expect, atol=1e-4)


def test_static_structure_rises_where_something_sits_on_the_lens(real_frames):
    frames = _drive(real_frames)
    dirty = []
    for f in frames:                                 # a fixed dark ring with a glint: a drop's outline
        g = f.copy()
        cv2.circle(g, (40, 40), 6, (20, 20, 20), 1)
        cv2.circle(g, (38, 38), 1, (255, 255, 255), -1)
        dirty.append(g)
    clean_maps, dirty_maps = _ratio_maps(frames), _ratio_maps(dirty)
    baseline = np.median(np.stack(clean_maps), axis=0)
    s = StaticStructure(baseline=baseline)
    clean_score = [s.score(m) for m in clean_maps[20:]]
    dirty_score = [s.score(m) for m in dirty_maps[20:]]
    assert min(dirty_score) > max(clean_score)
    excess = cv2.blur(np.maximum(dirty_maps[-1] - baseline, 0), (3, 3))
    y, x = np.unravel_index(np.argmax(excess), excess.shape)
    assert abs(x - 40) <= 8 and abs(y - 40) <= 8                        # the signal points at the drop
    assert np.isnan(StaticStructure().score(clean_maps[-1]))           # no baseline: unknown


def test_a_still_camera_reads_as_still_everywhere(real_frames):
    frozen = _drive(real_frames, 1) * 25
    assert np.median(_ratio_maps(frozen)[-1]) > 0.5
    moving = _ratio_maps(_drive(real_frames, 25))[-1]
    assert np.median(moving) < np.median(_ratio_maps(frozen)[-1])


def test_frame_signals_sharpness_and_brightness(real_frames):
    f = _drive(real_frames, 1)[0]
    out = FrameSignals()(f)
    assert out["sharpness"] == frame_sharpness(f)
    assert out["brightness"] == pytest.approx(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY).mean(), abs=1e-6)
    assert np.isnan(out["static"])
    assert FrameSignals()(cv2.GaussianBlur(f, (0, 0), 2))["sharpness"] < out["sharpness"]
    assert FrameSignals()((f * 0.5).astype(np.uint8))["brightness"] < out["brightness"]


def test_map_codec_round_trips_and_refuses_junk():
    m = np.random.RandomState(0).rand(64, 48).astype(np.float32)
    text = encode_map(m)
    assert text.startswith("64x48:") and np.array_equal(decode_map(text), m)
    for junk in ("", "64x64", "64x64:!!!", "2x2:" + encode_map(m).split(":", 1)[1]):
        with pytest.raises(ValueError):
            decode_map(junk)
    with pytest.raises(ValueError):
        StaticStructure(window=1)


def test_spot_measure_sees_round_spots_not_lines():
    """The blob measure behind ``spots``: a few discs of static structure count, a line as bright does not."""
    from donkey_latref.onboard.image_signals import spot_measure
    empty = np.zeros((64, 64), np.float32)
    line, spots = empty.copy(), empty.copy()
    cv2.line(line, (4, 50), (60, 10), 0.6, 2)
    for x, y in ((15, 15), (45, 20), (30, 45), (50, 50)):
        cv2.circle(spots, (x, y), 3, 0.6, -1)
    assert spot_measure(empty) == 0.0
    assert spot_measure(spots) > 5 * spot_measure(line)
    assert spot_measure(line + spots) > 0.9 * spot_measure(spots)   # lines around do not hide them


def test_frame_signals_spots_need_the_baseline_and_can_be_left_out(real_frames):
    frames = _drive(real_frames, 30)
    baseline = np.median(np.stack(_ratio_maps(frames)), axis=0)
    with_spots = FrameSignals(static_baseline=baseline)
    without = FrameSignals(static_baseline=baseline, spots=False)
    for f in frames:
        a, b = with_spots(f), without(f)
    assert np.isfinite(a["spots"]) and a["spots"] >= 0 and np.isnan(b["spots"])
    assert a["static"] == b["static"]
    assert np.isnan(FrameSignals()(frames[0])["spots"])            # no baseline: unknown


def test_frame_signals_can_leave_the_mean_levels_out_and_keep_the_gray_frame(real_frames):
    """A decision without brightness or colour does not pay for them; the rest are the same numbers,
    and the gray frame the rules read is the one the signals were taken of."""
    frames = _drive(real_frames, 30)
    baseline = np.median(np.stack(_ratio_maps(frames)), axis=0)
    full, lean = FrameSignals(static_baseline=baseline), FrameSignals(static_baseline=baseline, levels=False)
    for f in frames:
        a, b = full(f), lean(f)
        assert set(a) == set(b)
        assert all(np.array_equal(a[k], b[k], equal_nan=True) for k in ("sharpness", "static", "spots"))
        assert all(np.isnan(b[k]) for k in ("brightness", "warmth", "tint"))
        assert np.array_equal(lean.last_gray, cv2.cvtColor(f, cv2.COLOR_RGB2GRAY))
    assert np.isfinite([a["brightness"], a["warmth"], a["tint"], b["spots"]]).all()
    lean.clear()
    assert lean.last_gray is None


def test_spot_measure_operators_equal_the_cv2_chain(real_frames):
    """The matrix form of pyrDown + Gaussian + Sobel (built once) is that chain, on real maps, any size."""
    from donkey_latref.onboard.image_signals import SPOT_SIGMA, SPOT_SHARE, spot_measure

    def chain(excess):
        scale = 0.5 * SPOT_SIGMA
        g = cv2.GaussianBlur(cv2.pyrDown(excess), (0, 0), scale)
        hxx, hyy = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3)
        hxy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3)
        blob = np.maximum(-(hxx + hyy) / 2 - np.sqrt(((hxx - hyy) / 2) ** 2 + hxy ** 2), 0).ravel()
        k = int(round(SPOT_SHARE * blob.size))
        return float(np.sort(blob)[-k:].mean()) * scale * scale

    maps = _ratio_maps(_drive(real_frames, 40))
    baseline = np.median(np.stack(maps[:20]), axis=0)
    for m in maps[20:]:
        excess = np.maximum(m - baseline, 0).astype(np.float32)
        assert spot_measure(excess) == pytest.approx(chain(excess), rel=1e-4, abs=1e-7)
    rng = np.random.RandomState(3)
    for shape in ((48, 80), (45, 64), (64, 9)):                      # odd sizes: pyrDown rounds up
        other = np.maximum(rng.rand(*shape).astype(np.float32) - 0.5, 0)
        assert spot_measure(other) == pytest.approx(chain(other), rel=1e-4), shape


def test_the_spots_own_shorter_window_is_a_second_sum_over_the_same_ring(real_frames):
    """spots_window 10 beside a 20-frame static map: its map is exactly a 10-frame structure's, the static
    map is untouched, and the spots stay unknown until the 10 frames are there (the ring wraps many times)."""
    frames = _drive(real_frames, 64) * 3
    laps = [cv2.Laplacian(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), cv2.CV_32F) for f in frames]
    both, alone20, alone10 = StaticStructure(20, spots_window=10), StaticStructure(20), StaticStructure(10)
    for lap in laps:
        m = both.push(lap)
        np.testing.assert_array_equal(m, alone20.push(lap))
        np.testing.assert_array_equal(both.spots_map, alone10.push(lap))
    base20 = np.median(np.stack(_ratio_maps(frames[:40], 20)), axis=0)
    base10 = np.median(np.stack(_ratio_maps(frames[:40], 10)), axis=0)
    own = FrameSignals(static_baseline=base20, spots_window=10, spots_baseline=base10)
    shared10 = FrameSignals(static_baseline=base10, static_window=10)      # the spots of a plain 10-frame map
    plain = FrameSignals(static_baseline=base20)
    for k, f in enumerate(frames[:40]):
        a, b, c = own(f), shared10(f), plain(f)
        assert a["static"] == c["static"]                                   # the static signal does not move
        if k < 9:
            assert np.isnan(a["spots"])
        else:
            assert a["spots"] == pytest.approx(b["spots"], rel=1e-6, abs=1e-9)
    np.testing.assert_array_equal(own.last_spots_map, shared10.last_ratio_map)
    assert np.isnan(FrameSignals(static_baseline=base20, spots_window=10)(frames[0])["spots"])  # no own baseline
    with pytest.raises(ValueError, match=">= 2"):
        StaticStructure(20, spots_window=1)
