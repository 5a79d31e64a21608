"""The physical rules (onboard/driving.py): frozen camera, stuck, reversing, not driving."""
import numpy as np
import pytest

from donkey_latref.onboard import driving
from donkey_latref.onboard.driving import ThrottleProfile, rule_masks
from donkey_latref.runs import runs


def drive(n=600, throttle=0.4, seed=0):
    rng = np.random.RandomState(seed)
    progress = 5.0 + 0.8 * rng.randn(n)
    progress[0] = np.nan
    return progress, progress.copy(), np.full(n, throttle)


def masks_of(progress, repeat, throttle, **kw):
    masks, moving, profile, typical = rule_masks(progress, repeat, throttle, [slice(0, len(progress))], **kw)
    return masks, moving, profile, typical


def test_a_camera_that_repeats_one_image_is_frozen_whatever_the_throttle():
    progress, repeat, thr = drive()
    repeat[200:260] = 0.0            # frames 199..259 are one image
    progress[200:260] = 0.0
    thr[230:260] = 0.0               # the owner let go half way: still frozen
    repeat[400:403] = 0.0            # a camera that sent one frame three more times: not a frozen camera
    masks, _, _, _ = masks_of(progress, repeat, thr)
    assert runs(masks["frozen"]) == [(199, 260)]
    assert not masks["stuck"][199:260].any()      # named once, frozen


def test_the_throttle_profile_is_the_tubs_own_sign_and_scale():
    progress, repeat, thr = drive(throttle=-0.8)      # a car whose ESC drives forward on negative throttle
    thr[100:130] = 0.6                               # backing out of a crash
    thr[300:330] = 0.0                               # standing
    thr[500:508] = 0.0                               # a 0.4 s lift of the throttle is driving
    masks, _, profile, _ = masks_of(progress, repeat, thr)
    assert (profile.sign, profile.typical) == (-1.0, pytest.approx(0.8))
    assert runs(masks["reversing"]) == [(100, 130)]
    assert runs(masks["not_driving"]) == [(300, 330)]
    assert not masks["stuck"].any() and not masks["frozen"].any()


def test_a_view_that_stops_moving_while_driven_is_stuck_and_a_standing_car_is_not():
    progress, repeat, thr = drive()
    progress[200:240] = repeat[200:240] = 0.6         # pushing against a wall: only sensor noise moves
    progress[215:218] = repeat[215:218] = 6.0         # ... while a person walks past the camera
    progress[300:315] = repeat[300:315] = 0.6         # a car setting off from rest: under a second
    progress[400:440] = repeat[400:440] = 0.6         # the same stillness with the throttle released
    thr[400:440] = 0.0
    masks, moving, _, typical = masks_of(progress, repeat, thr)
    assert typical == pytest.approx(5.0, abs=0.2)
    stuck = runs(masks["stuck"])
    # the progress at 200 compares frame 195 with 200: the view stood from 195 (the run is back-dated)
    lag = driving.PROGRESS_LAG
    assert len(stuck) == 1 and abs(stuck[0][0] - (200 - lag)) <= 2 and abs(stuck[0][1] - 240) <= 2
    assert runs(masks["not_driving"]) == [(400, 440)]
    assert not masks["stuck"][300:315].any()
    assert not moving[200:240].any() and moving[100:150].all()
    assert not moving[240:290].any()                # settling after a stuck run: static maps not judged


def test_a_tub_without_throttle_keeps_the_frozen_and_still_view_rules_only():
    progress, repeat, thr = drive()
    thr[:] = np.nan
    repeat[100:120] = progress[100:120] = 0.0
    progress[300:340] = repeat[300:340] = 0.6
    masks, _, profile, _ = masks_of(progress, repeat, thr)
    assert profile is None
    assert runs(masks["frozen"]) == [(99, 120)]
    assert masks["stuck"][305:335].all()
    assert not masks["reversing"].any() and not masks["not_driving"].any()


def test_rules_never_bridge_a_segment_and_name_each_frame_once():
    progress, repeat, thr = drive()
    thr[292:308] = 0.0                                   # 16 frames, but cut in two by a gap at 300
    masks, _, _, _ = driving.rule_masks(progress, repeat, thr, [slice(0, 300), slice(300, 600)])
    assert not masks["not_driving"].any()
    names = driving.name_frames({"frozen": np.r_[np.ones(5, bool), np.zeros(5, bool)],
                                 "stuck": np.ones(10, bool)}, 10)
    assert list(names) == ["frozen"] * 5 + ["stuck"] * 5


def test_profile_needs_commands():
    assert ThrottleProfile.learn(np.zeros(100)) is None
    assert ThrottleProfile.learn(np.full(100, np.nan)) is None
    p = ThrottleProfile.learn(np.r_[np.zeros(50), np.full(50, 0.3)])
    assert ThrottleProfile.from_dict(p.to_dict()).typical == pytest.approx(0.3)


