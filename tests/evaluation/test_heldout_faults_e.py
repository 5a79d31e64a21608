"""Tests of held-out fault family E (broken live camera frames)."""

import cv2
import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation import heldout_faults_e as fe

SIZES = ((120, 160), (224, 224), (240, 320))
ALL_MODES = [(k, m) for k in fe.HELDOUT_E_KINDS for m in fe.HELDOUT_E_MODES[k]]
_SEEDS = {}
_FRAMES = {}


def seeds_for(kind, mode, n=3):
    if kind not in _SEEDS:
        found = {}
        for seed in range(400):
            found.setdefault(fe.random_fault_e(kind, seed, 40).mode, []).append(seed)
        _SEEDS[kind] = found
    return _SEEDS[kind].get(mode, [])[:n]


def moving(h=120, w=160, n=40, seed=0):
    """A blurred colour-noise texture (independent channels) moving 3 px right, 1 down."""
    key = (h, w, n, seed)
    if key not in _FRAMES:
        rng = np.random.default_rng(seed)
        base = cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), (0, 0), 1.5)
        base = cv2.normalize(base, None, 0, 255, cv2.NORM_MINMAX)
        _FRAMES[key] = [np.roll(np.roll(base, 3 * t, axis=1), t, axis=0) for t in range(n)]
    return _FRAMES[key]


def run(event, frames):
    return [event.apply(frames[t], t) for t in range(event.length)]


def broken_pairs(kind, mode, n_seeds=3, length=40, h=120, w=160):
    """(event, t, input, output, outputs) for the broken frames of a few stretches."""
    frames = moving(h, w, length)
    for seed in seeds_for(kind, mode, n_seeds):
        event = fe.random_fault_e(kind, seed, length)
        outs = run(event, frames)
        for t in range(length):
            if event.broken[t]:
                yield event, t, frames[t], outs[t], outs


def absdiff(a, b):
    return np.abs(a.astype(np.int16) - b.astype(np.int16))


def yuyv_roundtrip(frame):
    return fe._from_yuyv(fe._yuyv(frame))


def one_line(excinfo):
    text = str(excinfo.value)
    assert text and "\n" not in text


# ------------------------------------------------------------------ constants

def test_kinds_modes_and_salt():
    assert isinstance(fe.HELDOUT_E_KINDS, tuple) and len(fe.HELDOUT_E_KINDS) >= 3
    assert all(k.endswith("_e") for k in fe.HELDOUT_E_KINDS)
    assert isinstance(fe.SALT, int) and not isinstance(fe.SALT, bool)
    assert set(fe.HELDOUT_E_MODES) == set(fe.HELDOUT_E_KINDS)
    assert all(len(fe.HELDOUT_E_MODES[k]) >= 3 for k in fe.HELDOUT_E_KINDS)
    doc = " ".join(fe.__doc__.split())
    assert "What this family is for: out-of-sample measurement only." in doc
    assert "Written apart from the detector and from the project's other generators" in doc
    assert "nothing may be tuned on it" in doc


def test_every_mode_reachable():
    for kind in fe.HELDOUT_E_KINDS:
        seen = set(fe.random_fault_e(kind, s, 40).mode for s in range(400))
        assert seen == set(fe.HELDOUT_E_MODES[kind]), kind


def test_event_attributes_and_repr():
    for kind in fe.HELDOUT_E_KINDS:
        event = fe.random_fault_e(kind, 7, 33)
        assert event.kind == kind and event.length == 33
        assert event.mode in fe.HELDOUT_E_MODES[kind]
        text = repr(event)
        assert kind in text and event.mode in text
        for key in event.params:
            assert key in text
        assert len(event.broken) == 33


# ---------------------------------------------------------------- determinism

