"""`latref bench drive`: the paper's Table III - does cleaning the tub make the learned pilot drive better?

For each corruption type (the paper's collision, plastic, raindrop; and the two that
carry wrong actions: a frozen camera, a late-reacting driver) one simulated session is
recorded (clean driving with the paper's 10:1 share of corrupted stretches), then
behaviour-cloning pilots (the paper's Table I controller) are trained on

* ``h``             all live records (what `latref train-pilot` sees without cleaning),
* ``h_hat_clean``   the records `latref clean` (its defaults, the profile's epochs)
                    did not flag - ``TubResult.anomaly != 1``,
* ``h_clean``       the oracle: the records the simulator's ``truth.csv`` labels clean
                    (a wall hit's forward recovery is clean: it is a good demonstration),
* ``h_clean_norec`` wall hits only: the oracle without those recovery frames (the
                    reading that labels the whole crash), so the recovery data is measured,

each with the same seeds (a seed fixes the initial weights and the batch order, so two
pilots of one seed are a pair), exported to ONNX and driven through the onboard
``OnnxPilot`` in the same simulated world for K laps from a fixed set of start poses
(:mod:`donkey_latref.evaluation.drive`). Every finished cell is a JSON file under
``OUT/cells/``; a re-run skips cells whose settings did not change (resumable), and the
grid runs seed by seed, so a run cut off anywhere leaves every column with the same seeds.
The table (``OUT/table3.md``) gives per pilot and corruption the mean over seeds of the
CTE mean with its 95% interval, the paired test of filtered vs all data
(:mod:`donkey_latref.evaluation.power`), frames trained on and off-track events;
``OUT/trajectories_*.png`` shows one run of each pilot.
"""
import hashlib
import json
import logging
import os
import shutil
import time

import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import read_json_object

logger = logging.getLogger(__name__)

#: what a finished cell.json holds; one without them is an interrupted or damaged write
CELL_KEYS = {"key", "spec", "summary", "runs"}

CORRUPTIONS = ("collision", "plastic", "raindrop", "frozen", "lag")
PILOTS = ("h_hat_clean", "h", "h_clean", "h_clean_norec")
#: the pilots each session trains (only a wall hit has recovery frames to leave out)
SESSION_PILOTS = {c: PILOTS if c == "collision" else PILOTS[:3] for c in CORRUPTIONS}
LABELS = {"h_hat_clean": "h_hat_clean (filtered by latref clean)", "h": "h (all data)",
          "h_clean": "h_clean (oracle: truth clean frames)",
          "h_clean_norec": "h_clean minus the crash recoveries"}

# The paper: 16,000 + 1,600 frames per session, Table I controller, Adam 5e-5, batch 512,
# 100 epochs, camera 160x120. "quick" keeps the method and shrinks everything to fit 2 CPU
# cores: with 2,200 frames a batch of 512 gives 4 updates per epoch, so it trains with
# batch 64 at lr 1e-3 (about the same number of updates as the paper's ~3,400 needs far more
# epochs otherwise) at 80x60 input. Epochs and seeds follow the power analysis of docs/table3.md:
# at 12 epochs the all-data pilot's mean CTE spread by 45% between training seeds, at 24 by 8-30%;
# the paired differences of the grid need 11-13 seeds for a 25% difference at 80% power, and
# quick's 16 resolve 16-23% on the grid itself (12 resolved 26-27% on wall hits and a frozen camera).
PROFILES = {
    "tiny": {"frames": 900, "ratio": 1 / 11.0, "clean_epochs": 3, "width": 80, "height": 60, "epochs": 4,
             "batch_size": 64, "lr": 1e-3, "seeds": 1, "laps": 1, "starts": 1, "throttle": 0.30},
    "quick": {"frames": 2200, "ratio": 1 / 11.0, "clean_epochs": 6, "width": 80, "height": 60, "epochs": 24,
              "batch_size": 64, "lr": 1e-3, "seeds": 16, "laps": 1, "starts": 2, "throttle": 0.30},
    "paper": {"frames": 17600, "ratio": 1 / 11.0, "clean_epochs": None, "width": 160, "height": 120,
              "epochs": 100, "batch_size": 512, "lr": 5e-5, "seeds": 12, "laps": 3, "starts": 3, "throttle": 0.30},
}
LAYOUT, WORLD_SEED = "bean", 0
PAPER = {"h_hat_clean": {"collision": (0.102, 0.065), "raindrop": (0.089, 0.081), "plastic": (0.072, 0.052)},
         "h": {"collision": (0.130, 0.110), "raindrop": (0.135, 0.128), "plastic": (0.117, 0.093)},
         "h_clean": (0.063, 0.054)}


