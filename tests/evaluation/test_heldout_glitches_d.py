"""Held-out camera glitches, family D: determinism, modes, properties, bad input."""

import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation.heldout_glitches_d import (
    HELDOUT_D_KINDS, HELDOUT_D_MODES, SALT, random_glitch_d)

SEEDS = range(60)


def _texture(h, w, seed=0):
    rng = np.random.default_rng(seed)
    big = rng.integers(20, 236, (2 * h + 8, 2 * w + 8, 3)).astype(np.float32)
    # a little smoothing so neighbouring pixels correlate, still textured
    big = (big + np.roll(big, 1, 0) + np.roll(big, 1, 1)) / 3.0
    return big.astype(np.uint8)


def _frames(n, h=120, w=160, seed=0):
    """A moving scene: a noise texture panned by a few pixels per frame."""
    tex = _texture(h, w, seed)
    out = []
    for t in range(n):
        y = (3 * t) % (tex.shape[0] - h)
        x = (5 * t) % (tex.shape[1] - w)
        out.append(np.ascontiguousarray(tex[y:y + h, x:x + w]))
    return out


def _seeds_for(kind, mode, count=3):
    found = [s for s in SEEDS if random_glitch_d(kind, s, 40).mode == mode]
    return found[:count]


def _run(event, frames):
    """Apply over a stretch; returns outputs and each call's last_info."""
    outs, infos = [], []
    for t, f in enumerate(frames):
        outs.append(event.apply(f, t))
        infos.append(dict(event.last_info))
    return outs, infos


def test_constants():
    assert HELDOUT_D_KINDS == ("partial_d", "bands_d", "shift_d")
    assert isinstance(SALT, int) and not isinstance(SALT, bool)
    assert set(HELDOUT_D_MODES) == set(HELDOUT_D_KINDS)


@pytest.mark.parametrize("kind", HELDOUT_D_KINDS)
def test_every_mode_reachable(kind):
    modes = set(random_glitch_d(kind, s, 40).mode for s in SEEDS)
    assert modes == set(HELDOUT_D_MODES[kind])


@pytest.mark.parametrize("kind", HELDOUT_D_KINDS)
def test_determinism(kind):
    frames = _frames(30)
    for seed in range(6):
        a = random_glitch_d(kind, seed, 30)
        b = random_glitch_d(kind, seed, 30)
        assert repr(a) == repr(b)
        oa, _ = _run(a, frames)
        ob, _ = _run(b, frames)
        for x, y in zip(oa, ob):
            assert np.array_equal(x, y)
        # restarting the stretch at t = 0 replays it exactly
        oc, _ = _run(a, frames)
        for x, y in zip(oa, oc):
            assert np.array_equal(x, y)


@pytest.mark.parametrize("kind", HELDOUT_D_KINDS)
def test_different_seeds_differ(kind):
    frames = _frames(20)
    reprs, sigs = set(), set()
    for seed in range(10):
        ev = random_glitch_d(kind, seed, 20)
        reprs.add(repr(ev))
        outs, _ = _run(ev, frames)
        sigs.add(np.stack(outs).tobytes())
    assert len(reprs) == 10
    assert len(sigs) >= 9


def test_params_do_not_depend_on_length():
    for kind in HELDOUT_D_KINDS:
        for seed in range(10):
            a = random_glitch_d(kind, seed, 20)
            b = random_glitch_d(kind, seed, 200)
            assert a.mode == b.mode
            pa = dict(a.params)
            pb = dict(b.params)
            pa.pop("jumps", None)
            pb.pop("jumps", None)
            assert pa == pb


def test_repr_shows_mode_and_params():
    for kind in HELDOUT_D_KINDS:
        for seed in range(8):
            ev = random_glitch_d(kind, seed, 25)
            text = repr(ev)
            assert ev.mode in text and kind in text and "length=25" in text
            for key in ev.params:
                assert key + "=" in text
            assert ev.kind == kind and ev.length == 25
            assert ev.mode in HELDOUT_D_MODES[kind]


# ---------------------------------------------------------------- partial_d

def _check_schedule(infos):
    broken = [i["broken"] for i in infos]
    run = 0
    for b in broken:
        run = 0 if b else run + 1
        assert run <= 2
    assert sum(broken) >= len(broken) // 3