def test_live_rules_flag_a_frozen_camera_and_a_stuck_car_frame_by_frame():
    """LiveRules on frames: the same constants, trailing (a run flags once it reached its length)."""
    rng = np.random.RandomState(0)
    cal = {"rules": list(driving.RULES), "params": {}, "profile": {"sign": 1.0, "typical": 0.4}, "progress": 0.2}
    live = driving.LiveRules(cal, window=20)
    base = rng.randint(0, 255, (64, 96)).astype(np.uint8)
    out = []
    for t in range(200):
        if 60 <= t < 90:
            frame = base[:, 20:84]                          # the camera repeats one image
        elif 120 <= t < 160:
            frame = np.clip(base[:, 30:94] + rng.randint(-2, 3, (64, 64)), 0, 255).astype(np.uint8)   # stuck
        else:
            frame = base[:, t % 30:t % 30 + 64]              # the view travels
        out.append(live.push(frame, 0.4))
    rules = [r for r, _ in out]
    assert set(rules[64:90]) == {"frozen"} and "frozen" not in rules[:60] + rules[91:]
    assert set(rules[150:160]) == {"stuck"} and "stuck" not in rules[:140]    # 20 frames of standing, and the lag
    assert not any(j for _, j in out[120:200])              # static maps not judged while / after it stands
    assert any(j for _, j in out[30:60])
    live.clear()
    assert live.push(base[:, :64], 0.4) == ("", False)         # cleared: no frame of the stuck run is left


@pytest.mark.parametrize("ring, frozen", [(2, True), (driving.RING, True), (driving.RING + 1, False)])
def test_a_camera_cycling_through_its_buffers_is_frozen_offline_and_live(ring, frozen):
    """A stalled driver handing back its last ``ring`` buffers in turn repeats an image every ``ring``
    frames: frozen while the ring is no longer than ``RING``, offline (``motion_signals`` and
    ``rule_masks``) and live (``LiveRules``) alike; a travelling view never is."""
    rng = np.random.RandomState(2)
    base = rng.randint(0, 255, (64, 96)).astype(np.uint8)
    grays = [_travelling(t, base) for t in range(60)]
    grays += [grays[59 - ring + 1 + (k % ring)] for k in range(60)]     # 60..119: the last `ring` frames in turn
    grays += [_travelling(t, base) for t in range(120, 180)]
    masks, rules = _offline_and_live(grays)
    if frozen:
        assert runs(masks["frozen"]) == [(59, 120)]          # from the frame before its first repeat
        assert set(rules[64:120]) == {"frozen"} and "frozen" not in rules[:63]
    else:
        assert not masks["frozen"].any() and "frozen" not in rules
    assert "frozen" not in rules[121:]


def test_a_repeat_is_looked_for_among_the_last_frames_newest_first():
    a, b, c = (np.full((8, 8), v, np.uint8) for v in (10, 20, 30))
    assert np.isnan(driving.repeat_motion([], a))
    assert driving.repeat_motion([a, b], c) == pytest.approx(10.0)        # no repeat: the nearest of the two
    assert driving.repeat_motion([a, b, c], a) == 0.0                     # the image of three frames back
    near = a.copy()
    near[0, :5] += 1                                                      # 5 of 64 pixels a level off: 0.08
    assert driving.repeat_motion([a, b, near], a) == pytest.approx(5 / 64.0)   # the newest repeat ends it
    ring = []
    for frame in (a, b, c, a, b):
        ring = driving.remember(ring, frame)
    assert len(ring) == driving.RING and ring[-1] is b and ring[0] is b


def _torn(stale, live, t, rows=5):
    """A stalled buffer ``stale`` whose rows ``rows`` high, at a place that moves with ``t``, are the live frame's."""
    out = stale.copy()
    top = (7 * t) % (stale.shape[0] - rows)
    out[top:top + rows] = live[top:top + rows]
    return out


def test_a_torn_frame_repeats_most_of_a_stalled_buffer():
    """A stalled driver that updates a few rows of its buffer (a torn frame) repeats most of an image:
    the frozen test's change is that of its bands that repeat. A frame with half or more of its image
    changing does not repeat, and parts that show no image (blown out, black) count neither way."""
    rng = np.random.RandomState(4)
    base = rng.randint(0, 255, (64, 96)).astype(np.uint8)
    stale, moved = _travelling(0, base), _travelling(5, base)
    torn = _torn(stale, moved, 3)
    assert driving.gray_motion(stale, torn) > driving.FROZEN_DIFF           # the whole frame does not repeat
    assert driving.repeat_motion([stale], torn) < driving.FROZEN_DIFF      # most of it does
    half = stale.copy()
    half[32:] = moved[32:]                                                # 4 of 8 bands repeat: half is enough
    assert driving.repeat_motion([stale], half) < driving.FROZEN_DIFF
    half[24:] = moved[24:]                                                # 3 of 8: the frame changed
    assert driving.repeat_motion([stale], half) > driving.FROZEN_DIFF
    blown = moved.copy()
    blown[:40] = 255                                                      # a blown-out window over 5 bands
    before = stale.copy()
    before[:40] = 255
    assert driving.repeat_motion([before], blown) > driving.FROZEN_DIFF   # the image that shows moved
    dark = moved.copy()
    dark[:48] = 0                                                         # 6 black bands, 2 with an image ...
    dark[56:] = stale[56:]                                                # ... one of them repeating
    black = stale.copy()
    black[:48] = 0
    assert driving.repeat_motion([black], dark) > driving.FROZEN_DIFF     # one band of an image is no repeat
    odd = rng.randint(0, 255, (60, 80)).astype(np.uint8)                  # another model size: 60 rows
    tear = odd.copy()
    tear[10:14] = 255 - tear[10:14]
    assert driving.repeat_motion([odd], tear) < driving.FROZEN_DIFF


def test_a_torn_freeze_is_frozen_offline_and_live():
    """Offline (``motion_signals`` + ``rule_masks``) and live (``LiveRules``) alike, frame for frame."""
    rng = np.random.RandomState(5)
    base = rng.randint(0, 255, (64, 96)).astype(np.uint8)
    grays = [_travelling(t, base) for t in range(60)]
    grays += [_torn(grays[59], _travelling(t, base), t) for t in range(60, 120)]
    grays += [_travelling(t, base) for t in range(120, 180)]
    masks, rules = _offline_and_live(grays)
    assert runs(masks["frozen"]) == [(59, 120)]
    assert [r == "frozen" for r in rules[:121]] == [63 <= i < 120 for i in range(121)]


