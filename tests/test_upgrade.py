"""Files written by donkey-latref 0.1.0 (tests/data/v0_1_0/, made by its README's commands) still
work: its tub restores exactly, its scores.csv drives donkey train's filter, its detector.onnx loads
in the car part and scores the frames as they were scored then."""
import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from shared_tubs import deleted_indexes, images_back, latref, trained_on

V010 = Path(__file__).resolve().parent / "data" / "v0_1_0"
OWNER = {5}                              # the owner's soft-deletion, from before latref
FLAGGED = set(range(85, 98))             # what `latref clean --apply` soft-deleted


@pytest.fixture
def old_tub(tmp_path):
    """A writable copy of the 0.1.0 tub, after its `latref clean --apply`."""
    dst = tmp_path / "tub"
    shutil.copytree(str(V010 / "tub"), str(dst))
    return dst


def _scores(tub):
    with open(str(tub / "latref" / "scores.csv")) as fh:
        return list(csv.DictReader(fh))


def test_a_0_1_0_tub_restores_exactly(old_tub):
    assert deleted_indexes(old_tub) == OWNER | FLAGGED
    rc, out, err = latref("restore", old_tub)
    assert rc == 0, err
    assert "restored 13 record(s)" in out
    assert (old_tub / "manifest.json").read_bytes() == (V010 / "manifest_before_apply.json").read_bytes()


def test_a_0_1_0_apply_cut_off_by_a_kill_settles_then_restores(old_tub):
    for name in ("manifest.json", "ledger.json"):         # the manifest written, the journal still pending
        shutil.copy(str(V010 / "interrupted" / name), str(old_tub / ("latref" if name == "ledger.json" else "")
                                                          / name))
    assert "pending" in json.loads((old_tub / "latref" / "ledger.json").read_text())
    rc, out, err = latref("restore", old_tub)
    assert rc == 0, err
    assert "restored 5 record(s)" in out                  # the killed apply's deletions, not the first one's
    assert (old_tub / "manifest.json").read_bytes() == (V010 / "manifest_before_apply.json").read_bytes()


def test_a_0_1_0_scores_csv_drives_the_train_filter(old_tub):
    from donkey_latref import sidecar
    assert latref("restore", old_tub)[0] == 0             # every record live again but the owner's
    everything = set(int(r["_index"]) for r in _scores(old_tub)) | OWNER
    images_back(old_tub)
    assert trained_on(old_tub) == everything - OWNER - FLAGGED       # donkeycar's TubDataset + TRAIN_FILTER
    scores = sidecar.read_scores(old_tub / "latref")
    assert set(scores["_index"][scores["anomaly"] == 1].tolist()) == FLAGGED
    summary = sidecar.read_summary(old_tub / "latref")
    assert summary["flagged"] == len(FLAGGED) and summary["decision_config"]["window"] == 100   # 0.1.0's
    assert "threshold_rule" not in summary                                          # threshold_rule


def test_a_0_1_0_detector_onnx_scores_as_it_did_in_the_car_part(old_tub):
    import cv2
    from donkey_latref.onboard.detector import AnomalyDetector
    part = AnomalyDetector(str(V010 / "detector.onnx"), camera_size=(40, 30, 3))
    assert part.window == 100 and part.signal == "fused"
    offline = dict((int(r["_index"]), float(r["pcc"])) for r in _scores(old_tub) if r["pcc"])
    frames = sorted(old_tub.glob("images/*.jpg"))
    assert len(frames) == 12
    for path in frames:
        index = int(path.name.split("_")[0])
        image = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
        pcc, _ = part.run(image, 0.3)
        if index in offline:
            assert pcc == pytest.approx(offline[index], abs=2e-6)
    assert part.frames == 12 and part.failures == 0
    assert part.threshold is None                     # the car judges the image signals, the PCC only when asked
    asked = AnomalyDetector(str(V010 / "detector.onnx"), camera_size=(40, 30, 3), signals="pcc,sharpness")
    assert np.isfinite(asked.threshold)
