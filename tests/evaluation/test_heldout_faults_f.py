"""Held-out camera-fault family F (evaluation only): interface, determinism, schedules, rendering."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from donkey_latref.errors import LatrefError  # noqa: E402
from donkey_latref.evaluation.heldout_faults_f import (  # noqa: E402
    HELDOUT_F_KINDS, HELDOUT_F_MODES, random_fault_f)

SIZES = ((120, 160), (224, 224), (240, 320))
ALL_MODES = [(k, m) for k in HELDOUT_F_KINDS for m in HELDOUT_F_MODES[k]]


def _scene(h, w, n, seed=0):
    """A moving textured scene: a blurred random texture and flat shapes panning, a disc moving."""
    r = np.random.RandomState(seed)
    big = r.randint(0, 256, (2 * h, 2 * w, 3)).astype(np.uint8)
    big = cv2.GaussianBlur(big, (0, 0), 2.0)
    big = cv2.normalize(big, None, 0, 255, cv2.NORM_MINMAX)
    for _ in range(10):
        c = tuple(int(v) for v in r.randint(0, 256, 3))
        p0 = (int(r.randint(0, 2 * w)), int(r.randint(0, 2 * h)))
        p1 = (int(r.randint(0, 2 * w)), int(r.randint(0, 2 * h)))
        cv2.rectangle(big, p0, p1, c, -1)
    out = []
    for t in range(n):
        x0 = int(round(t * w * 0.02)) % w
        y0 = int(round(t * h * 0.01)) % h
        f = big[y0:y0 + h, x0:x0 + w].copy()
        cv2.circle(f, (int(w * (0.2 + 0.03 * t)) % w, h // 2), max(3, h // 8), (255, 255, 255), -1)
        out.append(f)
    return out


_SEEDS = {}


def _seed_for(kind, mode):
    if not _SEEDS:
        for k in HELDOUT_F_KINDS:
            for s in range(400):
                ev = random_fault_f(k, s, 20)
                _SEEDS.setdefault((k, ev.mode), s)
    return _SEEDS[(kind, mode)]


def _max_clean_run(broken):
    run = best = 0
    for b in broken:
        run = 0 if b else run + 1
        best = max(best, run)
    return best


def test_interface():
    assert isinstance(HELDOUT_F_KINDS, tuple) and len(HELDOUT_F_KINDS) == 4
    assert set(HELDOUT_F_MODES) == set(HELDOUT_F_KINDS)
    for k in HELDOUT_F_KINDS:
        assert k.endswith("_f")
        modes = HELDOUT_F_MODES[k]
        assert isinstance(modes, tuple) and 3 <= len(modes) <= 5
        assert len(set(modes)) == len(modes)


@pytest.mark.parametrize("kind,mode", ALL_MODES)
def test_every_mode_reachable(kind, mode):
    ev = random_fault_f(kind, _seed_for(kind, mode), 20)
    assert ev.kind == kind and ev.mode == mode
    r = repr(ev)
    assert r.startswith("HeldoutFaultF(") and "\n" not in r and len(r) < 200
    assert "kind=%s" % kind in r and "mode=%s" % mode in r


@pytest.mark.parametrize("kind,mode", ALL_MODES)
def test_renders_on_all_sizes(kind, mode):
    seed = _seed_for(kind, mode)
    n = 10
    for h, w in SIZES:
        frames = _scene(h, w, n, seed=h + w)
        ev = random_fault_f(kind, seed, n)
        assert len(ev.broken) == n
        prev = None
        for t, f in enumerate(frames):
            keep = f.copy()
            out = ev.apply(f, t)
            assert np.array_equal(f, keep), "input frame was modified"
            assert out.shape == f.shape and out.dtype == np.uint8
            assert out is not f
            if ev.broken[t]:
                assert not np.array_equal(out, f), (kind, mode, (h, w), t)
            else:
                assert np.array_equal(out, f), (kind, mode, (h, w), t)
            assert out.reshape(-1, 3).std(axis=0).max() > 2.0, "uniform output"
            if prev is not None:
                assert not np.array_equal(out, prev), "repeated the previous output"
            prev = out


@pytest.mark.parametrize("kind", HELDOUT_F_KINDS)
def test_deterministic(kind):
    frames = _scene(120, 160, 8, seed=3)
    a = random_fault_f(kind, 11, 8)
    b = random_fault_f(kind, 11, 8)
    assert repr(a) == repr(b) and a.broken == b.broken
    oa = [a.apply(f, t) for t, f in enumerate(frames)]
    ob = [b.apply(f, t) for t, f in enumerate(frames)]
    assert all(np.array_equal(x, y) for x, y in zip(oa, ob))
    # t=0 restarts: the same event replays the same frames
    oc = [a.apply(f, t) for t, f in enumerate(frames)]
    assert all(np.array_equal(x, y) for x, y in zip(oa, oc))
    # different seeds give different stretches
    reprs = set()
    outs = []
    for s in range(6):
        ev = random_fault_f(kind, s, 8)
        reprs.add(repr(ev).split(", seed=")[0] + repr(ev).split("length=8")[1])
        outs.append(ev.apply(frames[0].copy(), 0).tobytes() + ev.apply(frames[3], 3).tobytes())
    assert len(reprs) >= 4
    assert len(set(outs)) > 1


@pytest.mark.parametrize("kind,mode", ALL_MODES)
def test_gaps_and_restart(kind, mode):
    seed = _seed_for(kind, mode)
    frames = _scene(120, 160, 12, seed=5)
    ev = random_fault_f(kind, seed, 12)
    ts = (0, 2, 3, 7, 11)
    first = [ev.apply(frames[t], t) for t in ts]
    for t, out in zip(ts, first):
        assert out.shape == frames[t].shape
        assert np.array_equal(out, frames[t]) != ev.broken[t]
    again = [ev.apply(frames[t], t) for t in ts]
    assert all(np.array_equal(x, y) for x, y in zip(first, again))
    # a stretch entered mid-way (no t=0) still renders by the schedule
    ev2 = random_fault_f(kind, seed, 12)
    for t in (5, 9):
        out = ev2.apply(frames[t], t)
        assert np.array_equal(out, frames[t]) != ev2.broken[t]


@pytest.mark.parametrize("kind", HELDOUT_F_KINDS)
def test_schedule_rules(kind):
    r = np.random.RandomState(7)
    lengths = list(range(1, 13)) + [int(v) for v in r.randint(13, 201, size=30)]
    seen_clean = False
    for i, n in enumerate(lengths):
        for s in (i, 1000 + i, 5000 + 3 * i):
            ev = random_fault_f(kind, s, n)
            b = ev.broken
            assert isinstance(b, tuple) and len(b) == n and all(isinstance(x, bool) for x in b)
            assert 2 * sum(b) >= n, (repr(ev), b)
            assert _max_clean_run(b) <= 3, (repr(ev), b)
            seen_clean = seen_clean or not all(b)
    if kind in ("wifi_h264_f", "sensor_electrical_f", "pipeline_format_f"):
        assert seen_clean


def test_clean_frames_are_copies_in_long_stretches():
    frames = _scene(120, 160, 2, seed=9)
    for kind, mode in (("wifi_h264_f", "slice_fill"), ("sensor_electrical_f", "supply_ripple"),
                       ("pipeline_format_f", "binning_switch"),
                       ("sensor_electrical_f", "address_fault")):
        seed = _seed_for(kind, mode)
        ev = random_fault_f(kind, seed, 60)
        clean = [t for t in range(60) if not ev.broken[t]]
        assert clean, repr(ev)
        for t in clean[:4]:
            f = frames[t % 2]
            assert np.array_equal(ev.apply(f, t), f)


def test_odd_and_small_sizes():
    for kind, mode in ALL_MODES:
        ev = random_fault_f(kind, _seed_for(kind, mode), 4)
        for h, w in ((16, 16), (17, 23)):
            frames = _scene(h, w, 4, seed=1)
            for t, f in enumerate(frames):
                out = ev.apply(f, t)
                assert out.shape == (h, w, 3) and out.dtype == np.uint8


def _one_line(excinfo):
    msg = str(excinfo.value)
    assert msg and "\n" not in msg
    return msg


def test_bad_arguments():
    for args in (("nope_f", 0, 10), ("csi_ribbon", 0, 10), (None, 0, 10)):
        with pytest.raises(LatrefError) as ei:
            random_fault_f(*args)
        assert "kind" in _one_line(ei)
    for seed in (-1, 1.5, "3", True, None):
        with pytest.raises(LatrefError) as ei:
            random_fault_f("wifi_h264_f", seed, 10)
        assert "seed" in _one_line(ei)
    for length in (0, -3, 2.0, "10", None, False):
        with pytest.raises(LatrefError) as ei:
            random_fault_f("wifi_h264_f", 0, length)
        assert "length" in _one_line(ei)
    assert random_fault_f("wifi_h264_f", np.int64(4), np.int32(5)).length == 5


def test_bad_frames_and_t():
    ev = random_fault_f("rolling_shutter_f", 1, 5)
    good = _scene(120, 160, 1)[0]
    bad_frames = (good.astype(np.float32), good[:, :, 0], good[:, :, :2],
                  np.dstack([good, good[:, :, :1]]), good[:8, :8], [[1, 2, 3]], None)
    for f in bad_frames:
        with pytest.raises(LatrefError) as ei:
            ev.apply(f, 0)
        _one_line(ei)
    for t in (-1, 5, 99, 1.0, "0", None, True):
        with pytest.raises(LatrefError) as ei:
            ev.apply(good, t)
        _one_line(ei)
    ev.apply(good, 0)
    ev.apply(good, 3)
    with pytest.raises(LatrefError) as ei:
        ev.apply(good, 2)
    assert "increase" in _one_line(ei)
    with pytest.raises(LatrefError):
        ev.apply(good, 3)
    ev.apply(good, 0)  # t=0 restarts
