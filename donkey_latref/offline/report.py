"""`latref report TUB`: what was flagged, understandable in ten seconds.

Writes into the sidecar: ``report_pcc.png`` (raw and smoothed PCC, the
threshold, flagged spans shaded), ``report_gallery.png`` (the most anomalous
frames beside their reconstructions, when a model is available and its
reconstructions follow the frames: median PCC >= GALLERY_MIN_PCC, or a PCC-only
decision) and ``report.html`` showing both with the summary
numbers and each flagged event as a filmstrip with its reason in words (the
tub's own frames, embedded: the page opens from disk).
"""
import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import atomic_write
from donkey_latref.offline import ledger
from donkey_latref.offline.tubs import check_is_tub, open_tub
from donkey_latref.sidecar import (REPORT_CURVE_PNG, REPORT_GALLERY_PNG, REPORT_HTML, read_scores, read_signals,
                                   read_summary, sidecar_dir, tub_identity)

GALLERY_SIZE = 8
#: the tub's median PCC below which the worst-PCC gallery is left out of a fused decision's report: a fit
#: whose reconstructions barely correlate with their frames (flat grey) says nothing by its worst ones
GALLERY_MIN_PCC = 0.5
EVENT_STRIPS = 30          # flagged events shown as filmstrips
STRIP_FRAMES = 8           # frames per filmstrip


def _plot_curve(scores, summary, out_png, signals=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    idx, pcc, sm, flag = scores["_index"], scores["pcc"], scores["pcc_smoothed"], scores["anomaly"]
    fused = signals is not None and summary["decision_config"].get("signal") == "fused"
    if fused:
        fig, (ax, ax2) = plt.subplots(2, 1, figsize=(12, 5.6), dpi=100, sharex=True,
                                      gridspec_kw={"height_ratios": [3, 2]})
    else:
        fig, ax = plt.subplots(figsize=(12, 3.6), dpi=100)
    ax.plot(idx, pcc, lw=0.5, color="#9db4d0", label="PCC per frame")
    window = ((summary.get("recording") or {}).get("durations") or summary["decision_config"])["window"]
    ax.plot(idx, sm, lw=1.6, color="#1f4e8c", label="median-filtered PCC (window %d)" % window)
    ax.axhline(summary["threshold"], color="#d62728", ls="--", lw=1.2, label="threshold %.3f" % summary["threshold"])
    for a, b in summary["flagged_spans"]:
        ax.axvspan(a - 0.5, b + 0.5, color="#d62728", alpha=0.18, lw=0)
    unscored = idx[flag < 0]
    if unscored.size:
        ax.plot(unscored, np.full(unscored.size, np.nanmin(pcc)), "kx", ms=4, label="unscored frame")
    ax.set_ylabel("PCC (input vs reconstruction)")
    if fused:
        z = summary["decision_config"]["z"]
        ax2.plot(signals["_index"], signals["decision_z"], lw=1.2, color="#2b7a3d",
                 label="fused decision: lowest robust z of %s" % ", ".join(
                     summary["decision_config"].get("signals", ("pcc", "sharpness"))))
        ax2.axhline(-z, color="#d62728", ls="--", lw=1.2, label="flag below -%g" % z)
        for a, b in summary["flagged_spans"]:
            ax2.axvspan(a - 0.5, b + 0.5, color="#d62728", alpha=0.18, lw=0)
        ax2.set_ylabel("robust z")
        ax2.legend(loc="lower left", fontsize=8, ncol=2)
        ax2.grid(alpha=0.3)
        ax2.set_xlabel("record _index")
    else:
        ax.set_xlabel("record _index")
    ax.set_title("%s: %d of %d live frames flagged (shaded)" % (Path(summary["tub"]).name, summary["flagged"], summary["live"]))
    ax.legend(loc="lower left", fontsize=8, ncol=4)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, format="png")
    plt.close(fig)
    atomic_write(out_png, png.getvalue())      # a report cut off leaves the last one, never half a PNG


