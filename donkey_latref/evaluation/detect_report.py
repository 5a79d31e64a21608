"""The detection grid's report: Table II-style markdown, the per-stretch and pooled tables, Figs 4-6.

Reads finished cells (``bench_detect.run_cell``'s JSON) and the datasets beside them and
computes only summaries and plots, so ``latref bench detect --report-only`` re-tabulates
a finished grid without training anything.
"""
import json
from pathlib import Path

import numpy as np

from donkey_latref.evaluation import metrics
from donkey_latref.evaluation.detect_datasets import (ALL_INJECTED, CORRUPTIONS, EVENT_MARGIN, HELDOUT, NATURAL_KEYS,
                                                      REAL_TUB_KEYS, VISIBLE_LEVELS, WINDOW, Profile, base_name,
                                                      split_name, stretch_visibility, write_json)
from donkey_latref.runs import runs

TSNE_METHODS = ("paper", "ablation")        # the methods whose latents are snapshotted for Figs 5/6
PAPER_TABLE2 = {  # recall, precision (paper, Table II)
    "paper": {"wallhit": (1.0, 0.964), "raindrop": (1.0, 1.0), "plastic": (1.0, 0.924)},
    "gcl": {"wallhit": (1.0, 0.972), "raindrop": (0.188, 0.108), "plastic": (0.067, 0.035)},
    "ablation": {"wallhit": (0.0, 0.0), "raindrop": (0.0, 0.0), "plastic": (0.0, 0.0)},
}
LABELS = {"wallhit": "Wall hit", "plastic": "Plastic film", "raindrop": "Raindrop", "softdrop": "Soft drops",
          "frozen": "Frozen camera", "frozen_noisy": "Frozen camera + noise"}
LABELS.update((k, "%s (held out)" % k.capitalize()) for k in HELDOUT)   # the heldout profile's kinds
LABELS.update({"film_b": "Film (held out, B)", "drops_b": "Sharp drops (held out, B)",
               "softdrops_b": "Soft drops (held out, B)"})     # the heldout_b profile's
LABELS.update({"crash_c": "Crash (held out, C)", "frozen_c": "Frozen camera (held out, C)",
               "blank_c": "Blank camera (held out, C)"})      # the heldout_c profile's
LABELS.update({"partial_d": "Partial frames (held out, D)", "bands_d": "Interference bands (held out, D)",
               "shift_d": "Lost sync (held out, D)"})         # the heldout_d profile's
LABELS.update({"csi_link_e": "CSI link fault (held out, E)", "uvc_mjpeg_e": "MJPEG stream fault (held out, E)",
               "yuyv_bus_e": "YUYV stream fault (held out, E)", "isp_e": "Image processor fault (held out, E)"})
LABELS.update({"wifi_h264_f": "WiFi H.264 stream fault (held out, F)",
               "rolling_shutter_f": "Rolling shutter on a shaking mount (held out, F)",
               "pipeline_format_f": "Capture pipeline misconfigured (held out, F)",
               "sensor_electrical_f": "Sensor electronics fault (held out, F)"})
LABELS.update({"power_sag_g": "Power sag (held out, G)", "mount_loose_g": "Loose camera mount (held out, G)",
               "heat_light_g": "Heat and light (held out, G)", "capture_race_g": "Capture race (held out, G)"})


def _stretches(agg, out: Path, variant):
    """Each injected-corruption dataset of ``variant``'s cells: (name, kind, edges, looks, frame changed
    per stretch or None, recall per stretch per seed); datasets whose spans do not line up are left out."""
    for (d, v), a in sorted(agg.items()):
        if v != variant or not all("stretch_recall" in r for r in a["runs"]):
            continue
        meta = json.loads((out / "data" / d / "dataset.json").read_text())
        if meta.get("kind") not in ALL_INJECTED:
            continue                                  # natural: weak labels, not injected stretches
        looks = meta.get("stretches") or []
        edges = runs(np.asarray(meta["truth"], bool))
        per_seed = list(zip(*[r["stretch_recall"] for r in a["runs"]]))
        if len(per_seed) != len(edges) or (looks and len(looks) != len(edges)):
            continue  # stretches that touch, or one left unscored: recall per span would not line up
        vis = stretch_visibility(out / "data" / d) if not d.startswith("sim") else None
        yield d, meta["kind"], edges, looks, vis, per_seed


