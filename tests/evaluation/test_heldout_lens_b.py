"""The held-out lens family B: determinism, frame contract, visibility, lens-borne, refusals."""
import glob
import os

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from donkey_latref.errors import LatrefError  # noqa: E402
from donkey_latref.evaluation import heldout_lens_b as lb  # noqa: E402
from donkey_latref.evaluation.heldout_lens_b import HELDOUT_B_KINDS, random_lens_b  # noqa: E402

SIZES = [(120, 160), (224, 224), (240, 320)]
SEEDS = range(20)
REAL_DIR = "/work/shared/tubs/ccloud_office_wood/images"

# Mean absolute difference over the whole 160x120 textured frame (gray levels) that every
# draw must exceed. The film veils and blurs everything; a drop draw changes a part only.
MAD_FLOOR = {"film_b": 8.0, "drops_b": 0.8, "softdrops_b": 0.8}
# A pixel counts as changed when some channel moved by more than this many gray levels.
CHANGED = 10
# Share of the frame changed: drops are local (bounded above), the film is not (bounded below).
LOCAL_MAX = {"drops_b": 0.45, "softdrops_b": 0.65}
LOCAL_MIN = {"drops_b": 0.02, "softdrops_b": 0.03}
FILM_MIN = 0.5


def _textured(h, w, seed):
    """A frame with gradients, noise, a bright window and a dark tape line - texture everywhere."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    phase = rng.uniform(0, 6.28)
    f = np.dstack([60 + 100 * xx / w, 50 + 120 * yy / h, 90 + 40 * np.sin(xx / 7.0 + yy / 11.0 + phase)])
    f = f + rng.normal(0, 18, (h, w, 3))
    wx = int(rng.uniform(0.1, 0.6) * w)
    f[int(0.1 * h):int(0.3 * h), wx:wx + int(0.2 * w)] = 245
    y0, y1 = rng.uniform(0.5, 0.9, size=2)
    cv2.line(f, (0, int(y0 * h)), (w, int(y1 * h)), (20, 20, 20), max(2, w // 40))
    return np.clip(f, 0, 255).astype(np.uint8)


def _changed(clean, bad):
    return np.abs(bad.astype(np.int16) - clean.astype(np.int16)).max(axis=2) > CHANGED


def _iou(a, b):
    return float((a & b).sum()) / max(1, int((a | b).sum()))


def _rebuild(obj, **override):
    """The same corruption built again from its parameters, some overridden."""
    kwargs = dict((n, getattr(obj, n)) for n in obj._PARAMS)
    kwargs.update(override)
    return type(obj)(**kwargs)


def test_kinds():
    assert HELDOUT_B_KINDS == ("film_b", "drops_b", "softdrops_b")
    for kind in HELDOUT_B_KINDS:
        assert random_lens_b(kind, 0).kind == kind


@pytest.mark.parametrize("kind", HELDOUT_B_KINDS)
def test_deterministic_for_a_seed_and_different_across_seeds(kind):
    frame = _textured(120, 160, 1)
    a, b = random_lens_b(kind, 3), random_lens_b(kind, 3)
    assert repr(a) == repr(b)
    assert np.array_equal(a.apply(frame, 7), b.apply(frame, 7))
    reprs = set(repr(random_lens_b(kind, s)) for s in SEEDS)
    assert len(reprs) == len(SEEDS)
    assert not np.array_equal(random_lens_b(kind, 4).apply(frame), a.apply(frame))


@pytest.mark.parametrize("kind", HELDOUT_B_KINDS)
def test_repr_lists_every_parameter_and_rebuilds_the_same(kind):
    obj = random_lens_b(kind, 5)
    text = repr(obj)
    assert text.startswith(type(obj).__name__ + "(")
    for name in obj._PARAMS:
        assert (name + "=") in text
    again = eval(text, {type(obj).__name__: type(obj)})
    frame = _textured(120, 160, 2)
    assert np.array_equal(again.apply(frame, 11), obj.apply(frame, 11))


@pytest.mark.parametrize("kind", HELDOUT_B_KINDS)
@pytest.mark.parametrize("size", SIZES)
def test_shape_dtype_kept_and_input_untouched(kind, size):
    frame = _textured(size[0], size[1], 3)
    before = frame.copy()
    obj = random_lens_b(kind, 1)
    for t in (0, 40):
        out = obj.apply(frame, t)
        assert out.shape == frame.shape and out.dtype == np.uint8
        assert out is not frame and not np.shares_memory(out, frame)
        assert np.array_equal(frame, before)
        assert _changed(frame, out).mean() > 0.01


@pytest.mark.parametrize("kind", HELDOUT_B_KINDS)
def test_per_size_caches_do_not_mix(kind):
    obj = random_lens_b(kind, 2)
    small, large = _textured(120, 160, 4), _textured(240, 320, 4)
    first = obj.apply(small, 3)
    obj.apply(large, 3)
    assert np.array_equal(obj.apply(small, 3), first)
    assert np.array_equal(random_lens_b(kind, 2).apply(large, 3), obj.apply(large, 3))


@pytest.mark.parametrize("kind", HELDOUT_B_KINDS)
def test_every_draw_is_visible_and_drops_stay_local(kind):
    frame = _textured(120, 160, 5)
    for seed in SEEDS:
        obj = random_lens_b(kind, seed)
        out = obj.apply(frame, 0)
        mad = np.abs(out.astype(np.float32) - frame).mean()
        assert mad > MAD_FLOOR[kind], (repr(obj), mad)
        share = _changed(frame, out).mean()
        if kind == "film_b":
            assert share > FILM_MIN, (repr(obj), share)
        else:
            assert LOCAL_MIN[kind] < share < LOCAL_MAX[kind], (repr(obj), share)


@pytest.mark.parametrize("kind", HELDOUT_B_KINDS)
def test_corruption_is_lens_borne(kind):
    """Over two unrelated scenes, and over a scene that moved, the damage stays in one place."""
    h, w = 120, 160
    a, b = _textured(h, w, 6), _textured(h, w, 7)
    moved = np.roll(a, 23, axis=1)  # the scene panned; the lens did not
    for seed in range(10):
        obj = random_lens_b(kind, seed)
        ma = _changed(a, obj.apply(a, 12))
        assert _iou(ma, _changed(b, obj.apply(b, 12))) > 0.7, repr(obj)
        assert _iou(ma, _changed(moved, obj.apply(moved, 12))) > 0.7, repr(obj)
        # and it evolves slowly: one frame later it is nearly where it was
        assert _iou(ma, _changed(a, obj.apply(a, 13))) > 0.85, repr(obj)


def test_drops_slide_down_and_stop():
    obj = lb.DropsB(count=1, radius=0.06, elliptic=0.0, field=3.0, rim=0.6, rim_width=0.2,
                    glint=0.8, light=1.57, gain=0.9, sliders=1.0, speed=0.002, slide=0.1, layout=9)
    frame = _textured(120, 160, 8)

    def centre_row(t):
        rows = np.nonzero(_changed(frame, obj.apply(frame, t)).any(axis=1))[0]
        return 0.5 * (rows.min() + rows.max())

    start, mid, end, later = centre_row(0), centre_row(25), centre_row(50), centre_row(500)
    assert start < mid < end or end >= 119  # it moves down (unless it leaves the frame)
    assert abs(later - centre_row(400)) < 1.0  # then it stops


@pytest.mark.skipif(not os.path.isdir(REAL_DIR), reason="no shared tub frames at %s" % REAL_DIR)
@pytest.mark.parametrize("kind", HELDOUT_B_KINDS)
def test_visible_on_real_frames(kind):
    paths = sorted(glob.glob(os.path.join(REAL_DIR, "*.jpg")))[::1500][:4]
    if not paths:
        pytest.skip("no JPEGs in %s" % REAL_DIR)
    frames = [cv2.cvtColor(cv2.imread(p), cv2.COLOR_BGR2RGB) for p in paths]
    for seed in range(6):
        obj = random_lens_b(kind, seed)
        for frame in frames:
            mad = np.abs(obj.apply(frame).astype(np.float32) - frame).mean()
            assert mad > 0.5 * MAD_FLOOR[kind], (repr(obj), mad)


# ---------------------------------------------------------------- refusals


def _one_line(exc):
    text = str(exc.value)
    assert text and "\n" not in text
    return text


@pytest.mark.parametrize("kind", HELDOUT_B_KINDS)
def test_bad_frames_refused(kind):
    obj = random_lens_b(kind, 0)
    good = _textured(120, 160, 9)
    for bad in (good.astype(np.float32), good[..., 0], good[..., :2],
                np.dstack([good, good[..., :1]]), good[:8, :8], good.tolist()):
        with pytest.raises(LatrefError) as exc:
            obj.apply(bad)
        _one_line(exc)


@pytest.mark.parametrize("kind", HELDOUT_B_KINDS)
def test_bad_t_refused(kind):
    obj = random_lens_b(kind, 0)
    frame = _textured(120, 160, 9)
    for t in (-1, 1.5, True, "3", None):
        with pytest.raises(LatrefError) as exc:
            obj.apply(frame, t)
        _one_line(exc)
    obj.apply(frame, np.int64(4))  # a numpy frame counter is fine


def test_unknown_kind_names_the_valid_ones():
    for kind in ("film", "drops_a", "", None, ["film_b"]):
        with pytest.raises(LatrefError) as exc:
            random_lens_b(kind, 0)
        text = _one_line(exc)
        for valid in HELDOUT_B_KINDS:
            assert valid in text


def test_bad_seed_refused():
    for seed in (-1, 1.5, "1", None):
        with pytest.raises(LatrefError):
            random_lens_b("film_b", seed)


@pytest.mark.parametrize("kind, override", [
    ("film_b", {"blur": 0.5}),
    ("film_b", {"haze": -0.1}),
    ("film_b", {"tint": (1.0, 1.0)}),
    ("film_b", {"tint": (1.0, 2.0, 1.0)}),
    ("film_b", {"creases": 2.5}),
    ("film_b", {"coverage": 0.1}),
    ("film_b", {"period": 0.0}),
    ("drops_b", {"radius": 0.5}),
    ("drops_b", {"count": 0}),
    ("drops_b", {"rim": 1.5}),
    ("drops_b", {"speed": float("nan")}),
    ("drops_b", {"layout": -3}),
    ("softdrops_b", {"radius": 0.02}),
    ("softdrops_b", {"count": 50}),
    ("softdrops_b", {"blur": "wide"}),
    ("softdrops_b", {"edge": 0.0}),
])
def test_out_of_range_parameters_refused(kind, override):
    obj = random_lens_b(kind, 0)
    with pytest.raises(LatrefError) as exc:
        _rebuild(obj, **override)
    text = _one_line(exc)
    assert list(override)[0] in text


def _params(corruption):
    """A corruption's constructor keywords, read back from the object."""
    return {name: getattr(corruption, name) for name in corruption._PARAMS}


def test_an_array_where_a_number_goes_is_refused_in_one_line():
    """A numpy array passed for t, a seed or a parameter names its type and shape, not its values
    over several lines."""
    big = np.zeros((3, 3))
    for call in (lambda: random_lens_b("film_b", 0).apply(np.zeros((120, 160, 3), np.uint8), big),
                 lambda: random_lens_b("drops_b", big),
                 lambda: random_lens_b(big, 0),
                 lambda: lb.FilmB(**dict(_params(random_lens_b("film_b", 0)), blur=big))):
        with pytest.raises(LatrefError) as err:
            call()
        assert "\n" not in str(err.value) and "shape (3, 3)" in str(err.value)
