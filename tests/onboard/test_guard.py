"""AnomalyGuard: K consecutive anomalous frames under autopilot cap or stop the throttle until clear."""
import logging

import pytest

from donkey_latref.onboard.guard import ARM_FRAMES, AnomalyGuard


def drive(guard, tags, mode="local", throttle=0.5):
    return [guard.run(mode, throttle, t) for t in tags]


def test_caps_after_k_frames_and_releases_after_clear_frames():
    g = AnomalyGuard(mode="cap", trigger_frames=3, clear_frames=2, max_throttle=0.1)
    out = drive(g, [False, True, True, True, True, False, True, False, False, False])
    assert [t for t, _ in out] == [0.5, 0.5, 0.5, 0.1, 0.1, 0.1, 0.1, 0.1, 0.5, 0.5]
    assert [e for _, e in out] == [False, False, False, True, True, True, True, True, False, False]
    assert g.engagements == 1


def test_cap_is_symmetric_and_stop_is_zero():
    g = AnomalyGuard(mode="cap", trigger_frames=1, max_throttle=0.2)
    assert g.run("local", -0.9, True) == (-0.2, True)
    s = AnomalyGuard(mode="stop", trigger_frames=2)
    assert drive(s, [True, True, True]) == [(0.5, False), (0.0, True), (0.0, True)]


def test_non_consecutive_anomalies_do_not_trigger():
    g = AnomalyGuard(trigger_frames=3)
    assert all(not e for _, e in drive(g, [True, True, False, True, True, False] * 5))


def test_off_in_user_mode():
    g = AnomalyGuard(mode="stop", trigger_frames=1)
    assert drive(g, [True] * 5, mode="user") == [(0.5, False)] * 5
    assert g.run("local", 0.5, True) == (0.0, True)
    assert g.run("user", 0.7, True) == (0.7, False)           # back to the driver: off and reset
    assert g.run("local", 0.5, None) == (0.5, False)


def test_local_angle_mode_is_guarded_too():
    g = AnomalyGuard(mode="stop", trigger_frames=1)
    assert g.run("local_angle", 0.4, True) == (0.0, True)


def test_unknown_tags_hold_the_state_and_warn_once(caplog):
    g = AnomalyGuard(mode="stop", trigger_frames=2, clear_frames=1, warn_unknown_frames=10)
    drive(g, [True, True])
    assert drive(g, [None] * 3) == [(0.0, True)] * 3           # unknown does not clear
    with caplog.at_level(logging.WARNING):
        drive(g, [None] * 30)
    assert sum("no detector tag" in r.message for r in caplog.records) == 1
    assert g.run("local", 0.5, False) == (0.5, False)


def test_a_healthy_detector_on_a_fast_loop_never_sets_off_the_no_tag_warning(detector_onnx, real_frames, caplog):
    """The default detector's first tag comes after a full window (100 judged frames); a 40 Hz loop
    judges every other frame, so that is loop 200, and a camera's warm-up adds a few frames more."""
    from donkey_latref.onboard.detector import AnomalyDetector
    det = AnomalyDetector(str(detector_onnx), loop_hz=40)
    guard = AnomalyGuard(mode="stop")
    frames = [None] * 5 + (list(real_frames) + list(real_frames)[::-1]) * 2
    with caplog.at_level(logging.WARNING):
        tags = []
        for frame in frames:
            _, tag = det.run(frame, 0.3) if frame is not None else (None, None)
            guard.run("local", 0.3, tag)
            tags.append(tag)
    assert tags[:200] == [None] * 200 and tags[-1] is not None       # the first tag came, late
    assert not any("no detector tag" in r.message for r in caplog.records)


def test_none_throttle_passes_through():
    g = AnomalyGuard(trigger_frames=1)
    assert g.run("local", None, True) == (None, True)


def test_an_engaged_guard_lets_through_no_throttle_it_cannot_read(caplog):
    """A misbehaving part hands the guard NaN, a string or a list: engaged, in either mode, the car
    stops (min(cap, NaN) would read as the full cap), said once; released, the throttle is not the
    guard's business and passes through as it came."""
    import logging
    for mode in ("cap", "stop"):
        g = AnomalyGuard(mode=mode, trigger_frames=1)
        with caplog.at_level(logging.WARNING):
            for k, odd in enumerate([float("nan"), "0.9x", [0.3], float("inf")] * 50):
                odd = odd + str(k) if isinstance(odd, str) else odd        # a new string every frame
                assert g.run("local", odd, True) == (0.0, True)
        assert g.run("local", "fast", False) == ("fast", False)        # released
    said = [r.getMessage() for r in caplog.records if "not a number" in r.getMessage()]
    assert len(said) == 3 and len(g._said) <= 3                      # once per type of value, in cap mode