def _truncated(gray, quality=75, keep=0.5):
    """``gray`` as a USB webcam's MJPEG frame whose last packets were lost: the JPEG cut at ``keep`` of
    its bytes, closed by the end-of-image marker and decoded by libjpeg, which fills what it lost with
    mid-grey."""
    import cv2
    data = cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, quality])[1].tobytes()
    return cv2.imdecode(np.frombuffer(data[:int(len(data) * keep)] + b"\xff\xd9", np.uint8), cv2.IMREAD_GRAYSCALE)


def test_rows_no_sensor_delivers_mark_an_unwritten_frame():
    """A live camera's noise spreads every row it exposes; a buffer the camera never filled does not
    (libjpeg's grey after a truncated scan, a YUYV buffer's zeros shown as green). Clipped rows - a
    black floor, a blown-out window - are flat on a live camera too and count neither way."""
    rng = np.random.RandomState(6)
    scene = np.clip(90 + 25 * rng.randn(64, 64), 0, 255).astype(np.uint8)
    assert driving.unwritten_share(scene) == 0.0
    smooth = np.clip(120 + 0.8 * rng.randn(64, 64), 0, 255).astype(np.uint8)   # a plain wall, the sensor's noise
    assert driving.unwritten_share(smooth) == 0.0
    cut = _truncated(scene, keep=0.5)
    assert 0.3 < driving.unwritten_share(cut) < 0.7 and driving.unwritten_share(cut) >= driving.UNWRITTEN_SHARE
    green = scene.copy()
    green[60:] = 135                                # 4 rows of 64 of a YUYV buffer's zeros, as gray
    assert driving.unwritten_share(green) == 4 / 64.0 >= driving.UNWRITTEN_SHARE
    green[61:] = scene[61:]                         # 1 row: not a band
    assert driving.unwritten_share(green) < driving.UNWRITTEN_SHARE
    for level in (0, 3, 6, 249, 252, 255):         # clipped: black or blown out
        dark = scene.copy()
        dark[20:50] = level
        assert driving.unwritten_share(dark) == 0.0
    for level in (7, 248):                          # just inside the clip: flat
        dark[20:50] = level
        assert driving.unwritten_share(dark) == 30 / 64.0
    faint = scene.copy()
    faint[10:18] = 128
    faint[10:18, 0], faint[10:18, 1] = 131, 126     # a spread of 0.45, a range of 5: still no sensor's noise
    assert faint[10].std() < driving.UNWRITTEN_STD and driving.unwritten_share(faint) == 8 / 64.0
    faint[10:18, 2] = 124                           # 0.67: a sensor's
    assert driving.unwritten_share(faint) == 0.0
    with pytest.raises(ValueError, match="gray HxW"):
        driving.unwritten_share(np.zeros((64, 64, 3), np.uint8))


def test_an_unknown_share_is_not_unwritten_and_an_old_model_does_not_run_the_rule():
    """An unreadable frame (NaN) is not unwritten; a model fitted before the rule existed lists the
    rules it knew, and the car runs those."""
    progress, repeat, thr = drive(100)
    share = np.full(100, np.nan)
    share[40:45] = 0.5
    masks, _, _, _ = masks_of(progress, repeat, thr, unwritten=share)
    assert runs(masks["unwritten"]) == [(40, 48)]                    # and held for 3 frames
    cut = np.full((64, 64), 128, np.uint8)
    cut[:40] = np.clip(90 + 25 * np.random.RandomState(0).randn(40, 64), 0, 255).astype(np.uint8)
    old = driving.LiveRules({"rules": ["frozen", "stuck", "reversing", "not_driving"], "params": {}}, window=20)
    new = driving.LiveRules({"rules": list(driving.RULES), "params": {}}, window=20)
    assert old.push(cut, None)[0] == "" and new.push(cut, None)[0] == "unwritten"


def test_unwritten_frames_are_named_offline_and_live_frame_for_frame():
    """Offline (``motion_signals`` + ``rule_masks``) and live (``LiveRules``) alike, frame for frame: each
    truncated frame is ``unwritten``, and the rule holds for ``UNWRITTEN_HOLD`` (3) frames after it - a
    failing link delivers some whole frames between broken ones, and the car's guard acts on tags in a
    row. 3 whole frames between two broken ones are held over, 4 are not."""
    assert driving.UNWRITTEN_HOLD == 3
    rng = np.random.RandomState(7)
    base = np.clip(90 + 25 * rng.randn(64, 96), 0, 255).astype(np.uint8)
    grays = [_travelling(t, base) for t in range(160)]
    broken = [t for t in range(50, 90) if t % 4 != 3] + [100, 104, 120, 125]
    for t in broken:
        grays[t] = _truncated(grays[t], keep=0.4 + 0.01 * (t % 20))
    masks, rules = _offline_and_live(grays)
    assert runs(masks["unwritten"]) == [(50, 93), (100, 108), (120, 124), (125, 129)]
    assert [r == "unwritten" for r in rules] == masks["unwritten"].tolist()


def _lit(grays, gains):
    """``grays`` with frame t's light scaled by ``gains[t]`` (an exposure or gain the camera set)."""
    return [np.clip(g.astype(np.float32) * k, 0, 255).astype(np.uint8) for g, k in zip(grays, gains)]


