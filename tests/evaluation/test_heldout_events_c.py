"""Held-out family C (crashes, frozen and blank cameras): what each kind does to real frames."""
import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation.heldout_events_c import HELDOUT_C_KINDS, SALT, random_event_c
from shared_tubs import VINYL

cv2 = pytest.importorskip("cv2")

needs_vinyl = pytest.mark.skipif(not (VINYL / "images").is_dir(),
                                 reason="../shared/tubs is absent: real-tub tests need it")


def read_frames(start, count, step):
    frames = []
    for i in range(count):
        frame = cv2.imread(str(VINYL / "images" / "{}_cam_image_array_.jpg".format(start + i * step)))
        assert frame is not None, "a frame of the vinyl tub is missing"
        frames.append(frame)
    return frames


@pytest.fixture(scope="module")
def moving():
    """40 real frames, 5 recorded frames apart (a quarter of a second): the scene moves between them."""
    if not (VINYL / "images").is_dir():
        pytest.skip("../shared/tubs is absent: real-tub tests need it")
    frames = read_frames(1000, 40, 5)
    steps = [np.abs(a.astype(int) - b.astype(int)).mean() for a, b in zip(frames, frames[1:])]
    assert np.median(steps) > 5, "the chosen frames do not move: pick another stretch"
    return frames


def run(event, frames):
    return [event.apply(frame, t) for t, frame in enumerate(frames)]


def mad(a, b):
    return float(np.abs(a.astype(np.float32) - b.astype(np.float32)).mean())


def seeds_for(kind, attribute, value, count=3, limit=400):
    found = [s for s in range(limit) if getattr(random_event_c(kind, s, 40), attribute) == value][:count]
    assert found, "no seed below {} draws {}={}".format(limit, attribute, value)
    return found


def synthetic(count, h=120, w=160):
    rng = np.random.default_rng(5)
    return [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(count)]


def test_the_family_names_its_kinds_and_salt():
    assert HELDOUT_C_KINDS == ("crash_c", "frozen_c", "blank_c")
    assert isinstance(SALT, int)


@needs_vinyl
@pytest.mark.parametrize("kind", HELDOUT_C_KINDS)
def test_a_seed_renders_the_same_bytes_from_a_fresh_event_and_on_a_rerun(kind, moving):
    for seed in range(6):
        first = random_event_c(kind, seed, len(moving))
        again = random_event_c(kind, seed, len(moving))
        assert repr(first) == repr(again)
        a, b = run(first, moving), run(again, moving)
        rerun = run(first, moving)                    # the same object, started again at t=0
        for x, y, z in zip(a, b, rerun):
            assert np.array_equal(x, y) and np.array_equal(x, z)