def test_same_seed_same_frames_and_different_seeds_differ():
    frames = moving(n=30)
    for kind in fe.HELDOUT_E_KINDS:
        for seed in (0, 1, 5, 123):
            a = fe.random_fault_e(kind, seed, 30)
            b = fe.random_fault_e(kind, seed, 30)
            assert repr(a) == repr(b)
            outs_a, outs_b = run(a, frames), run(b, frames)
            assert all(np.array_equal(x, y) for x, y in zip(outs_a, outs_b))
        outs = [run(fe.random_fault_e(kind, s, 30), frames) for s in (0, 1)]
        assert any(not np.array_equal(x, y) for x, y in zip(outs[0], outs[1]))


def test_restart_at_zero_repeats_the_stretch():
    frames = moving(n=25)
    for kind, mode in ALL_MODES:
        event = fe.random_fault_e(kind, seeds_for(kind, mode, 1)[0], 25)
        first = run(event, frames)
        again = run(event, frames)
        assert all(np.array_equal(x, y) for x, y in zip(first, again)), mode


def test_mode_and_params_do_not_depend_on_length():
    for kind in fe.HELDOUT_E_KINDS:
        for seed in range(20):
            a, b = fe.random_fault_e(kind, seed, 20), fe.random_fault_e(kind, seed, 200)
            assert a.mode == b.mode and a.params == b.params


# ------------------------------------------------------- per-mode properties

def test_line_glitch_damages_whole_rows_in_bands():
    identical = []
    for event, t, inp, out, _ in broken_pairs("csi_link_e", "line_glitch"):
        differs = np.any(out != inp, axis=2)
        row_share = differs.mean(axis=1)
        assert row_share.max() > 0
        assert np.all((row_share == 0) | (row_share >= 0.3))
        identical.append(np.mean(row_share == 0))
    assert np.mean(identical) >= 0.3


def test_vsync_roll_is_a_vertical_roll_with_a_seam():
    for event, t, inp, out, _ in broken_pairs("csi_link_e", "vsync_roll"):
        h = inp.shape[0]
        best = max(range(1, h), key=lambda o: np.mean(np.all(
            out == np.roll(inp, -o, axis=0), axis=(1, 2))))
        assert np.mean(np.all(out == np.roll(inp, -best, axis=0), axis=(1, 2))) >= 0.9
        assert np.mean(np.all(out == inp, axis=(1, 2))) < 0.1


def test_bayer_phase_moves_colour_between_channels():
    for event, t, inp, out, _ in broken_pairs("csi_link_e", "bayer_phase"):
        o = out.reshape(-1, 3).astype(np.float64)
        i = inp.reshape(-1, 3).astype(np.float64)
        corr = np.corrcoef(o.T, i.T)[:3, 3:]
        assert any(corr[c, c] < max(corr[c, d] for d in range(3) if d != c) for c in range(3))
        # the picture is in place, not shifted
        luma_o = cv2.cvtColor(out, cv2.COLOR_BGR2GRAY).astype(np.float64)
        luma_i = cv2.cvtColor(inp, cv2.COLOR_BGR2GRAY).astype(np.float64)
        assert np.corrcoef(luma_o.ravel(), luma_i.ravel())[0, 1] > 0.3


def test_stale_tail_holds_an_old_buffer_below_a_tear():
    for event, t, inp, out, outs in broken_pairs("csi_link_e", "stale_tail"):
        h = inp.shape[0]
        same = np.all(out == inp, axis=(1, 2))
        tear = int(np.argmin(same)) if not same.all() else h
        assert 0.15 * h - 1 <= tear <= 0.9 * h + 1
        assert same[:tear].all()
        tail = out[tear:]
        older = [f[tear:] for f in moving(n=40)[max(0, t - 4):t]]
        assert not tail.any() or any(np.array_equal(tail, o) for o in older)
        assert not np.array_equal(tail, inp[tear:])


def blockiness(frame):
    g = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).astype(np.float64)
    d = np.abs(np.diff(g, axis=1))
    cols = np.arange(d.shape[1])
    edge = (cols + 1) % 8 == 0
    return d[:, edge].mean() / d[:, ~edge].mean()


