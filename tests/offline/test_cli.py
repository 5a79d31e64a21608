"""The `latref` command as a user runs it: one-line errors, exit codes, the clean/restore cycle. The command
runs in this process through its own main() (latref_main); a closed pipe needs a process of its own."""
import json

import pytest
from shared_tubs import latref_main as latref

from donkey_latref.errors import LatrefError




def assert_one_line_error(rc, err, pattern):
    assert rc == 2, err
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("INFO")]
    assert len(lines) == 1 and lines[0].startswith("latref: error:") and pattern in lines[0], err
    assert "Traceback" not in err


def test_help_for_every_command():
    for cmd in ["fit", "score", "clean", "restore", "report"]:
        rc, out, _ = latref(cmd, "--help")
        assert rc == 0 and "usage: latref " + cmd in out


def test_bad_paths_give_one_line_errors(tmp_path):
    rc, _, err = latref("clean", tmp_path / "missing")
    assert_one_line_error(rc, err, "does not exist")
    rc, _, err = latref("score", tmp_path, "--model", tmp_path)
    assert_one_line_error(rc, err, "not a latref model")
    rc, _, err = latref("restore", tmp_path)
    assert_one_line_error(rc, err, "not a tub")
    rc, _, err = latref("report", tmp_path)
    assert_one_line_error(rc, err, "not a tub")


def test_read_only_shared_tub_is_never_written(read_only_office, tmp_path):
    manifest = (read_only_office / "manifest.json").read_bytes()
    rc, _, err = latref("score", read_only_office, "--model", tmp_path)
    assert rc == 2
    rc, _, err = latref("clean", read_only_office, "--apply", "--epochs", "1", "--workdir", tmp_path)
    assert_one_line_error(rc, err, "read-only")
    assert not (read_only_office / "latref").exists()
    assert (read_only_office / "manifest.json").read_bytes() == manifest


def test_clean_apply_report_restore_cycle(tub_copy, fitted_model):
    manifest_before = (tub_copy / "manifest.json").read_text()
    rc, out, err = latref("score", tub_copy, "--model", fitted_model, "--window", "20", "--rule", "margin",
                          "--margin", "0.0", "--decision", "pcc", "--apply", "--quiet")
    assert rc == 0, err
    rows = (tub_copy / "latref" / "scores.csv").read_text().splitlines()
    assert rows[0] == "_index,pcc,pcc_smoothed,anomaly" and len(rows) == 301
    summary = json.loads((tub_copy / "latref" / "summary.json").read_text())
    assert summary["applied"] and summary["flagged"] > 0 and summary["model_id"]
    deleted = json.loads((tub_copy / "manifest.json").read_text().splitlines()[4])["deleted_indexes"]
    assert len(deleted) == summary["flagged"]
    rc, out, err = latref("report", tub_copy, "--model", fitted_model)
    assert rc == 0, err
    html = (tub_copy / "latref" / "report.html").read_text()
    assert "report_pcc.png" in html and "report_gallery.png" in html
    assert "median PCC of the kept frames" in html and "this decision applies no physical rules" in html
    assert (tub_copy / "latref" / "report_gallery.png").stat().st_size > 1000
    rc, out, err = latref("restore", tub_copy)
    assert rc == 0 and "restored %d" % summary["flagged"] in out
    assert (tub_copy / "manifest.json").read_text() == manifest_before


def test_tub_shorter_than_the_window_is_refused(tub_copy, fitted_model):
    rc, _, err = latref("score", tub_copy, "--model", fitted_model, "--window", "1000", "--quiet")
    assert_one_line_error(rc, err, "fewer than the filter window")
    assert not (tub_copy / "latref" / "scores.csv").exists()


def test_model_with_wrong_input_size_is_refused(tub_copy, fitted_model, tmp_path):
    import shutil
    bad = tmp_path / "bad"
    shutil.copytree(fitted_model, bad)
    cfg = json.loads((bad / "config.json").read_text())
    cfg["cae"]["width"] = cfg["cae"]["height"] = 96
    (bad / "config.json").write_text(json.dumps(cfg))
    rc, _, err = latref("score", tub_copy, "--model", bad)
    assert_one_line_error(rc, err, "96x96")


