"""Lens corruptions and the frozen camera: deterministic, actually visible, usable on any frames,
persistent over a stretch; a frozen stretch in a real tub copy is the same bytes."""
import json
from pathlib import Path

import numpy as np
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation import detect_datasets
from donkey_latref.evaluation.corruptions import (LENS_KINDS, PARAM_RANGES, PlasticFilm, Raindrops, SoftDrops,
                                                  corrupt_frames, make_lens, random_lens)
from donkey_latref.evaluation.detect_datasets import FrozenCamera
from donkey_latref.runs import runs

from shared_tubs import OFFICE, needs_shared

REAL = OFFICE / "images"


def _scene(h=120, w=160, seed=0):
    """A frame with structure (edges, gradients), like a camera frame."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([xx * 255 // w, yy * 255 // h, (xx + yy) % 64 * 4], -1).astype(np.uint8)
    img[h // 2:, ::16] = 255
    img = (img.astype(int) + rng.integers(-5, 5, img.shape)).clip(0, 255).astype(np.uint8)
    return img


def _real_frame():
    if not REAL.exists():
        pytest.skip("shared tubs not available")
    import cv2
    return cv2.imread(str(REAL / "2000_cam_image_array_.jpg"))[..., ::-1].copy()


@pytest.mark.parametrize("lens", [PlasticFilm(0.6, seed=3), Raindrops(20, seed=3), SoftDrops(4, seed=3)], ids=repr)
def test_deterministic_by_seed_and_time(lens):
    f = _scene()
    again = type(lens)(**{k: getattr(lens, k) for k in vars(lens) if not k.startswith("_")})
    for t in (0, 7, 350):
        assert np.array_equal(lens.apply(f, t), again.apply(f, t))


@pytest.mark.parametrize("kind", LENS_KINDS)
def test_changes_the_frame_and_seed_changes_the_look(kind):
    f = _scene()
    a = make_lens(kind, seed=1).apply(f, 10)
    b = make_lens(kind, seed=2).apply(f, 10)
    assert a.shape == f.shape and a.dtype == np.uint8
    changed = np.abs(a.astype(int) - f).max(axis=2) > 12
    assert changed.mean() > 0.03          # a visible part of the frame, not a few pixels
    assert not np.array_equal(a, b)


def test_film_is_fixed_for_the_stretch():
    film = PlasticFilm(0.7, seed=5)
    f = _scene()
    a, b = film.apply(f, 0).astype(int), film.apply(f, 200).astype(int)
    # only the glints flicker a little; the wrinkles, blur and haze stay put
    assert np.mean(np.abs(a - b)) < 3.0


def test_film_strength_scales_the_damage():
    f = _scene()
    weak = np.mean(np.abs(PlasticFilm(0.2, seed=1).apply(f).astype(int) - f))
    strong = np.mean(np.abs(PlasticFilm(1.0, seed=1).apply(f).astype(int) - f))
    assert strong > 1.5 * weak


def test_drops_persist_and_move_slowly():
    rain = Raindrops(count=20, speed=1.0, seed=4)
    d0, d1, d100 = rain.drops_at(0), rain.drops_at(1), rain.drops_at(100)
    assert len(d0) > 5
    # a frame later: the same drops, moved by well under a pixel (of 160)
    big = d0[:, 2] > 0.03
    near = [np.min(np.hypot(*(d1[:, :2] - p).T)) for p in d0[big, :2]]
    assert max(near) < 0.5 / 160
    # 100 frames (5 s) later most drops are still there
    still = [np.min(np.hypot(*(d100[:, :2] - p).T)) < 0.05 for p in d0[:, :2]]
    assert np.mean(still) > 0.6


def test_drops_refract_a_flipped_view():
    """Inside a drop the scene is inverted: bright above / dark below the drop's centre turns round."""
    for seed in range(100):      # a shower of one big drop, well inside the frame
        rain = Raindrops(count=1, radius_min=0.08, radius_max=0.08, speed=0.0, seed=seed)
        drops = rain.drops_at(0)
        if len(drops) == 1 and 0.3 < drops[0, 0] < 0.7 and 0.35 < drops[0, 1] < 0.65:
            break
    x, y, r, aspect, _ = drops[0]
    cx, cy, ry = int(x * 160), int(y * 120), int(r * 160 * aspect)
    f = np.zeros((120, 160, 3), np.uint8)
    f[:cy] = 220
    out = rain.apply(f, 0).astype(int)
    above, below = out[cy - ry // 2, cx].mean(), out[cy + ry // 2, cx].mean()
    assert f[cy - ry // 2, cx].mean() > f[cy + ry // 2, cx].mean()
    assert below > above + 40


@pytest.mark.parametrize("kind", LENS_KINDS)
def test_works_on_a_real_tub_frame_and_any_size(kind):
    f = _real_frame()
    out = make_lens(kind, seed=0).apply(f, 3)
    assert out.shape == f.shape and not np.array_equal(out, f)
    big = np.repeat(np.repeat(f, 2, 0), 2, 1)
    assert make_lens(kind, seed=0).apply(big, 3).shape == big.shape


def test_corrupt_frames_and_random_lens():
    frames = [_scene(seed=i) for i in range(4)]
    out = corrupt_frames(frames, "raindrop", seed=2, count=10)
    assert out.shape == (4, 120, 160, 3)
    assert np.array_equal(out, corrupt_frames(frames, "raindrop", seed=2, count=10))
    for kind in PARAM_RANGES:
        a, b = random_lens(kind, 7), random_lens(kind, 7)
        assert repr(a) == repr(b)


@pytest.mark.parametrize("call", [
    lambda: make_lens("mud"),
    lambda: make_lens("collision"),
    lambda: PlasticFilm(strength=1.5),
    lambda: Raindrops(count=-1),
    lambda: Raindrops(radius_min=0.1, radius_max=0.05),
    lambda: SoftDrops(haze=1.5),
    lambda: SoftDrops(blur=0),
    lambda: SoftDrops(radius_min=0.2, radius_max=0.1),
    lambda: FrozenCamera(40, noise=-1),
    lambda: PlasticFilm().apply(np.zeros((10, 10), np.uint8)),
])
def test_bad_parameters_give_one_clear_error(call):
    with pytest.raises(LatrefError):
        call()


def _one_soft_drop(seed_from=0):
    """A still soft drop well inside the frame, and its centre and radius in pixels (160 x 120)."""
    for seed in range(seed_from, seed_from + 200):
        rain = SoftDrops(count=1, radius_min=0.15, radius_max=0.15, speed=0.0, seed=seed)
        d = rain.drops_at(0)
        if len(d) == 1 and 0.3 < d[0, 0] < 0.7 and 0.35 < d[0, 1] < 0.65:
            x, y, r, _, _ = d[0]
            return rain, int(x * 160), int(y * 120), r * 160
    raise AssertionError("no seed gave one drop inside the frame")


def _disc(cx, cy, radius, h=120, w=160):
    yy, xx = np.mgrid[0:h, 0:w]
    return (xx - cx) ** 2 + (yy - cy) ** 2 < radius ** 2


def test_soft_drop_is_a_large_blurred_disc_that_lowers_local_sharpness():
    import cv2
    f = _real_frame()
    rain, cx, cy, radius = _one_soft_drop()
    assert 0.08 * 160 <= radius <= 0.2 * 160
    out = rain.apply(f, 0)
    inside = _disc(cx, cy, 0.6 * radius)
    lap = lambda img: cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float64), cv2.CV_64F)
    assert lap(out)[inside].var() < 0.2 * lap(f)[inside].var()          # the scene behind is strongly blurred
    assert out[inside].mean() > f[inside].mean() - 1                     # hazed: not darker
    far = ~_disc(cx, cy, 1.3 * radius)
    assert np.array_equal(out[far], f[far])                              # the rest of the view is untouched


