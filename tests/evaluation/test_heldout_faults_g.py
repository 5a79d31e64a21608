"""Held-out camera-fault family G: the interface, and each mode's mechanism on a textured moving scene."""
import math

import cv2
import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation.heldout_faults_g import (HELDOUT_G_KINDS, HELDOUT_G_MODES, HeldoutFaultG,
                                                       random_fault_g)

L = 40


def _texture():
    rng = np.random.default_rng(2024)
    tex = cv2.GaussianBlur(rng.normal(0.0, 1.0, (300, 420, 3)), (0, 0), 1.2)
    tex = 128.0 + 40.0 * tex / tex.std()
    return np.clip(np.round(tex), 30, 225).astype(np.uint8)


TEX = _texture()


def scene(t, h=120, w=160):
    """A random texture moving 2 px right and 1 px down per frame, values 30..225."""
    return TEX[1 + t:1 + t + h, 2 + 2 * t:2 + 2 * t + w].copy()


def _seed_for(kind, mode):
    for seed in range(400):
        if random_fault_g(kind, seed, L).mode == mode:
            return seed
    return None


PAIRS = [(kind, mode) for kind in HELDOUT_G_KINDS for mode in HELDOUT_G_MODES[kind]]
SEEDS = dict((pair, _seed_for(*pair)) for pair in PAIRS)
OTHER = ((224, 224), (240, 320))


def episode(ev, t):
    for ep in ev.params["episodes"]:
        if ep["start"] <= t < ep["start"] + ep["frames"]:
            return ep
    raise AssertionError("frame %d is in no episode" % t)


def run(ev, h=120, w=160, make=scene):
    ins, outs = [], []
    for t in range(ev.length):
        f = make(t, h, w)
        ins.append(f)
        outs.append(ev.apply(f, t))
    return ins, outs


# ------------------------------------------------------------------------------ mechanism checkers


def _is_lut(inp, out):
    """out is one function of in (a tone curve): every input value maps to a single output value."""
    a, b = inp.reshape(-1).astype(np.int64), out.reshape(-1).astype(np.int64)
    return len(np.unique(a * 256 + b)) == len(np.unique(a))


def _unclipped_ratios(inp, out):
    sel = (out < 250).all(-1) & (out > 4).all(-1)
    assert sel.sum() > 100
    return [out[..., c][sel].astype(float).sum() / inp[..., c][sel].astype(float).sum() for c in range(3)]


def check_sensor_restart_g(ev, t, ins, out):
    inp = ins[t]
    assert all(_is_lut(inp[..., c], out[..., c]) for c in range(3))
    rb, rg, rr = _unclipped_ratios(inp, out)
    assert abs(math.log(rg)) > math.log(1.3)            # exposure far off
    assert rg / rb > 1.12 and rg / rr > 1.12            # unconverged white balance: green


def check_readout_cut_g(ev, t, ins, out):
    h, w = out.shape[:2]
    fo, fi = out.reshape(-1, 3), ins[t].reshape(-1, 3)
    p = int(np.argmax((fo != fi).any(1)))
    assert 0.15 <= p / float(h * w) <= 0.9
    assert (fo[p:] == (0, 135, 0)).all()


def check_rail_ripple_g(ev, t, ins, out):
    ep = episode(ev, t)
    h = out.shape[0]
    d = out.astype(int) - ins[t]
    ok = (out > 0) & (out < 255)
    flat_rows = 0
    for r in range(h):
        for c in range(3):
            v = d[r, :, c][ok[r, :, c]]
            flat_rows += v.size == 0 or v.max() == v.min()
    assert flat_rows >= 0.95 * 3 * h                  # one offset per row: supply noise, row by row
    prof = d[..., 1].mean(1)
    assert prof.std() > 5
    k = int(np.argmax(np.abs(np.fft.rfft(prof - prof.mean()))[1:])) + 1
    assert abs(k - 1.0 / ep["period_h"]) <= 1.5       # bands at the ripple's period


def check_mount_droop_g(ev, t, ins, out):
    inp = ins[t]
    assert abs(out.mean() - inp.mean()) < 4           # geometry, not light
    assert np.abs(out.astype(int) - inp).mean() > 8


def _lap_energy(img):
    return cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float64), cv2.CV_64F).var()


def check_mount_shake_g(ev, t, ins, out):
    inp = ins[t]
    assert _lap_energy(out) < 0.6 * _lap_energy(inp)  # smeared
    assert abs(out.mean() - inp.mean()) < 4


def _row_shifts(inp, out):
    h, w = out.shape[:2]
    m = int(math.ceil(0.065 * w)) + 1
    ref = out[:, m:w - m].astype(np.int64)
    errs = np.stack([np.abs(ref - inp[:, m + s:w - m + s]).mean(axis=(1, 2)) for s in range(-m, m + 1)])
    return np.argmin(errs, 0) - m, errs.min(0)


