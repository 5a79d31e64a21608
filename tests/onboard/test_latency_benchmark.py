"""benchmarks/onboard_latency.py runs end to end on real frames (what it measures, not how fast:
speed targets live in the benchmark's own output, never in a test)."""
import json

from shared_tubs import load_script, needs_shared


@needs_shared
def test_the_latency_benchmark_compares_the_same_model_and_counts_its_passes(capsys):
    bench = load_script("benchmarks/onboard_latency.py")
    assert bench.main(["--frames", "120", "--warmup", "10", "--block", "20", "--repeat", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["frames"] == 120 and result["repeat"] == 2 and len(result["passes"]) == 2
    # onnxruntime (float32 file) and torch ran the same model on the same real frames: the same PCC, frame
    # by frame; the default file (int8 fully connected weights) stays close
    assert result["weights"] == "int8"
    assert result["pcc_agree_1e-5"] == 1.0
    assert 0 < result["pcc_max_abs_diff"] < 1e-2
    assert result["rss_part_process_torch_loaded"] is False
    # the rules are timed alone too (the part's default decision runs them), the repeat within them
    assert 0 < result["repeat_us_median"] < result["rules_us_median"] < 1000 * result["ort_ms_median"]
    for one in result["passes"]:
        assert set(one) == {"default", "pcc", "float32"}
        for v in one.values():
            assert v["ort_ms_median"] > 0 and abs(v["speedup_median"] - v["torch_ms_median"] / v["ort_ms_median"]) < 1e-9
    met = result["passes_meeting_targets"]
    assert met == {k: sum(bench.meets_targets(p[k]["ort_ms_median"], p[k]["torch_ms_median"])
                          for p in result["passes"]) for k in ("default", "pcc", "float32")}
    assert result["targets"] == {"ms_median": 1.0, "speedup": 2.0}


def test_meeting_the_targets_needs_both_the_median_and_the_ratio():
    bench = load_script("benchmarks/onboard_latency.py")
    assert bench.meets_targets(0.9, 1.9)
    assert bench.meets_targets(1.0, 2.0)           # the targets themselves count as met
    assert not bench.meets_targets(1.0001, 2.1)
    assert not bench.meets_targets(0.9, 1.7)       # fast enough, but under 2x torch
    assert not bench.meets_targets(1.1, 3.0)       # 2x torch, but over 1.0 ms


@needs_shared
def test_the_torch_side_is_the_car_part_itself_with_torch_for_onnxruntime(tmp_path):
    """The comparison is fair only if the torch side does all the part does: the same image signals,
    the same physical rules, the same decision. On real frames with a frozen stretch, both give the
    same tag and name the same rule on every frame."""
    import numpy as np
    from donkey_latref.evaluation.part_latency import load_frames, quick_detector, torch_frame_fn
    from donkey_latref.offline.export import export_detector
    from donkey_latref.onboard.detector import AnomalyDetector
    from shared_tubs import OFFICE
    frames = load_frames(OFFICE, 160)[0]
    det = quick_detector(frames[:120], epochs=1)
    path = export_detector(det, tmp_path / "detector.onnx")
    part = AnomalyDetector(str(path), threads=1)
    torch_run = torch_frame_fn(det, lambda: AnomalyDetector(str(path), threads=1))
    twin = torch_run.__self__
    assert twin is not part and twin._rules is not None and twin._signals is not None
    stream = frames[:100] + [frames[100]] * 12 + frames[101:]       # the camera sends one image 12 more times
    rules = []
    for frame in stream:
        (pcc, tag), (tpcc, ttag) = part.run(frame), torch_run(frame)
        assert tag == ttag and abs(pcc - tpcc) < 1e-4
        assert part.last_rule == twin.last_rule
        rules.append(part.last_rule)
    assert "frozen" in rules[100:113] and "frozen" not in rules[:100]