def _gallery(tub_path, scores, detector, out_png, workdir=None):
    """Most anomalous frames (lowest PCC) on top, their reconstructions below."""
    import cv2
    from donkey_latref.offline.frame_cache import build_or_load
    index = open_tub(tub_path)
    cache = build_or_load(index, detector.contract, sidecar_dir(index.path, workdir), progress=False)
    if cache.source_depth != getattr(detector, "source_depth_", 3):
        return None, "No reconstruction gallery: the model was fitted on another kind of camera (grey or RGB)."
    pos_of = {int(i): p for p, i in enumerate(index.indexes)}
    order = np.argsort(np.where(np.isfinite(scores["pcc"]), scores["pcc"], np.inf))
    picks = [int(scores["_index"][k]) for k in order if np.isfinite(scores["pcc"][k])
             and int(scores["_index"][k]) in pos_of][:GALLERY_SIZE]      # scores of records the tub still has
    if not picks:
        return None, "No scored frame for the reconstruction gallery."
    frames = np.stack([cache.frames[pos_of[i]] for i in picks])
    rec = (detector.reconstruct(frames).transpose(0, 2, 3, 1) * 255).round().astype(np.uint8)
    scale = 2
    tiles_in, tiles_rec = [], []
    for i, f, r in zip(picks, frames, rec):
        big = lambda a: cv2.resize(a, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)  # noqa: E731
        a, b = big(f).copy(), big(r).copy()
        k = int(np.flatnonzero(scores["_index"] == i)[0])
        cv2.putText(a, "#%d" % i, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1)
        cv2.putText(b, "pcc %.2f" % scores["pcc"][k], (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1)
        tiles_in.append(a)
        tiles_rec.append(b)
    sheet = np.vstack([np.hstack(tiles_in), np.hstack(tiles_rec)])
    ok, png = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    if not ok:
        raise LatrefError("cannot encode the gallery %s" % out_png)
    atomic_write(out_png, png.tobytes())
    return picks, ""


def _event_strips(path, summary):
    """HTML: each flagged event (up to EVENT_STRIPS) as a filmstrip of its own frames, embedded, with the
    reason in words."""
    from donkey_latref.offline.review.decisions import DEFAULT_FRAME_S, MIN_FRAME_S, read_timestamps
    from donkey_latref.offline.review.reasons import reason_text
    spans = summary["flagged_spans"]
    if not spans:
        return "<h2>Flagged events</h2><p>None: nothing was flagged in this tub.</p>"
    names = (summary.get("flagged_by") or {}).get("spans") or [None] * len(spans)
    index = open_tub(path)
    stamps = read_timestamps(path) / 1000.0
    steps = np.diff(stamps)
    steps = steps[np.isfinite(steps) & (steps > 0)]
    frame_s = float(np.median(steps)) if steps.size else 0.0
    pos_of = {int(i): p for p, i in enumerate(index.indexes)}
    out = ["<h2>Flagged events</h2><p>Each event's frames (red: inside the event) and why it was flagged. "
           "Decide on them, one key each, with <code>latref review %s</code>.</p>" % html.escape(str(path))]
    for (a, b), name in list(zip(spans, names))[:EVENT_STRIPS]:
        inside = [p for p in range(pos_of.get(int(a), 0), pos_of.get(int(b), -1) + 1)]
        if not inside:
            continue
        if frame_s >= MIN_FRAME_S and np.isfinite(stamps[inside[-1]] - stamps[inside[0]]):
            seconds = float(stamps[inside[-1]] - stamps[inside[0]]) + frame_s
        else:
            seconds = len(inside) * DEFAULT_FRAME_S
        picks = sorted(set(inside[round(k * (len(inside) - 1) / max(1, STRIP_FRAMES - 1))]
                           for k in range(min(STRIP_FRAMES, len(inside)))))
        tiles = []
        for p in picks:
            image = index.images[p]
            try:
                data = Path(image).read_bytes() if image else b""
            except OSError:
                data = b""
            kind = "png" if image.lower().endswith(".png") else "jpeg"
            tiles.append('<figure><img src="data:image/%s;base64,%s" alt="record %d"><figcaption>%d</figcaption>'
                         '</figure>' % (kind, base64.b64encode(data).decode(), index.indexes[p], index.indexes[p])
                         if data else "<figure><figcaption>%d: no image</figcaption></figure>" % index.indexes[p])
        out.append('<div class="ev"><p><b>%d-%d</b> %s</p><div class="strip">%s</div></div>'
                   % (a, b, html.escape(reason_text(name, seconds, len(inside))), "".join(tiles)))
    if len(spans) > EVENT_STRIPS:
        out.append("<p>... and %d more events (all of them in <code>latref review</code>).</p>"
                   % (len(spans) - EVENT_STRIPS))
    return "\n".join(out)


def _profile_text(driving):
    if driving is None:
        return "- (this decision applies no physical rules)"
    profile = driving.get("throttle_profile")
    if not profile:
        return "not recorded or never commanded: the throttle rules (stuck, reversing, not driving) were off"
    return "%+.2f typical (forward is %s)" % (profile["sign"] * profile["typical"],
                                             "positive" if profile["sign"] > 0 else "negative")


def _find_model(summary, model_dir):
    """The model given, else the one that scored the tub (if it is still there)."""
    from donkey_latref.offline.estimator import LatrefDetector
    if model_dir:
        return LatrefDetector.load(model_dir)
    saved = summary.get("model_dir")
    if saved and Path(saved, "config.json").is_file():
        return LatrefDetector.load(saved)
    return None


def _deleted_line(path, sidecar, workdir):
    """What latref has soft-deleted in the tub now (its ledger against the manifest), and the undo."""
    try:
        ours = ledger.latref_deletions(sidecar, path) & ledger.manifest_deleted(path)
    except LatrefError as exc:
        return "unknown (%s)" % exc
    if not ours:
        return "none (tags only)"
    return "%d records (undo: latref restore %s%s)" % (len(ours), path, " --workdir %s" % workdir if workdir else "")


def write_report(tub, workdir=None, model_dir=None, detector=None):
    """Write the report files for a scored tub; returns the HTML path. LatrefError (one line) when
    the scores beside it are damaged or from another version."""
    try:
        return _write_report(tub, workdir, model_dir, detector)
    except (KeyError, TypeError, IndexError, ValueError, AttributeError) as exc:
        raise LatrefError("the scores of %s are damaged or from another version of latref (%s: %s); score the "
                          "tub again" % (tub, type(exc).__name__, exc))


def _write_report(tub, workdir=None, model_dir=None, detector=None):
    path = check_is_tub(tub)
    sidecar = sidecar_dir(path, workdir, create=False)
    scores, summary = read_scores(sidecar), read_summary(sidecar)
    scored, mine = summary.get("tub_id"), tub_identity(path)
    if scored and mine and scored != mine:
        raise LatrefError("the scores at %s are of another tub that was at %s before; score this one again"
                          % (sidecar, path))
    curve_png, gallery_png = sidecar / REPORT_CURVE_PNG, sidecar / REPORT_GALLERY_PNG
    _plot_curve(scores, summary, curve_png, read_signals(sidecar))
    detector = detector or _find_model(summary, model_dir)
    median = float(summary.get("pcc_median", np.nan))
    if (summary.get("decision_config") or {}).get("signal") != "pcc" and not median >= GALLERY_MIN_PCC:
        picks, gallery_note = None, (
            "No reconstruction gallery: the model's reconstructions barely follow this tub's frames (median PCC "
            "%.2f), so its lowest-PCC frames are not telling; the flagged events are above." % median)
    elif detector is not None:
        picks, gallery_note = _gallery(path, scores, detector, gallery_png, workdir)
    else:
        picks, gallery_note = None, "No model available for the reconstruction gallery."
    spans = summary["flagged_spans"]
    by = summary.get("flagged_by") or {}
    span_by = by.get("spans") or [None] * len(spans)
    span_text = ", ".join("%d-%d" % (a, b) + (" (%s)" % who if who else "")
                          for (a, b), who in zip(spans[:30], span_by)) + (" ..." if len(spans) > 30 else "")
    rows = [("tub", summary["tub"]), ("model", summary["model_id"]),
            ("live / scored / unscored", "%d / %d / %d" % (summary["live"], summary["scored"], len(summary["unscored"]))),
            ("flagged", "%d frames in %d spans: %s" % (summary["flagged"], len(spans), span_text or "none")),
            ("flagged by", ", ".join("%s: %d frames" % kv for kv in sorted(by.get("frames", {}).items(),
                                                                          key=lambda kv: -kv[1])) or "-"),
            ("decision", summary.get("decision", "smoothed PCC < threshold")),
            ("median PCC of the kept frames", "%s (how well the autoencoder learned this tub's normal frames)"
             % ("%.3f" % summary["pcc_median_clean"] if summary.get("pcc_median_clean") is not None else "-")),
            ("throttle the tub drives on", _profile_text(summary.get("driving"))),
            ("threshold", "%.4f on the smoothed PCC (%s)" % (summary["threshold"], json.dumps(summary["decision_config"]))),
            ("soft-deleted by latref", _deleted_line(path, sidecar, workdir))]
    table = "\n".join("<tr><th>%s</th><td>%s</td></tr>" % (html.escape(k), html.escape(str(v))) for k, v in rows)
    gallery = ('<h2>Most anomalous frames (top) and their reconstructions (bottom)</h2><img src="%s">'
               % gallery_png.name) if picks else "<p>%s</p>" % html.escape(gallery_note)
    page = """<!doctype html><html><head><meta charset="utf-8"><title>latref report: {name}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1250px}} th{{text-align:left;padding-right:1em}}
img{{max-width:100%}} .red{{color:#d62728}} .strip{{display:flex;gap:4px;flex-wrap:wrap}}
figure{{margin:0;font-size:.75em;text-align:center;color:#555}} .strip img{{width:140px;border:2px solid #d62728}}
</style></head><body>
<h1>latref report: {name}</h1>
<p><b class="red">{flagged}</b> of {live} live frames look corrupted (red shading below).</p>
<img src="{curve}"><table>{table}</table>{events}{gallery}</body></html>""".format(
        name=html.escape(path.name), flagged=summary["flagged"], live=summary["live"], curve=curve_png.name,
        table=table, events=_event_strips(path, summary), gallery=gallery)
    out = sidecar / REPORT_HTML
    atomic_write(out, page)
    return out