@pytest.mark.parametrize("kwargs", [{"mode": "slow"}, {"trigger_frames": 0}, {"clear_frames": -2},
                                    {"clear_frames": 0}, {"max_throttle": float("nan")}, {"max_throttle": 5},
                                    {"max_throttle": -0.1}, {"max_throttle": "fast"}])
def test_bad_configuration(kwargs):
    with pytest.raises(ValueError):
        AnomalyGuard(**kwargs)


DROVE = [""] * ARM_FRAMES          # two seconds of driving without any rule: a hold may arm


def test_a_stuck_car_holds_the_guard_until_the_driver_takes_over(caplog):
    """latref/rule "stuck" is never a tag (the guard changes the throttle the rule reads): once the car
    has driven, K stuck frames in a row hold it at throttle 0 - no clear tag, no "not_driving", no lost
    mode releases it, and released it would push on - until the driver has the throttle."""
    for mode in ("stop", "cap"):
        g = AnomalyGuard(mode=mode, trigger_frames=3, clear_frames=2, max_throttle=0.1)
        rules = DROVE + ["stuck", "stuck", None, "stuck", "not_driving", "not_driving", "", ""]
        with caplog.at_level(logging.WARNING):
            out = [g.run("local", 0.5, False, r) for r in rules][ARM_FRAMES:]
        assert [e for _, e in out] == [False] * 3 + [True] * 5
        assert [t for t, _ in out][3:] == [0.0] * 5 and g.engagements == 1       # 0 in cap mode too
        assert "stuck for 3 frames under autopilot" in caplog.text and "until the driver takes over" in caplog.text
        assert g.run(None, 0.5, False, "") == (0.0, True)                     # a lost mode frees nothing
        assert g.run("user", 0.7, False, "") == (0.7, False)                  # the driver takes over: released
        assert g.run("local", 0.5, False, "") == (0.5, False)
    g = AnomalyGuard(mode="stop", trigger_frames=2)
    drove = [g.run("local", 0.5, False, r) for r in DROVE + ["stuck", "stuck"]]
    assert drove[-1] == (0.0, True) and g.run("local_angle", 0.4, False, "stuck") == (0.4, False)


def test_a_car_stuck_before_it_has_moved_is_never_held(detector_onnx, real_frames):
    """On a bench stand or held at the start line the view never moves: the detector reports no rule
    for its first second of counting, then "stuck" - the guard never holds such a car. A local_angle
    stretch starts the count over."""
    import numpy as np
    from donkey_latref.onboard.detector import AnomalyDetector
    part = AnomalyDetector(str(detector_onnx), window=10, min_frames=5, report_rule=True)
    rng = np.random.default_rng(0)
    view = real_frames[0].astype(np.float32)
    rules = [part.run(np.clip(view + rng.normal(0, 2.0, view.shape), 0, 255).astype(np.uint8), 0.3)[2]
             for _ in range(120)]
    assert "stuck" in rules and rules.index("stuck") > 10            # the detector counts before it names it
    g = AnomalyGuard(mode="stop", trigger_frames=5)
    assert not any(e for _, e in [g.run("local", 0.3, False, r) for r in rules])
    g = AnomalyGuard(mode="stop", trigger_frames=3)
    [g.run("local", 0.5, False, r) for r in DROVE[:-1]]
    g.run("local_angle", 0.5, False, "")                               # the driver's throttle: starts over
    assert not any(e for _, e in [g.run("local", 0.5, False, r) for r in ["", "stuck", "stuck", "stuck"]])
    angle = AnomalyGuard(mode="stop", trigger_frames=1)
    assert [angle.run("local_angle", 0.5, False, r) for r in DROVE + ["stuck", "stuck"]][-1] == (0.5, False)


def test_stuck_frames_must_come_in_a_row_and_the_hold_can_be_turned_off():
    g = AnomalyGuard(mode="cap", trigger_frames=3, max_throttle=0.1)
    assert not any(e for _, e in [g.run("local", 0.5, False, r) for r in DROVE + ["stuck", "stuck", ""] * 4])
    off = AnomalyGuard(mode="cap", trigger_frames=1, hold_stuck=False)
    assert [off.run("local", 0.5, False, r) for r in DROVE + ["stuck"]][-1] == (0.5, False)
    old = AnomalyGuard(mode="cap", trigger_frames=1)                          # wired without the rule
    assert old.run("local", 0.5, False) == (0.5, False)
    tagged = AnomalyGuard(mode="cap", trigger_frames=2, clear_frames=3, max_throttle=0.1)
    [tagged.run("local", 0.5, False, "") for _ in DROVE]
    [tagged.run("local", 0.5, True, "") for _ in range(2)]                    # engaged by the tags
    assert tagged.run("local", 0.5, False, "stuck") == (0.1, True)
    assert tagged.run("local", 0.5, False, "stuck") == (0.0, True) and tagged.held   # then held by the rule
    assert [tagged.run("local", 0.5, False, "") for _ in range(5)] == [(0.0, True)] * 5   # no clear tag frees it
    assert tagged.engagements == 1