def _key(d):
    return hashlib.sha1(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:10]


def _save_json(path, obj):
    tmp = str(path) + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=1, default=float)
    os.replace(tmp, str(path))


# -- data ----------------------------------------------------------------------------
def session(out, corruption, plan, log=print):
    """Record (once) the corruption's session; returns the tub path."""
    from donkey_latref.evaluation.sim.recorder import record_session
    from donkey_latref.evaluation.sim.recorder import RECORDING_VERSION
    tub = os.path.join(str(out), "datasets", corruption)
    spec = {"frames": plan["frames"], "ratio": plan["ratio"], "layout": LAYOUT, "seed": WORLD_SEED,
            "corruption": corruption, "recording": RECORDING_VERSION}
    marker = os.path.join(tub, "latref", "bench_session.json")
    if os.path.exists(marker) and read_json_object(marker) == spec:     # a damaged one: recorded again
        return tub
    log("recording %s session: %d frames" % (corruption, plan["frames"]))
    record_session(tub, plan["frames"], corruption, plan["ratio"], WORLD_SEED, layout=LAYOUT, overwrite=True)
    _save_json(marker, spec)
    return tub


def filtered_flags(tub, plan, log=print):
    """{_index: anomaly} from `latref clean` with its defaults (epochs from the profile); cached."""
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.training import TrainConfig
    path = os.path.join(tub, "latref", "bench_clean.json")
    train = TrainConfig() if plan["clean_epochs"] is None else TrainConfig(epochs=plan["clean_epochs"])
    det = LatrefDetector(train=train)
    # the detector's whole recipe: when `latref clean`'s defaults change, the flags (and so the
    # h_hat_clean cells, whose key holds the kept _index set) are recomputed
    recipe = {"cae": _plain(det.cae), "train": _plain(det.train), "thresholds": _plain(det.decision_config)}
    spec = {"clean_epochs": plan["clean_epochs"], "detector": recipe,
            "session": read_json_object(os.path.join(tub, "latref", "bench_session.json"))}
    d = read_json_object(path) if os.path.exists(path) else None
    if d is not None and d.get("spec") == spec:
        try:
            return {int(k): int(v) for k, v in d["anomaly"].items()}, dict(d["metrics"])
        except (KeyError, TypeError, ValueError, AttributeError):
            logger.warning("%s is damaged; cleaning again", path)
    log("latref clean on %s (%s epochs)" % (tub, plan["clean_epochs"] or "default"))
    t0 = time.time()
    _, results = pipeline.clean([tub], det, progress=False)
    r = results[0]
    flags = {int(i): int(a) for i, a in zip(r.indexes, r.anomaly)}
    from donkey_latref.evaluation.sim.recorder import read_truth
    truth = read_truth(tub)
    lab = dict(zip(truth["_index"].astype(int), truth["label"].astype(int)))
    flagged = np.array([flags.get(i, 0) == 1 for i in lab])
    bad = np.array(list(lab.values())) == 1
    tp = int((flagged & bad).sum())
    metrics = {"recall": tp / max(1, int(bad.sum())), "precision": tp / max(1, int(flagged.sum())),
               "flagged": int(flagged.sum()), "corrupted": int(bad.sum()), "seconds": round(time.time() - t0, 1)}
    _save_json(path, {"spec": spec, "anomaly": {str(k): v for k, v in flags.items()}, "metrics": metrics})
    return flags, metrics


def _plain(cfg):
    """A config object as JSON-ready data (dataclass fields, else its public attributes)."""
    import dataclasses
    if dataclasses.is_dataclass(cfg):
        return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))
    return {k: str(v) for k, v in sorted(vars(cfg).items()) if not k.startswith("_")}