def test_a_light_that_hunts_is_named_offline_from_its_first_turn_and_live_from_its_third():
    """An exposure loop hunting: the frame's light drops to 0.55 (ln 0.56 at this level) and back every 4 frames from frame 60
    to 100. Its first turn back (64) is the first ``hunting`` frame offline; the car names it from the
    third turn (72, the rule's evidence); both hold ``hunt_hold`` (10) frames after the last turn (96).
    The stuck rule does not take the frames (the view travels on)."""
    assert (driving.HUNT_STEP, driving.HUNT_TURNS) == (0.5, 3)
    assert (driving.DEFAULTS["hunt_frames"], driving.DEFAULTS["hunt_hold"]) == (20, 10)
    rng = np.random.RandomState(9)
    base = np.clip(90 + 25 * rng.randn(64, 96), 0, 255).astype(np.uint8)
    gains = [0.55 if 60 <= t < 100 and (t - 60) // 4 % 2 == 0 else 1.0 for t in range(160)]
    masks, rules = _offline_and_live(_lit([_travelling(t, base) for t in range(160)], gains))
    assert runs(masks["hunting"]) == [(64, 107)]
    assert [t for t, r in enumerate(rules) if r == "hunting"] == list(range(72, 107))
    assert not masks["stuck"].any() and not masks["frozen"].any()


@pytest.mark.parametrize("gains", [
    [1.0 - 0.06 * min(t - 60, 80 - t) if 60 <= t < 80 else 1.0 for t in range(160)],   # a dark chair passing
    [0.55 if 60 <= t < 108 and (t - 60) // 12 % 2 == 0 else 1.0 for t in range(160)],  # turns 12 frames apart
    [0.55 if 60 <= t < 68 and (t - 60) // 4 % 2 == 0 else 1.0 for t in range(160)],   # two turns within a second
    [0.72 if 60 <= t < 100 and (t - 60) // 4 % 2 == 0 else 1.0 for t in range(160)],  # x0.72: under HUNT_STEP
])
def test_light_that_turns_once_a_second_or_by_less_is_not_hunting(gains):
    """What a scene's light does: a dark chair the car passes (down by x0.4 and back up within a second:
    one turn, the way back up), a light that turns four times but 12 frames apart, and a flicker of x0.72 (ln 0.31 at this
    level, under ``HUNT_STEP``) every 4 frames: none is hunting, offline or live."""
    rng = np.random.RandomState(10)
    base = np.clip(90 + 25 * rng.randn(64, 96), 0, 255).astype(np.uint8)
    masks, rules = _offline_and_live(_lit([_travelling(t, base) for t in range(160)], gains))
    assert not masks["hunting"].any() and "hunting" not in rules


def test_a_model_fitted_before_the_hunting_rule_does_not_run_it():
    rng = np.random.RandomState(11)
    base = np.clip(90 + 25 * rng.randn(64, 96), 0, 255).astype(np.uint8)
    gains = [0.5 if t % 4 < 2 else 1.0 for t in range(40)]
    grays = _lit([_travelling(t, base) for t in range(40)], gains)
    old = driving.LiveRules({"rules": ["frozen", "unwritten", "stuck", "reversing", "not_driving"], "params": {}},
                            window=20)
    new = driving.LiveRules({"rules": list(driving.RULES), "params": {}}, window=20)
    assert "hunting" not in [old.push(g, None)[0] for g in grays]
    assert "hunting" in [new.push(g, None)[0] for g in grays]
    # offline, scoring with that model: the rule it lacks names no frame, so it shapes no other rule's run
    # (a stuck run reaching over the frames the rule would have named, as that model's own decision had it)
    progress, repeat, thr = drive(40)
    light = np.log(np.array([90.0 * k + 4 for k in gains]))
    share = np.full(40, 0.2)
    active = ("frozen", "stuck", "reversing", "not_driving")
    masks, _, _, _ = masks_of(progress, repeat, thr, light=light, unwritten=share, active=active)
    assert not masks["hunting"].any() and not masks["unwritten"].any()
    assert masks_of(progress, repeat, thr, light=light)[0]["hunting"].any()


def test_a_broken_frame_does_not_make_the_static_structure_wait_as_a_stop_does():
    """After a stop or a crash the static structure waits ``settle_frames`` (a car setting off creeps);
    after a frame the camera left part unwritten the car drives on: its static structure is judged
    again from the next frame, offline and live."""
    from donkey_latref.offline.features import motion_signals
    rng = np.random.RandomState(8)
    base = np.clip(90 + 25 * rng.randn(64, 160), 0, 255).astype(np.uint8)
    grays = [base[:, (3 * t) % 96:(3 * t) % 96 + 64].copy() for t in range(200)]
    grays[120] = _truncated(grays[120], keep=0.4)
    frames = np.stack([np.repeat(g[..., None], 3, axis=2) for g in grays])
    got = motion_signals(frames, np.arange(len(frames)), [slice(0, len(frames))])
    masks, moving, _, _ = masks_of(got["progress"], got["repeat"], np.full(len(grays), 0.4), jitter=got["jitter"],
                                   unwritten=got["unwritten"])
    assert runs(masks["unwritten"]) == [(120, 124)] and not any(masks[r].any() for r in driving.SETTLES)
    assert moving[100:120].all() and not moving[120:124].any() and moving[124:200].all()
    live = driving.LiveRules({"rules": list(driving.RULES), "params": dict(driving.DEFAULTS),
                              "profile": {"sign": 1.0, "typical": 0.4},
                              "progress": float(np.nanmedian(got["progress"]))}, window=20)
    judged = [live.push(g, 0.4) for g in grays]
    assert judged[120:124] == [("unwritten", False)] * 4 and all(j == ("", True) for j in judged[124:200])


def test_the_ring_is_the_same_offline_and_live_across_a_cut_in_the_recording():
    """Offline the repeat is read against the last readable frames whatever the gap (a camera that froze
    across the owner's deletions is still frozen), as the car reads it against the last frames it had:
    frame for frame the same, a freeze of two buffers cut in two by a gap included."""
    from donkey_latref.offline.features import motion_signals
    rng = np.random.RandomState(3)
    base = rng.randint(0, 255, (64, 96)).astype(np.uint8)
    grays = [_travelling(t, base) for t in range(40)] + [_travelling(38 + k % 2, base) for k in range(40)]
    grays += [_travelling(t, base) for t in range(80, 120)]
    frames = np.stack([np.repeat(g[..., None], 3, axis=2) for g in grays])
    groups = [slice(0, 60), slice(60, 120)]                               # a gap in _index after record 59
    repeat = motion_signals(frames, np.arange(len(frames)), groups)["repeat"]
    live = driving.LiveRules({"rules": ["frozen"], "params": {}, "profile": None, "progress": 0.2}, window=20)
    rules = [live.push(g, None)[0] for g in grays]
    same = repeat < driving.FROZEN_DIFF
    assert same[40:80].all() and not same[:40].any() and not same[80:].any()
    masks, _, _, _ = driving.rule_masks(np.full(len(grays), 1.0), repeat, np.full(len(grays), np.nan), groups)
    assert runs(masks["frozen"]) == [(39, 80)]
    assert [r == "frozen" for r in rules] == [i >= 43 and i < 80 for i in range(len(grays))]


def _offline_and_live(grays, throttle=0.4):
    """The rules' masks offline (``motion_signals`` + ``rule_masks``) and each frame's live rule
    (``LiveRules``) for the same gray frames, driven at ``throttle``."""
    from donkey_latref.offline.features import motion_signals
    frames = np.stack([np.repeat(g[..., None], 3, axis=2) for g in grays])
    got = motion_signals(frames, np.arange(len(frames)), [slice(0, len(frames))])
    progress, repeat, jitter = got["progress"], got["repeat"], got["jitter"]
    live = driving.LiveRules({"rules": list(driving.RULES), "params": {},
                              "profile": {"sign": 1.0, "typical": throttle}, "progress": 0.2}, window=20)
    rules = [live.push(g, throttle)[0] for g in grays]
    masks, _, _, _ = masks_of(progress, repeat, np.full(len(grays), throttle), jitter=jitter,
                              unwritten=got["unwritten"], light=got["light"])
    return masks, rules


def _travelling(t, base):
    return base[:, t % 30:t % 30 + 64]


def test_live_rules_read_the_throttle_the_tub_taught_them():
    """Reverse and released throttle on a car whose forward is negative; without a throttle the
    frame is judged as in a tub without one (static structure judged once the view has travelled)."""
    rng = np.random.RandomState(1)
    base = rng.randint(0, 255, (64, 96)).astype(np.uint8)
    cal = {"rules": list(driving.RULES), "params": {"settle_frames": 0, "judged_share": 0.75},
           "profile": {"sign": -1.0, "typical": 0.8}, "progress": 0.2}
    live = driving.LiveRules(cal, window=20)
    out = [live.push(_travelling(t, base), -0.8 if t < 40 else (0.5 if t < 60 else (0.0 if t < 80 else -0.8)))[0]
           for t in range(100)]
    assert set(out[45:60]) == {"reversing"} and set(out[70:80]) == {"not_driving"}
    assert "reversing" not in out[:44] and "not_driving" not in out[:69] + out[81:]
    blind = driving.LiveRules(cal, window=20)
    judged = [blind.push(_travelling(t, base), None)[1] for t in range(60)]
    # the view moves from the first progress (frame PROGRESS_LAG) on; judged once it has for 3/4 of a window
    first = driving.PROGRESS_LAG + int(0.75 * 20) - 1
    assert judged.index(True) == first and all(judged[first:])
    # a drive's first frames: the share is of the frames seen, once they are half a window
    long = driving.LiveRules(cal, window=100)
    judged = [long.push(_travelling(t, base), None)[1] for t in range(80)]
    assert judged.index(True) == 49 and all(judged[49:])          # 45 of 50 moved (the offline edge too)
    # a model fitted before the judged share stored none: its whole window, as it was fitted
    old = driving.LiveRules(dict(cal, params={"settle_frames": 0}), window=20)
    judged = [old.push(_travelling(t, base), None)[1] for t in range(60)]
    assert judged.index(True) == driving.PROGRESS_LAG + 20 - 1
    with pytest.raises(ValueError):
        driving.LiveRules(dict(cal, params={"judged_share": 1.5}))
    with pytest.raises(ValueError):
        driving.LiveRules(dict(cal, params={"stuck_frames": "twenty"}))


def _shaking_drive(seed=3):
    """Frames of a car that drives (the view slides 3 px a frame), pushes against a wall for 60
    frames (the view shakes by 1.5 px, with gain flicker and sensor noise) and drives on; and a
    stretch where it creeps (1 px a frame, slower than the shake)."""
    import cv2
    rng = np.random.RandomState(seed)
    world = cv2.GaussianBlur(rng.randint(0, 255, (64, 1200)).astype(np.float32), (0, 0), 3.0) * 4 - 380
    frames, x = [], 0.0
    for t in range(400):
        if 150 <= t < 210:                                  # against the wall: shakes, never travels
            shift = np.float32([[1, 0, rng.normal(0, 1.5)], [0, 1, rng.normal(0, 1.5)]])
            view = cv2.warpAffine(world[:, int(x):int(x) + 64], shift, (64, 64), borderMode=cv2.BORDER_REFLECT)
            view = view * (1 + rng.normal(0, 0.02)) + rng.normal(0, 2, (64, 64))
        else:
            x += 1.0 if 300 <= t < 360 else 3.0
            view = world[:, int(x):int(x) + 64] + rng.normal(0, 2, (64, 64))
        frames.append(np.clip(view, 0, 255).astype(np.uint8))
    return frames


def test_a_view_that_shakes_but_does_not_travel_is_stuck_offline_and_live():
    """Shake, flicker and noise change the view every frame but do not add up over frames: the crash
    is stuck although its view changes more than a slow creep's, and the creep is not."""
    from donkey_latref.offline.features import motion_signals
    frames = _shaking_drive()
    rgb = np.stack([np.repeat(f[..., None], 3, axis=2) for f in frames])
    n = len(frames)
    got = motion_signals(rgb, np.arange(n), [slice(0, n)])
    progress, repeat, jitter = got["progress"], got["repeat"], got["jitter"]
    thr = np.full(n, 0.4)
    typical = driving.driving_progress(progress, thr, ThrottleProfile.learn(thr), 0.1)
    masks, _, _, _ = masks_of(progress, repeat, thr, jitter=jitter)
    stuck = runs(masks["stuck"])
    assert len(stuck) == 1 and abs(stuck[0][0] - 150) <= 3 and abs(stuck[0][1] - 210) <= 3
    assert not masks["stuck"][300:360].any()
    without, _, _, _ = masks_of(progress, repeat, thr)
    assert not without["stuck"][150:210].any()

    cal = {"rules": list(driving.RULES), "params": {}, "profile": {"sign": 1.0, "typical": 0.4}, "progress": typical}
    live = driving.LiveRules(cal, window=20)
    rules = [live.push(f, 0.4)[0] for f in frames]
    # trailing: flagged once 20 frames stood; a frame whose shake happens to add up pauses the run
    assert rules[175:210].count("stuck") >= 20 and "stuck" not in rules[:150] + rules[215:]


def test_an_unreadable_frame_is_no_step_of_the_shake_level():
    """Offline the records of a tub include unreadable frames (NaN); the car never sees them. The
    shake level of each progress is the median of the last 5 *readable* frame-to-frame changes on
    both sides, so one hole changes no frame's verdict."""
    n, hole, typical = 60, 30, 100.0
    jitter = np.linspace(3.0, 1.0, n)                 # falling: a window that took the hole in would differ
    level = np.array([np.median(jitter[max(0, i - 4):i + 1]) for i in range(n)])
    progress = driving.SHAKE_RATIO * level - 0.01     # just shaking, everywhere
    progress[:driving.PROGRESS_LAG] = np.nan
    want = driving.travel(progress, jitter, [slice(0, n)], typical)
    assert np.all(want[driving.PROGRESS_LAG:] == 0.0)
    spread = [np.insert(a, hole, np.nan) for a in (progress, jitter)]
    got = driving.travel(spread[0], spread[1], [slice(0, n + 1)], typical)
    np.testing.assert_array_equal(np.delete(got, hole), want)
    assert np.isnan(got[hole])


def _crash_drive(seed=4):
    """A car that drives (2 px a frame), hits a bright wall at frame 150 (it jumps into 60 % of the view
    and rises over 6 frames), pushes against it until frame 206, backs off as the wall sinks over 8
    frames (shaking all along) and drives on from frame 214, where the view jumps back to the track."""
    import cv2
    rng = np.random.RandomState(seed)
    world = cv2.GaussianBlur(rng.randint(0, 255, (64, 1200)).astype(np.float32), (0, 0), 8.0) * 10.7 - 1240
    wall = cv2.GaussianBlur(rng.randint(0, 255, (64, 64)).astype(np.float32), (0, 0), 2.0) * 0.3 + 215
    rows = np.arange(64, dtype=np.float32)[:, None]
    frames, x = [], 0.0
    for t in range(300):
        if 150 <= t < 214:
            cover = min(1.0, (t - 149) / 6.0, (214 - t) / 8.0) * 0.35 + 0.6
            shift = np.float32([[1, 0, rng.normal(0, 1.0)], [0, 1, rng.normal(0, 1.0)]])
            scene = cv2.warpAffine(world[:, int(x):int(x) + 64], shift, (64, 64), borderMode=cv2.BORDER_REFLECT)
            alpha = np.clip(rows - 64 * (1 - cover), 0, 1)
            view = (scene * (1 - alpha) + wall * alpha) * (1 + rng.normal(0, 0.02)) + rng.normal(0, 2, (64, 64))
        else:
            x += 2.0
            view = world[:, int(x):int(x) + 64] + rng.normal(0, 2, (64, 64))
        frames.append(np.clip(view, 0, 255).astype(np.uint8))
    return frames


def test_a_stuck_run_reaches_the_impact_that_began_it_and_the_jump_that_ended_it(monkeypatch):
    """Offline, the crash is flagged from the frame the wall jumped into view to the last frame before
    the view jumped back to the track; the still progress alone misses the ramps at both ends."""
    from donkey_latref.offline.features import motion_signals
    frames = _crash_drive()
    rgb = np.stack([np.repeat(f[..., None], 3, axis=2) for f in frames])
    n = len(frames)
    got = motion_signals(rgb, np.arange(n), [slice(0, n)])
    progress, repeat, jitter = got["progress"], got["repeat"], got["jitter"]
    thr = np.full(n, 0.4)
    masks, _, _, _ = masks_of(progress, repeat, thr, jitter=jitter)
    assert runs(masks["stuck"]) == [(150, 214)]
    with monkeypatch.context() as m:
        m.setattr(driving, "IMPACT_RATIO", 1e9)                 # no impact is large enough: the old reach
        without, _, _, _ = masks_of(progress, repeat, thr, jitter=jitter)
    (a, b), = runs(without["stuck"])
    assert a >= 153 and b <= 210
    # another rule's frames are never taken: a car reversing right after the crash keeps that name
    thr[b:b + 6] = -0.4
    masks, _, _, _ = masks_of(progress, repeat, thr, jitter=jitter)
    assert not masks["stuck"][b:].any() and masks["reversing"][b:b + 6].all()


def test_a_push_shorter_than_a_second_that_the_car_backs_out_of_is_stuck():
    """A car pushed into a heap for 0.6 s and then backed out was blocked, not setting off: the push is
    stuck (back-dated as any stuck run), a reverse that flickers through zero still counts from its
    first frame; a set-off from rest as long, or a stillness reversed only after a second, is not."""
    progress, repeat, thr = drive()
    progress[200:212] = repeat[200:212] = 0.6        # pushing into the cups: too short for the 1-s rule
    thr[214:218] = -0.4                              # backing out: 4 frames, the joystick passes zero,
    thr[218:222] = 0.0
    thr[222:240] = -0.4                              # ... and on, past the reach: the reverse counts from 214
    progress[300:312] = repeat[300:312] = 0.6        # a set-off from rest as long: it drives on
    progress[400:412] = repeat[400:412] = 0.6        # still, then driven on, reversed 1 s later
    thr[432:460] = -0.4
    masks, _, _, _ = masks_of(progress, repeat, thr)
    lag = driving.PROGRESS_LAG
    assert runs(masks["stuck"]) == [(200 - lag, 212)]
    assert runs(masks["reversing"]) == [(222, 240), (432, 460)]
    late = thr.copy()
    late[212:222] = 0.4                              # the first reverse 10 frames after the push: too late
    late[222:240] = -0.4
    assert not masks_of(progress, repeat, late)[0]["stuck"][190:215].any()
    out = driving.pushes(np.arange(30) < 8, np.arange(30) >= 14, [slice(0, 30)], 10, 5)
    assert runs(out) == [(0, 8)]
    assert not driving.pushes(np.arange(30) < 8, np.arange(30) >= 18, [slice(0, 30)], 10, 5).any()  # reach
    assert not driving.pushes(np.arange(30) < 4, np.arange(30) >= 6, [slice(0, 30)], 10, 5).any()   # too short
    assert not driving.pushes(np.arange(30) < 8, np.arange(30) >= 14, [slice(0, 10), slice(10, 30)], 10, 5).any()


def test_a_reach_never_joins_two_stuck_runs_nor_crosses_another_rule():
    """A jump inside the next stuck run is not this run's getaway, nor a jump inside the previous
    run its impact; a reversing frame between a run and its impact keeps the run where it was."""
    mask = np.zeros(100, bool)
    mask[20:40] = mask[45:70] = True
    jitter = np.ones(100)
    jitter[47] = 10.0                                           # inside the second run
    jitter[37] = 10.0                                           # inside the first
    none = np.zeros(100, bool)
    out = driving.to_impacts(mask, jitter, [slice(0, 100)], 10, 1.0, none)
    assert runs(out) == [(20, 40), (45, 70)]
    jitter[42] = 10.0                                           # between them: the first's getaway, the second's impact
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 100)], 10, 1.0, none)) == [(20, 70)]
    jitter = np.ones(100)
    jitter[12] = 10.0                                           # an impact 8 frames before the first run
    blocked = none.copy()
    blocked[15] = True
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 100)], 10, 1.0, none))[0] == (12, 40)
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 100)], 10, 1.0, blocked))[0] == (20, 40)
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 15), slice(15, 100)], 10, 1.0, none))[0] == (20, 40)