def test_partial_stale_rows_are_previous_frames():
    frames = _frames(60)
    for seed in _seeds_for("partial_d", "stale"):
        ev = random_glitch_d("partial_d", seed, 60)
        outs, infos = _run(ev, frames)
        _check_schedule(infos)
        assert not infos[0]["broken"]
        lag = ev.params["lag"]
        cuts = set()
        for t in range(len(frames)):
            info = infos[t]
            if not info["broken"]:
                assert np.array_equal(outs[t], frames[t])
                continue
            cut, col = info["cut"], info["col"]
            cuts.add(cut)
            src = outs[t - lag] if t - lag >= 0 else outs[0]
            assert np.array_equal(outs[t][:cut], frames[t][:cut])
            assert np.array_equal(outs[t][cut + 1:], src[cut + 1:])
            assert np.array_equal(outs[t][cut, col:], src[cut, col:])
            assert np.array_equal(outs[t][cut, :col], frames[t][cut, :col])
            lo, hi = ev.params["cut_lo"], ev.params["cut_hi"]
            assert lo * 120 - 1 <= cut <= hi * 120 + 1
        assert len(cuts) > 3  # the cut moves


def test_partial_fill_is_flat():
    frames = _frames(40)
    names = set()
    for seed in _seeds_for("partial_d", "fill", 6):
        ev = random_glitch_d("partial_d", seed, 40)
        names.add(ev.params["fill"])
        outs, infos = _run(ev, frames)
        _check_schedule(infos)
        colour = np.array(ev.params["colour_bgr"], dtype=float)
        for t, info in enumerate(infos):
            if not info["broken"]:
                assert np.array_equal(outs[t], frames[t])
                continue
            cut = info["cut"]
            assert np.array_equal(outs[t][:cut], frames[t][:cut])
            below = outs[t][cut + 1:].reshape(-1, 3).astype(float)
            assert below.std(axis=0).max() < 4.0
            assert np.abs(below.mean(axis=0) - colour).max() < 3.0
    assert names <= {"grey", "green", "black"}


def test_partial_smear_repeats_last_row():
    frames = _frames(40)
    for seed in _seeds_for("partial_d", "smear"):
        ev = random_glitch_d("partial_d", seed, 40)
        outs, infos = _run(ev, frames)
        _check_schedule(infos)
        for t, info in enumerate(infos):
            if not info["broken"]:
                continue
            cut = info["cut"]
            assert np.array_equal(outs[t][:cut], frames[t][:cut])
            assert (outs[t][cut:] == frames[t][cut - 1][None]).all()


def test_partial_blocks_grey_or_stale():
    sources = set()
    for seed in _seeds_for("partial_d", "blocks", 8):
        ev = random_glitch_d("partial_d", seed, 40)
        sources.add(ev.params["source"])
        frames = _frames(40)
        outs, infos = _run(ev, frames)
        _check_schedule(infos)
        for t, info in enumerate(infos):
            if not info["broken"]:
                assert np.array_equal(outs[t], frames[t])
                continue
            bs = info["block"]
            assert bs == int(round(ev.params["block_frac"] * 160))
            assert 0.14 <= info["bad_share"] <= 0.86
            bad = info["bad_blocks"]
            for r in range(bad.shape[0]):
                for c in range(bad.shape[1]):
                    sl = (slice(r * bs, (r + 1) * bs), slice(c * bs, (c + 1) * bs))
                    blk = outs[t][sl].reshape(-1, 3).astype(float)
                    if not bad[r, c]:
                        assert np.array_equal(outs[t][sl], frames[t][sl])
                    elif info["stale_blocks"][r, c]:
                        assert np.array_equal(outs[t][sl], outs[t - 1][sl])
                    else:
                        assert blk.std() < 3.0 and abs(blk.mean() - 128) < 2.0
    assert len(sources) >= 2


# ---------------------------------------------------------------- bands_d