def test_a_tub_with_deleted_records_in_the_middle_scores_around_the_gap(tub_copy, fitted_model):
    from shared_tubs import import_donkeycar_tub
    tub = import_donkeycar_tub()(str(tub_copy))
    tub.delete_records(list(range(120, 160)))                   # the owner deleted a crash: a cut in time
    tub.close()
    rc, out, err = latref("score", tub_copy, "--model", fitted_model, "--window", "20", "--quiet")
    assert rc == 0, err
    rows = (tub_copy / "latref" / "scores.csv").read_text().splitlines()
    scored = {int(r.split(",")[0]) for r in rows[1:]}
    assert len(rows) == 301 - 40 and not scored & set(range(120, 160))   # deleted records stay as they were
    signals = (tub_copy / "latref" / "signals.csv").read_text().splitlines()
    assert signals[0].startswith("_index,") and "static_smoothed" in signals[0] and len(signals) == 301 - 40
    deleted = json.loads((tub_copy / "manifest.json").read_text().splitlines()[4])["deleted_indexes"]
    assert sorted(deleted) == list(range(120, 160))            # score never applies anything by itself


def _manifest_deleted(tub):
    return json.loads((tub / "manifest.json").read_text().splitlines()[4])["deleted_indexes"]


def test_the_old_signal_option_still_decides_as_decision_with_a_warning(tub_copy, fitted_model, tmp_path):
    """`--signal` was renamed `--decision` (it reads like `--signals`, the list): scripts that pass the
    old spelling keep working for one release and are told the new one."""
    scores = {}
    for option in ("--decision", "--signal"):
        work = tmp_path / option.strip("-")
        rc, _, err = latref("score", tub_copy, "--model", fitted_model, "--window", "20", option, "pcc",
                            "--workdir", work, "--quiet")
        assert rc == 0, err
        assert ("--signal is now --decision" in err) == (option == "--signal"), err
        scores[option] = next(work.rglob("scores.csv")).read_text()
        summary = json.loads(next(work.rglob("summary.json")).read_text())
        assert summary["decision_config"]["signal"] == "pcc", summary["decision_config"]   # the PCC decision ran
    assert scores["--signal"] == scores["--decision"]


def test_a_second_apply_rescores_latrefs_own_deletions_so_restore_keeps_their_tags(tub_copy, fitted_model):
    """Re-running --apply must not drop the records it soft-deleted from scores.csv: after
    `latref restore` the filter hook would train on them (review finding)."""
    import os
    import stat
    os.chmod(str(tub_copy / "manifest.json"), 0o664)
    manifest_before = (tub_copy / "manifest.json").read_text()
    args = ("score", tub_copy, "--model", fitted_model, "--window", "20", "--rule", "margin", "--margin", "0.0",
            "--decision", "pcc", "--apply", "--quiet")
    rc, _, err = latref(*args)
    assert rc == 0, err
    first = (tub_copy / "latref" / "scores.csv").read_text()
    flagged = {int(r.split(",")[0]) for r in first.splitlines()[1:] if r.endswith(",1")}
    assert flagged and set(_manifest_deleted(tub_copy)) == flagged
    rc, _, err = latref(*args)                                   # again, on the cleaned tub
    assert rc == 0, err
    assert (tub_copy / "latref" / "scores.csv").read_text() == first      # every record, the same tags
    assert stat.S_IMODE(os.stat(str(tub_copy / "manifest.json")).st_mode) == 0o664   # permissions kept
    rc, out, err = latref("restore", tub_copy)
    assert rc == 0 and "restored %d" % len(flagged) in out, err
    assert (tub_copy / "manifest.json").read_text() == manifest_before
    assert stat.S_IMODE(os.stat(str(tub_copy / "manifest.json")).st_mode) == 0o664