def stretches_markdown(agg, out: Path, variant="latref"):
    """Per corrupted stretch: its look, how much of the frame it changes, and the default's recall on it."""
    lines = ["| Dataset | stretch (frames) | look | frame changed | recall per seed |", "|---|---|---|---|---|"]
    for d, _, edges, looks, vis, per_seed in _stretches(agg, out, variant):
        for i, recalls in enumerate(per_seed):
            a_, b_ = edges[i]
            look = looks[i].get("look", "–") if i < len(looks) and isinstance(looks[i], dict) else "–"
            lines.append("| %s | %d-%d (%d) | `%s` | %s | %s |" % (
                d, a_, b_, b_ - a_, look, "%.1f%%" % (100 * vis[i]) if vis and np.isfinite(vis[i]) else "–",
                " / ".join("%.2f" % r for r in recalls)))
    return "\n".join(lines) if len(lines) > 2 else ""


def stretch_rows(agg, out: Path, variant="latref"):
    """One row per corrupted stretch of the real-tub datasets: dataset, kind, frame changed, mean recall over seeds."""
    rows = []
    for d, kind, _, _, vis, per_seed in _stretches(agg, out, variant):
        if d.split("-", 1)[0] not in REAL_TUB_KEYS or not vis or len(vis) != len(per_seed):
            continue
        for frac, recalls in zip(vis, per_seed):
            rows.append((d, kind, float(frac), float(np.nanmean(np.asarray(recalls, dtype=np.float64)))))
    return rows


#: the frame-changed bins of the detection-limit table (fractions of the frame)
VISIBILITY_BINS = (0.0, 0.03, 0.10, 0.30, 1.01)


def visibility_markdown(agg, out: Path, variant="latref"):
    """The detection limit: the default's recall per stretch, binned by how much of the frame it changes."""
    rows = stretch_rows(agg, out, variant)
    if not rows:
        return ""
    lines = ["| Corruption | frame changed | stretches | mean recall | caught whole (>= 0.98) | missed (< 0.5) |",
             "|---|---|---|---|---|---|"]
    for kind in ALL_INJECTED:
        for lo, hi in zip(VISIBILITY_BINS[:-1], VISIBILITY_BINS[1:]):
            r = np.asarray([rec for _, k, frac, rec in rows if k == kind and lo <= frac < hi])
            if r.size:
                lines.append("| %s | %d-%d%% | %d | %.3f | %d | %d |" % (
                    LABELS[kind], round(100 * lo), min(100, round(100 * hi)), r.size, r.mean(),
                    int((r >= 0.98).sum()), int((r < 0.5).sum())))
    return "\n".join(lines)


POOLED_VARIANTS = ("latref", "paper", "ablation", "gcl", "gcl-D", "cleanvision", "cleanvision-best")


def draws_markdown(agg, variants=POOLED_VARIANTS):
    """Each real-tub corruption pooled over its draws: mean ± sd over every (draw, seed) run."""
    pooled = {}
    for (d, v), a in agg.items():
        src = d.split("-", 1)[0]
        if src in REAL_TUB_KEYS and v in variants:
            pooled.setdefault((base_name(d), v), []).append(a)
    if not any(len(g) > 1 for g in pooled.values()):
        return ""
    lines = ["| Dataset | Method | draws | runs | R | P | FF | lowest R of a draw |", "|---|---|---|---|---|---|---|---|"]
    for (d, v) in sorted(pooled, key=lambda k: (k[0], variants.index(k[1]))):
        group = pooled[(d, v)]
        runs = [r for a in group for r in a["runs"]]
        s = lambda k: metrics.summarize([r.get(k) for r in runs])
        lines.append("| %s | %s | %d | %d | %s | %s | %s | %.3f |" % (
            d, v, len(group), len(runs), metrics.fmt(s("recall")), metrics.fmt(s("precision")),
            metrics.fmt(s("ff_rate"), 4), min(a["recall"]["mean"] for a in group)))
    return "\n".join(lines)