def check_rolling_wobble_g(ev, t, ins, out):
    w = out.shape[1]
    shifts, err = _row_shifts(ins[t], out)
    assert np.median(err) < 6                         # rows are sideways-shifted copies
    assert shifts.max() - shifts.min() >= 0.025 * w   # by a wave down the frame


def check_ribbon_contact_g(ev, t, ins, out):
    h, w = out.shape[:2]
    ib, ob = ins[t].reshape(h, 3 * w), out.reshape(h, 3 * w)
    changed = np.flatnonzero((ib != ob).any(1))
    assert len(changed) >= 0.04 * h
    n = 3 * w
    idx = (np.arange(n)[None, :] - np.arange(n)[:, None]) % n
    for r in changed[np.linspace(0, len(changed) - 1, min(6, len(changed))).astype(int)]:
        match = (ib[r][idx] == ob[r][None, :]).mean(1)   # match[m]: row = input row rolled by m bytes
        m = int(np.argmax(match))
        assert match[m] >= 0.9 and m != 0               # lost line sync: a byte-rotated row


def check_led_flicker_g(ev, t, ins, out):
    ratio = out[..., 1].astype(float) / ins[t][..., 1]
    assert np.median(ratio.std(1)) < 0.02             # one gain along each row
    rows = ratio.mean(1)
    assert rows.min() < 0.8 and rows.max() > 0.93     # dark bands between lit rows


def check_sensor_heat_g(ev, t, ins, out):
    inp = ins[t]
    res = out.astype(float) - inp
    mid = (inp >= 90) & (inp <= 170)
    assert res[mid].mean() > 2.5                      # raised black level
    assert res[mid].std() > 5                         # noise
    a, b = res[:, :-1].reshape(-1), res[:, 1:].reshape(-1)
    assert np.corrcoef(a, b)[0, 1] < 0.25             # per-pixel, not structure


def check_exposure_hunt_g(ev, t, ins, out):
    inp = ins[t]
    assert _is_lut(inp, out)                          # one tone curve for all channels
    sel = (inp >= 60) & (inp <= 160)
    assert abs(math.log(np.median(out[sel].astype(float) / inp[sel]))) > math.log(1.3)


def check_awb_hunt_g(ev, t, ins, out):
    inp = ins[t]
    assert all(_is_lut(inp[..., c], out[..., c]) for c in range(3))
    rb, rg, rr = _unclipped_ratios(inp, out)
    cast = math.log(rr / rb)
    assert abs(cast) > math.log(1.2)
    assert (cast > 0) == episode(ev, t)["warm"]


def check_torn_buffer_g(ev, t, ins, out):
    h, w = out.shape[:2]
    k = episode(ev, t)["stale"]
    fo, fi = out.reshape(-1, 3), ins[t].reshape(-1, 3)
    p = int(np.argmax((fo != fi).any(1)))
    assert 0.15 <= p / float(h * w) <= 0.85
    old = ins[t - k].reshape(-1, 3) if t >= k else (ins[0].reshape(-1, 3) if t > 0 else np.zeros_like(fo))
    assert (fo[p:] == old[p:]).all()                  # the rest of the buffer: an earlier frame


def check_queue_lag_g(ev, t, ins, out):
    d = episode(ev, t)["delay"]
    if t >= d:
        assert (out == ins[t - d]).all()              # exactly the frame d earlier
    elif t > 0:
        assert (out == ins[0]).all()
    else:
        assert not (out == ins[t]).all()


def check_jpeg_truncated_g(ev, t, ins, out):
    h = out.shape[0]
    grey = (out == 128).all(axis=(1, 2))
    assert grey[int(0.95 * h):].all()                 # the decoder's fill after the cut
    assert 0.04 <= grey.mean() <= 0.9
    whole = cv2.imdecode(cv2.imencode(".jpg", ins[t], [int(cv2.IMWRITE_JPEG_QUALITY), ev.params["quality"]])[1],
                         cv2.IMREAD_COLOR)
    assert (out[:int(0.08 * h)] == whole[:int(0.08 * h)]).all()   # above the cut: the file as written


