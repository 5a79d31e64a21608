"""`latref events scan` on a real-frame tub written through donkeycar's Tub with known suspects: a
byte-identical run, a stretch of throttle 0, records the owner soft-deleted."""
import contextlib
import csv
import io

import pytest

from shared_tubs import latref_main as latref      # the command's main(), in this process

from donkey_latref.events import Event, read_events


@pytest.fixture(scope="module")
def suspect_tub(office_300, tmp_path_factory):
    import cv2
    from donkey_latref.offline.tubs import open_tub
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.tub_v2 import Tub
    src = open_tub(office_300)
    dst = tmp_path_factory.mktemp("scan") / "tub"
    tub = Tub(str(dst), inputs=["cam/image_array", "user/angle", "user/throttle", "user/mode"],
              types=["image_array", "float", "float", "str"])
    frozen = cv2.cvtColor(cv2.imread(src.images[30]), cv2.COLOR_BGR2RGB)
    for k in range(120):
        frame = frozen if 30 <= k <= 49 else cv2.cvtColor(cv2.imread(src.images[k]), cv2.COLOR_BGR2RGB)
        tub.write_record({"cam/image_array": frame, "user/angle": float(src.angles[k]),
                          "user/throttle": 0.0 if 80 <= k <= 104 else 0.4, "user/mode": "user"})
    tub.delete_records(list(range(10, 20)))           # the owner's erase (tub.manifest deleted_indexes)
    tub.close()
    return dst


def test_scan_lists_the_suspects_and_the_owners_runs(suspect_tub, tmp_path):
    out = tmp_path / "scan"
    rc, stdout, err = latref("events", "scan", suspect_tub, "--out", out, "--every", "10")
    assert rc == 0, err
    with open(out / "suspects.csv") as fh:
        rows = list(csv.DictReader(fh))
    found = {(r["what"], int(r["first"]), int(r["last"])) for r in rows}
    assert ("identical", 30, 49) in found                  # 20 byte-identical images
    assert ("still", 30, 49) in found
    assert ("stopped", 80, 104) in found
    assert sum(1 for r in rows if r["what"] == "change") == 40
    assert read_events(out / "owner_events.csv") == [Event(10, 19, "deleted", "owner",
                                                           "soft-deleted by the owner (10 records)")]
    sheets = sorted(out.glob("sheet_*.png"))
    assert [p.name for p in sheets] == ["sheet_000000-000110.png"] and (out / "actions.png").is_file()
    from PIL import Image
    assert Image.open(sheets[0]).size == (10 * 82, 2 * 74)  # 12 frames, 10 a row, 80x60 + label


def test_a_range_sheet_and_bad_arguments(suspect_tub, tmp_path):
    rc, stdout, err = latref("events", "scan", suspect_tub, "--out", tmp_path / "r", "--range", "25:54")
    assert rc == 0, err
    assert stdout.strip().endswith("range_25-54_every1.png")
    from PIL import Image
    assert Image.open(stdout.strip()).size == (10 * 162, 3 * 134)   # 30 frames at full size
    rc, _, err = latref("events", "scan", suspect_tub, "--out", tmp_path / "r", "--range", "500:600")
    assert rc == 2 and err.count("\n") == 1 and "no record with _index 500..600" in err
    rc, _, err = latref("events", "scan", suspect_tub, "--out", tmp_path / "r", "--range", "9:3")
    assert rc == 2 and "FIRST must be" in err
    rc, _, err = latref("events", "scan", suspect_tub, "--out", suspect_tub / "images")
    assert rc == 2 and err.count("\n") == 1
    assert not list((suspect_tub / "images").glob("*.png"))