@pytest.mark.parametrize("mode", HELDOUT_D_MODES["bands_d"])
def test_bands_cover_drawn_share(mode):
    h, w = 120, 160
    frames = _frames(30)
    for seed in _seeds_for("bands_d", mode):
        ev = random_glitch_d("bands_d", seed, 30)
        p = ev.params
        assert 0.10 <= p["coverage"] <= 0.70
        outs, infos = _run(ev, frames)
        masks = []
        for t, info in enumerate(infos):
            mask = info["mask"]
            masks.append(mask)
            diff = (outs[t] != frames[t]).any(axis=2)
            assert not diff[~mask].any()  # scene untouched between bands
            col_share = mask.mean(axis=0)
            tol = (p["n_bands"] + 1.0) / h
            assert np.abs(col_share - p["coverage"]).max() <= tol
            changed = diff[mask].mean()
            assert changed > (0.1 if mode == "snow" else 0.5)
            if p["tilt"] == 0.0:
                # horizontal bands: whole rows
                rows = mask.any(axis=1)
                assert np.array_equal(mask, np.repeat(rows[:, None], w, axis=1))
        # the bands move or flicker: masks are not all the same
        if abs(p["speed"]) > 0.01 or p["jitter_sd"] > 0.002:
            assert any(not np.array_equal(masks[0], m) for m in masks[1:])


# ---------------------------------------------------------------- shift_d

def test_shift_wrap_is_roll():
    jumped = False
    axes = set()
    for seed in _seeds_for("shift_d", "wrap", 6):
        ev = random_glitch_d("shift_d", seed, 120)
        axes.add(ev.params["axes"])
        frames = _frames(120)
        outs, infos = _run(ev, frames)
        offsets = []
        for t, info in enumerate(infos):
            dy, dx = info["dy"], info["dx"]
            assert (dy, dx) != (0, 0)
            assert np.array_equal(outs[t], np.roll(frames[t], (dy, dx), axis=(0, 1)))
            if ev.params["axes"] == "v":
                assert dx == 0 and dy != 0
            if ev.params["axes"] == "h":
                assert dy == 0 and dx != 0
            offsets.append((dy, dx))
        if len(set(offsets)) > 1:
            jumped = True
    assert jumped
    assert len(axes) >= 2


def test_shift_interlace_rows():
    variants = set()
    for seed in _seeds_for("shift_d", "interlace", 8):
        ev = random_glitch_d("shift_d", seed, 30)
        frames = _frames(30)
        outs, infos = _run(ev, frames)
        for t, info in enumerate(infos):
            par, var = info["parity"], info["variant"]
            variants.add(var)
            other = 1 - par
            assert np.array_equal(outs[t][other::2], frames[t][other::2])
            if var == "field":
                assert t > 0
                assert np.array_equal(outs[t][par::2], frames[t - 1][par::2])
            else:
                if par == 1:
                    assert np.array_equal(outs[t][1::2], frames[t][0::2][:60])
                else:
                    assert np.array_equal(outs[t][0::2], frames[t][1::2])
    assert variants == {"field", "double"}


def test_shift_planes_displaced():
    for seed in _seeds_for("shift_d", "planes"):
        ev = random_glitch_d("shift_d", seed, 20)
        frames = _frames(20)
        outs, infos = _run(ev, frames)
        for t, info in enumerate(infos):
            assert np.array_equal(outs[t][:, :, 1], frames[t][:, :, 1])
            for c in (0, 2):
                dy, dx = info["shifts"][c]
                assert 2 <= abs(dx) <= 8
                assert np.array_equal(outs[t][:, :, c], np.roll(frames[t][:, :, c], (dy, dx), axis=(0, 1)))


def test_shift_swap_channels():
    perms = set()
    for seed in _seeds_for("shift_d", "swap", 8):
        ev = random_glitch_d("shift_d", seed, 20)
        perm = tuple(ev.params["perm"])
        perms.add(perm)
        assert perm != (0, 1, 2) and sorted(perm) == [0, 1, 2]
        frames = _frames(20)
        outs, _ = _run(ev, frames)
        for t in range(20):
            assert np.array_equal(outs[t], frames[t][:, :, list(perm)])
    assert (2, 1, 0) in perms


# ---------------------------------------------------------------- all kinds

@pytest.mark.parametrize("kind", HELDOUT_D_KINDS)
def test_frames_keep_changing_never_blank_input_untouched(kind):
    frames = _frames(40)
    for seed in range(30):
        ev = random_glitch_d(kind, seed, 40)
        prev = None
        for t, f in enumerate(frames):
            before = f.copy()
            out = ev.apply(f, t)
            assert np.array_equal(f, before)
            assert out is not f and out.dtype == np.uint8 and out.shape == f.shape
            assert out.reshape(-1, 3).std(axis=0).max() > 5.0
            assert (out != out[:1, :1]).any(axis=2).mean() > 0.5
            if prev is not None:
                assert not np.array_equal(out, prev), (kind, seed, ev.mode, t)
            prev = out