# -- the report -----------------------------------------------------------------------------
VARIANT_ORDER = ["paper", "latref", "latref-central", "latref-pcc+sharpness", "latref-no-brightness", "latref-no-static", "latref-no-colour", "latref-no-spots",
                 "latref-no-extend", "latref-no-hold", "latref-no-lens", "ablation",
                 "gcl", "gcl-D", "cleanvision", "cleanvision-props", "cleanvision-best", "stat:laplacian_var", "stat:contrast", "stat:brightness", "stat:static",
                 "stat:spots"]
VARIANT_LABEL = {
    "paper": "CAE with L_refer, paper recipe (ours, faithful)",
    "latref": "latref default detector (`LatrefDetector()`)",
    "latref-central": "latref default, references among typical frames (`--ref-policy central`)",
    "latref-pcc+sharpness": "latref, fused PCC + sharpness only (previous default)",
    "latref-no-brightness": "latref without the brightness signal",
    "latref-no-static": "latref without the static-structure maximum (`static`; the spots stay)",
    "latref-no-colour": "latref without the mean-colour signals (warmth, tint)",
    "latref-no-spots": "latref without the round-spots signal (drops on the lens)",
    "latref-no-extend": "latref without growing flagged runs to their stretch's edges (`--extend-z 0`)",
    "latref-no-hold": "latref with the static-structure median shrinking at a tub's edges (`hold_edges=()`)",
    "latref-no-lens": "latref without the lens signals' summed evidence (`--lens-z 0`)",
    "ablation": "CAE without L_refer (ablation)",
    "gcl": "GCL-like (loose adaptation): generator PCC, paper threshold",
    "gcl-D": "GCL-like (loose adaptation): discriminator on G's latent, p > 0.5",
    "cleanvision": "CleanVision defaults, any issue",
    "cleanvision-props": "CleanVision defaults, property issues (no duplicates)",
    "cleanvision-best": "CleanVision best score (oracle pick) + label-free threshold",
    "stat:laplacian_var": "diag: Laplacian variance, abs. deviation + label-free threshold",
    "stat:contrast": "diag: contrast, abs. deviation + label-free threshold",
    "stat:brightness": "diag: brightness, abs. deviation + label-free threshold",
    "stat:static": "diag: static structure (lens), abs. deviation + label-free threshold",
    "stat:spots": "diag: round static spots (drops), abs. deviation + label-free threshold",
}


#: what the GCL rows are: not GCL as published (baselines/gcl.py says how it differs)
GCL_NOTE = ("GCL-like rows: a loose adaptation of GCL (Zaheer et al. 2022) to single frames, not GCL as "
            "published: no frozen feature extractor (G reconstructs pixels) and the discriminator reads the "
            "generator's own latent (baselines/gcl.py).")


def aggregate(cells):
    """{(dataset, variant): {metric: summary over seeds}, plus 'seeds' and 'extra' lists}."""
    groups = {}
    for c in cells:
        for v, m in c["variants"].items():
            g = groups.setdefault((c["dataset"], v), {"runs": [], "cells": []})
            g["runs"].append(m)
            g["cells"].append(c)
    out = {}
    for key, g in groups.items():
        keys = []                   # every run's numbers (a cell from before a metric existed lacks it)
        for r in g["runs"]:
            keys += [k for k, val in r.items() if k not in keys and val is not None
                     and isinstance(val, (int, float)) and not isinstance(val, bool)]
        summ = {k: metrics.summarize([r.get(k) for r in g["runs"]]) for k in keys}
        summ["seeds"] = len(g["runs"])
        summ["runs"] = g["runs"]
        summ["cells"] = g["cells"]
        out[key] = summ
    return out