def test_soft_drops_persist_while_the_scene_moves():
    rain, cx, cy, radius = _one_soft_drop()
    a = rain.apply(_scene(seed=1), 0)
    b = rain.apply(_scene(seed=2), 150)
    inside = _disc(cx, cy, 0.6 * radius)
    # the same blurred disc 7.5 s later over another scene: the scene differs, the blur there stays
    assert np.abs(a[inside].astype(int) - b[inside]).mean() < np.abs(_scene(seed=1)[inside].astype(int)
                                                                     - _scene(seed=2)[inside]).mean()
    moving = SoftDrops(count=6, speed=2.0, seed=4)
    d0, d200 = moving.drops_at(0), moving.drops_at(200)
    slid = [np.min(np.abs(d200[:, 1] - y)) for y in d0[:, 1]]
    assert max(slid) > 0.02 and np.median(slid) < 0.02                 # a few slide, most stay


def test_random_soft_drops_are_drawn_from_their_ranges():
    pr = PARAM_RANGES["softdrop"]
    for seed in range(20):
        d = random_lens("softdrop", seed)
        assert isinstance(d, SoftDrops)
        assert pr["radius_min"][0] <= d.radius_min <= d.radius_max <= pr["radius_max"][1]
        assert pr["haze"][0] <= d.haze <= pr["haze"][1] and pr["blur"][0] <= d.blur <= pr["blur"][1]


