"""The default decision on real tubs: a frozen camera, a tub without actions, unreadable frames."""
import hashlib
import json

import numpy as np
import pytest

from shared_tubs import CUPS, needs_shared
from shared_tubs import latref_main as latref      # the command's main(), in this process


def scores(tub, sidecar=None):
    """{_index: 1 / 0 / -1 (unscored)} from the tub's scores.csv, read by latref's own reader."""
    from donkey_latref.sidecar import read_scores
    rows = read_scores(sidecar or tub / "latref")
    return {int(i): int(a) for i, a in zip(rows["_index"], rows["anomaly"])}


@pytest.fixture(scope="module")
def cups_frozen(tmp_path_factory):
    """1,000 live cups records around the owner's frozen camera, as a fresh tub: (tub, frozen _index)."""
    if not CUPS.is_dir():
        pytest.skip("../shared/tubs is absent: real-tub tests need it")
    from donkey_latref.evaluation.tub_subset import copy_subset
    from donkey_latref.offline.tubs import open_tub
    index = open_tub(CUPS)
    live = np.flatnonzero(index.live)
    start = int(np.searchsorted(index.indexes[live], 1500))
    tub = tmp_path_factory.mktemp("cups") / "tub"
    copy_subset(CUPS, tub, start, 1000)
    digests = [hashlib.sha1(open(index.images[p], "rb").read()).hexdigest() for p in live[start:start + 1000]]
    frozen = [k for k in range(1, 1000) if digests[k] == digests[k - 1] or
              (k + 1 < 1000 and digests[k] == digests[k + 1])]
    assert len(frozen) >= 300             # the owner's 314 live frozen records are inside the copy
    return tub, frozen


@needs_shared
def test_default_flags_the_frozen_camera_on_cups_and_names_it(cups_frozen):
    tub, frozen = cups_frozen
    rc, out, err = latref("clean", tub, "--quiet", "--epochs", "1")
    assert rc == 0, err
    flags = scores(tub)
    caught = sum(flags[k] == 1 for k in frozen)
    assert caught >= 0.95 * len(frozen), (caught, len(frozen))
    summary = json.loads((tub / "latref" / "summary.json").read_text())
    assert "frozen" in summary["flagged_by"]["spans"]
    assert summary["driving"]["throttle_profile"]["sign"] == -1.0     # cups drives on negative throttle


@needs_shared
def test_a_push_into_the_cups_backed_out_of_is_flagged_on_cups(tmp_path):
    """Cups' first crash: the car pushes into the cup line for under a second with the view still
    (labelled 37-54), then backs out (55-86). The push is stuck, though shorter than a set-off's second."""
    from donkey_latref.evaluation.tub_subset import copy_subset
    from donkey_latref.events import read_events
    from shared_tubs import ROOT
    tub = tmp_path / "tub"
    copy_subset(CUPS, tub, 0, 400)                   # live records 33-... as _index 0-399
    push = next(e for e in read_events(ROOT / "tests" / "data" / "events" / "cl3m3nt_cups_home.csv") if e.first == 37)
    first, last = push.first - 33, push.last - 33
    rc, _, err = latref("clean", tub, "--quiet", "--epochs", "1")
    assert rc == 0, err
    flags = scores(tub)
    assert all(flags[k] == 1 for k in range(first, last + 1)), [flags[k] for k in range(first, last + 1)]
    summary = json.loads((tub / "latref" / "summary.json").read_text())
    assert summary["flagged_by"]["spans"][0] == "stuck"