def check_stride_skew_g(ev, t, ins, out):
    ep = episode(ev, t)
    h, w = out.shape[:2]
    rowb = 3 * w
    stride = rowb + 3 * max(1, int(round(ep["pad_w"] * w))) + ep["pad_bytes"]
    src = ins[t].reshape(-1)
    i = np.arange(h * rowb)
    if ep["layout"] == "padded":                      # byte i of the read is byte i of a padded buffer
        row, col = i // stride, i % stride
        want = np.where(col < rowb, src[np.minimum(row * rowb + col, src.size - 1)], 0)
    else:                                             # row r read from r * stride of a packed one
        j = (i // rowb) * stride + i % rowb
        want = np.where(j < src.size, src[np.minimum(j, src.size - 1)], 0)
    assert (out.reshape(-1) == want).all()


CHECKS = dict((name[6:], fn) for name, fn in list(globals().items()) if name.startswith("check_"))


# ------------------------------------------------------------------------------------------ tests


def test_kinds_and_modes():
    assert len(HELDOUT_G_KINDS) == 4 and all(k.endswith("_g") for k in HELDOUT_G_KINDS)
    assert set(HELDOUT_G_MODES) == set(HELDOUT_G_KINDS)
    assert all(3 <= len(HELDOUT_G_MODES[k]) <= 5 for k in HELDOUT_G_KINDS)
    assert set(CHECKS) == set(m for k in HELDOUT_G_KINDS for m in HELDOUT_G_MODES[k])


@pytest.mark.parametrize("kind,mode", PAIRS)
def test_mode(kind, mode):
    seed = SEEDS[(kind, mode)]
    assert seed is not None, "no seed draws " + mode
    i = PAIRS.index((kind, mode))
    for h, w in ((120, 160), OTHER[i % 2]):
        ev = random_fault_g(kind, seed, L)
        assert isinstance(ev, HeldoutFaultG) and ev.mode == mode and ev.kind == kind
        assert len(ev.broken) == L and 2 * sum(ev.broken) >= L
        assert len(repr(ev)) < 200 and mode in repr(ev)
        ins, outs = run(ev, h, w)
        for t in range(L):
            assert outs[t].shape == (h, w, 3) and outs[t].dtype == np.uint8
            if ev.broken[t]:
                assert not (outs[t] == ins[t]).all()
                CHECKS[mode](ev, t, ins, outs[t])
            else:
                assert (outs[t] == ins[t]).all()
        twin = random_fault_g(kind, seed, L)
        assert twin.params == ev.params and twin.broken == ev.broken
        assert all((a == b).all() for a, b in zip(run(twin, h, w)[1], outs))


def test_half_broken_at_any_length():
    for kind in HELDOUT_G_KINDS:
        for seed in range(12):
            for n in (1, 2, 3, 5, 20, 77, 200):
                ev = random_fault_g(kind, seed, n)
                assert 2 * sum(ev.broken) >= n, (kind, seed, n)


def test_every_mode_drawn_and_seeds_differ():
    for kind in HELDOUT_G_KINDS:
        evs = [random_fault_g(kind, seed, 100) for seed in range(40)]
        counts = dict((m, sum(e.mode == m for e in evs)) for m in HELDOUT_G_MODES[kind])
        assert min(counts.values()) >= 3, counts     # uniform over the kind's modes
        draws = set(repr(sorted(e.params.items())) + e.mode for e in evs)
        assert len(draws) == len(evs)
    for kind, mode in PAIRS:
        a = random_fault_g(kind, SEEDS[(kind, mode)], L)
        other = [s for s in range(SEEDS[(kind, mode)] + 1, 400) if random_fault_g(kind, s, L).mode == mode][0]
        b = random_fault_g(kind, other, L)
        assert a.params != b.params


def test_bad_input_is_one_line():
    bad_calls = [lambda: random_fault_g("lens_g", 0, 10), lambda: random_fault_g(None, 0, 10),
                 lambda: random_fault_g(HELDOUT_G_KINDS[0], -1, 10),
                 lambda: random_fault_g(HELDOUT_G_KINDS[0], 1.5, 10),
                 lambda: random_fault_g(HELDOUT_G_KINDS[0], True, 10),
                 lambda: random_fault_g(HELDOUT_G_KINDS[0], 0, 0),
                 lambda: random_fault_g(HELDOUT_G_KINDS[0], 0, 2.0),
                 lambda: random_fault_g(HELDOUT_G_KINDS[0], 0, "20")]
    ev = random_fault_g(HELDOUT_G_KINDS[1], 0, 10)
    good = scene(0)
    bad_calls += [lambda: ev.apply(good.astype(np.float32), 0), lambda: ev.apply(good[..., 0], 0),
                  lambda: ev.apply(np.zeros((120, 160, 4), np.uint8), 0),
                  lambda: ev.apply(np.zeros((15, 160, 3), np.uint8), 0),
                  lambda: ev.apply(good.tolist(), 0), lambda: ev.apply(good, -1),
                  lambda: ev.apply(good, 10), lambda: ev.apply(good, 1.0), lambda: ev.apply(good, None)]
    for call in bad_calls:
        with pytest.raises(LatrefError) as e:
            call()
        assert str(e.value) and "\n" not in str(e.value)


def _flipped(t, h=120, w=160):
    return np.ascontiguousarray(scene(t, h, w)[::-1, ::-1])


@pytest.mark.parametrize("kind,mode", PAIRS)
def test_t0_restarts_state(kind, mode):
    """A second stretch from t=0 (fed with gaps, so a frame left from the first one would be the
    nearest earlier frame) renders as on a fresh event."""
    seed = SEEDS[(kind, mode)]
    used = random_fault_g(kind, seed, 30)
    run(used)                                          # a first stretch leaves its frames behind
    again = [used.apply(_flipped(t), t) for t in range(0, 30, 3)]
    fresh_ev = random_fault_g(kind, seed, 30)
    fresh = [fresh_ev.apply(_flipped(t), t) for t in range(0, 30, 3)]
    assert all((a == b).all() for a, b in zip(again, fresh))


def test_gaps_return_an_earlier_seen_frame():
    kind, mode = "capture_race_g", "queue_lag_g"
    ev = random_fault_g(kind, SEEDS[(kind, mode)], L)
    seen = {}
    for t in range(0, L, 3):
        f = scene(t)
        out = ev.apply(f, t)
        seen[t] = f
        if ev.broken[t] and t >= 12:
            d = episode(ev, t)["delay"]
            k = max(s for s in seen if s <= t - d)
            assert (out == seen[k]).all()


def test_horizon_rolls_pitches_and_stays():
    """mount_droop_g on a two-tone horizon: the edge tilts with the roll, moves with the pitch and
    does not come back."""
    kind, mode = "mount_loose_g", "mount_droop_g"
    h, w = 120, 160
    sky = np.full((h, w, 3), 60, np.uint8)
    sky[:h // 2] = 200
    for seed in [s for s in range(400) if random_fault_g(kind, s, L).mode == mode][:4]:
        ev = random_fault_g(kind, seed, L)
        first = ev.broken.index(True)
        assert all(ev.broken[first:]) and not any(ev.broken[:first])
        steps = ev.params["episodes"][0]["steps"]
        for t in range(L):
            out = ev.apply(sky, t)
            if not ev.broken[t]:
                continue
            col = out[..., 1].astype(int)
            edge = [int(np.argmax(col[:, int(f * w)] < 130)) for f in (0.25, 0.5, 0.75)]
            assert abs(edge[1] - (h - 1) / 2.0) >= 0.02 * h
            assert np.sign(edge[1] - (h - 1) / 2.0) == np.sign(steps[0][2])
            assert abs(edge[2] - edge[0]) >= 1.5
            assert np.sign(edge[0] - edge[2]) == np.sign(steps[0][1])


def test_hot_pixels_stay_put():
    """sensor_heat_g at full temperature (the end of a 10 s stretch) on a flat grey frame: the
    pixels far above the rest are the same ones in two windows of 10 frames, and about as many as
    the drawn density."""
    kind, mode = "heat_light_g", "sensor_heat_g"
    flat = np.full((120, 160, 3), 100, np.uint8)
    for seed in [s for s in range(400) if random_fault_g(kind, s, 200).mode == mode][:3]:
        ev = random_fault_g(kind, seed, 200)
        hot = []
        for window in (range(180, 190), range(190, 200)):
            res = np.mean([ev.apply(flat, t).astype(float) - 100 for t in window], axis=0)
            hot.append(((res - np.median(res, axis=(0, 1))) > 50).any(-1))
        n = ev.params["episodes"][0]["hot_fraction"] * flat.shape[0] * flat.shape[1]
        both = (hot[0] & hot[1]).sum()
        assert hot[0].sum() >= 0.5 * n and hot[1].sum() >= 0.5 * n
        assert both >= 0.8 * min(hot[0].sum(), hot[1].sum())


@pytest.mark.parametrize("mode", ["readout_cut_g", "mount_droop_g", "rolling_wobble_g", "led_flicker_g",
                                  "exposure_hunt_g", "awb_hunt_g", "sensor_restart_g"])
def test_sizes_render_alike(mode):
    kind = [k for k in HELDOUT_G_KINDS if mode in HELDOUT_G_MODES[k]][0]
    ev = random_fault_g(kind, SEEDS[(kind, mode)], L)
    t = [i for i in range(L) if ev.broken[i]][-1]
    small = scene(t)
    big = cv2.resize(small, (320, 240), interpolation=cv2.INTER_LINEAR)
    a = ev.apply(small, t)
    b = cv2.resize(ev.apply(big, t), (160, 120), interpolation=cv2.INTER_AREA)
    base = np.abs(cv2.resize(big, (160, 120), interpolation=cv2.INTER_AREA).astype(int) - small).mean()
    assert np.abs(a.astype(int) - b).mean() < base + 0.3 * np.abs(a.astype(int) - small).mean()
