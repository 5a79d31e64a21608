"""`latref demo`: recall/precision come from joining scores.csv with truth.csv on _index."""
import json

import pandas as pd
import pytest

from donkey_latref.errors import LatrefError
from donkey_latref.evaluation.sim.demo import evaluate, run_demo


def test_evaluate_joins_on_index_not_on_position():
    truth = pd.DataFrame({"_index": [0, 1, 2, 3, 4, 5], "label": [0, 1, 1, 0, 1, 0],
                          "kind": ["clean", "plastic", "plastic", "clean", "collision", "clean"]})
    scores = pd.DataFrame({"_index": [5, 4, 3, 2, 1, 0], "anomaly": [0, 1, 1, 1, -1, 0]})   # shuffled rows
    res = evaluate(scores, truth)
    o = res["overall"]
    assert (o["corrupted"], o["flagged"], o["false_flags"]) == (3, 3, 1)
    assert o["recall"] == pytest.approx(2 / 3) and o["precision"] == pytest.approx(2 / 3)
    assert res["plastic"]["recall"] == 0.5 and res["collision"]["recall"] == 1.0   # -1 (unscored) is not a flag


def test_tiny_demo_runs_end_to_end(tmp_path, capsys):
    pytest.importorskip("torch")
    res = run_demo(out=tmp_path, frames=500, epochs=1, corruption="plastic", seed=1)
    assert set(res["metrics"]) == {"overall", "plastic"}
    assert res["metrics"]["overall"]["frames"] == 500
    assert (tmp_path / "sim_tub" / "latref" / "scores.csv").exists()
    assert json.loads((tmp_path / "demo.json").read_text())["plan"]["frames"] == 500
    out = capsys.readouterr().out
    assert "| plastic |" in out and "recall" in out


def test_demo_refuses_a_session_shorter_than_the_filter(tmp_path):
    with pytest.raises(LatrefError):
        run_demo(out=tmp_path, frames=100)


def test_the_demo_never_writes_into_a_cars_tub_or_an_unnamed_folder(tmp_path, office_300):
    import shutil
    car_tub = tmp_path / "car_tub"
    shutil.copytree(str(office_300), str(car_tub))
    before = sorted(p.name for p in car_tub.iterdir())
    with pytest.raises(LatrefError, match="latref never writes a tub's own files"):
        run_demo(out=car_tub, quick=True)
    assert sorted(p.name for p in car_tub.iterdir()) == before
    with pytest.raises(LatrefError, match="--out is empty"):
        run_demo(out="", quick=True)