def test_starved_quality_is_blocky():
    for event, t, inp, out, _ in broken_pairs("uvc_mjpeg_e", "starved_quality"):
        assert blockiness(out) > 1.2 > blockiness(inp)


def test_truncated_ends_in_grey_rows():
    for event, t, inp, out, _ in broken_pairs("uvc_mjpeg_e", "truncated"):
        h = inp.shape[0]
        assert np.all(out[-1] == 128)
        top = int(0.2 * h)
        assert np.array_equal(out[:top], jpeg_ref(inp, event.params["q_base"])[:top])


def jpeg_ref(frame, quality):
    return cv2.imdecode(cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], 1)


def corrupted_from_a_place(kind, mode):
    for event, t, inp, out, _ in broken_pairs(kind, mode):
        h = inp.shape[0]
        ref = jpeg_ref(inp, event.params["q_base"])
        top = int(0.1 * h)
        assert np.array_equal(out[:top], ref[:top])
        assert np.mean(absdiff(out, ref).max(axis=2) > 24) >= 0.01


def test_packet_drop_corrupts_from_a_place_on():
    corrupted_from_a_place("uvc_mjpeg_e", "packet_drop")


def test_bit_errors_corrupt_from_a_place_on():
    corrupted_from_a_place("uvc_mjpeg_e", "bit_errors")


def test_byte_slip_shifts_the_frame_after_a_loss():
    for event, t, inp, out, _ in broken_pairs("yuyv_bus_e", "byte_slip"):
        h = inp.shape[0]
        rt = yuyv_roundtrip(inp)
        top = max(1, int(0.04 * h))
        assert np.array_equal(out[:top], rt[:top])
        assert np.mean(absdiff(out, rt).max(axis=2) > 30) >= 0.03


def test_short_frame_ends_early():
    green = cv2.cvtColor(np.zeros((2, 2, 2), np.uint8), cv2.COLOR_YUV2BGR_YUY2)[0, 0]
    for event, t, inp, out, _ in broken_pairs("yuyv_bus_e", "short_frame"):
        h = inp.shape[0]
        rt = yuyv_roundtrip(inp)
        top = int(0.25 * h)
        assert np.array_equal(out[:top], rt[:top])
        assert not np.array_equal(out[-1], rt[-1])
        if t == 0 or event.params["fill"] == "zero":
            assert np.all(out[-1] == green)


def test_fid_slip_starts_frames_mid_buffer():
    frames = moving(n=40)
    for event, t, inp, out, _ in broken_pairs("yuyv_bus_e", "fid_slip"):
        rt = yuyv_roundtrip(inp)
        if event.params["odd"]:
            # luma read as chroma and back: false colours over the whole frame
            assert absdiff(out, rt).mean() > 30
            continue
        # out = the previous frame's last k pixels, then the current frame's first N - k
        prev = yuyv_roundtrip(frames[t - 1] if t else inp).reshape(-1, 3)
        cur, got = rt.reshape(-1, 3), out.reshape(-1, 3)
        n, probe = cur.shape[0], 64
        windows = np.lib.stride_tricks.as_strided(
            cur, (n - probe + 1, probe, 3), (cur.strides[0],) + cur.strides, writeable=False)
        hits = np.flatnonzero(np.all(windows == got[-probe:], axis=(1, 2)))
        assert hits.size >= 1
        k = n - (int(hits[0]) + probe)
        assert 0.04 * n <= k <= 0.96 * n
        assert np.array_equal(got[k:], cur[: n - k])
        assert np.array_equal(got[:k], prev[n - k:])


def per_channel_function(inp, out):
    """True if each output channel is a non-decreasing function of the same input channel."""
    for c in range(3):
        i, o = inp[..., c].ravel(), out[..., c].ravel()
        order = np.lexsort((o, i))
        i, o = i[order], o[order]
        starts = np.r_[True, i[1:] != i[:-1]]
        lo = o[starts]
        hi = o[np.r_[starts[1:], True]]
        if np.any(lo != hi) or np.any(np.diff(lo.astype(int)) < 0):
            return False
    return True


