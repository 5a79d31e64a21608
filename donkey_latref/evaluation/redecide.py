"""`latref bench redecide`: a finished detection grid re-decided under other decision settings, no CAE refitted.

The decision (``DecisionConfig``: z, short_z, static_z, floors, signals...) only reads per-frame
signals, so a setting can be tried on the grid's datasets in seconds: each dataset's seed-0 PCC comes
from its newest finished default (``latref``) cell - the cell keeps it to 5 decimals, so a "default"
row can differ from the cell's own flags by a frame - and the image signals are recomputed from the
dataset's tub (they do not depend on the CAE) and cached beside it. With ``clean_tubs`` the default
is also fitted once on each full shared tub (cached under the grid's folder) and the frames each
setting flags there are counted: on the clean office and tlz tubs every flag is a false one. The
grid has two or three stretches per dataset, so a setting that helps here is a candidate only:
confirm it with a full ``latref bench detect`` run (3 seeds). The research scripts in
docs/research/scripts/ build on these caches.
"""

import dataclasses
import json
import re
from pathlib import Path

import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.onboard.image_signals import IMAGE_SIGNALS

CLEAN_TUBS = ("ccloud_office_wood", "tlz_vinyl_blacktape", "cl3m3nt_cups_home")
MAX_DRAWS = 64


def parse_setting(text):
    """'short_z=4.5,z=3.5' -> {"short_z": 4.5, "z": 3.5}; 'signals=pcc,static' -> {"signals": ("pcc", "static")}.

    A comma starts a new key only when a ``key=`` follows it; values are parsed as JSON where they can be."""
    out = {}
    for part in filter(None, re.split(r",(?=\s*\w+\s*=)", text)):
        key, _, value = part.partition("=")
        key, value = key.strip(), value.strip()
        if key == "signals":
            out[key] = tuple(n.strip() for n in value.split(",") if n.strip())
            continue
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value
    return out


def spots_window_now():
    from donkey_latref.offline.thresholds import DecisionConfig
    return DecisionConfig().spots_window


def signals_current(cached):
    """Whether a cache holds every image signal, the spots read off today's default window."""
    return all(k in cached for k in IMAGE_SIGNALS) and int(cached.get("spots_window", -1)) == spots_window_now()


def dataset_signals(out, name, bd):
    """{truth, indexes, pcc, and every image signal} of one grid dataset (cached beside it)."""
    from donkey_latref.evaluation import detect_datasets as dd
    cache = out / "data" / name / "redecide_signals.npz"
    prof = dd.PROFILES[json.loads((out / "data" / name / "dataset.json").read_text()).get("profile", "quick")]
    ds = dd.build_dataset(name, prof, out, dd.default_tubs_root())
    # the newest finished seed-0 default cell (any config: the PCC barely depends on the decision)
    cells = sorted((p for p in (out / "cells" / name).glob("latref-*-s0.json")
                    if re.match(r"^latref-[0-9a-f]{8}-s0\.json$", p.name)), key=lambda p: p.stat().st_mtime)
    if not cells:
        return None
    cell_path = cells[-1]
    if cache.is_file() and cache.stat().st_mtime >= cell_path.stat().st_mtime:
        data = dict(np.load(cache))
        if signals_current(data):                              # a cache from before a signal changed is recomputed
            return data
    pcc = np.asarray(json.loads(cell_path.read_text())["curves"]["latref"]["score"], float)
    usable, indexes, raw = bd.tub_image_signals(ds.tub)
    data = dict(raw, truth=ds.truth[usable], indexes=indexes, pcc=pcc[:len(usable)], spots_window=spots_window_now())
    np.savez(cache, **data)
    return data


def clean_tub_signals(out, name, tubs_root):
    """The default fitted on one full shared tub: its raw signals (cached under out/redecide)."""
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    cache = out / "redecide" / ("clean-%s.npz" % name)
    if cache.is_file():
        data = dict(np.load(cache))
        if signals_current(data):
            return data
    cache.parent.mkdir(parents=True, exist_ok=True)
    _, _, results = pipeline.fit([Path(tubs_root) / name], LatrefDetector(), workdir=out / "redecide" / "work",
                                 progress=False)
    res = results[0]
    data = dict(res.raw, indexes=res.indexes, pcc=res.pcc, spots_window=spots_window_now())
    np.savez(cache, **data)
    return data