@needs_vinyl
@pytest.mark.parametrize("kind", HELDOUT_C_KINDS)
def test_seeds_draw_different_events(kind, moving):
    def drawn(seed):                                  # the repr less its seed
        return repr(random_event_c(kind, seed, 40)).split(", length=40")[1]
    if kind == "frozen_c":                            # `same` and `alternate` have nothing else to draw
        assert len(set(random_event_c(kind, seed, 40).mode for seed in range(20))) == 5
        seeds = [s for s in range(40) if random_event_c(kind, s, 40).mode in ("jpeg", "torn", "drift")][:6]
    else:
        assert len(set(drawn(seed) for seed in range(20))) == 20
        seeds = list(range(6))
    for seed, other in zip(seeds, seeds[1:]):
        a = run(random_event_c(kind, seed, 20), moving[:20])
        b = run(random_event_c(kind, other, 20), moving[:20])
        assert any(not np.array_equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("kind", HELDOUT_C_KINDS)
@pytest.mark.parametrize("h,w", [(120, 160), (224, 224), (240, 320), (16, 16), (17, 23)])
def test_shape_and_dtype_kept_and_the_input_untouched(kind, h, w):
    frames = synthetic(12, h, w)
    copies = [f.copy() for f in frames]
    for seed in range(8):
        for out in run(random_event_c(kind, seed, len(frames)), frames):
            assert out.shape == (h, w, 3) and out.dtype == np.uint8
            assert not any(out is f for f in frames)
        assert all(np.array_equal(f, c) for f, c in zip(frames, copies))


@needs_vinyl
@pytest.mark.parametrize("kind", HELDOUT_C_KINDS)
def test_every_draw_visibly_changes_real_frames(kind, moving):
    for seed in range(25):
        outs = run(random_event_c(kind, seed, len(moving)), moving)
        late = [mad(out, frame) for out, frame in zip(outs[15:], moving[15:])]
        assert np.mean(late) > 8, "{} seed {} leaves the frames almost as they were".format(kind, seed)


@needs_vinyl
def test_frozen_same_hands_back_the_stale_frame_byte_for_byte(moving):
    for seed in seeds_for("frozen_c", "mode", "same"):
        for out in run(random_event_c("frozen_c", seed, len(moving)), moving):
            assert np.array_equal(out, moving[0])


@needs_vinyl
@pytest.mark.parametrize("mode", ["jpeg", "alternate", "torn", "drift"])
def test_frozen_modes_stay_near_the_stale_frame_not_the_current_one(mode, moving):
    for seed in seeds_for("frozen_c", "mode", mode):
        outs = run(random_event_c("frozen_c", seed, len(moving)), moving)
        for t in range(2, len(moving)):
            stale = moving[t % 2] if mode == "alternate" else moving[0]
            out = outs[t]
            if mode == "drift":                       # a gain of a few %: compare the frames at one gain
                out = out * (stale.mean(axis=(0, 1)) / np.maximum(out.mean(axis=(0, 1)), 1.0))
            to_stale, to_current = mad(out, stale), mad(outs[t], moving[t])
            near = {"jpeg": 4.0, "alternate": 0.0, "torn": 15.0, "drift": 4.0}[mode]
            assert to_stale <= near and to_current > 3 * to_stale + 5, (mode, seed, t, to_stale, to_current)


@needs_vinyl
def test_frozen_jpeg_bytes_differ_from_frame_to_frame(moving):
    for seed in seeds_for("frozen_c", "mode", "jpeg"):
        outs = run(random_event_c("frozen_c", seed, len(moving)), moving)
        assert not all(np.array_equal(outs[1], out) for out in outs[2:])
        assert all(not np.array_equal(out, moving[0]) for out in outs)


@needs_vinyl
def test_frozen_alternate_repeats_the_last_two_clean_frames_exactly(moving):
    for seed in seeds_for("frozen_c", "mode", "alternate"):
        outs = run(random_event_c("frozen_c", seed, len(moving)), moving)
        for t, out in enumerate(outs):
            assert np.array_equal(out, moving[t % 2])


@needs_vinyl
def test_frozen_torn_replaces_a_few_rows_on_some_frames(moving):
    torn_frames = 0
    for seed in seeds_for("frozen_c", "mode", "torn"):
        ev = random_event_c("frozen_c", seed, len(moving))
        for t, out in enumerate(run(ev, moving)):
            rows = np.flatnonzero(np.any(out != moving[0], axis=(1, 2)))
            assert len(rows) <= 2 * 10, (seed, t, len(rows))
            torn_frames += len(rows) > 0
    assert torn_frames >= 5


@needs_vinyl
def test_frozen_drift_adds_fresh_noise_and_a_slow_gain_change(moving):
    for seed in seeds_for("frozen_c", "mode", "drift"):
        ev = random_event_c("frozen_c", seed, len(moving))
        outs = run(ev, moving)
        assert all(not np.array_equal(a, b) for a, b in zip(outs, outs[1:]))
        ratio = outs[-1].mean() / moving[0].mean()
        assert 0.88 < ratio < 1.12 and abs(ratio - 1.0) > 0.005


@needs_vinyl
def test_crash_does_not_follow_the_scene_after_its_ramp(moving):
    for seed in range(20):
        ev = random_event_c("crash_c", seed, len(moving))
        outs = run(ev, moving)
        after = range(ev.ramp + 1, (ev.backoff or (len(moving),))[0])
        assert len(after) > 5
        steady, scene = [], []
        for t in after:
            to_current = mad(outs[t], moving[t])
            steady.append(mad(outs[t], outs[t - 1]))  # noise and a vibrating camera, no more
            scene.append(mad(moving[t], moving[ev.ramp]))
            assert to_current > 10 and steady[-1] < 25, (seed, t, to_current, steady[-1])
        assert np.mean(steady) < 0.5 * np.mean(scene), (seed, np.mean(steady), np.mean(scene))
        # the car stands: after t=0 the current frames do not matter at all
        other = run(random_event_c("crash_c", seed, len(moving)), [moving[0]] + moving[:0:-1])
        assert all(np.array_equal(a, b) for a, b in zip(outs, other))


def test_crash_obstacle_covers_at_least_a_third_of_the_view():
    blue = np.zeros((120, 160, 3), np.uint8)
    blue[:, :, 0] = 255                               # no indoor surface of the family is this colour
    for seed in range(40):
        ev = random_event_c("crash_c", seed, 30)
        outs = run(ev, [blue] * 30)
        t = min(ev.ramp + 2, 29)
        covered = np.mean(np.abs(outs[t].astype(int) - blue).max(axis=2) > 60)
        assert covered > 0.27, (seed, ev.obstacle, covered)


def scene_correlation(out, frame, rows=None):
    """Correlation of the two frames' detail (grey, less a blur of itself): the scene's edges and
    texture, not a vignette both happen to share."""
    def detail(img):
        grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
        return grey - cv2.GaussianBlur(grey, (0, 0), 4)
    a, b = detail(out), detail(frame)
    if rows is not None:
        a, b = a[rows[0]:rows[1]], b[rows[0]:rows[1]]
    if a.std() < 1e-6:
        return 0.0
    return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])