def test_ae_hunt_is_a_global_exposure_change():
    for event, t, inp, out, _ in broken_pairs("isp_e", "ae_hunt"):
        assert per_channel_function(inp, out)
        assert abs(out.mean() - inp.mean()) > 8


def test_flicker_bands_vary_along_rows():
    for event, t, inp, out, _ in broken_pairs("isp_e", "flicker_bands"):
        ratio = out.reshape(out.shape[0], -1).mean(axis=1) / inp.reshape(inp.shape[0], -1).mean(axis=1)
        assert ratio.max() / ratio.min() > 1.1
        assert ratio.max() <= 1.01


def test_awb_fail_casts_the_colours():
    for event, t, inp, out, _ in broken_pairs("isp_e", "awb_fail"):
        assert per_channel_function(inp, out)
        r = out.reshape(-1, 3).mean(axis=0) / inp.reshape(-1, 3).mean(axis=0)
        assert r.max() / r.min() > 1.2


def test_sensor_hot_adds_noise():
    for event, t, inp, out, _ in broken_pairs("isp_e", "sensor_hot"):
        assert not per_channel_function(inp, out)
        resid = out.astype(np.float64) - inp.astype(np.float64)
        assert resid.std() > 5
        assert out.min() >= 0 and (out.astype(int) - inp).mean() > 0


def test_isp_reset_restarts_green_and_reconverges():
    for seed in seeds_for("isp_e", "isp_reset"):
        event = fe.random_fault_e("isp_e", seed, 40)
        frames = moving(n=40)
        outs = run(event, frames)
        period = event.params["period"]
        dev = [absdiff(o, f).mean() for o, f in zip(outs, frames)]
        r = outs[0].reshape(-1, 3).mean(axis=0) / frames[0].reshape(-1, 3).mean(axis=0)
        assert r[1] > 1.1 * max(r[0], r[2])
        settle = period - event.params["clean_tail"]
        assert dev[period] > dev[settle - 1]
        assert dev[0] > dev[settle - 1]


# --------------------------------------------------------------- general ones

def test_frames_keep_changing_never_uniform_and_input_untouched():
    frames = moving(n=40)
    for kind, mode in ALL_MODES:
        for seed in seeds_for(kind, mode, 2):
            event = fe.random_fault_e(kind, seed, 40)
            prev = None
            for t in range(40):
                inp = frames[t]
                keep = inp.copy()
                out = event.apply(inp, t)
                assert np.array_equal(inp, keep)
                assert out is not inp and not np.shares_memory(out, inp)
                assert out.dtype == np.uint8 and out.shape == inp.shape
                assert out.reshape(-1, 3).std(axis=0).max() > 3, (mode, seed, t)
                if prev is not None:
                    assert not np.array_equal(out, prev), (mode, seed, t)
                prev = out


def test_three_frame_sizes_render_alike():
    for kind, mode in ALL_MODES:
        seed = seeds_for(kind, mode, 1)[0]
        shares = []
        for h, w in SIZES:
            frames = moving(h, w, 20)
            event = fe.random_fault_e(kind, seed, 20)
            outs = run(event, frames)
            assert all(o.shape == (h, w, 3) and o.dtype == np.uint8 for o in outs)
            shares.append(np.mean([np.mean(absdiff(o, f).max(axis=2) > 20)
                                   for o, f, b in zip(outs, frames, event.broken) if b]))
        assert max(shares) - min(shares) < 0.12, (mode, shares)


def test_odd_and_small_frames_work():
    for kind, mode in ALL_MODES:
        event = fe.random_fault_e(kind, seeds_for(kind, mode, 1)[0], 20)
        frames = moving(17, 21, 20)
        for t in range(20):
            out = event.apply(frames[t], t)
            assert out.shape == (17, 21, 3)