def test_an_impact_out_jumps_the_approach_before_it():
    """A jump is a stuck run's impact only when no frame of the half second before it jumped as far: a
    jumpy video's ordinary jump before a view that stood without an impact (a camera frozen with
    sensor noise) is not reached back to, while a crash's impact after a calm approach still is."""
    mask = np.zeros(100, bool)
    mask[50:80] = True
    none = np.zeros(100, bool)
    jitter = np.ones(100)
    jitter[42] = 5.0                                            # the largest jump of the reach before the run
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 100)], 10, 1.0, none))[0] == (42, 80)
    jitter[35] = 9.0                                            # ... but the drive before it jumped further
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 100)], 10, 1.0, none))[0] == (50, 80)
    jitter[35] = 5.0                                            # as far: an ordinary jump of this video
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 100)], 10, 1.0, none))[0] == (50, 80)
    jitter[35] = 4.0                                            # less far: 42 ends the approach
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 100)], 10, 1.0, none))[0] == (42, 80)
    jitter[35] = 9.0                                            # a cut in the recording: the drive before is not the approach
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 40), slice(40, 100)], 10, 1.0, none))[0] == (42, 80)
    jitter[35], jitter[32], jitter[31] = 1.0, 5.0, 9.0          # the half second's edges: 32 is in it, 31 not
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 100)], 10, 1.0, none))[0] == (50, 80)
    jitter[32] = 1.0
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 100)], 10, 1.0, none))[0] == (42, 80)
    blocked = none.copy()
    blocked[38] = True                                          # another rule's frame: the approach begins after it
    jitter[36] = 9.0
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 100)], 10, 1.0, blocked))[0] == (42, 80)
    jitter[39] = 9.0                                            # ... and after the jump out of it (a freeze's catch-up)
    assert runs(driving.to_impacts(mask, jitter, [slice(0, 100)], 10, 1.0, blocked))[0] == (42, 80)
    # a car bouncing off twice: the first run's getaway is not the second's approach
    twice = np.zeros(100, bool)
    twice[20:40] = twice[55:80] = True
    jitter = np.ones(100)
    jitter[43], jitter[45] = 9.0, 5.0                           # the first's way out, then the second's impact
    assert runs(driving.to_impacts(twice, jitter, [slice(0, 100)], 10, 1.0, none)) == [(20, 43), (45, 80)]