def _variants_present(agg, datasets):
    present = {v for (d, v) in agg if d in datasets}
    return [v for v in VARIANT_ORDER if v in present] + sorted(present - set(VARIANT_ORDER))


def table_markdown(agg, tub, kinds=ALL_INJECTED):
    datasets = ["%s-%s" % (tub, k) for k in kinds]
    present = [d for d in datasets if any(key[0] == d for key in agg)]
    if not present:
        return ""
    lines = []
    head = "| Method |" + "".join(" %s R | P | AUROC | FF |" % LABELS[d.split("-", 1)[1]] for d in present)
    lines.append(head)
    lines.append("|---|" + "---|---|---|---|" * len(present))
    for v in _variants_present(agg, present):
        row = "| %s |" % VARIANT_LABEL.get(v, v)
        for d in present:
            a = agg.get((d, v))
            if a is None:
                row += " – | – | – | – |"
                continue
            row += " %s | %s | %s | %s |" % (metrics.fmt(a["recall"]), metrics.fmt(a["precision"]),
                                             metrics.fmt(a["auroc"]) if "auroc" in a else "–",
                                             metrics.fmt(a["ff_rate"]))
        lines.append(row)
    return "\n".join(lines)


def _fmt_rate(a, key, digits=3):
    return metrics.fmt(a[key], digits) if key in a else "–"


def events_markdown(agg, datasets):
    """Event-level numbers beside frame recall/precision, one row per (dataset, method): event recall
    (an event is caught when at least half its frames are flagged), false events and false frames per
    10,000 clean frames, mean boundary error of the caught events (frames)."""
    rows = [(d, v) for d in datasets for v in _variants_present(agg, [d]) if (d, v) in agg]
    rows = [(d, v) for d, v in rows if "event_recall" in agg[(d, v)]]
    if not rows:
        return ""
    lines = ["| Dataset | Method | frame R | frame P | events | event recall | false events / 10k clean | "
             "false frames / 10k clean | boundary error |", "|---|---|---|---|---|---|---|---|---|"]
    for d, v in rows:
        a = agg[(d, v)]
        lines.append("| %s | %s | %s | %s | %.0f | %s | %s | %s | %s |" % (
            d, VARIANT_LABEL.get(v, v), _fmt_rate(a, "event_frame_recall"), _fmt_rate(a, "event_frame_precision"),
            a["n_events"]["mean"] if "n_events" in a else float("nan"), _fmt_rate(a, "event_recall"),
            _fmt_rate(a, "false_events_10k", 1), _fmt_rate(a, "false_frames_10k", 0),
            _fmt_rate(a, "boundary_error", 1)))
    return "\n".join(lines)


def _per_kind(runs):
    """'crash 4/13, frozen 1/1, ...' (caught of events, mean over seeds) and the clean events touched."""
    kinds = {}
    for r in runs:
        for k, d in (r.get("events") or {}).get("per_kind", {}).items():
            kinds.setdefault(k, []).append(d)
    parts = []
    for k in sorted(kinds):
        ds = kinds[k]
        if k == "clean":
            parts.append("clean touched %s/%d" % (_num(np.mean([d["n_touched"] for d in ds])), ds[0]["n_events"]))
        else:
            parts.append("%s %s/%d" % (k, _num(np.mean([d["n_caught"] for d in ds])), ds[0]["n_events"]))
    return ", ".join(parts) or "–"


def _num(x):
    return "%d" % x if float(x).is_integer() else "%.1f" % x