def test_restore_refuses_a_damaged_ledger_and_one_without_the_workdir_used(tub_copy, fitted_model, tmp_path):
    work = tmp_path / "work"
    rc, _, err = latref("score", tub_copy, "--model", fitted_model, "--window", "20", "--rule", "margin",
                        "--margin", "0.0", "--decision", "pcc", "--apply", "--quiet", "--workdir", work)
    assert rc == 0, err
    deleted = _manifest_deleted(tub_copy)
    assert deleted
    ledger = next(work.glob("*/ledger.json"))
    text = ledger.read_text()
    ledger.write_text(text[:20])                                 # truncated
    rc, _, err = latref("restore", tub_copy, "--workdir", work)
    assert_one_line_error(rc, err, "is damaged")
    assert _manifest_deleted(tub_copy) == deleted               # nothing changed
    ledger.write_text(text)
    rc, _, err = latref("restore", tub_copy)                     # without the --workdir used at --apply
    assert_one_line_error(rc, err, "pass the --workdir --apply used")
    assert _manifest_deleted(tub_copy) == deleted
    rc, _, err = latref("restore", tub_copy, "--workdir", work)
    assert rc == 0 and not set(_manifest_deleted(tub_copy)) & set(deleted), err


def test_restore_goes_on_past_a_tub_it_cannot_restore_and_the_report_follows(tub_copy, fitted_model, tmp_path):
    import shutil
    other = tmp_path / "never_applied"
    shutil.copytree(tub_copy, other)
    rc, _, err = latref("score", tub_copy, "--model", fitted_model, "--window", "20", "--rule", "margin",
                        "--margin", "0.0", "--decision", "pcc", "--apply", "--quiet")
    assert rc == 0, err
    rc, _, _ = latref("report", tub_copy)
    assert rc == 0 and "records (undo: latref restore" in (tub_copy / "latref" / "report.html").read_text()
    rc, out, err = latref("restore", other, tub_copy)             # the first has no ledger
    assert rc == 2 and "no latref ledger" in err and "tub: restored" in out
    assert _manifest_deleted(tub_copy) == []
    rc, _, _ = latref("report", tub_copy)
    assert rc == 0 and "none (tags only)" in (tub_copy / "latref" / "report.html").read_text()