def pilot_data(tub, plan, which, flags):
    """PilotData of the tub's live records, subset for pilot ``which``."""
    from donkey_latref.contract import FrameContract
    from donkey_latref.evaluation.sim.recorder import read_truth
    from donkey_latref.offline.frame_cache import build_or_load
    from donkey_latref.offline.pilot_training import PilotData
    from donkey_latref.offline.tubs import open_tub
    from donkey_latref.sidecar import sidecar_dir
    index = open_tub(tub)
    cache = build_or_load(index, FrameContract(plan["width"], plan["height"]), sidecar_dir(index.path), progress=False)
    keep = index.live & cache.valid & np.isfinite(index.angles) & np.isfinite(index.throttles)
    if which == "h_hat_clean":
        keep &= np.array([flags.get(int(i), 0) != 1 for i in index.indexes])
    elif which in ("h_clean", "h_clean_norec"):
        truth = read_truth(tub)
        clean = (truth["label"] == 0) & ((truth["phase"] != "recover") if which == "h_clean_norec" else True)
        lab = dict(zip(truth["_index"].astype(int), clean))
        keep &= np.array([bool(lab.get(int(i), False)) for i in index.indexes])
    elif which != "h":
        raise LatrefError("unknown pilot %r" % which)
    pos = np.flatnonzero(keep)
    kept = hashlib.sha1(np.ascontiguousarray(index.indexes[pos], dtype=np.int64).tobytes()).hexdigest()[:12]
    return PilotData(np.asarray(cache.frames[pos]), index.angles[pos].astype(np.float32),
                     index.throttles[pos].astype(np.float32), [{"tub": tub, "used": int(len(pos)), "kept": kept}])


# -- one cell ----------------------------------------------------------------------------
def run_cell(out, corruption, which, seed, plan, data, world=None, threads=1, session_spec=None):
    """Train, export, drive one pilot; returns the cell dict (cached under OUT/cells)."""
    from donkey_latref.evaluation.drive import drive
    from donkey_latref.offline.pilot_training import PilotConfig, export_pilot, train_pilot
    from donkey_latref.onboard.pilot import OnnxPilot
    cfg = PilotConfig.paper(width=plan["width"], height=plan["height"], epochs=plan["epochs"],
                            batch_size=plan["batch_size"], lr=plan["lr"], seed=seed, threads=threads,
                            val_fraction=0.0)
    spec = {"corruption": corruption, "pilot": which, "seed": seed, "pilot_cfg": cfg.to_dict(),
            "frames": int(len(data.frames)), "kept": data.per_tub[0].get("kept") if data.per_tub else None,
            "laps": plan["laps"], "starts": plan["starts"],
            "throttle": plan["throttle"], "session": session_spec or plan["frames"], "layout": LAYOUT}
    d = os.path.join(str(out), "cells", corruption, which, "seed%d" % seed)
    path = os.path.join(d, "cell.json")
    if os.path.exists(path):
        c = read_json_object(path)
        if c is None or not CELL_KEYS <= set(c):
            logger.warning("cell %s is damaged; computing it again", path)
        elif c.get("key") == _key(spec):
            c["cached"] = True
            return c
    os.makedirs(d, exist_ok=True)
    twin = _twin(out, spec)
    if twin is not None:          # the same frames and seed as another pilot's (nothing flagged): the same pilot
        for name in ("pilot.onnx", "xy_run0.npy"):
            if os.path.exists(os.path.join(twin[0], name)):
                shutil.copy(os.path.join(twin[0], name), os.path.join(d, name))
        cell = dict(twin[1], key=_key(spec), spec=spec, same_as=twin[1]["spec"]["pilot"], cached=False)
        _save_json(path, cell)
        return cell
    t0 = time.time()
    model, history = train_pilot(data, cfg, progress=False)
    t_train = time.time() - t0
    onnx = export_pilot(model, cfg, os.path.join(d, "pilot.onnx"), history)
    pilot = OnnxPilot(str(onnx), threads=1, fixed_throttle=plan["throttle"])
    t1 = time.time()
    res = drive(pilot, layout=LAYOUT, seed=WORLD_SEED, laps=plan["laps"], starts=plan["starts"], world=world,
                start_seed=seed, max_lap_s=plan.get("max_lap_s"))
    np.save(os.path.join(d, "xy_run0.npy"), res.runs[0].xy.astype(np.float32))
    cell = {"key": _key(spec), "spec": spec, "summary": res.summary(), "runs": [r.to_dict() for r in res.runs],
            "train_mse": history[-1]["train_mse"], "train_s": round(t_train, 1),
            "drive_s": round(time.time() - t1, 1), "cached": False}
    _save_json(path, cell)
    return cell


def _data_key(spec):
    return _key({k: v for k, v in spec.items() if k != "pilot"})