def natural_markdown(agg, dataset="cups-natural"):
    """A natural dataset: its labelled events (tests/data/events, the owner's deletions as kind
    ``deleted``) caught per kind, the event-level rates, and the frame numbers against the owner's deletions."""
    rows = [(v, a) for (d, v), a in agg.items() if d == dataset]
    if not rows:
        return ""
    lines = ["| Method | events caught per kind | event recall | false events / 10k clean | false frames / 10k clean "
             "| boundary error | flagged | R / P vs the owner's deletions |", "|---|---|---|---|---|---|---|---|"]
    for v in _variants_present(agg, [dataset]):
        a = agg[(dataset, v)]
        frac = a["n_flagged"]["mean"] / max(a["n"]["mean"], 1)
        owner = "%s / %s" % (metrics.fmt(a["recall"]), metrics.fmt(a["precision"])) if a["n_corrupt"]["mean"] \
            else "– (none)"
        lines.append("| %s | %s | %s | %s | %s | %s | %.1f%% | %s |" % (
            VARIANT_LABEL.get(v, v), _per_kind(a["runs"]), _fmt_rate(a, "event_recall"),
            _fmt_rate(a, "false_events_10k", 1), _fmt_rate(a, "false_frames_10k", 0),
            _fmt_rate(a, "boundary_error", 1), 100 * frac, owner))
    return "\n".join(lines)


def diagnostics_markdown(agg, cells):
    """Extra per-dataset numbers: smoothed AUROC, far false flags, stats AUROC, reference contamination."""
    lines = ["| Dataset | Method | AUROC smoothed | FF far from stretches | n flagged / n corrupt | seeds |",
             "|---|---|---|---|---|---|"]
    for (d, v), a in sorted(agg.items()):
        lines.append("| %s | %s | %s | %s | %.0f / %.0f | %d |" % (
            d, v, metrics.fmt(a["auroc_smoothed"]) if "auroc_smoothed" in a else "–", metrics.fmt(a["ff_far"]),
            a["n_flagged"]["mean"], a["n_corrupt"]["mean"], a["seeds"]))
    stats = ["", "| Dataset | statistic | AUROC (low = corrupted) | AUROC (abs. deviation from median) |", "|---|---|---|---|"]
    for (d, v), a in sorted(agg.items()):
        if v.startswith("stat:"):
            stats.append("| %s | %s | %s | %s |" % (d, v[5:], metrics.fmt(a["auroc_low"]), metrics.fmt(a["auroc"])))
    best = ["", "| Dataset | CleanVision score picked (oracle) | its AUROC | all score AUROCs |", "|---|---|---|---|"]
    for (d, v), a in sorted(agg.items()):
        if v == "cleanvision-best":
            r = a["runs"][0]
            allv = ", ".join("%s %.2f" % (k.replace("_score", ""), x) for k, x in sorted(r["all_auroc"].items())
                             if x is not None and np.isfinite(x))
            best.append("| %s | %s | %.3f | %s |" % (d, r["score_name"], r["auroc"], allv))
    refs = ["", "| Dataset | Method | refs corrupted (of M) | corrupted frames whose nearest ref is corrupted | "
            "clean frames whose nearest ref is corrupted | latent norm clean / corrupted |", "|---|---|---|---|---|---|"]
    rgroups = {}
    for c in cells:
        r = c.get("extra", {}).get("references")
        if r and "refs" in r:
            rgroups.setdefault((c["dataset"], c["method"]), []).append(r)
    for (d, m), rs in sorted(rgroups.items()):
        s = lambda k: metrics.fmt(metrics.summarize([r[k] for r in rs]), 2)
        refs.append("| %s | %s | %s of %d | %s | %s | %s / %s |" % (
            d, m, s("refs_corrupt"), rs[0]["refs"], s("corrupt_nearest_ref_corrupt"), s("clean_nearest_ref_corrupt"),
            s("latent_norm_clean"), s("latent_norm_corrupt")))
    return "\n".join(lines + stats + best + refs)