@pytest.mark.parametrize("shape", [(120, 160), (224, 224), (240, 320)])
@pytest.mark.parametrize("kind", HELDOUT_D_KINDS)
def test_sizes(kind, shape):
    h, w = shape
    frames = _frames(20, h, w)
    for mode in HELDOUT_D_MODES[kind]:
        seed = _seeds_for(kind, mode, 1)[0]
        ev = random_glitch_d(kind, seed, 20)
        outs, _ = _run(ev, frames)
        for o in outs:
            assert o.shape == (h, w, 3) and o.dtype == np.uint8


def test_sizes_render_alike():
    """Sizes are fractions of the frame: the same draw gives the same shares."""
    shapes = [(120, 160), (224, 224), (240, 320)]
    for kind in HELDOUT_D_KINDS:
        for seed in range(24):
            ev = random_glitch_d(kind, seed, 10)
            per_shape = []
            for h, w in shapes:
                outs, infos = _run(ev, _frames(10, h, w))
                per_shape.append((h, w, infos))
            for t in range(10):
                vals = []
                for h, w, infos in per_shape:
                    info = infos[t]
                    if "cut" in info:
                        vals.append(info["cut"] / float(h))
                    elif "row_share" in info:
                        vals.append(info["row_share"])
                    elif "dy" in info:
                        vals.append(info["dy"] / float(h) + info["dx"] / float(w))
                if vals:
                    assert max(vals) - min(vals) < 0.05, (kind, seed, ev.mode, vals)


def test_short_and_single_frame_stretches():
    for kind in HELDOUT_D_KINDS:
        for seed in range(12):
            ev = random_glitch_d(kind, seed, 20)
            outs, _ = _run(ev, _frames(20))
            assert len(outs) == 20
            one = random_glitch_d(kind, seed, 1)
            out = one.apply(_frames(1)[0], 0)
            assert out.shape == (120, 160, 3)


def _one_line_error(fn, *args):
    with pytest.raises(LatrefError) as err:
        fn(*args)
    msg = str(err.value)
    assert msg and "\n" not in msg
    return msg


@pytest.mark.parametrize("seed", [-1, 1.5, True, "3", None, np.float64(2.0)])
def test_bad_seed(seed):
    _one_line_error(random_glitch_d, "bands_d", seed, 20)


@pytest.mark.parametrize("length", [0, -3, 2.0, False, True, "20", None])
def test_bad_length(length):
    _one_line_error(random_glitch_d, "bands_d", 1, length)


def test_bad_kind():
    for kind in ("partial", "bands_x", "", None, 3):
        _one_line_error(random_glitch_d, kind, 1, 20)


def test_numpy_ints_accepted():
    ev = random_glitch_d("shift_d", np.int64(3), np.int32(20))
    assert repr(ev) == repr(random_glitch_d("shift_d", 3, 20))
    ev.apply(_frames(1)[0], np.int64(0))


@pytest.mark.parametrize("kind", HELDOUT_D_KINDS)
def test_bad_frames_and_t(kind):
    good = _frames(3)
    ev = random_glitch_d(kind, 0, 10)
    bad_frames = [
        good[0].astype(np.float32),
        good[0][:, :, 0],
        np.zeros((120, 160, 4), np.uint8),
        np.zeros((15, 160, 3), np.uint8),
        np.zeros((120, 15, 3), np.uint8),
        good[0][None],
        good[0].tolist(),
    ]
    for f in bad_frames:
        _one_line_error(ev.apply, f, 0)
    # t > 0 before t = 0
    ev = random_glitch_d(kind, 0, 10)
    _one_line_error(ev.apply, good[0], 1)
    # t out of range / not an int
    for t in (-1, 10, 11, 1.0, True, None):
        _one_line_error(ev.apply, good[0], t)
    ev.apply(good[0], 0)
    ev.apply(good[1], 1)
    # not increasing
    _one_line_error(ev.apply, good[2], 1)
    ev.apply(good[2], 3)
    _one_line_error(ev.apply, good[2], 2)
    # size differs from t = 0's
    _one_line_error(ev.apply, _frames(1, 224, 224)[0], 4)
    # a new stretch at t = 0 may take another size
    out = ev.apply(_frames(1, 224, 224)[0], 0)
    assert out.shape == (224, 224, 3)