@needs_vinyl
def test_blank_frames_carry_almost_nothing_of_the_scene(moving):
    for seed in range(30):
        ev = random_event_c("blank_c", seed, len(moving))
        outs = run(ev, moving)
        rows = None
        if ev.mode == "bands":
            h = moving[0].shape[0]
            rows = (int(round(ev.band_rows[0] * h)), int(round(ev.band_rows[1] * h)))
        corr = [scene_correlation(out, frame, rows) for out, frame in zip(outs, moving)]
        assert max(np.abs(corr)) < (0.3 if rows else 0.15), (seed, ev.mode, max(np.abs(corr)))
        same = sum(np.array_equal(a, b) for a, b in zip(outs, outs[1:]))
        assert same == 0, (seed, ev.mode)


def test_blank_bands_roll_from_frame_to_frame():
    frames = [np.full((120, 160, 3), 90, np.uint8)] * 6
    for seed in seeds_for("blank_c", "mode", "bands"):
        outs = run(random_event_c("blank_c", seed, 6), frames)
        profiles = [out.mean(axis=(1, 2)) for out in outs]
        assert all(np.abs(a - b).mean() > 5 for a, b in zip(profiles, profiles[1:]))


@pytest.mark.parametrize("kind", HELDOUT_C_KINDS)
def test_a_draw_renders_the_same_at_other_frame_sizes(kind):
    if not (VINYL / "images").is_dir():
        pytest.skip("../shared/tubs is absent: real-tub tests need it")
    small = read_frames(2000, 16, 5)
    large = [cv2.resize(f, (320, 240), interpolation=cv2.INTER_LINEAR) for f in small]
    for seed in range(6):
        a = run(random_event_c(kind, seed, 16), small)
        b = [cv2.resize(x, (160, 120), interpolation=cv2.INTER_AREA)
             for x in run(random_event_c(kind, seed, 16), large)]
        other = run(random_event_c(kind, seed + 1, 16), small)
        def smooth(frames):                           # noise is per pixel: compare what lies under it
            return [cv2.GaussianBlur(f, (0, 0), 1.5) for f in frames]
        same = np.mean([mad(x, y) for x, y in zip(smooth(a), smooth(b))])
        assert same < 6.0, (kind, seed, same)
        if kind != "frozen_c":                        # two frozen draws may both hold the first frame
            apart = np.mean([mad(x, y) for x, y in zip(smooth(a), smooth(other))])
            assert same < 0.5 * apart + 1.0, (kind, seed, same, apart)


@pytest.mark.parametrize("kind,seed,length,words", [
    ("crash", 0, 10, "unknown held-out family C kind"),
    (None, 0, 10, "unknown held-out family C kind"),
    ("crash_c", -1, 10, "seed"),
    ("crash_c", 1.5, 10, "seed"),
    ("crash_c", True, 10, "seed"),
    ("crash_c", "3", 10, "seed"),
    ("frozen_c", 0, 0, "length"),
    ("frozen_c", 0, 2.0, "length"),
    ("blank_c", 0, -3, "length"),
])
def test_bad_draws_raise_a_one_line_latref_error(kind, seed, length, words):
    with pytest.raises(LatrefError) as info:
        random_event_c(kind, seed, length)
    assert words in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("kind", HELDOUT_C_KINDS)
def test_bad_frames_and_places_raise_a_latref_error(kind):
    good = synthetic(3)
    ev = random_event_c(kind, 3, 5)
    bad_frames = [good[0].astype(np.float32), good[0][:, :, 0], np.zeros((120, 160, 4), np.uint8),
                  np.zeros((15, 160, 3), np.uint8), np.zeros((120, 15, 3), np.uint8), good[0].tolist(), None]
    for frame in bad_frames:
        with pytest.raises(LatrefError):
            ev.apply(frame, 0)
    for t in (-1, 5, 1.0, True, "0"):
        with pytest.raises(LatrefError):
            ev.apply(good[0], t)
    with pytest.raises(LatrefError, match="t=0 first"):
        random_event_c(kind, 3, 5).apply(good[0], 2)
    ev.apply(good[0], 0)
    with pytest.raises(LatrefError, match="began at"):
        ev.apply(np.zeros((240, 320, 3), np.uint8), 1)
    ev.apply(good[1], 2)
    with pytest.raises(LatrefError, match="increase"):
        ev.apply(good[2], 1)
    ev.apply(good[0], 0)                              # a new stretch may start again at t=0
    ev.apply(good[1], 1)


@pytest.mark.parametrize("kind", HELDOUT_C_KINDS)
def test_repr_lists_the_drawn_parameters(kind):
    ev = random_event_c(kind, 11, 30)
    text = repr(ev)
    assert text.startswith(type(ev).__name__ + "(seed=11, length=30")
    for name in ev._params:
        assert name + "=" in text
    assert len(ev._params) >= 1
