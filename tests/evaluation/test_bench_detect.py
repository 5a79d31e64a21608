"""`latref bench detect` on the tiny profile: 400 real frames, 1 epoch, 1-2 methods."""
import json

import numpy as np
import pytest
from shared_tubs import SHARED_TUBS, load_script, needs_shared

from donkey_latref.cli import main
from donkey_latref.errors import LatrefError
from donkey_latref.evaluation import bench_detect, detect_datasets, detect_report, metrics
from donkey_latref.runs import runs


def test_metrics_on_a_known_case():
    truth = np.zeros(300, bool)
    truth[100:150] = True
    flags = np.zeros(300, bool)
    flags[110:160] = True
    m = metrics.detection(truth, flags, score=-truth.astype(float))
    assert m["recall"] == pytest.approx(40 / 50) and m["precision"] == pytest.approx(40 / 50)
    assert m["ff_rate"] == pytest.approx(10 / 250) and m["ff_far"] == 0.0
    assert m["auroc"] == 1.0
    assert metrics.detection(truth, np.zeros(300, bool))["precision"] == 0.0
    truth[200:220] = True                                  # a second stretch, wholly missed
    assert metrics.detection(truth, flags)["stretch_recall"] == [pytest.approx(40 / 50), 0.0]
    assert metrics.fmt(metrics.summarize([0.5, 0.7])) == "0.600 ± 0.100"


def test_stretches_are_apart_and_crashes_are_2_to_5_s():
    rng = np.random.default_rng(0)
    lengths = detect_datasets.stretch_lengths("wallhit", 220, rng)
    assert sum(lengths) == 220 and all(40 <= n <= 100 for n in lengths)
    lens = detect_datasets.stretch_lengths("raindrop", 220, rng)
    assert sum(lens) == 220 and all(n > 100 for n in lens)
    spans = detect_datasets.place_stretches(2420, lengths, rng)
    assert spans[0][0] >= 100 and spans[-1][1] <= 2420 - 100
    assert all(b2 - a2 > 0 and a2 - b1 >= 100 for (a1, b1), (a2, b2) in zip(spans, spans[1:]))


