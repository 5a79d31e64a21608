"""The decision keeps its seconds at a tub's own recording rate (offline/frame_rate.py)."""
import json

import numpy as np
import pytest

from donkey_latref.offline import frame_rate
from donkey_latref.offline.thresholds import DecisionConfig
from donkey_latref.offline.tubs import segments
from donkey_latref.onboard.driving import judge_every


def _times(hz, n=200, jitter=0.0, seed=0):
    gaps = 1000.0 / hz + np.random.RandomState(seed).uniform(-jitter, jitter, n - 1)
    return np.concatenate([[1.7e12], 1.7e12 + np.cumsum(gaps)])


@pytest.mark.parametrize("hz", [10, 20, 40, 60])
def test_the_rate_is_read_off_the_record_times(hz):
    times = _times(hz, jitter=0.3 * 1000.0 / hz)          # a loop that runs late and early
    assert frame_rate.record_rate(times, segments(np.arange(200))) == pytest.approx(hz, rel=0.05)


def test_no_rate_without_times_or_outside_a_drive_loops():
    segs = segments(np.arange(200))
    assert np.isnan(frame_rate.record_rate(None, segs))
    assert np.isnan(frame_rate.record_rate(np.full(200, np.nan), segs))
    assert np.isnan(frame_rate.record_rate(_times(1000), segs))     # written faster than real time
    assert np.isnan(frame_rate.record_rate(_times(20)[:8], segments(np.arange(8))))   # too few gaps


def test_the_gap_across_an_erased_run_is_no_record_gap():
    idx = np.concatenate([np.arange(0, 100), np.arange(300, 400)])  # 200 records erased between
    times = np.concatenate([_times(20, 100), _times(20, 100) + 10000.0])
    assert frame_rate.record_rate(times, segments(idx)) == pytest.approx(20)


def test_a_fast_tub_is_judged_on_every_mth_record_and_a_slow_one_has_its_durations_scaled():
    assert [judge_every(r) for r in (np.nan, 10, 20, 29, 30, 40, 60)] == [1, 1, 1, 1, 2, 2, 3]
    cfg = DecisionConfig()
    assert frame_rate.at_rate(cfg, 20) is cfg and frame_rate.at_rate(cfg, np.nan) is cfg
    slow = frame_rate.at_rate(cfg, 10)
    assert (slow.window, slow.short_window, slow.stuck_frames, slow.reverse_frames, slow.stop_frames,
            slow.settle_frames) == (50, 10, 10, 3, 5, 25)
    assert (slow.hunt_frames, slow.hunt_hold) == (10, 5)     # a light's turns within a second, at 10 Hz
    assert slow.frozen_frames == cfg.frozen_frames          # identical images are counted, not timed
    assert frame_rate.at_rate(DecisionConfig(short_window=0), 10).short_window == 0     # off stays off
    paper = DecisionConfig(signal="pcc", rule="margin")
    assert frame_rate.at_rate(paper, 10) is paper             # the paper's recipe counts records


def test_each_record_takes_the_decision_of_the_judged_record_before_it():
    segs = [slice(0, 5), slice(5, 8), slice(8, 10)]
    usable = np.array([1, 1, 1, 1, 1, 0, 1, 1, 0, 0], bool)
    judged, judged_segs, owner = frame_rate.judged_records(segs, usable, 2)
    assert judged.tolist() == [0, 2, 4, 6]                  # every 2nd usable record of each segment
    assert judged_segs == [slice(0, 3), slice(3, 4)]        # a segment with no usable record has none
    # an unreadable first record takes its segment's first judge; a segment without one, nothing
    assert owner.tolist() == [0, 0, 1, 1, 2, 3, 3, 3, -1, -1]
    out = frame_rate.spread({"a": np.array([1.0, 2.0, 3.0, 4.0]), "by": np.array(list("wxyz"), object),
                             "n": 7.0, "p": None}, owner)
    assert out["a"][:8].tolist() == [1, 1, 2, 2, 3, 4, 4, 4] and np.isnan(out["a"][8:]).all()
    assert out["by"].tolist() == list("wwxxyzzz") + [None, None]
    assert out["n"] == 7.0 and out["p"] is None
    none = np.full(3, -1)                                       # no usable record at all: nothing judged
    assert np.isnan(frame_rate.spread(np.zeros(0), none)).all() and len(frame_rate.spread(np.zeros(0), none)) == 3


def test_the_window_check_counts_the_records_a_fast_tub_is_judged_on(tmp_path):
    """Ten 3-record stretches of a 40 Hz tub are judged on 20 records (each stretch from its first),
    not on 30 / 2 = 15."""
    from donkey_latref.errors import LatrefError
    from donkey_latref.offline.frame_cache import FrameCache
    from donkey_latref.offline.tub_frames import TubFrames, check_windows
    from donkey_latref.offline.tubs import TubIndex
    idx = np.concatenate([np.arange(k * 10, k * 10 + 3) for k in range(10)])
    times = 1.7e12 + 25.0 * idx
    nan = np.full(30, np.nan)
    index = TubIndex(path=tmp_path / "fast", indexes=idx, positions=np.arange(30), images=[""] * 30, angles=nan,
                     throttles=nan, times=times)
    tub = TubFrames(index, FrameCache(np.zeros((30, 64, 64, 3), np.uint8), np.ones(30, bool), {}, None, False))
    check_windows([tub], DecisionConfig(window=20))
    with pytest.raises(LatrefError, match=r"30 scorable frames \(20 judged at its 40 Hz\), fewer than the filter "
                                          r"window 21"):
        check_windows([tub], DecisionConfig(window=21))


