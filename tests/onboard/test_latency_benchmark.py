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
    # onnxruntime and torch ran the same model on the same real frames: the same PCC, frame by frame
    assert result["pcc_agree_1e-5"] == 1.0
    assert result["int8"]["pcc_max_abs_diff"] < 1e-2
    assert result["rss_part_process_torch_loaded"] is False
    for one in result["passes"]:
        assert set(one) == {"default", "pcc", "int8"}
        for v in one.values():
            assert v["ort_ms_median"] > 0 and abs(v["speedup_median"] - v["torch_ms_median"] / v["ort_ms_median"]) < 1e-9
    met = result["passes_meeting_targets"]
    assert met == {k: sum(bench.meets_targets(p[k]["ort_ms_median"], p[k]["torch_ms_median"])
                          for p in result["passes"]) for k in ("default", "pcc", "int8")}
    assert result["targets"] == {"ms_median": 1.0, "speedup": 2.0}


def test_meeting_the_targets_needs_both_the_median_and_the_ratio():
    bench = load_script("benchmarks/onboard_latency.py")
    assert bench.meets_targets(0.9, 1.9)
    assert bench.meets_targets(1.0, 2.0)           # the targets themselves count as met
    assert not bench.meets_targets(1.0001, 2.1)
    assert not bench.meets_targets(0.9, 1.7)       # fast enough, but under 2x torch
    assert not bench.meets_targets(1.1, 3.0)       # 2x torch, but over 1.0 ms
