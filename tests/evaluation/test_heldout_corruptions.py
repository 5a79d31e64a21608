"""The held-out lens corruptions: contract, determinism, visibility, locality and a lens fixed in t."""
import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation import heldout_corruptions as hc
from donkey_latref.evaluation.heldout_corruptions import (
    HELDOUT_KINDS, ClingCorruption, DropletsCorruption, FingerCorruption, FogCorruption,
    SmudgeCorruption, random_heldout)

SEEDS = (0, 1, 2, 7, 31)
# Mean absolute difference (grey levels) a corruption must at least make on the whole frame; the
# local kinds cover only part of it.
MIN_MAD = {"fog": 8.0, "smudge": 2.5, "droplets": 1.0, "cling": 8.0, "finger": 2.5}


def textured_frame(h=120, w=160, seed=0):
    """A floor-track-like RGB frame: gradients, grain, a dark wall with a bright window, a white
    tape line, a dark post and a floor seam."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.empty((h, w, 3), np.float32)
    img[..., 0] = 60 + 90 * yy / h + 30 * xx / w
    img[..., 1] = 50 + 80 * yy / h + 20 * np.sin(xx / 9.0)
    img[..., 2] = 40 + 60 * yy / h + 40 * (1 - xx / w)
    img += rng.normal(0, 12, (h, w, 1)) + rng.normal(0, 4, (h, w, 3))
    img[: h // 3] *= 0.6
    img[: h // 5, int(0.6 * w): int(0.8 * w)] = 245
    img[np.abs(yy - (0.55 * h + 0.25 * (xx - w / 2))) < 3] = 235
    img[:, int(0.3 * w): int(0.3 * w) + 2] *= 0.3
    img[int(0.75 * h): int(0.75 * h) + 2] *= 0.4
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def frame():
    return textured_frame()


def mad(a, b):
    return float(np.abs(a.astype(np.float32) - b.astype(np.float32)).mean())


def test_the_five_kinds_and_their_classes():
    assert HELDOUT_KINDS == ("fog", "smudge", "droplets", "cling", "finger")
    classes = (FogCorruption, SmudgeCorruption, DropletsCorruption, ClingCorruption,
               FingerCorruption)
    for kind, cls in zip(HELDOUT_KINDS, classes):
        assert isinstance(random_heldout(kind, 3), cls)


@pytest.mark.parametrize("kind", HELDOUT_KINDS)
@pytest.mark.parametrize("seed", SEEDS)
def test_shape_determinism_and_visibility(kind, seed, frame):
    before = frame.copy()
    out = random_heldout(kind, seed).apply(frame, 0)
    assert out.shape == frame.shape and out.dtype == np.uint8
    np.testing.assert_array_equal(frame, before)           # the input is not written to
    # The same (seed, t) gives the same frame, from a fresh instance and from the same one.
    for t in (0, 13):
        a = random_heldout(kind, seed).apply(frame, t)
        np.testing.assert_array_equal(a, random_heldout(kind, seed).apply(frame, t))
    np.testing.assert_array_equal(out, random_heldout(kind, seed).apply(frame, 0))
    assert mad(out, frame) > MIN_MAD[kind], repr(random_heldout(kind, seed))


@pytest.mark.parametrize("kind", HELDOUT_KINDS)
def test_different_seeds_differ(kind, frame):
    outs = [random_heldout(kind, s).apply(frame, 0) for s in SEEDS]
    reprs = set(repr(random_heldout(kind, s)) for s in SEEDS)
    assert len(reprs) == len(SEEDS)
    for i in range(len(outs)):
        for j in range(i + 1, len(outs)):
            assert mad(outs[i], outs[j]) > 0.5, (kind, SEEDS[i], SEEDS[j])


@pytest.mark.parametrize("seed", SEEDS)
def test_a_smudge_is_local(seed, frame):
    c = random_heldout("smudge", seed)
    out = c.apply(frame).astype(np.int16)
    mask = c.mask(frame.shape)
    assert mask.shape == frame.shape[:2]
    assert 0.12 <= float((mask > 0.5).mean()) <= 0.45      # 15-40% nominal, edges softened
    clean = mask == 0
    assert clean.mean() > 0.35
    assert np.abs(out - frame)[clean].max() <= 1            # the rest of the frame is untouched
    inside = mask > 0.9
    assert np.abs(out - frame)[inside].mean() > 8.0


@pytest.mark.parametrize("seed", SEEDS)
def test_a_finger_is_local_and_covers_an_edge(seed, frame):
    c = random_heldout("finger", seed)
    for t in (0, 9, 40):
        out = c.apply(frame, t).astype(np.int16)
        cover = c.coverage_mask(frame.shape, t)
        assert 0.08 <= float((cover > 0.5).mean()) <= 0.4
        clean = cover == 0
        assert clean.mean() > 0.3
        assert np.abs(out - frame)[clean].max() <= 1
        assert np.abs(out - frame)[cover > 0.8].mean() > 15.0
        # It comes in from the frame's border: some border pixel is covered.
        border = np.concatenate([cover[0], cover[-1], cover[:, 0], cover[:, -1]])
        assert border.max() > 0.8


def _step_ratios(c, frame, ts, skip=()):
    """|frame(t+1) - frame(t)| over |frame(t) - clean|, for t in ts outside `skip` windows."""
    ratios = []
    for t in ts:
        if any(s - 1 <= t <= s + 3 for s in skip):
            continue
        a, b = c.apply(frame, t), c.apply(frame, t + 1)
        ratios.append(mad(a, b) / max(mad(a, frame), 1e-6))
    return np.array(ratios)


@pytest.mark.parametrize("kind", HELDOUT_KINDS)
@pytest.mark.parametrize("seed", SEEDS)
def test_the_lens_stays_put_from_frame_to_frame(kind, seed, frame):
    c = random_heldout(kind, seed)
    skip = c.landings if kind == "droplets" else ()
    ratios = _step_ratios(c, frame, list(range(0, 60, 3)) + [100, 150, 250], skip)
    assert len(ratios) > 10
    assert ratios.max() < (0.4 if kind == "droplets" else 0.15), ratios.max()
    assert np.median(ratios) < 0.08


def test_a_static_lens_gives_the_same_frame_at_every_t(frame):
    static = [FogCorruption(build_frames=0, seed=4), SmudgeCorruption(seed=4),
              DropletsCorruption(drops=10, new_drops=0, sliding=0.0, seed=4),
              ClingCorruption(seed=4), FingerCorruption(tremble=0.0, seed=4)]
    for c in static:
        first = c.apply(frame, 0)
        for t in (1, 17, 400):
            np.testing.assert_array_equal(first, c.apply(frame, t), err_msg=repr(c))


def test_fog_builds_up_then_holds(frame):
    c = FogCorruption(density=0.7, build_frames=20, start_level=0.5, seed=1)
    d = [mad(c.apply(frame, t), frame) for t in (0, 5, 10, 20, 40)]
    assert d[0] > 5.0 and d[0] < d[1] < d[2] < d[3]
    assert d[3] == pytest.approx(d[4], abs=1e-6)


def test_drops_land_and_slide(frame):
    c = DropletsCorruption(drops=5, new_drops=3, land_frames=50, sliding=1.0, seed=2)
    assert len(c.landings) == 3 and all(0 < t <= 50 for t in c.landings)
    last = c.landings[-1]
    assert mad(c.apply(frame, 0), c.apply(frame, int(last) + 5)) > 0.5
    # Sliding drops come to rest: late frames hardly change.
    assert mad(c.apply(frame, 2000), c.apply(frame, 2001)) == 0.0


def test_a_finger_trembles_only_slightly(frame):
    c = FingerCorruption(tremble=0.02, tremble_hz=1.0, seed=3)
    covers = [c.coverage_mask(frame.shape, t) for t in range(0, 40, 4)]
    assert max(float(np.abs(a - covers[0]).max()) for a in covers[1:]) > 0.01
    assert max(float(np.abs(a - b).mean()) for a, b in zip(covers, covers[1:])) < 0.05


@pytest.mark.parametrize("kind", HELDOUT_KINDS)
def test_repr_names_every_parameter_and_rebuilds_the_same_corruption(kind, frame):
    c = random_heldout(kind, 5)
    text = repr(c)
    for name in type(c)._params:
        assert name + "=" in text
    names = {n: getattr(hc, n) for n in dir(hc) if n.endswith("Corruption")}
    rebuilt = eval(text, names)
    np.testing.assert_array_equal(rebuilt.apply(frame, 21), c.apply(frame, 21))


@pytest.mark.parametrize("kind", HELDOUT_KINDS)
def test_other_frame_sizes(kind):
    for h, w in ((96, 128), (240, 320), (120, 120)):
        f = textured_frame(h, w, seed=1)
        out = random_heldout(kind, 2).apply(f, 3)
        assert out.shape == (h, w, 3) and out.dtype == np.uint8
        assert mad(out, f) > MIN_MAD[kind] * 0.5


@pytest.mark.parametrize("kind", HELDOUT_KINDS)
def test_bad_frames_and_times_raise(kind, frame):
    c = random_heldout(kind, 0)
    bad = [frame.astype(np.float32), frame[..., 0], np.dstack([frame, frame[..., :1]]),
           frame.tolist(), frame[:8, :8], None]
    for f in bad:
        with pytest.raises(LatrefError):
            c.apply(f)
    for t in (-1, float("nan"), "3", None, True):
        with pytest.raises(LatrefError):
            c.apply(frame, t)


BAD_PARAMS = [
    (FogCorruption, {"density": 0.0}), (FogCorruption, {"density": 2}),
    (FogCorruption, {"blur": -0.1}), (FogCorruption, {"build_frames": 2.5}),
    (FogCorruption, {"start_level": 0.0}), (FogCorruption, {"warmth": float("nan")}),
    (SmudgeCorruption, {"coverage": 0.9}), (SmudgeCorruption, {"blobs": 3}),
    (SmudgeCorruption, {"smear": 0.0}), (SmudgeCorruption, {"haze": "much"}),
    (DropletsCorruption, {"drops": 0}), (DropletsCorruption, {"r_min": 0.1, "r_max": 0.05}),
    (DropletsCorruption, {"r_max": 0.5}), (DropletsCorruption, {"sliding": 1.5}),
    (DropletsCorruption, {"land_frames": 0}),
    (ClingCorruption, {"cast": (1.0, 1.0)}), (ClingCorruption, {"cast": (1.0, 1.0, 3.0)}),
    (ClingCorruption, {"cast": 1.0}), (ClingCorruption, {"folds": -1}),
    (ClingCorruption, {"warp": 0.5}),
    (FingerCorruption, {"side": "middle"}), (FingerCorruption, {"coverage": 0.8}),
    (FingerCorruption, {"color": (300, 0, 0)}), (FingerCorruption, {"tremble": True}),
    (FingerCorruption, {"opacity": 0.1}),
    (FogCorruption, {"seed": -1}), (SmudgeCorruption, {"seed": 1.5}),
    (DropletsCorruption, {"seed": "x"}),
]


@pytest.mark.parametrize("cls,kwargs", BAD_PARAMS)
def test_bad_parameters_raise(cls, kwargs):
    with pytest.raises(LatrefError) as err:
        cls(**kwargs)
    assert "\n" not in str(err.value)


def test_unknown_kind_names_the_valid_ones():
    with pytest.raises(LatrefError) as err:
        random_heldout("snow", 0)
    for kind in HELDOUT_KINDS:
        assert kind in str(err.value)
    with pytest.raises(LatrefError):
        random_heldout("fog", -3)