@pytest.mark.parametrize("argv, msg", [
    (["--profile", "tiny", "--methods", "nonsense"], "unknown method"),
    (["--profile", "tiny", "--datasets", "mars"], "unknown dataset"),
    (["--profile", "tiny", "--seeds", "0"], "--seeds"),
    (["--profile", "tiny", "--draws", "0"], "--draws"),
])
def test_bad_input_is_one_line_error(tmp_path, capsys, argv, msg):
    rc = main(["bench", "detect", "--out", str(tmp_path / "o")] + argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and msg in err and "\n" not in err


@pytest.mark.parametrize("command", ["detect", "drive"])
def test_a_bench_never_writes_into_a_tub_or_a_read_only_folder(tmp_path, capsys, command):
    tub = tmp_path / "car_tub"
    (tub / "images").mkdir(parents=True)
    (tub / "manifest.json").write_text('["cam/image_array"]\n')
    assert main(["bench", command, "--profile", "tiny", "--out", str(tub / "bench")]) == 2
    assert "latref never writes a tub's own files" in capsys.readouterr().err
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        assert main(["bench", command, "--profile", "tiny", "--out", str(locked / "bench"), "--report-only"]) == 2
        assert "read-only" in capsys.readouterr().err and not (locked / "bench").exists()
    finally:
        locked.chmod(0o755)
    assert sorted(p.name for p in tub.iterdir()) == ["images", "manifest.json"]
    assert main(["bench", command, "--profile", "tiny", "--out", "", "--report-only"]) == 2
    assert "--out is empty" in capsys.readouterr().err


def test_missing_source_tubs_is_a_clear_error(tmp_path):
    with pytest.raises(LatrefError, match="source tub"):
        bench_detect.run("tiny", tmp_path / "o", methods=["stats"], datasets=["office-wallhit"], seeds=1,
                         tubs_root=tmp_path / "nowhere", figures=False)


@needs_shared
def test_tiny_grid_writes_table_and_reuses_cells(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["bench", "detect", "--profile", "tiny", "--out", str(out), "--methods", "paper", "stats",
            "--datasets", "office-wallhit", "--seeds", "1", "--tubs", str(SHARED_TUBS), "--threads", "1"]
    assert main(argv) == 0
    first = capsys.readouterr().out
    assert "2 computed" in first
    table = (out / "table.md").read_text()
    assert "Wall hit R" in table and "paper recipe" in table and "Laplacian" in table
    assert (out / "img" / "bench_fig4_office-wallhit.png").is_file()
    assert (out / "img" / "bench_tsne_office-wallhit.png").is_file()
    cells = sorted((out / "cells" / "office-wallhit").glob("*.json"))
    assert len(cells) == 2
    cell = json.loads(next(c for c in cells if c.name.startswith("paper")).read_text())
    m = cell["variants"]["paper"]
    assert cell["config"]["train"]["lam"] == 1.0 and cell["config"]["thresholds"]["rule"] == "margin"
    assert m["n"] == 400 and m["n_corrupt"] == 36
    assert 0.0 <= m["auroc"] <= 1.0
    meta = json.loads((out / "data" / "office-wallhit" / "dataset.json").read_text())
    assert sum(meta["truth"]) == m["n_corrupt"]
    # event level: the injected stretches are the events, judged on the flags the cell kept
    from donkey_latref.events import evaluate, events_from_mask
    truth = np.asarray(meta["truth"], bool)
    flagged = np.zeros(400, int)
    flagged[cell["curves"]["paper"]["flagged"]] = 1
    want = evaluate(np.arange(400), flagged, events_from_mask(np.arange(400), truth, "wallhit"))
    assert m["n_events"] == len(meta["stretches"]) == want["n_events"] >= 1
    assert (m["n_caught"], m["false_events"], m["false_frames"]) == \
        (want["n_caught"], want["false_events"], want["false_frames"])
    assert m["events"]["per_kind"]["wallhit"]["n_events"] == m["n_events"]
    assert "### event level (office)" in table and "false events / 10k clean" in table
    # per stretch: its recall and how much of the frame it changes (a close-up wall: most of it)
    agg = detect_report.aggregate([json.loads(c.read_text()) for c in cells])
    rows = detect_report.stretches_markdown(agg, out, variant="paper").splitlines()[2:]
    visible = detect_datasets.stretch_visibility(out / "data" / "office-wallhit")
    assert len(rows) == len(m["stretch_recall"]) == len(meta["stretches"]) == len(visible) >= 1
    assert all(v > 0.3 for v in visible) and (out / "data" / "office-wallhit" / "visibility.json").is_file()
    mtimes = [c.stat().st_mtime_ns for c in cells]
    # a second run computes nothing: every cell comes from the cache
    assert main(argv + ["--no-figures"]) == 0
    assert "0 computed, 2 from cache" in capsys.readouterr().out
    assert [c.stat().st_mtime_ns for c in cells] == mtimes
    # a damaged cell is left out of --report-only and computed again; a damaged dataset.json is rebuilt
    next(c for c in cells if c.name.startswith("stats")).write_text("{}")
    (out / "data" / "office-wallhit" / "dataset.json").write_text('{"kind": "wallh')
    assert main(argv + ["--no-figures", "--report-only"]) == 0
    assert "1 cells (0 computed, 1 from cache)" in capsys.readouterr().out
    assert main(argv + ["--no-figures"]) == 0
    assert "2 cells (1 computed, 1 from cache)" in capsys.readouterr().out
    assert json.loads((out / "data" / "office-wallhit" / "dataset.json").read_text())["truth"] == meta["truth"]


def test_an_exact_method_name_selects_that_method_only_and_prefixes_select_families():
    methods = list(bench_detect.METHODS)
    assert detect_datasets.select(methods, ["latref"], "method") == ["latref"]
    assert detect_datasets.select(methods, ["latref-central"], "method") == ["latref-central"]
    names = detect_datasets.select(detect_datasets.dataset_names(), ["office", "raindrop"], "dataset")
    assert names == ["office-wallhit", "office-plastic", "office-raindrop", "office-softdrop", "office-frozen",
                     "office-frozen_noisy", "tlz-raindrop", "cups-raindrop", "yuki-raindrop", "sim-raindrop"]
    with pytest.raises(LatrefError):
        detect_datasets.select(methods, ["nope"], "method")


def test_draw_names_parse_and_select_every_draw_of_a_dataset():
    assert detect_datasets.split_name("office-raindrop-d2") == ("office", "raindrop", 2)
    assert detect_datasets.split_name("office-raindrop") == ("office", "raindrop", 0)
    assert detect_datasets.split_name("cups-natural") == ("cups", "natural", 0)
    names = detect_datasets.dataset_names(draws=3)
    assert names[:len(detect_datasets.dataset_names())] == detect_datasets.dataset_names()
    assert "tlz-wallhit-d2" in names and "cups-frozen-d1" in names
    assert not any((n.startswith("sim-") or "natural" in n) and "-d" in n for n in names)
    key = detect_datasets.base_name
    assert detect_datasets.select(names, ["office-raindrop"], "dataset", key=key) == \
        ["office-raindrop", "office-raindrop-d1", "office-raindrop-d2"]
    assert detect_datasets.select(names, ["office-raindrop-d2"], "dataset", key=key) == ["office-raindrop-d2"]
    assert detect_datasets.select(names, ["raindrop"], "dataset", key=key) == \
        ["office-raindrop", "tlz-raindrop", "cups-raindrop", "yuki-raindrop", "sim-raindrop", "office-raindrop-d1",
         "tlz-raindrop-d1", "cups-raindrop-d1", "yuki-raindrop-d1", "office-raindrop-d2", "tlz-raindrop-d2",
         "cups-raindrop-d2", "yuki-raindrop-d2"]


@needs_shared
def test_a_second_draw_reads_another_part_of_the_tub_with_other_looks_and_is_pooled(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["bench", "detect", "--profile", "tiny", "--out", str(out), "--methods", "latref", "gcl",
            "--datasets", "office-raindrop", "--draws", "2", "--seeds", "1", "--tubs", str(SHARED_TUBS),
            "--threads", "1", "--no-figures"]
    assert main(argv) == 0
    assert "4 computed" in capsys.readouterr().out
    d0, d1 = [json.loads((out / "data" / n / "dataset.json").read_text()) for n in ("office-raindrop",
                                                                                       "office-raindrop-d1")]
    assert d0["draw"] == 0 and d1["draw"] == 1 and d1["start"] == d0["start"] + d0["n"]
    assert [s["look"] for s in d0["stretches"]] != [s["look"] for s in d1["stretches"]]
    assert d0["truth"] != d1["truth"]
    table = (out / "table.md").read_text()
    pooled = table.split("## every draw pooled")[1].split("\n## ")[0]
    for method in ("latref", "gcl", "gcl-D"):                        # every compared method is pooled
        row = next(line for line in pooled.splitlines() if line.startswith("| office-raindrop | %s |" % method))
        assert row.split("|")[3].strip() == "2" and row.split("|")[4].strip() == "2"    # 2 draws, 2 runs
    assert "detection limit" in table and "| Raindrop |" in table
    # `latref bench redecide` re-decides the finished cells, the draws of a dataset pooled in one column
    assert main(["bench", "redecide", "--out", str(out), "--set", "pcc_z=0"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("|")]
    assert "office-raindrop (2)" in rows[0] and len(rows) == 4          # header, rule, default, pcc_z=0
    assert rows[2].startswith("| default |") and rows[3].startswith('| {"pcc_z": 0} |')
    # the research script score_choice.py refits the CAE per seed and puts each score in the PCC's place
    variants = load_script("docs/research/scripts/score_choice.py")
    argv = ["--out", str(out), "--epochs", "1", "--seeds", "2", "--datasets", "office-raindrop-d1",
            "--set", "signals=pcc,sharpness,brightness,static"]
    assert variants.main(argv) == 0
    captured = capsys.readouterr()
    assert captured.err.count("office-raindrop-d1 seed") == 2
    rows = {line.split("|")[1].strip(): line for line in captured.out.splitlines() if line.startswith("| ")}
    assert {"pcc", "none", "ssim", "patch8_min", "grad_pcc", "latent_rarity", "pcc, mean of the seeds",
            "pcc, pcc_z 5", 'pcc, {"signals": ["pcc", "sharpness", "brightness", "static"]}'} <= set(rows)
    assert "office-raindrop (2)" in rows["score"]                       # 1 draw x 2 seeds
    assert " 0.50 · " in rows["none"]                                   # no score: chance AUROC
    assert variants.main(argv) == 0 and "seed" not in capsys.readouterr().err   # cached, nothing refitted
    # the research script detection_margins.py: every signal's clean maximum, and the stretches caught or missed
    margins = load_script("docs/research/scripts/detection_margins.py")
    assert margins.main(["--out", str(out), "--no-full-tubs", "--scales", "0.5"]) == 0
    text = capsys.readouterr().out
    import re
    caught, missed = [int(v) for v in re.search(r"(\d+) stretches caught, (\d+) missed", text).groups()]
    assert caught + missed == sum(len(runs(json.loads((out / "data" / n / "dataset.json").read_text())
                                                        ["truth"])) for n in ("office-raindrop", "office-raindrop-d1"))
    assert all("| %s | " % m in text for m in bench_detect.default_decision_config().signals)
    assert text.count("missed: ") == missed
    cfg = margins.scaled(bench_detect.default_decision_config(), "sharpness", 0.5)
    base = bench_detect.default_decision_config()
    assert cfg.z_for("sharpness") == 0.5 * base.z_for("sharpness") and cfg.floor("sharpness") == 0.5 * base.floor("sharpness")
    assert cfg.z_for("static") == base.z_for("static") and cfg.short_z_for("sharpness") == 0.5 * base.short_z_for("sharpness")
    # the research script latent_size.py pools the default's newest cells per dataset, draws and seeds together
    pooled = load_script("docs/research/scripts/latent_size.py").pooled_cells(out)
    assert set(pooled) == {"office-raindrop"} and pooled["office-raindrop"][2] == 2
    # the research script rules_redecide.py re-decides with the rules as latref clean does: the default
    # gives each cell's own flags (it says where not), and a setting changes them
    rules = load_script("docs/research/scripts/rules_redecide.py")
    assert rules.main([str(out), "--set", "judged_share=1.0", "stuck_share=0.9"]) == 0
    text = capsys.readouterr().out
    assert "other than its cell" not in text and text.count("  raindrop ") == 3
    assert text.split("\n")[0] == "default" and "stuck_share=0.9" in text
    # benchmarks/injected_targets.py pools the newest cell of this bench per dataset: a cell an older
    # bench left in the same --out (other records, no indexes) is not read
    targets = load_script("benchmarks/injected_targets.py")
    assert targets.summary(out) == 0
    table = capsys.readouterr().out
    stale = json.loads(next((out / "cells" / "office-raindrop").glob("latref-*-s0.json")).read_text())
    stale.update(bench_version=1, curves={"latref": dict(stale["curves"]["latref"], flagged=[0, 1, 2])})
    del stale["curves"]["latref"]["indexes"]
    (out / "cells" / "office-raindrop" / "latref-00000000-s0.json").write_text(json.dumps(stale))
    assert targets.summary(out) == 0 and capsys.readouterr().out == table
    assert "| raindrop | 2 |" in table


@needs_shared
def test_a_profile_can_train_longer_on_another_profiles_very_datasets(tmp_path):
    """`--profile long` draws the quick profile's datasets, so its cells compare with quick's frame for frame."""
    assert detect_datasets.PROFILES["long"].data == "quick"
    assert detect_datasets.PROFILES["long"].epochs("wallhit") > detect_datasets.PROFILES["quick"].epochs("wallhit")
    tiny = detect_datasets.PROFILES["tiny"]
    longer = detect_datasets.Profile("tiny-long", tiny.n_clean, tiny.n_corrupt, 3, 3, tiny.start, tiny.natural_count,
                                  data="tiny")
    own = detect_datasets.Profile("other", tiny.n_clean, tiny.n_corrupt, 3, 3, tiny.start, tiny.natural_count)
    built = [detect_datasets.build_dataset("office-wallhit", prof, tmp_path / prof.name, SHARED_TUBS)
             for prof in (tiny, longer, own)]
    meta = [json.loads((tmp_path / prof.name / "data" / "office-wallhit" / "dataset.json").read_text())
            for prof in (tiny, longer, own)]
    assert built[0].truth.tolist() == built[1].truth.tolist() and meta[0]["stretches"] == meta[1]["stretches"]
    assert meta[0]["stretches"] != meta[2]["stretches"]                # a profile of its own draws its own
    assert bench_detect.cell_key(built[1], "ablation", 0, longer)[1] == 3


@needs_shared
def test_natural_datasets_are_judged_on_the_labelled_events_of_their_tub(tmp_path, capsys):
    """cups-natural (tiny: cups records 2000-2399) and yuki-natural carry tests/data/events mapped onto the copy."""
    from donkey_latref.events import Event
    tiny = detect_datasets.PROFILES["tiny"]
    out = tmp_path / "bench"
    cups = detect_datasets.build_dataset("cups-natural", tiny, out, SHARED_TUBS)
    assert detect_datasets.dataset_events(cups) == [
        Event(0, 370, "frozen", "label", "one byte-identical image while the owner steers and throttles"),
        Event(0, 154, "deleted", "owner", "soft-deleted by the owner (168 records)"),
        Event(396, 399, "crash", "label", "into the cups at the wall, reversing (the owner erased what follows)")]
    yuki = detect_datasets.build_dataset("yuki-natural", tiny, out, SHARED_TUBS)
    assert [(e.first, e.last, e.kind) for e in detect_datasets.dataset_events(yuki)] == \
        [(112, 147, "clean"), (311, 339, "clean")]
    office = detect_datasets.build_dataset("office-plastic", tiny, out, SHARED_TUBS)
    kinds = {e.kind for e in detect_datasets.dataset_events(office)}
    assert kinds == {"plastic"}          # office's clean scenes lie outside records 2000-2399
    argv = ["bench", "detect", "--profile", "tiny", "--out", str(out), "--methods", "stats", "--datasets",
            "cups-natural", "yuki-natural", "--seeds", "1", "--tubs", str(SHARED_TUBS), "--no-figures"]
    assert main(argv) == 0
    cell = json.loads(next((out / "cells" / "cups-natural").glob("stats-*.json")).read_text())
    m = cell["variants"]["stat:brightness"]
    assert m["n_events"] == 3 and set(m["events"]["per_kind"]) == {"deleted", "frozen", "crash"}
    table = (out / "table.md").read_text()
    assert "## cups-natural (labelled natural events" in table and "## yuki-natural" in table
    row = next(line for line in table.split("## yuki-natural")[1].splitlines() if "brightness" in line)
    assert "clean touched" in row and "– (none)" in row


@needs_shared
def test_an_injected_copy_keeps_the_owners_erased_runs_apart(tmp_path):
    """cups' live records 2000-2399 span runs its owner erased: the copy keeps them, deleted, so the
    two sides of an erased run are two segments as in the real tub, and every method judges the live
    records only (a copy of live records alone joined them into one drive: a false cut in the view)."""
    from donkey_latref.offline.tubs import open_tub, segments
    tiny = detect_datasets.PROFILES["tiny"]
    out = tmp_path / "bench"
    ds = detect_datasets.build_dataset("cups-wallhit", tiny, out, SHARED_TUBS)
    src, copy = open_tub(SHARED_TUBS / "cl3m3nt_cups_home"), open_tub(ds.tub)
    src_idx = np.asarray(ds.info["source_indexes"])
    assert int(copy.live.sum()) == 400 < len(copy) == len(ds.truth) == len(src_idx)
    assert np.array_equal(~copy.live, np.isin(src_idx, list(src.deleted)))       # the owner's very records
    assert np.array_equal(np.flatnonzero(~copy.live), ds.info["deleted"])
    assert len(segments(copy.indexes[copy.live])) == len(segments(src.indexes[np.isin(src.indexes, src_idx)
                                                                            & src.live])) > 1
    assert not ds.truth[~copy.live].any() and ds.truth.sum() == round(400 / 11.0)
    # each stretch lies in one stretch of recording (the injected profile's second cups draw would
    # put a crash across two erased runs)
    wide = detect_datasets.build_dataset("cups-wallhit-d1", detect_datasets.PROFILES["injected"], out, SHARED_TUBS)
    wide_live = open_tub(wide.tub).live
    assert (~wide_live).sum() > 1000
    for d in (ds, wide):
        for a, b in runs(d.truth):
            assert wide_live[a - 1:b + 1].all() if d is wide else copy.live[a - 1:b + 1].all()
    events = [e for e in detect_datasets.dataset_events(ds) if e.kind == "wallhit"]
    assert len(events) == len(ds.info["stretches"])           # one event per stretch, over live records
    assert main(["bench", "detect", "--profile", "tiny", "--out", str(out), "--methods", "stats", "paper",
                 "--datasets", "cups-wallhit", "--seeds", "1", "--tubs", str(SHARED_TUBS), "--no-figures",
                 "--threads", "1"]) == 0
    cell = json.loads(next((out / "cells" / "cups-wallhit").glob("stats-*.json")).read_text())
    m = cell["variants"]["stat:brightness"]
    assert m["n"] == 400 and m["n_corrupt"] == ds.truth.sum()
    assert m["events"]["per_kind"]["wallhit"]["n_events"] == len(events)
    # the CAE methods judge the 400 live frames too, and their latent snapshots sample those frames
    paper = json.loads(next((out / "cells" / "cups-wallhit").glob("paper-*.json")).read_text())
    assert paper["variants"]["paper"]["n"] == 400 and len(paper["curves"]["paper"]["indexes"]) == 400
    snaps = np.load(next((out / "cells" / "cups-wallhit").glob("*.npz")))
    assert snaps["sample"].max() < 400 and snaps["truth"].sum() > 0
    # a dataset an older bench built is built again, not judged with its joined copy
    meta = json.loads((out / "data" / "cups-wallhit" / "dataset.json").read_text())
    meta["bench_version"] = 1
    (out / "data" / "cups-wallhit" / "dataset.json").write_text(json.dumps(meta))
    again = detect_datasets.build_dataset("cups-wallhit", tiny, out, SHARED_TUBS)
    assert again.info["bench_version"] == detect_datasets.BENCH_VERSION and again.truth.tolist() == ds.truth.tolist()


@pytest.mark.parametrize("profile,family", [("heldout", "HELDOUT"), ("heldout_b", "HELDOUT_B"),
                                            ("heldout_c", "HELDOUT_C"), ("heldout_d", "HELDOUT_D"),
                                            ("heldout_e", "HELDOUT_E"), ("heldout_f", "HELDOUT_F"),
                                            ("heldout_g", "HELDOUT_G")])
def test_the_heldout_profile_draws_the_kinds_written_apart_on_the_real_tubs_only(profile, family):
    prof = detect_datasets.PROFILES[profile]
    assert prof.kinds == getattr(detect_datasets, family) and not set(prof.kinds) & set(detect_datasets.INJECTED)
    families = detect_datasets.WRITTEN_APART
    assert len(families) == 7 and sum(len(f) for f in families) == len(set().union(*families))   # none in two
    names = detect_datasets.dataset_names(draws=2, kinds=prof.kinds)
    assert len(names) == 2 * len(detect_datasets.REAL_TUB_KEYS) * len(prof.kinds)
    assert {detect_datasets.split_name(n)[1] for n in names} == set(prof.kinds)
    assert not any(n.startswith("sim-") or "natural" in n for n in names) and "yuki-%s-d1" % prof.kinds[-1] in names
    design = detect_datasets.dataset_names()                 # the design grid, as it was: no held-out kind in it
    assert len(design) == len(detect_datasets.REAL_TUB_KEYS) * len(detect_datasets.INJECTED) + \
        len(detect_datasets.NATURAL_KEYS) + len(detect_datasets.CORRUPTIONS)
    assert not {detect_datasets.split_name(n)[1] for n in design} & set(prof.kinds)


def test_every_injected_kind_has_a_report_label():
    """The report tabulates each kind under its label: a kind added to a family without one would
    stop the table with a KeyError after a long run."""
    assert set(detect_datasets.ALL_INJECTED) <= set(detect_report.LABELS)
    assert len({detect_report.LABELS[k] for k in detect_datasets.ALL_INJECTED}) == len(detect_datasets.ALL_INJECTED)


def test_every_profile_is_a_choice_of_the_bench_command(capsys):
    """The CLI lists its profiles without importing the bench (``latref --help`` stays instant): the
    list must be the bench's own."""
    from donkey_latref.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices["bench"]
    detect = next(a for a in sub._actions if a.dest == "bench_command").choices["detect"]
    choices = next(a for a in detect._actions if a.dest == "profile").choices
    assert set(choices) == set(detect_datasets.PROFILES)


@needs_shared
@pytest.mark.parametrize("family,kind,look,label", [
    ("HELDOUT", "smudge", "SmudgeCorruption(", "Smudge (held out) R"),
    ("HELDOUT_B", "softdrops_b", "SoftDropsB(", "Soft drops (held out, B) R"),
    ("HELDOUT_C", "blank_c", "BlankC(", "Blank camera (held out, C) R"),
    ("HELDOUT_D", "bands_d", "HeldoutGlitchD(kind='bands_d'", "Interference bands (held out, D) R"),
    ("HELDOUT_E", "isp_e", "HeldoutFaultE(kind='isp_e'", "Image processor fault (held out, E) R")])
def test_a_heldout_dataset_changes_its_stretch_alone_and_the_bench_reports_it(tmp_path, capsys, monkeypatch,
                                                                            family, kind, look, label):
    """A held-out kind (of any family written apart) is injected in one stretch, its look recorded, and
    tabulated under its own label, on real office frames with the tiny profile's sizes."""
    import cv2
    tiny = detect_datasets.PROFILES["tiny"]
    prof = detect_datasets.Profile("tiny-heldout", tiny.n_clean, tiny.n_corrupt, 1, 1, tiny.start,
                                   tiny.natural_count, kinds=getattr(detect_datasets, family))
    monkeypatch.setitem(detect_datasets.PROFILES, prof.name, prof)
    out = tmp_path / "bench"
    name = "office-" + kind
    bench_detect.run(profile=prof.name, out=out, methods=["latref"], datasets=[name], seeds=1,
                     tubs_root=SHARED_TUBS, threads=1, figures=False)
    meta = json.loads((out / "data" / name / "dataset.json").read_text())
    truth = np.asarray(meta["truth"], bool)
    assert meta["kind"] == kind and len(meta["stretches"]) == len(runs(truth)) == 1
    assert meta["stretches"][0]["look"].startswith(look)
    src = SHARED_TUBS / detect_datasets.TUBS["office"] / "images"
    copy = out / "data" / name / "tub" / "images"

    def change(k):          # the copy's frame k against its source frame (both decoded)
        a = cv2.imread(str(copy / ("%d_cam_image_array_.jpg" % k))).astype(np.float32)
        b = cv2.imread(str(src / ("%d_cam_image_array_.jpg" % meta["source_indexes"][k]))).astype(np.float32)
        return float(np.abs(a - b).mean())
    inside = [change(k) for k in np.flatnonzero(truth)[::8]]
    outside = [change(k) for k in np.flatnonzero(~truth)[::40]]
    assert min(inside) > 3 * max(outside)
    table = (out / "table.md").read_text()
    assert label in table and "paper's Table II" not in table     # none of its corruptions here
    # `latref bench redecide` re-decides a held-out run too
    capsys.readouterr()
    assert main(["bench", "redecide", "--out", str(out), "--set", "pcc_z=0"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("|")]
    assert name in rows[0] and rows[2].startswith("| default |")


def test_a_default_cell_is_keyed_by_how_the_rules_compute_their_inputs(monkeypatch):
    """A change to the rules' code that moves no constant (the torn-frame test's band count) bumps
    ``driving.RULES_VERSION``: the default's cells are computed again, a PCC-only method's are not."""
    from donkey_latref.onboard import driving
    before = {m: bench_detect.method_config(m, 5, 0) for m in ("latref", "ablation")}
    monkeypatch.setattr(driving, "RULES_VERSION", driving.RULES_VERSION + 1)
    assert bench_detect.method_config("latref", 5, 0) != before["latref"]
    assert bench_detect.method_config("ablation", 5, 0) == before["ablation"]