def _dead_stop_drive(seed=5):
    """A car that drives (3 px a frame), its camera frozen at frame 99 for 20 frames but sending the
    one image with fresh sensor noise (frames 100-119), driving on; then it stops (throttle 0 from
    frame 200), stands, and sets off at 260 with a view that stands for 15 more frames. Returns the
    gray frames and the throttle."""
    import cv2
    rng = np.random.RandomState(seed)
    world = cv2.GaussianBlur(rng.randint(0, 255, (64, 1400)).astype(np.float32), (0, 0), 3.0) * 4 - 380
    frames, thr, x = [], np.full(340, 0.4), 0.0
    thr[200:260] = 0.0
    for t in range(340):
        if not (100 <= t < 120 or 200 <= t < 275):
            x += 3.0
        view = world[:, int(x):int(x) + 64] + rng.normal(0, 2, (64, 64))   # frozen: the same x, new noise
        frames.append(np.clip(view, 0, 255).astype(np.uint8))
    return frames, thr


def test_a_view_that_stops_dead_while_driven_on_is_stuck_from_its_first_frame():
    """A noisy freeze shorter than a second: no repeat for the frozen rule, too short for the still
    progress (a car setting off may stand that long). But the view stopped dead from driving with the
    throttle on: stuck from the frame the camera repeats, offline and (trailing) live. The set-off
    after a stop stands as long with the throttle on and is not flagged."""
    from donkey_latref.offline.features import motion_signals
    frames, thr = _dead_stop_drive()
    rgb = np.stack([np.repeat(f[..., None], 3, axis=2) for f in frames])
    n = len(frames)
    got = motion_signals(rgb, np.arange(n), [slice(0, n)])
    progress, repeat, jitter = got["progress"], got["repeat"], got["jitter"]
    masks, _, _, typical = masks_of(progress, repeat, thr, jitter=jitter)
    assert not masks["frozen"].any()
    assert runs(masks["stuck"]) == [(99, 120)]
    assert runs(masks["not_driving"]) == [(200, 260)]
    without = masks_of(progress, repeat, thr, jitter=jitter, params={"frozen_frames": 1000})[0]
    assert not without["stuck"].any()                      # the still-progress rule alone misses it
    step = driving.driving_progress(jitter, thr, ThrottleProfile.learn(thr), 0.1)
    cal = {"rules": list(driving.RULES), "params": {}, "profile": {"sign": 1.0, "typical": 0.4},
           "progress": typical, "jitter": step}
    live = driving.LiveRules(cal, window=20)
    rules = [live.push(f, t)[0] for f, t in zip(frames, thr)]
    # trailing: from the fifth still frame (the camera froze at 99; 100-104 are still)
    assert rules.index("stuck") == 104 and set(rules[104:120]) == {"stuck"} and "stuck" not in rules[121:]
    old = driving.LiveRules(dict(cal, jitter=None), window=20)      # a model fitted before the test
    assert "stuck" not in [old.push(f, t)[0] for f, t in zip(frames, thr)]