def paper_beside_ours(agg, tub):
    lines = ["| Method | | " + " | ".join("%s R | %s P" % (LABELS[k], LABELS[k]) for k in CORRUPTIONS) + " |",
             "|---|---|" + "---|---|" * len(CORRUPTIONS)]
    names = {"gcl": "gcl (GCL-like, loose adaptation)"}
    for v in ("paper", "gcl", "ablation"):
        lines.append("| %s | paper Table II | " % names.get(v, v) + " | ".join("%.3f | %.3f" % PAPER_TABLE2[v][k] for k in CORRUPTIONS) + " |")
        cells = []
        for k in CORRUPTIONS:
            a = agg.get(("%s-%s" % (tub, k), v))
            cells.append("%s | %s" % ((metrics.fmt(a["recall"]), metrics.fmt(a["precision"])) if a else ("–", "–")))
        lines.append("| %s | measured (%s) | " % (names.get(v, v), tub) + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(out: Path, cells, skipped, profile: Profile, figures=True):
    agg = aggregate(cells)
    parts = ["# latref bench detect: profile %s" % profile.name, "",
             "Recall (R), precision (P), AUROC of the raw per-frame score and false-flag rate on clean frames (FF); "
             "mean ± sd over seeds (deterministic methods: one run). Written by `latref bench detect`.", "",
             "Event level (donkey_latref/events.py, margin %d frames): an event is caught when at least half its "
             "frames are flagged; a false event is a flagged run touching no event; false frames are flags more "
             "than %d frames outside every event; both per 10,000 clean frames; boundary error: mean distance in "
             "frames between a caught event's edges and its flagged run's. Frame R / P beside them are against "
             "the same events." % (EVENT_MARGIN, EVENT_MARGIN), "", GCL_NOTE, ""]
    for tub in REAL_TUB_KEYS + ("sim",):
        t = table_markdown(agg, tub)
        if t:
            parts += ["## %s" % tub, "", t, ""]
            ev = events_markdown(agg, ["%s-%s" % (tub, k) for k in ALL_INJECTED])
            if ev:
                parts += ["### event level (%s)" % tub, "", ev, ""]
            if any(("%s-%s" % (tub, k), v) in agg for k in CORRUPTIONS for v in PAPER_TABLE2):
                parts += ["### paper's Table II beside ours (%s)" % tub, "", paper_beside_ours(agg, tub), ""]
    for key in NATURAL_KEYS:
        nat = natural_markdown(agg, "%s-natural" % key)
        if nat:
            parts += ["## %s-natural (labelled natural events, tests/data/events; report only)" % key, "", nat, ""]
    per_stretch = stretches_markdown(agg, out)
    if per_stretch:
        parts += ["## the default per corrupted stretch", "",
                  "Frame changed: the median fraction of the frame (gray, at model size) the corruption moves by "
                  "more than %d levels; real tubs only." % VISIBLE_LEVELS, "", per_stretch, ""]
    pooled = draws_markdown(agg)
    if pooled:
        parts += ["## every draw pooled (real tubs)", "",
                  "Each corruption drawn several times (`--draws`): other stretches, looks and parts of the tub; "
                  "mean ± sd over every draw and seed.", "", pooled, ""]
    limit = visibility_markdown(agg, out)
    if limit:
        parts += ["## the default's detection limit (real tubs, every draw)", "",
                  "Stretches binned by how much of the frame they change; recall is the mean over seeds.", "",
                  limit, ""]
    parts += ["## diagnostics", "", diagnostics_markdown(agg, cells), ""]
    if skipped:
        parts += ["## skipped", ""] + ["- %s: %s" % kv for kv in sorted(skipped.items())] + [""]
    timing = {}
    for c in cells:
        timing.setdefault(c["method"], []).append(c["seconds"])
    parts += ["## time per cell (s)", ""] + ["- %s: mean %.0f, total %.0f over %d cells" % (
        m, np.mean(t), np.sum(t), len(t)) for m, t in sorted(timing.items())] + [""]
    table = out / "table.md"
    table.write_text("\n".join(parts))
    write_json(out / "summary.json", {"profile": profile.name, "skipped": skipped, "aggregate": {
        "%s|%s" % k: {m: s for m, s in a.items() if m not in ("runs", "cells")} for k, a in agg.items()}})
    if figures:
        img = out / "img"
        img.mkdir(exist_ok=True)
        for d in sorted({c["dataset"] for c in cells if split_name(c["dataset"])[2] == 0}):   # draw 0 only
            truth = np.asarray(json.loads((out / "data" / d / "dataset.json").read_text())["truth"], bool)
            plot_fig4(d, [c for c in cells if c["dataset"] == d], truth, img / ("bench_fig4_%s.png" % d))
            plot_tsne(d, out / "cells" / d, img / ("bench_tsne_%s.png" % d))
    return table


def plot_fig4(dataset, cells, truth, path):
    """Figure 4 style: raw and median-filtered score per method, corrupted frames shaded, threshold drawn."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = [(v, c) for v in ("paper", "gcl", "ablation", "latref", "cleanvision-best")
            for c in cells if c["seed"] == 0 and v in c.get("curves", {})]
    if not rows:
        return None
    fig, axes = plt.subplots(len(rows), 1, figsize=(11, 2.1 * len(rows)), sharex=True, squeeze=False)
    for ax, (v, c) in zip(axes[:, 0], rows):
        cu = c["curves"][v]
        stretches = runs(truth[cu["indexes"]] if "indexes" in cu else truth)   # over the judged records
        score = np.array([np.nan if x is None else x for x in cu["score"]], float)
        sm = np.array([np.nan if x is None else x for x in cu["smoothed"]], float)
        x = np.arange(len(score))
        ax.plot(x, score, lw=0.4, color="0.6", label="raw")
        ax.plot(x, sm, lw=1.2, color="C0", label="median %d" % WINDOW)
        ax.axhline(cu["threshold"], color="C3", lw=0.9, ls="--", label="threshold")
        for a, b in stretches:
            ax.axvspan(a, b, color="C3", alpha=0.15, lw=0)
        fl = np.asarray(cu["flagged"], int)
        if fl.size:
            lo = np.nanmin(score) if np.isfinite(score).any() else 0
            ax.plot(fl, np.full(fl.size, lo), "|", color="C1", ms=6, label="flagged")
        m = c["variants"][v]
        ax.set_title("%s — %s: R %.3f P %.3f AUROC %.3f" % (dataset, VARIANT_LABEL.get(v, v), m["recall"],
                                                             m["precision"], m.get("auroc", float("nan"))),
                     fontsize=8, loc="left")
        ax.set_ylabel("PCC" if v != "cleanvision-best" else m.get("score_name", "score"), fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=7, loc="lower left", ncol=4)
    axes[-1, 0].set_xlabel("frame (record order); shaded = corrupted", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_tsne(dataset, cdir, path):
    """Figures 5/6 style: t-SNE of latents early and late in training, paper (L_refer) vs ablation."""
    snaps = {}
    for m in TSNE_METHODS:
        found = sorted(Path(cdir).glob("%s-*-s0.tsne.npz" % m))
        if found:
            snaps[m] = found[-1]
    if not snaps:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sklearn.manifold import TSNE
    fig, axes = plt.subplots(len(snaps), 2, figsize=(8, 3.8 * len(snaps)), squeeze=False)
    for row, (m, f) in enumerate(sorted(snaps.items(), key=lambda kv: TSNE_METHODS.index(kv[0]))):
        z = np.load(f)
        epochs = sorted(int(k.split("_")[1]) for k in z.files if k.startswith("epoch_"))
        truth = z["truth"].astype(bool)
        for col, ep in enumerate([epochs[0], epochs[-1]]):
            emb_path = f.with_name(f.name.replace(".tsne.npz", ".tsne-e%d.npy" % ep))
            if emb_path.is_file():
                emb = np.load(emb_path)
            else:
                lat = z["epoch_%d" % ep]
                emb = TSNE(n_components=2, perplexity=30, init="pca", random_state=0).fit_transform(lat)
                np.save(emb_path, emb)
            ax = axes[row, col]
            ax.scatter(emb[~truth, 0], emb[~truth, 1], s=4, c="C0", label="normal")
            ax.scatter(emb[truth, 0], emb[truth, 1], s=4, c="C3", label="corrupted")
            ax.set_title("%s, %s, epoch %d" % (dataset, "with L_refer (paper)" if m == "paper" else
                                                "without L_refer (ablation)", ep), fontsize=8)
            ax.set_xticks([]), ax.set_yticks([])
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