@needs_shared
def test_a_tub_driven_by_the_autopilot_is_judged_by_the_pilot_command(tmp_path):
    """The same 400 cups records driven by the user and under autopilot (user/mode "local", the commands
    in pilot/angle and pilot/throttle, the joystick at rest): the rules read the command that drove
    the car, so both give the same flags, the push into the cup line stuck in both. Read as the
    user's zero throttle, the autopilot's push would be missed."""
    from donkey_latref.evaluation.tub_subset import copy_subset
    from donkey_latref.events import read_events
    from donkey_latref.offline.tubs import open_tub
    from shared_tubs import ROOT
    push = next(e for e in read_events(ROOT / "tests" / "data" / "events" / "cl3m3nt_cups_home.csv") if e.first == 37)
    source = open_tub(CUPS)
    first_live = int(source.indexes[np.flatnonzero(source.live)[0]])     # the copies start at _index 0
    flags = {}
    for driver in ("user", "autopilot"):
        tub = tmp_path / driver
        copy_subset(CUPS, tub, 0, 400, autopilot=driver == "autopilot")
        rc, _, err = latref("clean", tub, "--quiet", "--epochs", "1", "--seed", "0")
        assert rc == 0, err
        flags[driver] = scores(tub)
        summary = json.loads((tub / "latref" / "summary.json").read_text())
        assert summary["driving"]["throttle_profile"]["sign"] == -1.0
    index = open_tub(tmp_path / "autopilot")
    assert np.all(index.throttles == 0) and np.any(index.drive_throttles != 0)
    assert flags["autopilot"] == flags["user"]
    assert all(flags["autopilot"][k] == 1 for k in range(push.first - first_live, push.last - first_live + 1))


@pytest.fixture(scope="module")
def vinyl_700(tmp_path_factory):
    """700 tlz records as a fresh tub and a model fitted on them: (tub, model folder)."""
    from shared_tubs import VINYL
    if not VINYL.is_dir():
        pytest.skip("../shared/tubs is absent: real-tub tests need it")
    from donkey_latref.evaluation.tub_subset import copy_subset
    home = tmp_path_factory.mktemp("vinyl")
    copy_subset(VINYL, home / "tub", 0, 700)
    rc, _, err = latref("fit", home / "tub", "--out", home / "model", "--epochs", "2", "--quiet")
    assert rc == 0, err
    return home / "tub", home / "model"


@needs_shared
def test_a_missing_image_leaves_its_neighbours_decision_unchanged(vinyl_700, tmp_path):
    """One unreadable frame is one unusable frame: swept over the tub's start, middle and end,
    and several at once, the other frames' flags and PCC stay those of the intact tub (a hole
    at record 30 once split off a 30-frame segment that flagged 51 healthy frames)."""
    import shutil
    src, model = vinyl_700
    intact_tub = tmp_path / "intact"
    shutil.copytree(src, intact_tub, ignore=shutil.ignore_patterns("latref"))
    rc, _, err = latref("score", intact_tub, "--model", model, "--quiet")
    assert rc == 0, err
    intact = scores(intact_tub)
    base = np.genfromtxt(intact_tub / "latref" / "scores.csv", delimiter=",", names=True)
    for holes in ([30], [3], [350], [698], [10, 11, 30, 400, 650]):
        tub = tmp_path / ("holes_%s" % "_".join(map(str, holes)))
        shutil.copytree(src, tub, ignore=shutil.ignore_patterns("latref"))
        for k in holes:
            (tub / "images" / ("%d_cam_image_array_.jpg" % k)).unlink()
        rc, _, err = latref("score", tub, "--model", model, "--quiet")
        assert rc == 0, err
        got = scores(tub)
        assert all(got[k] == -1 for k in holes)
        changed = sorted(k for k in got if k not in holes and got[k] != intact[k])
        assert changed == [], (holes, changed[:20], len(changed))
        rows = np.genfromtxt(tub / "latref" / "scores.csv", delimiter=",", names=True)
        keep = ~np.isin(rows["_index"], holes)
        assert np.allclose(rows["pcc"][keep], base["pcc"][keep], atol=1e-6)