def _twin(out, spec):
    """(folder, cell) of a finished cell of another pilot trained on exactly the same records with
    the same seed and settings (e.g. h_hat_clean where latref flagged nothing is h), else None."""
    root = os.path.join(str(out), "cells", spec["corruption"])
    want = _data_key(spec)
    for pilot in PILOTS:
        d = os.path.join(root, pilot, "seed%d" % spec["seed"])
        c = read_json_object(os.path.join(d, "cell.json")) if pilot != spec["pilot"] and \
            os.path.exists(os.path.join(d, "cell.json")) else None
        if c is not None and CELL_KEYS <= set(c) and isinstance(c.get("spec"), dict) and \
                c["key"] == _key(c["spec"]) and _data_key(c["spec"]) == want:
            return d, c
    return None


# -- the grid ----------------------------------------------------------------------------
def run(profile="quick", out=None, corruptions=None, pilots=None, seeds=None, threads=1, report_only=False,
        log=print):
    """Run/resume the grid; returns (cells, table path)."""
    import torch
    if profile not in PROFILES:
        raise LatrefError("unknown profile %r; choose one of %s" % (profile, ", ".join(PROFILES)))
    plan = dict(PROFILES[profile])
    if seeds is not None:
        if seeds < 1:
            raise LatrefError("--seeds must be >= 1")
        plan["seeds"] = int(seeds)
    corruptions = list(dict.fromkeys(corruptions or CORRUPTIONS))    # one of each: a name twice is one cell
    pilots = list(dict.fromkeys(pilots or PILOTS))
    for c in corruptions:
        if c not in CORRUPTIONS:
            raise LatrefError("unknown corruption %r; choose from %s" % (c, ", ".join(CORRUPTIONS)))
    for p in pilots:
        if p not in PILOTS:
            raise LatrefError("unknown pilot %r; choose from %s" % (p, ", ".join(PILOTS)))
    out = out or os.path.join("latref-bench", "drive-%s" % profile)
    if not report_only:
        os.makedirs(out, exist_ok=True)
    if threads:
        torch.set_num_threads(int(threads))
    detection = {}
    if not report_only:
        from donkey_latref.evaluation.sim.world import World
        world = World(LAYOUT, WORLD_SEED)
        tubs, flags = {}, {}
        for c in corruptions:
            tubs[c] = session(out, c, plan, log)
            flags[c], detection[c] = filtered_flags(tubs[c], plan, log) if "h_hat_clean" in pilots else ({}, None)
        for seed in range(plan["seeds"]):          # seed by seed: a run cut off leaves balanced columns
            for c in corruptions:
                spec = read_json_object(os.path.join(tubs[c], "latref", "bench_session.json"))
                for which in [p for p in pilots if p in SESSION_PILOTS[c]]:
                    data = pilot_data(tubs[c], plan, which, flags[c])
                    cell = run_cell(out, c, which, seed, plan, data, world=world, threads=threads, session_spec=spec)
                    s = cell["summary"]
                    log("%-9s %-13s seed %d: %d frames, CTE %.3f +- %.3f m, %d/%d laps, %d off-track%s"
                        % (c, which, seed, cell["spec"]["frames"], s["cte_mean"], s["cte_std"], s["laps_completed"],
                           s["laps_asked"], s["off_track_events"], " (cached)" if cell.get("cached") else
                           " (train %.0f s, drive %.0f s)" % (cell["train_s"], cell["drive_s"])))
    for c in corruptions:
        p = os.path.join(out, "datasets", c, "latref", "bench_clean.json")
        got = read_json_object(p) if os.path.exists(p) else None
        if got is not None and isinstance(got.get("metrics"), dict):
            detection[c] = got["metrics"]
    # the table holds every finished cell on disk: a run over some corruptions or more seeds adds to it
    cells = [c for c in _read_cells(out) if c["spec"]["corruption"] in corruptions and c["spec"]["pilot"] in pilots
             and c["spec"]["seed"] < plan["seeds"]]
    table = write_table(out, cells, detection, profile, plan)
    try:
        plot(out, cells)
    except Exception as exc:      # a figure is not worth losing the table for
        logger.warning("trajectory plot failed: %s", exc)
    return cells, table