def test_frozen_camera_repeats_its_first_frame_and_the_noisy_one_adds_fresh_noise():
    f = _scene()
    assert FrozenCamera(40).apply(f, 0) is f and FrozenCamera(40).apply(f, 39) is f
    noisy = FrozenCamera(40, noise=2.0, seed=3)
    a, b = noisy.apply(f, 1).astype(int), noisy.apply(f, 2).astype(int)
    assert np.array_equal(a, FrozenCamera(40, noise=2.0, seed=3).apply(f, 1))        # deterministic
    assert a.shape == f.shape and not np.array_equal(a, b)
    assert 1.5 < np.std(a - f) < 2.5 and abs(np.mean(a - f)) < 0.2


@pytest.mark.parametrize("kind", ["frozen", "frozen_noisy", "frozen_c", "blank_c", "partial_d", "bands_d", "shift_d",
                                  "csi_link_e", "uvc_mjpeg_e", "yuyv_bus_e", "isp_e", "wifi_h264_f",
                                  "rolling_shutter_f", "pipeline_format_f", "sensor_electrical_f", "power_sag_g",
                                  "mount_loose_g", "heat_light_g", "capture_race_g"])
def test_frozen_stretches_are_1_to_10_s_and_one_is_as_short_as_allowed(kind):
    """Family C's frozen and blank cameras and families D's to G's camera faults are placed as the
    project's frozen camera is; family C's crashes as a wall hit."""
    for seed in range(5):
        lengths = detect_datasets.stretch_lengths(kind, 220, np.random.default_rng(seed))
        assert sum(lengths) == 220 and len(lengths) >= 3
        assert all(20 <= n <= 200 for n in lengths) and min(lengths) == 20
    crashes = detect_datasets.stretch_lengths("crash_c", 220, np.random.default_rng(0))
    assert crashes == detect_datasets.stretch_lengths("wallhit", 220, np.random.default_rng(0))


def test_stretches_stay_off_a_tubs_natural_events():
    rng = np.random.default_rng(0)
    forbidden = np.zeros(2420, bool)
    for a in range(150, 2420, 400):
        forbidden[a:a + 120] = True
    lengths = detect_datasets.stretch_lengths("raindrop", 220, rng)
    spans = detect_datasets.place_away(2420, lengths, rng, forbidden)
    assert sorted(b - a for a, b in spans) == sorted(lengths)
    for a, b in spans:
        assert not forbidden[max(0, a - 20):b + 20].any()
    assert all(a2 - b1 >= 20 for (a1, b1), (a2, b2) in zip(spans, spans[1:]))
    with pytest.raises(LatrefError):
        detect_datasets.place_away(300, [200, 200], rng, np.ones(300, bool))


@needs_shared
@pytest.mark.parametrize("kind", ["frozen", "frozen_noisy"])
def test_a_frozen_stretch_in_a_real_tub_copy_is_one_image_while_the_actions_go_on(tmp_path, kind):
    from donkey_latref.offline.tubs import open_tub
    prof = detect_datasets.PROFILES["tiny"]
    ds = detect_datasets.build_dataset("office-" + kind, prof, tmp_path, detect_datasets.default_tubs_root())
    index = open_tub(ds.tub)
    (a, b), = runs(ds.truth)
    assert 20 <= b - a <= 200
    blobs = [Path(index.images[k]).read_bytes() for k in range(a - 1, b + 1)]
    inside, before, after = blobs[1:-1], blobs[0], blobs[-1]
    if kind == "frozen":
        assert all(x == inside[0] for x in inside)               # the very same bytes
    else:
        assert len(set(inside)) == len(inside)                   # fresh noise on each frame
    assert before not in inside and after not in inside          # the camera was live around it
    meta = json.loads((tmp_path / "data" / ("office-" + kind) / "dataset.json").read_text())
    # the recorded actions go on as the source recorded them: the car drives on blind
    src = open_tub(meta["source"])
    pos = np.searchsorted(src.indexes, np.asarray(meta["source_indexes"][a:b]))
    assert np.allclose(index.throttles[a:b], src.throttles[pos]) and np.allclose(index.angles[a:b], src.angles[pos])
    assert np.all(np.abs(index.throttles[a:b]) > 0.1)
    assert meta["stretches"][0]["look"].startswith("FrozenCamera(length=%d" % (b - a))


@needs_shared
def test_an_injected_dataset_on_cups_keeps_its_stretches_off_the_natural_events(tmp_path):
    prof = detect_datasets.PROFILES["tiny"]
    ds = detect_datasets.build_dataset("cups-softdrop", prof, tmp_path, detect_datasets.default_tubs_root())
    events = detect_datasets.dataset_events(ds)
    natural = [e for e in events if e.kind == detect_datasets.NATURAL]
    injected = [e for e in events if e.kind == "softdrop"]
    assert natural and len(injected) == 1
    for n in natural:
        for e in injected:
            assert n.last < e.first or n.first > e.last