@needs_shared
def test_unreadable_records_never_reach_donkey_train(tub_copy, fitted_model):
    """A zero-byte and a truncated image, and a record without its throttle (donkeycar leaves a None
    out): the filter drops them, --apply soft-deletes them as latref's own (so a stock donkey train
    stops crashing on them), restore puts them back."""
    import contextlib
    import io
    from donkey_latref.offline.tubs import read_manifest_lines
    from donkey_latref.onboard.train_filter import latref_train_filter
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.config import Config
        from donkeycar.pipeline.types import TubDataset
    (tub_copy / "images" / "40_cam_image_array_.jpg").write_bytes(b"")
    image = tub_copy / "images" / "41_cam_image_array_.jpg"
    image.write_bytes(image.read_bytes()[:300])
    catalog = tub_copy / "catalog_0.catalog"
    lines = catalog.read_text().split("\n")
    line = lines[42]
    value = json.loads(line)["user/throttle"]
    head, tail = line.split('"user/throttle": ')
    rest = tail[len(json.dumps(value)):]
    lines[42] = head + '"user/throttle": null' + " " * (len(json.dumps(value)) - 4) + rest   # the same length
    catalog.write_text("\n".join(lines))
    assert json.loads(lines[42])["user/throttle"] is None

    def records(train_filter=None):
        cfg = Config()
        if train_filter is not None:
            cfg.TRAIN_FILTER = train_filter
        ds = TubDataset(cfg, [str(tub_copy)])
        try:
            return [r.underlying["_index"] for r in ds.get_records()]
        finally:
            ds.close()
    rc, _, err = latref("score", tub_copy, "--model", fitted_model, "--quiet")
    assert rc == 0, err
    assert {40, 41} <= {k for k, v in scores(tub_copy).items() if v == -1}
    assert {40, 41, 42} & set(records(latref_train_filter())) == set()
    assert {40, 41, 42} <= set(records())                   # on disk nothing changed yet
    rc, out, err = latref("score", tub_copy, "--model", fitted_model, "--quiet", "--apply")
    assert rc == 0, err
    assert {40, 41, 42} <= set(read_manifest_lines(tub_copy)[4]["deleted_indexes"])
    assert {40, 41, 42} & set(records()) == set()           # a stock donkey train no longer sees them
    summary = json.loads((tub_copy / "latref" / "summary.json").read_text())
    assert summary["unusable_soft_deleted"] == 2 and summary["no_controls_soft_deleted"] in (0, 1)
    assert summary["no_controls_soft_deleted"] == int(scores(tub_copy)[42] == 0)   # unless it was flagged
    rc, _, err = latref("restore", tub_copy)
    assert rc == 0, err
    assert {40, 41, 42} & set(read_manifest_lines(tub_copy)[4]["deleted_indexes"]) == set()


@needs_shared
def test_the_car_part_flags_the_frozen_camera_live(cups_frozen, tmp_path):
    """The exported detector replayed frame by frame with the drive loop's throttle, as the car runs it:
    the frozen camera is flagged live once five identical frames came, and the part names the rule."""
    import cv2
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.onboard.detector import AnomalyDetector
    tub, frozen = cups_frozen
    model = tub / "latref" / "model"
    if not (model / "config.json").is_file():
        rc, _, err = latref("clean", tub, "--quiet", "--epochs", "1")
        assert rc == 0, err
    rc, _, err = latref("export", model, "--out", tmp_path / "detector.onnx")
    assert rc == 0, err
    part = AnomalyDetector(str(tmp_path / "detector.onnx"))
    index = open_tub(tub)
    tags, rules = {}, {}
    for i, path, throttle in zip(index.indexes, index.images, index.drive_throttles):
        frame = cv2.cvtColor(cv2.imread(path), cv2.COLOR_BGR2RGB)
        tags[int(i)] = part.run(frame, float(throttle))[1]
        rules[int(i)] = part.last_rule
    from donkey_latref.runs import runs
    mask = np.isin(np.arange(1000), frozen)
    a, b = max(runs(mask), key=lambda ab: ab[1] - ab[0])     # the owner's long freeze
    late = list(range(a + 4, b))      # flagged live from the fifth identical frame on
    assert sum(tags[k] is True for k in late) >= 0.95 * len(late)
    assert {rules[k] for k in late} == {"frozen"}
    assert not any(rules[k] == "frozen" for k in rules if k not in frozen)
