"""Suspects to look at when labelling a tub's natural events, found without the detector.

``scan(tub, out)`` writes, for a person deciding labels by looking at frames:

- ``sheet_<first>-<last>.png``: contact sheets, one frame every ``every`` records, ``_index``
  printed on each (soft-deleted records framed red, with the owner's ``x``);
- ``actions.png``: the commanded steering and throttle over ``_index`` (``user/*`` in user mode,
  ``pilot/*`` under autopilot, per ``user/mode``), soft-deleted records shaded;
- ``suspects.csv``: ``first,last,what,value``: the largest frame-to-frame changes (``change``),
  runs of byte-identical consecutive images (``identical``) and of near-identical ones
  (``still``: mean absolute difference of 32x24 grey thumbnails under 0.5 grey levels), runs of
  throttle ~0 while records go on (``stopped``), pauses of the recording over a second
  (``gap``, from ``_timestamp_ms``), records without a readable image (``unreadable``);
- ``owner_events.csv``: the owner's soft-deleted runs (manifest ``deleted_indexes``) as events of
  source ``owner`` and kind ``deleted``: a weak label (why the owner deleted them is not said).

``sheet(tub, out, first, last, every)`` draws one sheet of a range (edges of an event, frame by frame).
Nothing here reads latref's scores: a label must never be a false flag renamed.
"""
import contextlib
import csv
import hashlib
import io
import os

import numpy as np

from donkey_latref.errors import LatrefError
from donkey_latref.events import Event, write_events
from donkey_latref.runs import index_runs
from donkey_latref.runs import runs

THUMB = (32, 24)            # the grey thumbnail the changes are measured on
STILL_LEVEL = 0.5           # grey levels (0-255): below this two consecutive frames are "near-identical"
STILL_MIN = 10              # records: a shorter still run is ordinary (the car waiting a moment)
STOP_THROTTLE = 0.05        # |throttle| below this is "not driving"
STOP_MIN = 20               # records
GAP_S = 1.0                 # seconds between consecutive records: the recording paused


def read_records(tub):
    """Every record of ``tub`` (live and soft-deleted) in record order, through donkeycar's Tub:
    dict of arrays ``_index``, ``deleted``, ``image`` (path or ''), ``angle``, ``throttle`` (the
    command that drove the car: user/* in user mode, pilot/* otherwise, where recorded), ``mode``."""
    from donkey_latref.offline.tubs import check_is_tub, read_manifest_lines
    path = check_is_tub(tub)
    read_manifest_lines(path)
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.tub_v2 import Tub
    try:
        t = Tub(str(path), read_only=True)
    except Exception as exc:        # donkeycar raises bare asserts / JSON errors
        raise LatrefError("cannot open tub %s: %s" % (path, exc))
    out = {"_index": [], "image": [], "angle": [], "throttle": [], "mode": [], "time": []}
    try:
        deleted = set(int(i) for i in t.manifest.deleted_indexes)
        t.manifest.deleted_indexes = set()
        it = iter(t)
        while True:
            try:
                r = next(it)
            except StopIteration:
                break
            except Exception as exc:
                raise LatrefError("cannot read tub %s: %s" % (path, exc))
            mode = str(r.get("user/mode") or "user")
            src = "user" if mode == "user" or "pilot/angle" not in r else "pilot"
            out["_index"].append(int(r.get("_index", it.current_index - 1)))
            name = r.get("cam/image_array")
            out["image"].append(os.path.join(str(path), "images", name) if name else "")
            out["angle"].append(_num(r.get(src + "/angle")))
            out["throttle"].append(_num(r.get(src + "/throttle")))
            out["mode"].append(mode)
            out["time"].append(_num(r.get("_timestamp_ms")) / 1000.0)
    finally:
        with contextlib.suppress(Exception):
            t.manifest.deleted_indexes = set()
            t.close()
    idx = np.asarray(out["_index"], dtype=np.int64)
    return {"_index": idx, "deleted": np.isin(idx, np.fromiter(deleted, np.int64, len(deleted))),
            "image": out["image"], "angle": np.asarray(out["angle"]), "throttle": np.asarray(out["throttle"]),
            "mode": out["mode"], "time": np.asarray(out["time"]), "path": path}


def _num(v):
    try:
        v = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return v if np.isfinite(v) else float("nan")


def image_facts(paths):
    """For each image: md5 of its bytes ('' when unreadable) and a 32x24 grey thumbnail (NaN when unreadable)."""
    from PIL import Image
    digests, thumbs = [], np.full((len(paths), THUMB[1], THUMB[0]), np.nan, np.float32)
    for k, p in enumerate(paths):
        try:
            with open(p, "rb") as fh:
                data = fh.read()
            img = Image.open(io.BytesIO(data))
            img.draft("L", (THUMB[0] * 2, THUMB[1] * 2))
            thumbs[k] = np.asarray(img.convert("L").resize(THUMB, Image.BILINEAR), np.float32)
            digests.append(hashlib.md5(data).hexdigest())
        except (OSError, ValueError):
            digests.append("")
    return digests, thumbs