def test_lagged_actions_on_a_real_tub_copy_steer_for_an_older_frame(office_300, tmp_path):
    """A late-reacting driver on real frames: inside the stretch each record carries the action of
    ``lag`` records earlier, the images and every action outside the stretch are the source's."""
    from donkey_latref.evaluation.corruptions import LaggedActions
    from donkey_latref.evaluation.tub_subset import copy_subset
    from donkey_latref.offline.tubs import open_tub
    src = open_tub(office_300)
    lag = LaggedActions(start=230, length=60, lag=12)          # the office copy turns in its last 70 records
    n = copy_subset(office_300, tmp_path / "lagged", actions=lag.apply)
    out = open_tub(tmp_path / "lagged")
    assert n == len(out) == len(src) == 300
    inside = slice(230, 290)
    assert np.allclose(out.angles[inside], src.angles[218:278]) and np.allclose(out.throttles[inside],
                                                                              src.throttles[218:278])
    outside = np.r_[0:230, 290:300]
    assert np.allclose(out.angles[outside], src.angles[outside])
    assert not np.allclose(out.angles[inside], src.angles[inside])        # the real steering moves
    for k in (229, 230, 260, 299):
        assert Path(out.images[k]).read_bytes() == Path(src.images[k]).read_bytes() or \
            np.abs(_imread(out.images[k]).astype(int) - _imread(src.images[k])).mean() < 2   # JPEG again
    with pytest.raises(LatrefError, match="start >= lag"):
        LaggedActions(start=5, length=10, lag=12)


def _imread(path):
    import cv2
    return cv2.imread(str(path))


def test_family_c_draws_in_bgr_on_the_benchs_rgb_frames():
    """``copy_subset`` hands the transform RGB frames; family C draws on OpenCV's BGR ones. Through
    the bench's transform a cardboard box (red-brown) must come out red-dominant in the copy, not
    blue, on a plain grey view."""
    from donkey_latref.evaluation.heldout_events_c import random_event_c
    seed = next(s for s in range(2000) if random_event_c("crash_c", s * 1000, 60).surface == "cardboard")
    transform, looks = detect_datasets._corrupting_transform("crash_c", [(0, 60)], seed)
    grey = np.full((120, 160, 3), 128, np.uint8)
    out = [transform(k, grey.copy()) for k in range(60)]
    assert looks[0]["look"].startswith("CrashC(") and "cardboard" in looks[0]["look"]
    red, blue = (float(np.mean([f[..., c].mean() for f in out[30:]])) for c in (0, 2))
    assert red > blue + 20


@pytest.mark.parametrize("kind", ["partial_d", "bands_d", "shift_d", "csi_link_e", "uvc_mjpeg_e", "yuyv_bus_e",
                                  "isp_e", "wifi_h264_f", "rolling_shutter_f", "pipeline_format_f",
                                  "sensor_electrical_f", "power_sag_g", "mount_loose_g", "heat_light_g",
                                  "capture_race_g"])
def test_families_d_to_g_draw_in_bgr_on_the_benchs_rgb_frames(kind):
    """Families D to G, like family C, draw on OpenCV's BGR frames: through the bench's transform each
    frame of a stretch is the family's own frame of the BGR input, turned back to RGB (a channel swap,
    a wrong white balance or a coloured band must not come out the other way round)."""
    import cv2
    from donkey_latref.evaluation.heldout_faults_e import random_fault_e
    from donkey_latref.evaluation.heldout_faults_f import random_fault_f
    from donkey_latref.evaluation.heldout_faults_g import random_fault_g
    from donkey_latref.evaluation.heldout_glitches_d import random_glitch_d
    transform, looks = detect_datasets._corrupting_transform(kind, [(5, 45)], 3)
    draw = {"d": random_glitch_d, "e": random_fault_e, "f": random_fault_f, "g": random_fault_g}[kind[-1]]
    event = draw(kind, 3000, 40)
    rng = np.random.default_rng(0)
    scene = rng.integers(0, 255, (120, 260, 3)).astype(np.uint8)
    scene[..., 0] //= 2                                  # red and blue differ: a swap shows
    for k in range(50):
        frame = np.ascontiguousarray(scene[:, k:k + 160])
        out = transform(k, frame.copy())
        if 5 <= k < 45:
            bgr = event.apply(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), k - 5)
            assert np.array_equal(out, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        else:
            assert np.array_equal(out, frame)
    assert looks[0]["look"] == repr(event)