def test_bad_outputs_and_options_are_refused_before_training(tub_copy, fitted_model, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    rc, _, err = latref("fit", tub_copy, "--out", afile, "--epochs", "1", "--quiet")
    assert_one_line_error(rc, err, "is a file")
    assert not (tub_copy / "latref" / "cache").exists()          # refused before reading any frame
    rc, _, err = latref("export", fitted_model, "--out", tmp_path)
    assert_one_line_error(rc, err, "is a folder")
    rc, _, err = latref("export", fitted_model, "--out", tmp_path / "d.onnx", "--source-size", "160x0")
    assert_one_line_error(rc, err, "WIDTHxHEIGHT")
    for bad in (("--epochs", "0"), ("--lr", "-1"), ("--threads", "-2"), ("--margin", "nan"), ("--z", "-3")):
        rc, _, err = latref("fit", tub_copy, "--out", tmp_path / "m", *bad)
        assert rc == 2 and bad[0] in err and "Traceback" not in err, err
    rc, _, err = latref("fit", tub_copy, "--out", tmp_path / "m", "--size", "128", "--epochs", "1", "--quiet")
    assert_one_line_error(rc, err, "smaller than the model input 128x128")
    assert "--size 120" in err                                   # 160x120: the largest size that fits
    from donkey_latref.contract import FrameContract
    from donkey_latref.offline.pipeline import check_source_size
    with pytest.raises(LatrefError, match="no model is that small"):     # a remedy that exists (--size >= 8)
        check_source_size(tub_copy, (8, 6), FrameContract())


def test_export_records_the_camera_size_the_model_was_fitted_on(fitted_model, tmp_path):
    from donkey_latref.offline.export import read_metadata
    assert json.loads((fitted_model / "config.json").read_text())["source_size"] == "160x120"
    rc, out, err = latref("export", fitted_model, "--out", tmp_path / "d.onnx")
    assert rc == 0, err
    assert read_metadata(tmp_path / "d.onnx")["latref.source_size"] == "160x120"
    rc, out, err = latref("export", fitted_model, "--out", tmp_path / "big.onnx", "--source-size", "320x240")
    assert rc == 0 and read_metadata(tmp_path / "big.onnx")["latref.source_size"] == "320x240", err   # same aspect
    rc, _, err = latref("export", fitted_model, "--out", tmp_path / "sq.onnx", "--source-size", "224x224")
    assert_one_line_error(rc, err, "another aspect ratio than the 160x120 frames")    # the car's check, kept
    assert not (tmp_path / "sq.onnx").exists()


def test_apply_under_a_workdir_is_refused_before_training_while_the_tub_has_its_own_deletions(
        tub_copy, fitted_model, tmp_path):
    rc, _, err = latref("score", tub_copy, "--model", fitted_model, "--window", "20", "--rule", "margin",
                        "--margin", "0.0", "--decision", "pcc", "--apply", "--quiet")
    assert rc == 0, err
    deleted = _manifest_deleted(tub_copy)
    rc, _, err = latref("clean", tub_copy, "--apply", "--workdir", tmp_path / "work", "--epochs", "1", "--quiet")
    assert_one_line_error(rc, err, "without --workdir")
    assert not (tmp_path / "work").exists()                       # refused before any file or training
    assert _manifest_deleted(tub_copy) == deleted


def test_outputs_never_replace_someone_elses_file(tub_copy, fitted_model, tmp_path):
    """--out on a tub's own file, the model's weights, the command's own input, a folder holding
    another program's config.json: refused with one line, before training, and the file is intact."""
    manifest = (tub_copy / "manifest.json").read_bytes()
    weights = (fitted_model / "model.pt").read_bytes()
    rc, _, err = latref("train-pilot", tub_copy, "--out", tub_copy / "manifest.json", "--epochs", "1", "--quiet")
    assert_one_line_error(rc, err, "latref never writes a tub's own files")
    rc, _, err = latref("export", fitted_model, "--out", fitted_model / "model.pt")
    assert_one_line_error(rc, err, "is not a latref detector model")
    rc, _, err = latref("train-pilot", tub_copy, "--out", "", "--epochs", "1", "--quiet")
    assert_one_line_error(rc, err, "--out is empty")
    rc, _, err = latref("fit", tub_copy, "--out", tub_copy, "--epochs", "1", "--quiet")
    assert_one_line_error(rc, err, "is the tub")
    foreign = tmp_path / "car"
    foreign.mkdir()
    (foreign / "config.json").write_text('{"CAR": "mine"}')
    rc, _, err = latref("fit", tub_copy, "--out", foreign, "--epochs", "1", "--quiet")
    assert_one_line_error(rc, err, "not written by latref")
    assert not (tub_copy / "latref" / "cache").exists()          # refused before reading any frame
    assert (tub_copy / "manifest.json").read_bytes() == manifest
    assert (fitted_model / "model.pt").read_bytes() == weights
    assert (foreign / "config.json").read_text() == '{"CAR": "mine"}'
    # latref's own outputs are replaced as before: a re-export, a refit into the same folder
    for _ in range(2):
        rc, _, err = latref("export", fitted_model, "--out", tmp_path / "d.onnx")
        assert rc == 0, err
    frame = tmp_path / "frame.png"
    import cv2
    import numpy as np
    cv2.imwrite(str(frame), np.zeros((48, 64, 3), np.uint8))
    points = ["--points", "1,1=0,0", "60,1=1,0", "60,40=1,1", "1,40=0,1"]
    rc, _, err = latref("cte", "calibrate", frame, "--out", frame, *points)
    assert_one_line_error(rc, err, "this command's input")
    (tmp_path / "notes.json").write_text('{"mine": 1}')
    rc, _, err = latref("cte", "calibrate", frame, "--out", tmp_path / "notes.json", *points)
    assert_one_line_error(rc, err, "is not a latref CTE calibration")
    assert (tmp_path / "notes.json").read_text() == '{"mine": 1}'
    for _ in range(2):
        rc, _, err = latref("cte", "calibrate", frame, "--out", tmp_path / "calib.json", *points)
        assert rc == 0, err


def test_every_tub_is_checked_before_any_is_changed(tub_copy, tmp_path, fitted_model):
    """score A B --apply with B too short for the window: A's manifest is not touched either; the
    same tub given twice is used once."""
    from donkey_latref.evaluation.tub_subset import copy_subset
    short = tmp_path / "short"
    copy_subset(tub_copy, short, start=0, count=15)
    before = (tub_copy / "manifest.json").read_text()
    rc, _, err = latref("score", tub_copy, short, "--model", fitted_model, "--window", "20", "--rule", "margin",
                        "--margin", "0.0", "--decision", "pcc", "--apply", "--quiet")
    assert_one_line_error(rc, err, "fewer than the filter window 20")
    assert (tub_copy / "manifest.json").read_text() == before
    assert not (tub_copy / "latref" / "scores.csv").exists()
    rc, out, err = latref("score", tub_copy, tub_copy / ".." / tub_copy.name, "--model", fitted_model,
                          "--window", "20", "--quiet")
    assert rc == 0 and "given more than once" in err and out.count("live frames flagged") == 1, (out, err)


def test_a_workdir_in_a_read_only_folder_is_refused(tub_copy, fitted_model, tmp_path):
    """Even for root, who can write anywhere: the folder's write bits are the owner's word."""
    import os
    import stat
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(str(ro), stat.S_IRUSR | stat.S_IXUSR)
    try:
        rc, _, err = latref("score", tub_copy, "--model", fitted_model, "--window", "20", "--workdir", ro / "w",
                            "--quiet")
        assert_one_line_error(rc, err, "is read-only")
        assert not (ro / "w").exists()
    finally:
        os.chmod(str(ro), stat.S_IRWXU)


def test_a_reader_that_stops_early_is_no_error(tmp_path):
    """`latref ... | head -1`: the pipe closes before latref has printed everything."""
    import os
    import subprocess
    import sys
    import cv2
    import numpy as np
    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), np.zeros((48, 64, 3), np.uint8))
    r, w = os.pipe()
    os.close(r)                                  # the reader is gone before the first line
    try:
        p = subprocess.run([sys.executable, "-m", "donkey_latref", "cte", "calibrate", str(frame), "--out",
                            str(tmp_path / "c.json"), "--points", "1,1=0,0", "60,1=1,0", "60,40=1,1", "1,40=0,1"],
                           stdout=w, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(w)
    assert p.returncode == 0 and "Broken pipe" not in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert (tmp_path / "c.json").is_file()


def test_outputs_through_links_and_tilde_are_checked_where_they_land(tub_copy, fitted_model, tmp_path):
    """A link named like an output but pointing at a tub's manifest is refused; `--out=~/x` (which the
    shell leaves unexpanded) writes to the home folder it names, not to a folder called '~'."""
    import os
    link = tmp_path / "link.onnx"
    os.symlink(str(tub_copy / "manifest.json"), str(link))
    manifest = (tub_copy / "manifest.json").read_bytes()
    rc, _, err = latref("export", fitted_model, "--out", link)
    assert_one_line_error(rc, err, "latref never writes a tub's own files")
    assert (tub_copy / "manifest.json").read_bytes() == manifest
    rc, _, err = latref("export", fitted_model, "--out", tub_copy / "models" / "d.onnx")     # deeper in the tub
    assert_one_line_error(rc, err, "inside the tub")
    rc, _, err = latref("export", fitted_model, "--out", tub_copy / "latref" / "d.onnx")     # its sidecar: fine
    assert rc == 0, err
    import shutil
    fresh = tmp_path / "fresh"                    # a tub with no latref/ yet: a file of that name would block it
    shutil.copytree(str(tub_copy), str(fresh), ignore=shutil.ignore_patterns("latref"))
    rc, _, err = latref("export", fitted_model, "--out", fresh / "latref")
    assert_one_line_error(rc, err, "inside the tub")
    assert not (fresh / "latref").exists()
    webapp = tmp_path / "webapp"                  # a web app's / extension's manifest.json up the path: not a tub
    (webapp / "models").mkdir(parents=True)
    (webapp / "images").mkdir()
    (webapp / "manifest.json").write_text('{\n "manifest_version": 3\n}\n')
    rc, _, err = latref("export", fitted_model, "--out", webapp / "models" / "d.onnx")
    assert rc == 0, err
    home = tmp_path / "home"
    home.mkdir()
    import subprocess
    import sys
    p = subprocess.run([sys.executable, "-m", "donkey_latref", "export", str(fitted_model), "--out=~/d.onnx"],
                       cwd=str(tmp_path), capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, HOME=str(home)))
    assert p.returncode == 0, p.stderr
    assert (home / "d.onnx").is_file() and not (tmp_path / "~").exists()