def suspects(rec, digests, thumbs, top=40):
    """The suspect rows (first, last, what, value) of one tub's records."""
    idx = rec["_index"]
    rows = []
    diff = np.nanmean(np.abs(np.diff(thumbs, axis=0)), axis=(1, 2)) if len(idx) > 1 else np.zeros(0)
    ok = np.isfinite(diff)
    for k in np.argsort(-np.where(ok, diff, -1))[:top]:
        if ok[k]:
            rows.append((int(idx[k]), int(idx[k + 1]), "change", "%.1f" % diff[k]))
    same = np.array([a == b and a != "" for a, b in zip(digests[:-1], digests[1:])])
    for a, b in runs(same):                       # positions a..b are identical to their successor
        rows.append((int(idx[a]), int(idx[b]), "identical", str(b - a + 1)))
    for a, b in runs(ok & (diff < STILL_LEVEL)):
        if b - a + 1 >= STILL_MIN:
            rows.append((int(idx[a]), int(idx[b]), "still", str(b - a + 1)))
    thr = rec["throttle"]
    for a, b in runs(np.abs(np.nan_to_num(thr, nan=1.0)) < STOP_THROTTLE):
        if b - a >= STOP_MIN:
            rows.append((int(idx[a]), int(idx[b - 1]), "stopped", str(b - a)))
    gaps = np.diff(rec["time"]) if len(idx) > 1 else np.zeros(0)
    for k in np.flatnonzero(np.nan_to_num(gaps, nan=0.0) > GAP_S):
        rows.append((int(idx[k]), int(idx[k + 1]), "gap", "%.1f" % gaps[k]))
    for a, b in runs(np.array([d == "" for d in digests])):
        rows.append((int(idx[a]), int(idx[b - 1]), "unreadable", str(b - a)))
    return rows


def owner_events(rec):
    """The owner's soft-deleted runs as weak events (source ``owner``, kind ``deleted``)."""
    return [Event(a, b, "deleted", "owner", "soft-deleted by the owner (%d records)" % (b - a + 1))
            for a, b in index_runs(rec["_index"][rec["deleted"]])]


def _font(size=10):
    from PIL import ImageFont
    for name in ("DejaVuSans.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"):
        with contextlib.suppress(OSError):
            return ImageFont.truetype(name, size)
    return ImageFont.load_default()


def draw_sheet(rec, positions, path, columns=10, scale=0.5):
    """One PNG grid of the records at ``positions`` (``_index`` printed; deleted: red frame + 'x')."""
    from PIL import Image, ImageDraw
    tw, th = int(160 * scale), int(120 * scale)
    rows = max(1, -(-len(positions) // columns))
    sheet = Image.new("RGB", (columns * (tw + 2), rows * (th + 14)), (40, 40, 40))
    draw, font = ImageDraw.Draw(sheet), _font()
    for n, k in enumerate(positions):
        x, y = (n % columns) * (tw + 2), (n // columns) * (th + 14)
        try:
            img = Image.open(rec["image"][k]).convert("RGB").resize((tw, th))
            sheet.paste(img, (x + 1, y + 13))
        except (OSError, ValueError):
            draw.text((x + 4, y + 30), "unreadable", fill=(255, 80, 80), font=font)
        gone = bool(rec["deleted"][k])
        draw.text((x + 2, y + 1), "%d%s" % (rec["_index"][k], " x" if gone else ""),
                  fill=(255, 90, 90) if gone else (230, 230, 230), font=font)
        if gone:
            draw.rectangle([x, y + 12, x + tw + 1, y + th + 13], outline=(255, 0, 0))
    sheet.save(str(path))
    return path


def plot_actions(rec, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    idx = rec["_index"]
    fig, axes = plt.subplots(2, 1, figsize=(16, 5), sharex=True)
    for ax, key in zip(axes, ("angle", "throttle")):
        ax.plot(idx, rec[key], lw=0.5)
        ax.set_ylabel(key)
        for a, b in runs(rec["deleted"]):
            ax.axvspan(idx[a], idx[b - 1], color="red", alpha=0.15, lw=0)
    axes[1].set_xlabel("_index (red: soft-deleted)")
    fig.tight_layout()
    fig.savefig(str(path), dpi=80)
    plt.close(fig)
    return path


def _range_positions(rec, first, last, every):
    idx = rec["_index"]
    pos = np.flatnonzero((idx >= first) & (idx <= last))
    return pos[::every].tolist()


def sheet(tub, out, first, last, every=1, columns=10):
    """A contact sheet of records ``first``..``last`` (every ``every``-th), at full thumbnail size."""
    rec = read_records(tub)
    pos = _range_positions(rec, first, last, every)
    if not pos:
        raise LatrefError("%s holds no record with _index %d..%d" % (tub, first, last))
    os.makedirs(str(out), exist_ok=True)
    return draw_sheet(rec, pos, os.path.join(str(out), "range_%d-%d_every%d.png" % (first, last, every)),
                      columns=columns, scale=0.5 if every > 1 or len(pos) > 40 else 1.0)


def scan(tub, out, every=25, columns=10, top=40, per_sheet=100):
    """Write the sheets, actions plot, suspects.csv and owner_events.csv of ``tub`` under ``out``;
    returns the paths written."""
    rec = read_records(tub)
    if len(rec["_index"]) == 0:
        raise LatrefError("%s has no records" % tub)
    out = str(out)
    os.makedirs(out, exist_ok=True)
    digests, thumbs = image_facts(rec["image"])
    written = []
    rows = sorted(suspects(rec, digests, thumbs, top), key=lambda r: (r[0], r[1]))
    path = os.path.join(out, "suspects.csv")
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["first", "last", "what", "value"])
        w.writerows(rows)
    written.append(path)
    path = os.path.join(out, "owner_events.csv")
    write_events(path, owner_events(rec))
    written.append(path)
    written.append(plot_actions(rec, os.path.join(out, "actions.png")))
    pos = list(range(0, len(rec["_index"]), every))
    for s in range(0, len(pos), per_sheet):
        chunk = pos[s:s + per_sheet]
        name = "sheet_%06d-%06d.png" % (rec["_index"][chunk[0]], rec["_index"][chunk[-1]])
        written.append(draw_sheet(rec, chunk, os.path.join(out, name), columns=columns))
    return written