def test_twenty_frame_stretch():
    frames = moving(n=20)
    for kind in fe.HELDOUT_E_KINDS:
        for seed in range(12):
            event = fe.random_fault_e(kind, seed, 20)
            outs = run(event, frames)
            assert len(outs) == 20 and sum(event.broken) >= 10


def max_clean_run(flags):
    run_, best = 0, 0
    for b in flags:
        run_ = 0 if b else run_ + 1
        best = max(best, run_)
    return best


def test_broken_share_and_clean_runs():
    for kind in fe.HELDOUT_E_KINDS:
        for seed in range(80):
            for length in (1, 2, 20, 37, 200):
                flags = fe.random_fault_e(kind, seed, length).broken
                assert sum(flags) * 2 >= length
                assert max_clean_run(flags) <= 3
                assert flags[0] and flags[-1]
    intermittent = 0
    frames = moving(n=60)
    for kind in fe.HELDOUT_E_KINDS:
        for seed in range(10):
            event = fe.random_fault_e(kind, seed, 60)
            intermittent += not all(event.broken)
            for t, out in enumerate(run(event, frames)):
                assert np.array_equal(out, frames[t]) == (not event.broken[t])
                assert event.is_broken(t) == event.broken[t]
    assert intermittent > 0


def test_gaps_in_t_are_allowed():
    frames = moving(n=20)
    for kind in fe.HELDOUT_E_KINDS:
        event = fe.random_fault_e(kind, 3, 20)
        for t in (0, 1, 4, 9, 19):
            assert event.apply(frames[t], t).shape == frames[t].shape


# ----------------------------------------------------------------- bad inputs

@pytest.mark.parametrize("kind, seed, length", [
    ("nope_e", 0, 20), (None, 0, 20), (["isp_e"], 0, 20),
    ("isp_e", -1, 20), ("isp_e", 1.5, 20), ("isp_e", True, 20), ("isp_e", "3", 20),
    ("isp_e", None, 20), ("isp_e", 0, 0), ("isp_e", 0, -3), ("isp_e", 0, 2.0),
    ("isp_e", 0, False), ("isp_e", np.array([1, 2]), 20),
])
def test_bad_event_arguments(kind, seed, length):
    with pytest.raises(LatrefError) as excinfo:
        fe.random_fault_e(kind, seed, length)
    one_line(excinfo)


def test_numpy_integers_accepted():
    event = fe.random_fault_e("isp_e", np.int64(4), np.int32(20))
    assert event.apply(moving(n=1)[0], np.int64(0)).shape == (120, 160, 3)


@pytest.mark.parametrize("kind", fe.HELDOUT_E_KINDS)
def test_bad_frames_and_times(kind):
    good = moving(n=3)[0]
    bad_frames = [
        good.astype(np.float32), good[..., 0], good[..., :2],
        np.concatenate([good, good[..., :1]], axis=2), good[:15], good[:, :15],
        good.tolist(), None, good[None],
    ]
    for frame in bad_frames:
        event = fe.random_fault_e(kind, 1, 10)
        with pytest.raises(LatrefError) as excinfo:
            event.apply(frame, 0)
        one_line(excinfo)
    event = fe.random_fault_e(kind, 1, 10)
    with pytest.raises(LatrefError) as excinfo:
        event.apply(good, 1)  # t > 0 before t = 0
    one_line(excinfo)
    event.apply(good, 0)
    for t in (-1, 10, 11, 0.0, 1.0, True, "1", None):
        with pytest.raises(LatrefError) as excinfo:
            event.apply(good, t)
        one_line(excinfo)
    with pytest.raises(LatrefError) as excinfo:
        event.apply(moving(100, 160, 1)[0], 1)  # another size than t = 0's
    one_line(excinfo)
    event.apply(good, 2)
    for t in (2, 1):
        with pytest.raises(LatrefError) as excinfo:
            event.apply(good, t)  # t not increasing
        one_line(excinfo)
    event.apply(good, 3)  # still usable after refusals
    with pytest.raises(LatrefError) as excinfo:
        event.is_broken(10)
    one_line(excinfo)