# -- damaged files and out-of-range options (a review's findings) --------------------------------
def test_damaged_scores_csv_is_one_line_for_report(tub_copy, fitted_model):
    rc, _, err = latref("score", tub_copy, "--model", fitted_model, "--quiet")
    assert rc == 0, err
    with open(str(tub_copy / "latref" / "scores.csv"), "a") as f:     # a block of zeros left by a power loss
        f.write("\x00" * 200000 + "\n")
    rc, _, err = latref("report", tub_copy)
    assert_one_line_error(rc, err, "is damaged")


def test_damaged_summary_json_is_one_line_for_report(tub_copy, fitted_model):
    rc, _, err = latref("score", tub_copy, "--model", fitted_model, "--quiet")
    assert rc == 0, err
    path = tub_copy / "latref" / "summary.json"
    summary = json.loads(path.read_text())
    summary["flagged_by"] = [1]
    path.write_text(json.dumps(summary))
    rc, _, err = latref("report", tub_copy)
    assert_one_line_error(rc, err, "damaged or from another version")


def test_a_manifest_with_lines_of_the_wrong_shape_is_damaged(tub_copy, fitted_model):
    lines = (tub_copy / "manifest.json").read_text().split("\n")
    for line4, why in ((json.dumps([1, 2]), "not donkeycar's"),
                       (json.dumps(dict(json.loads(lines[4]), deleted_indexes=["a"])), "not whole numbers")):
        damaged = list(lines)
        damaged[4] = line4
        (tub_copy / "manifest.json").write_text("\n".join(damaged))
        rc, _, err = latref("score", tub_copy, "--model", fitted_model, "--quiet")
        assert_one_line_error(rc, err, "manifest.json is damaged: its ")
        assert why in err