def load_grid(out, clean_tubs=True):
    """({name: signals}, {name: (tub path, workdir, live_length)}) of every finished grid dataset (every
    draw ``--draws`` built) and, with ``clean_tubs``, of each full shared tub ("full:NAME"): the data the
    decision scripts re-decide, and where to recompute a signal another way. ``live_length``: a full
    tub's signals cover its live records (NaN where a frame is unusable), a dataset's its usable ones.
    A LatrefError when nothing is finished."""
    from donkey_latref.evaluation import bench_detect as bd
    from donkey_latref.evaluation import detect_datasets as dd
    data, tubs = {}, {}
    names = dd.dataset_names(draws=MAX_DRAWS)
    for family in dd.WRITTEN_APART:
        names += dd.dataset_names(draws=MAX_DRAWS, kinds=family)
    for name in names:
        if (out / "data" / name / "dataset.json").is_file():
            d = dataset_signals(out, name, bd)
            if d is not None:
                data[name], tubs[name] = d, (out / "data" / name / "tub", None, False)
    for name in CLEAN_TUBS if clean_tubs else ():
        if (dd.default_tubs_root() / name).is_dir():
            data["full:" + name] = clean_tub_signals(out, name, dd.default_tubs_root())
            tubs["full:" + name] = (dd.default_tubs_root() / name, out / "redecide" / "work", True)
    if not data:
        raise LatrefError("no finished default cells under %s; run `latref bench detect --out %s` first" % (out, out))
    return data, tubs


def decide_all(data, cfg, signal=None):
    """{dataset: (recall, precision)}, or {full tub: frames flagged}, of one decision setting.

    ``signal``: {dataset: array} to judge in place of that dataset's own values of a signal
    (e.g. ``{"spots": ...}``, another way to compute it)."""
    from donkey_latref.offline.thresholds import decide
    from donkey_latref.offline.tubs import segments
    result = {}
    for name, d in data.items():
        raw = {k: d[k] for k in ("pcc",) + cfg.image_signals}
        for key, values in (signal or {}).items():
            raw[key] = values[name]
        flags = decide(raw, segments(d["indexes"]), cfg)["anomaly"] == 1
        truth = d.get("truth")
        if truth is not None and truth.any():
            tp = int((flags & truth.astype(bool)).sum())
            result[name] = (tp / float(truth.sum()), tp / float(max(flags.sum(), 1)))
        else:
            result[name] = int(flags.sum())
    return result


def pooled_cell(got):
    """One table cell: mean recall / precision over draws, or the frames flagged on full tubs."""
    if isinstance(got[0], int):
        return "%d flagged" % sum(got)
    return "%.3f / %.3f" % tuple(np.mean(got, axis=0))


def table(out, settings, clean_tubs=False, per_dataset=False):
    """The markdown rows: one per setting ({DecisionConfig field: value}), the default first; recall /
    precision per dataset (its draws pooled unless ``per_dataset``) or the frames flagged on a full tub."""
    from donkey_latref.evaluation import bench_detect as bd
    from donkey_latref.evaluation import detect_datasets as dd
    out = Path(out).expanduser().resolve()
    data, _ = load_grid(out, clean_tubs=clean_tubs)
    names = list(data)
    columns = names if per_dataset else list(dict.fromkeys(dd.base_name(n) if ":" not in n else n for n in names))
    draws = {c: [n for n in names if n == c or (":" not in n and dd.base_name(n) == c)] for c in columns}
    rows = ["| setting | " + " | ".join("%s (%d)" % (c, len(draws[c])) if len(draws[c]) > 1 else c
                                        for c in columns) + " |",
            "|---|" + "---|" * len(columns)]
    for setting in [{}] + list(settings):
        try:
            cfg = dataclasses.replace(bd.default_decision_config(), **setting)
        except (TypeError, ValueError) as exc:
            raise LatrefError("bad --set %s: %s" % (json.dumps(setting), exc))
        result = decide_all(data, cfg)
        row = [pooled_cell([result[n] for n in draws[c]]) for c in columns]
        rows.append("| %s | %s |" % (json.dumps(setting) if setting else "default", " | ".join(row)))
    return rows