def _read_cells(out):
    """Every finished cell under ``out``; a damaged one is skipped with a warning (an interrupted
    write), and none at all is an error, as for `bench detect --report-only`."""
    cells = []
    for root, _, files in os.walk(os.path.join(str(out), "cells")):
        if "cell.json" in files:
            path = os.path.join(root, "cell.json")
            cell = read_json_object(path)
            if cell is None or not CELL_KEYS <= set(cell):
                logger.warning("skipping damaged cell %s", path)
                continue
            cell["cached"] = True
            cells.append(cell)
    if not cells:
        raise LatrefError("no finished cells under %s; run `latref bench drive` without --report-only first" % out)
    return cells


def aggregate(cells):
    """{(corruption, pilot): stats over seeds} (``per_seed``: {seed: mean |CTE|})."""
    from donkey_latref.evaluation.power import interval
    groups = {}
    for c in cells:
        groups.setdefault((c["spec"]["corruption"], c["spec"]["pilot"]), []).append(c)
    out = {}
    for k, cs in groups.items():
        cs = sorted(cs, key=lambda c: c["spec"]["seed"])
        mu = np.array([c["summary"]["cte_mean"] for c in cs])
        sd = np.array([c["summary"]["cte_std"] for c in cs])
        mean, half = interval(mu)
        out[k] = {"n": len(cs), "mu": mean, "mu_half": half,
                  "mu_spread": float(mu.std(ddof=1)) if len(cs) > 1 else 0.0,
                  "mu_min": float(mu.min()), "mu_max": float(mu.max()), "sigma": float(sd.mean()),
                  "per_seed": {int(c["spec"]["seed"]): float(c["summary"]["cte_mean"]) for c in cs},
                  "laps": int(sum(c["summary"]["laps_completed"] for c in cs)),
                  "clean_laps": (int(sum(c["summary"]["clean_laps"] for c in cs))
                                 if all("clean_laps" in c["summary"] for c in cs) else None),
                  "laps_asked": int(sum(c["summary"]["laps_asked"] for c in cs)),
                  "off_track": int(sum(c["summary"]["off_track_events"] for c in cs)),
                  "resets": int(sum(c["summary"]["resets"] for c in cs)),
                  "frames_trained": int(cs[0]["spec"]["frames"])}
    return out


#: the paired comparisons in the table: (pilot, against, what it answers)
COMPARISONS = (("h_hat_clean", "h", "filtered vs all data"), ("h_clean", "h", "oracle vs all data"),
               ("h_clean_norec", "h_clean", "oracle without vs with the recoveries"))


def comparisons(agg):
    """{(corruption, pilot, against): paired stats over the seeds both have}."""
    from donkey_latref.evaluation.power import paired
    out = {}
    for (c, p), a in agg.items():
        for pilot, against, _ in COMPARISONS:
            b = agg.get((c, against))
            if p == pilot and b:
                seeds = sorted(set(a["per_seed"]) & set(b["per_seed"]))
                if len(seeds) > 1:
                    out[(c, pilot, against)] = paired([a["per_seed"][s] for s in seeds],
                                                      [b["per_seed"][s] for s in seeds])
    return out