def test_a_short_stop_blanks_its_own_frames_not_the_window_around_it():
    """The static-structure signals are judged where the view moved on most of their window: a
    10-frame stop in a corner costs its own frames, not the 100 around it; a 2-s stand blanks the
    frames whose window it fills past a quarter; where a segment's edge cuts the window, the share is of
    the frames inside it, and a segment shorter than half a window is never judged."""
    moving = np.ones(600, bool)
    moving[200:210] = False                       # a slow corner: 10 frames under moving_share
    moving[300:340] = False                       # the car stands 2 s
    seg = [slice(0, 600)]
    whole = driving.steady(moving, 100, seg, share=1.0)
    most = driving.steady(moving, 100, seg, share=0.75)
    padded = np.r_[np.ones(50, bool), moving, np.ones(49, bool)]      # the erosion share 1 is (cut: not seen)
    assert np.array_equal(whole, np.logical_and.reduce([padded[k:k + 600] for k in range(100)]))
    assert not whole[151:260].any() and whole[150]                # it loses 109 frames round the corner
    assert most[:200].all() and most[210:276].all() and not most[200:210].any()    # the edges: judged
    # frame k's window [k-50, k+49] holds more than 25 standing frames from k = 276 to k = 364
    assert np.array_equal(np.flatnonzero(~most[210:]) + 210, np.r_[276:365])
    start = np.r_[np.zeros(20, bool), np.ones(580, bool)]       # a segment that starts standing for 1 s
    edge = driving.steady(start, 100, seg, share=0.75)
    # frame k's window is [0, k+49]: 20 standing frames are more than a quarter of its k+50 until k = 30
    assert np.flatnonzero(edge[:60]).tolist() == list(range(30, 60)) and edge[60:].all()
    assert not driving.steady(np.ones(49, bool), 100, [slice(0, 49)], share=0.75).any()   # under half a window