def test_options_out_of_range_are_refused_by_the_parser(tmp_path):
    for argv, message in ((["fit", tmp_path, "--out", tmp_path / "m", "--seed", "4294967296"], "too large for a seed"),
                          (["train-pilot", tmp_path, "--out", tmp_path / "p.onnx", "--seed", "1" + "0" * 20],
                           "too large for a seed"),
                          (["fit", tmp_path, "--out", tmp_path / "m", "--latent", "1000000000"],
                           "too large for a latent dimension"),
                          (["fit", tmp_path, "--out", tmp_path / "m", "--size", "100000"],
                           "too large for a model input size")):
        rc, _, err = latref(*argv)
        assert rc == 2 and message in err and "Traceback" not in err, err


def test_a_diverged_fit_saves_nothing(tub_copy, tmp_path):
    rc, _, err = latref("fit", tub_copy, "--out", tmp_path / "m", "--epochs", "1", "--lr", "1e30", "--quiet")
    assert_one_line_error(rc, err, "training diverged in epoch 1")
    assert not (tmp_path / "m" / "model.pt").exists()


def test_a_non_numeric_threshold_in_a_model_config_is_one_line(fitted_model, tmp_path):
    import shutil
    model = tmp_path / "m"
    shutil.copytree(str(fitted_model), str(model))
    cfg = json.loads((model / "config.json").read_text())
    cfg["threshold"] = "x"
    (model / "config.json").write_text(json.dumps(cfg))
    rc, _, err = latref("export", model, "--out", tmp_path / "d.onnx")
    assert_one_line_error(rc, err, "threshold 'x' is not a number")