def write_table(out, cells, detection, profile, plan):
    agg = aggregate(cells)
    cols = [p for p in PILOTS if any(k[1] == p for k in agg)]
    rows = [c for c in CORRUPTIONS if any(k[0] == c for k in agg)]
    lines = ["# Table III (simulator, profile `%s`)" % profile, "",
             "Mean |CTE| in metres over the seeds (each seed: one pilot's mean over all its frames) with the 95%% "
             "t interval, (n seeds). Sessions: %d frames, 10:1; pilots: Table I, %dx%d, %d epochs, batch %d, lr %g; "
             "%d lap(s) x %d start(s) per seed, throttle %.2f."
             % (plan["frames"], plan["width"], plan["height"], plan["epochs"], plan["batch_size"], plan["lr"],
                plan["laps"], plan["starts"], plan["throttle"]), "",
             "| session | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for c in rows:
        cell = []
        for p in cols:
            a = agg.get((c, p))
            cell.append("%.3f +- %.3f (%d)" % (a["mu"], a["mu_half"], a["n"]) if a else "")
        lines.append("| %s | %s |" % (c, " | ".join(cell)))
    lines += ["", "Frames trained on / off-track events / laps completed of laps asked (all seeds):", "",
              "| session | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for c in rows:
        cell = []
        for p in cols:
            a = agg.get((c, p))
            cell.append("%d / %d / %d of %d" % (a["frames_trained"], a["off_track"], a["laps"], a["laps_asked"])
                        if a else "")
        lines.append("| %s | %s |" % (c, " | ".join(cell)))
    comp = comparisons(agg)
    lines += ["", "Paired over seeds (two-sided paired t-test); change = mean difference / the second pilot's mean, "
              "with its 95% interval; resolves = the difference these seeds find with 80% power at alpha 0.05:", "",
              "| session | comparison | change | p | resolves | paper |", "|---|---|---|---|---|---|"]
    for c in rows:
        for pilot, against, what in COMPARISONS:
            r = comp.get((c, pilot, against))
            if r and not r["sd_diff"] and not r["diff"]:
                lines.append("| %s | %s (%s / %s) | the same pilot: nothing flagged | | | |" % (c, what, pilot, against))
            elif r:
                ref = PAPER["h_hat_clean"].get(c, (None,))[0] if pilot == "h_hat_clean" else None
                paper = "%+.0f%%" % (100 * (ref / PAPER["h"][c][0] - 1)) if ref else ""
                lines.append("| %s | %s (%s / %s) | %+.0f%% +- %.0f%% | %.2f | %.0f%% | %s |" % (
                    c, what, pilot, against, 100 * r["rel"], 100 * r["rel_half"], r["p"], 100 * r["resolves_rel"],
                    paper))
    if detection:
        lines += ["", "`latref clean` on each session (vs truth.csv): " + "; ".join(
            "%s recall %.3f precision %.3f (%d flagged, %d corrupted)" % (c, m["recall"], m["precision"], m["flagged"],
                                                                         m["corrupted"])
            for c, m in detection.items() if m)]
    path = os.path.join(str(out), "table3.md")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    _save_json(os.path.join(str(out), "table3.json"),
               {"pilots": {"%s/%s" % k: v for k, v in agg.items()},
                "paired": {"%s/%s/%s" % k: v for k, v in comp.items()}})
    return path


def plot(out, cells):
    """trajectories_CORRUPTION.png: seed 0, first run of each pilot."""
    from donkey_latref.evaluation.drive import plot_trajectories
    from donkey_latref.evaluation.sim.track import Track
    track = Track(LAYOUT, WORLD_SEED)
    paths = []
    for c in CORRUPTIONS:
        trajs = {}
        for cell in cells:
            sp = cell["spec"]
            if sp["corruption"] == c and sp["seed"] == 0:
                f = os.path.join(str(out), "cells", c, sp["pilot"], "seed0", "xy_run0.npy")
                if os.path.exists(f):
                    trajs["%s: CTE %.3f m" % (sp["pilot"], cell["runs"][0]["cte_mean"])] = np.load(f)
        if trajs:
            paths.append(plot_trajectories(track, trajs, os.path.join(str(out), "trajectories_%s.png" % c),
                                           title="%s session, seed 0, first start" % c))
    return paths


def compare_pilots(tub, anomaly_by_index, layout, world_seed, epochs=6, width=80, height=60, laps=1, starts=1,
                   throttle=0.30, max_lap_s=40.0, log=print):
    """The demo's short version: h / h_hat_clean / h_clean on one tub, one seed; returns {pilot: summary}."""
    from donkey_latref.evaluation.drive import drive
    from donkey_latref.offline.pilot_training import PilotConfig, export_pilot, train_pilot
    from donkey_latref.onboard.pilot import OnnxPilot
    plan = {"width": width, "height": height}
    out = {}
    for which in PILOTS[:3]:
        data = pilot_data(tub, plan, which, anomaly_by_index)
        cfg = PilotConfig.paper(width=width, height=height, epochs=epochs, batch_size=64, lr=1e-3, val_fraction=0.0)
        model, history = train_pilot(data, cfg, progress=False)
        onnx = export_pilot(model, cfg, os.path.join(tub, "latref", "pilot_%s.onnx" % which), history)
        res = drive(OnnxPilot(str(onnx), fixed_throttle=throttle), layout=layout, seed=world_seed, laps=laps,
                    starts=starts, max_lap_s=max_lap_s)
        out[which] = dict(res.summary(), trained_on=int(len(data.frames)))
        s = out[which]
        log("    %-11s trained on %d frames: CTE %.3f +- %.3f m, %d/%d laps, %d off-track"
            % (which, s["trained_on"], s["cte_mean"], s["cte_std"], s["laps_completed"], s["laps_asked"],
               s["off_track_events"]))
    return out