@pytest.fixture(scope="module")
def yuki_at_three_rates(tmp_path_factory):
    """1,400 of yuki's records (two of its stops) as recorded at 20 Hz, by a 40 Hz loop over its
    20 fps camera (each image twice) and by a 10 Hz loop (every other record), each cleaned; "home":
    the folder holding the three tubs."""
    from shared_tubs import YUKI
    if not YUKI.is_dir():
        pytest.skip("../shared/tubs is absent: real-tub tests need it")
    from donkey_latref.evaluation.tub_subset import copy_subset
    from donkey_latref.sidecar import read_scores
    from shared_tubs import latref_main as latref
    home = tmp_path_factory.mktemp("rates")
    out = {}
    for name, kwargs in (("20", {}), ("40", {"repeat": 2}), ("10", {"every": 2})):
        copy_subset(YUKI, home / name, 0, 1400, **kwargs)
        rc, _, err = latref("clean", home / name, "--quiet", "--epochs", "1")
        assert rc == 0, err
        summary = json.loads((home / name / "latref" / "summary.json").read_text())
        out[name] = (np.asarray(read_scores(home / name / "latref")["anomaly"], dtype=int), err, summary["recording"])
    out["home"] = home
    return out


def test_a_tub_recorded_faster_than_its_camera_is_judged_as_its_camera_saw_it(yuki_at_three_rates):
    flags20, _, recording = yuki_at_three_rates["20"]
    assert recording == {"hz": 20.0, "judged_every": 1, "durations_scaled": False}
    flags40, err, recording = yuki_at_three_rates["40"]
    assert recording == {"hz": 40.0, "judged_every": 2, "durations_scaled": False}
    assert (flags20 == 1).sum() > 20                        # the stops are flagged
    # taken as 20 Hz, the repeats read as a view that stops dead: 96 more frames flagged here (0.966);
    # judged on every other record it is the 20 Hz tub (two CAEs, so the PCC may differ by a frame)
    assert (flags40 == np.repeat(flags20, 2)).mean() >= 0.995
    assert "recorded at 40 Hz: judged on every 2 records" in err


def test_a_tub_recorded_slower_is_judged_in_the_same_seconds(yuki_at_three_rates):
    flags20 = yuki_at_three_rates["20"][0]
    flags10, err, recording = yuki_at_three_rates["10"]
    assert recording == {"hz": 10.0, "judged_every": 1, "durations_scaled": True, "durations": {
        "window": 50, "short_window": 10, "extend_window": 20, "stuck_frames": 10, "reverse_frames": 3,
        "stop_frames": 5, "settle_frames": 25, "hunt_frames": 10, "hunt_hold": 5}}
    assert (flags10 == flags20[::2]).mean() >= 0.99
    assert "recorded at 10 Hz: the decision's durations scaled to it" in err


def test_the_cars_calibration_is_the_same_at_each_rate(yuki_at_three_rates):
    """The calibration ``latref clean`` hands the car (each signal's typical value and spread over the
    frames no rule flags) describes the same drive whatever loop recorded it: a 40 Hz tub's is read
    off the records it is judged on, the 20 Hz tub's frames; a 10 Hz tub's sharpness (a frame's own)
    is the same, while its static maps keep their 20 records, two seconds there, and read lower."""
    cal = {name: json.loads((yuki_at_three_rates["home"] / name / "latref" / "model" / "config.json")
                            .read_text())["calibration"] for name in ("20", "40", "10")}
    signals = {"40": ("sharpness", "static", "spots"), "10": ("sharpness",)}
    for name in ("40", "10"):
        for signal in signals[name]:
            ref, got = cal["20"][signal], cal[name][signal]
            assert got["median"] == pytest.approx(ref["median"], rel=0.01), (name, signal)
            assert got["sigma"] == pytest.approx(ref["sigma"], rel=0.05), (name, signal)
        assert cal[name]["driving"]["profile"]["sign"] == cal["20"]["driving"]["profile"]["sign"]
    assert cal["10"]["static"]["median"] < cal["20"]["static"]["median"]       # a longer map is smoother


@pytest.mark.parametrize("every,repeat,hz", [(2, 1, 10), (1, 2, 40)])
def test_the_rate_benchmark_records_a_tub_as_another_loop_would(office_300, tmp_path, every, repeat, hz):
    from shared_tubs import ROOT, load_script
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.tubs import segments
    bench = load_script(ROOT / "benchmarks" / "frame_rate.py")
    tub = pipeline.load_tubs([office_300], FrameContract(), tmp_path, progress=False)[0]
    tub.index.deleted = {100}                               # an erased record: the copy keeps the cut
    other, to_new = bench.derived(tub, every, repeat)
    assert len(other.index) == (100 // every + -(-199 // every)) * repeat
    assert frame_rate.tub_rate(other.index) == pytest.approx(hz, rel=0.1)
    assert len(segments(other.index.indexes)) == 2
    assert other.index.indexes[2 * repeat] == to_new(2 * every) == 2 * repeat
    assert np.array_equal(other.cache.frames[2 * repeat], tub.cache.frames[2 * every])
    assert np.array_equal(other.cache.frames[2 * repeat + repeat - 1], tub.cache.frames[2 * every])