def test_an_onnx_output_replaces_only_a_latref_model_of_its_own_kind(fitted_model, tub_copy, tmp_path):
    detector = tmp_path / "detector.onnx"
    rc, _, err = latref("export", fitted_model, "--out", detector)
    assert rc == 0, err
    rc, _, err = latref("export", fitted_model, "--out", detector)          # a re-export replaces it
    assert rc == 0, err
    before = detector.read_bytes()
    rc, _, err = latref("train-pilot", tub_copy, "--out", detector, "--epochs", "1", "--quiet")
    assert_one_line_error(rc, err, "exists and is not a latref pilot model")
    assert detector.read_bytes() == before
    other = tmp_path / "someone_elses.onnx"
    other.write_bytes(b"another program's model")
    rc, _, err = latref("export", fitted_model, "--out", other)
    assert_one_line_error(rc, err, "exists and is not a latref detector model")
    assert other.read_bytes() == b"another program's model"


def _frozen_copy(src, dst):
    """A copy of ``src`` whose camera froze over positions 100-159 (the frozen rule flags it)."""
    from donkey_latref.evaluation.tub_subset import copy_subset
    held = []

    def freeze(k, frame):
        if k == 100:
            held.append(frame)
        return held[0] if 100 <= k < 160 else frame
    copy_subset(src, dst, transform=freeze)
    return dst


def test_a_short_tub_is_said_to_be_short(tub_copy, fitted_model, tmp_path):
    """300 real frames judged by the fused decision, a frozen camera in them: a tub this short reads
    its spreads off three windows, and the output says so; with nothing flagged, or with the PCC-only
    decision (the note is measured for the fused one), it says nothing."""
    frozen = _frozen_copy(tub_copy, tmp_path / "frozen")
    rc, out, err = latref("score", frozen, "--model", fitted_model, "--quiet")
    assert rc == 0, err
    summary = json.loads((frozen / "latref" / "summary.json").read_text())
    assert summary["flagged"] > 0
    assert "note: a short tub (300 scored frames, 3 windows of 100 records)" in out and "Short tubs" in out
    rc, out, err = latref("score", frozen, "--model", fitted_model, "--decision", "pcc", "--rule", "margin",
                          "--margin", "0.05", "--quiet")
    assert rc == 0, err
    assert "flagged" in out and "note:" not in out


def test_the_short_tub_note_counts_windows_at_the_tubs_own_rate(tub_copy, fitted_model, tmp_path):
    """The windows are counted in the tub's records: at 40 Hz (every 2nd record judged) 3,000 records
    hold 15 windows, at 10 Hz (durations halved) 1,500 hold 30."""
    from donkey_latref.cli.core import _short_tub_note
    frozen = _frozen_copy(tub_copy, tmp_path / "frozen")
    rc, _, err = latref("score", frozen, "--model", fitted_model, "--quiet")
    assert rc == 0, err
    summary = json.loads((frozen / "latref" / "summary.json").read_text())
    fast = dict(summary, scored=3000, recording={"hz": 40.0, "judged_every": 2, "durations_scaled": False})
    slow = dict(summary, scored=1500, recording={"hz": 10.0, "judged_every": 1, "durations_scaled": True,
                                                 "durations": dict(summary["decision_config"], window=50)})
    assert "15 windows of 200 records" in _short_tub_note(fast)
    assert _short_tub_note(slow) is None and _short_tub_note(dict(summary, scored=2000)) is None
    assert _short_tub_note(dict(summary, flagged=0)) is None                  # nothing to review


def test_a_model_calibrated_on_a_short_tub_says_so(tub_copy, tmp_path):
    """The car judges its frames by the training tubs' typical values: fitted on 300 real frames
    (three windows), `latref fit` and `latref clean --model-out` say the live tags will be noisier."""
    rc, out, err = latref("fit", tub_copy, "--out", tmp_path / "m", "--epochs", "1", "--quiet")
    assert rc == 0, err
    assert "read off 3 windows of the training tubs" in out
    rc, out, err = latref("clean", tub_copy, "--model-out", tmp_path / "m2", "--epochs", "1", "--quiet")
    assert rc == 0, err
    assert "read off 3 windows of the training tubs" in out
