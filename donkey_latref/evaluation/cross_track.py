"""Cross-track error from a ceiling camera, the paper's way (Sec. V, "Racing evaluation").

    latref cte calibrate FRAME.png --points 102,88=0,0 540,91=4.2,0 ... --out calib.json
    latref cte overhead.mp4 --calib calib.json --out cte_out/

1. Calibration: >= 4 image <-> floor point pairs (metres, measured on the floor) give a
   homography image pixels -> floor (``cv2.findHomography``; the reprojection error is
   saved and printed). The green tape sits on the car roof, ``marker_height_m`` above the
   floor; with the camera's floor position and height (``camera_position_m``) its pixel is
   projected down to the floor under the tape, as the paper does, instead of where its
   ray meets the floor (a 12 cm marker seen from 3 m off-axis is several cm off).
   The simulator's ``overhead_calibration.json`` is read as is (it carries P, R, t).
2. Centre line: a background image (the per-pixel median of frames spread over the
   video, so the car is gone) is thresholded for the orange tape in HSV, with a local
   contrast test so an orange-brown floor is not taken for tape; each tape pixel is moved
   to the centroid of the tape around it (the middle of the tape, sub-pixel), and mapped
   to the floor: the paper's "N midpoints".
3. Each frame: the green marker by HSV threshold (largest blob of plausible size, the
   nearest to the last position when several), its centroid mapped to the floor; CTE is
   the distance to the centre line near the nearest midpoints (a line fitted through the
   ``k`` nearest midpoints, so the midpoint spacing does not add to the error).
   A frame without a marker is reported (``found = 0``, CTE empty), never guessed.

Outputs: ``cte.csv`` (frame, found, u, v, x_m, y_m, cte_m), ``summary.json`` (CTE mean,
std, percentiles; frames found / missing, the missing frame numbers) and ``trajectory.png``.
"""
import csv
import json
import logging
import os
from dataclasses import asdict, dataclass, field
from typing import Optional, Tuple

import numpy as np

from donkey_latref.errors import LatrefError

logger = logging.getLogger(__name__)
#: more pieces than this in the centre-line mask are worth a look (a solid loop is 1-3)
MANY_PIECES = 10


@dataclass
class CteConfig:
    """Colour thresholds (OpenCV HSV: H in 0-180, S and V in 0-255) and detection limits."""
    orange_lo: Tuple[int, int, int] = (4, 110, 120)
    orange_hi: Tuple[int, int, int] = (24, 255, 255)
    orange_contrast: int = 18           # tape must beat the local floor median by this much in S or V
    green_lo: Tuple[int, int, int] = (40, 90, 60)
    green_hi: Tuple[int, int, int] = (90, 255, 255)
    marker_min_px: int = 4
    marker_max_px: int = 2000
    line_min_px: int = 30               # smaller orange blobs are not the tape
    tape_share: float = 0.7             # the second pass keeps pixels this share of the way from the floor's
                                        # colour to the tape's own (measured on the largest piece): an
                                        # orange-brown floor's planks pass the first test, not this one
    background_frames: int = 31
    k_nearest: int = 8
    marker_height_m: Optional[float] = None   # override the calibration's

    def to_dict(self):
        return asdict(self)


# -- calibration -------------------------------------------------------------------
def parse_point_pair(text):
    """"u,v=x,y" -> ((u, v), (x, y)); pixels = floor metres."""
    try:
        img, floor = text.split("=")
        u, v = (float(a) for a in img.split(","))
        x, y = (float(a) for a in floor.split(","))
    except ValueError:
        raise LatrefError("bad point pair %r: write it as u,v=x,y (pixel = floor metres)" % text)
    return (u, v), (x, y)


def calibrate(image_pts, floor_pts, image_size, marker_height_m=0.0, camera_position_m=None):
    """A calibration dict from >= 4 pixel <-> floor point pairs (no three of them on one line)."""
    import cv2
    img = np.asarray(image_pts, np.float64).reshape(-1, 2)
    flo = np.asarray(floor_pts, np.float64).reshape(-1, 2)
    if len(img) < 4 or len(img) != len(flo):
        raise LatrefError("a homography needs at least 4 point pairs, got %d" % min(len(img), len(flo)))
    H, _ = cv2.findHomography(img, flo, 0)
    if H is None or not np.all(np.isfinite(H)) or abs(np.linalg.det(H)) < 1e-18:
        raise LatrefError("the points give no homography (are three or more of them on one line?)")
    err = np.linalg.norm(_apply_h(H, img) - flo, axis=1)
    cal = {"image_size": [int(image_size[0]), int(image_size[1])], "floor_px_to_m": H.tolist(),
           "floor_m_to_px": np.linalg.inv(H).tolist(), "marker_height_m": float(marker_height_m),
           "points_px": img.tolist(), "points_m": flo.tolist(),
           "reprojection_error_m": {"mean": float(err.mean()), "max": float(err.max())},
           "units": "metres on the floor"}
    if camera_position_m is not None:
        cal["camera_position_m"] = [float(a) for a in camera_position_m]
    check_marker_height(float(marker_height_m), cal.get("camera_position_m"), "the marker height")
    return cal


def check_marker_height(height, camera_position_m, what="the marker height"):
    """LatrefError unless ``height`` (m) can be a marker under this camera: finite, >= 0, below
    the camera, and with the camera's position known when it is not 0."""
    if not (np.isfinite(height) and height >= 0):
        raise LatrefError("%s must be a finite height >= 0 in metres, got %r" % (what, height))
    if height and camera_position_m is None:
        raise LatrefError("%s is %g m, but there is no camera position to project the marker down to the floor "
                          "(calibrate with --camera X,Y,Z)" % (what, height))
    if height and not height < camera_position_m[2]:
        raise LatrefError("%s is %g m, not below the camera (%g m up); heights are in metres"
                          % (what, height, camera_position_m[2]))


@dataclass
class Calibration:
    floor_px_to_m: np.ndarray
    image_size: Tuple[int, int]
    marker_height_m: float = 0.0
    camera_position_m: Optional[np.ndarray] = None
    raw: dict = field(default_factory=dict, repr=False)

    @classmethod
    def load(cls, path):
        """A calibration JSON (`latref cte calibrate`'s or the simulator's); LatrefError (one line)
        when it is unreadable or any part of it cannot be a camera over a floor."""
        try:
            with open(str(path)) as fh:
                d = json.load(fh)
            H = np.asarray(d["floor_px_to_m"], np.float64).reshape(3, 3)
            cam = d.get("camera_position_m")
            if cam is None and "R" in d and "t" in d:     # the simulator's: camera centre C = -R^T t
                R, t = np.asarray(d["R"], np.float64).reshape(3, 3), np.asarray(d["t"], np.float64).reshape(3)
                cam = -R.T @ t
            cam = None if cam is None else np.asarray(cam, np.float64).reshape(3)
            h = float(d.get("marker_height_m") or 0.0)
            size = d.get("image_size") or (0, 0)
            size = (int(size[0]), int(size[1])) if len(size) == 2 else None
        except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError) as exc:
            raise LatrefError("cannot read calibration %s: %s" % (path, exc))
        if not np.all(np.isfinite(H)) or not abs(np.linalg.det(H)) > 1e-18:
            raise LatrefError("calibration %s: its floor_px_to_m is not an invertible finite homography; "
                              "make it again with `latref cte calibrate`" % path)
        if size is None or min(size) < 0:
            raise LatrefError("calibration %s: image_size must be [width, height], got %r"
                              % (path, d.get("image_size")))
        if cam is not None and not (np.all(np.isfinite(cam)) and cam[2] > 0):
            raise LatrefError("calibration %s: camera_position_m must be three finite numbers with the height "
                              "above the floor (z > 0), got %s" % (path, cam.tolist()))
        cal = cls(H, size, 0.0, cam, d)
        cal.check_marker_height(h, "its marker_height_m of %s" % path)
        cal.marker_height_m = h
        return cal

    def check_marker_height(self, height, what="the marker height"):
        """See the module-level check_marker_height: against this calibration's camera."""
        check_marker_height(height, self.camera_position_m, what)

    def to_floor(self, px):
        """Pixels (N, 2) -> floor metres (N, 2) for points on the floor."""
        return _apply_h(self.floor_px_to_m, px)

    def marker_to_floor(self, px, height=None):
        """Pixels of the marker (``height`` m up) -> the floor point under it."""
        h = self.marker_height_m if height is None else float(height)
        xy = self.to_floor(px)
        if not h:
            return xy
        c = self.camera_position_m
        if c is None:
            raise LatrefError("the calibration has no camera_position_m to correct a marker height")
        return c[:2] + (xy - c[:2]) * (c[2] - h) / c[2]


def _apply_h(H, pts):
    p = np.asarray(pts, np.float64).reshape(-1, 2)
    q = np.hstack([p, np.ones((len(p), 1))]) @ np.asarray(H).T
    return q[:, :2] / q[:, 2:3]


# -- image analysis ----------------------------------------------------------------
def _in_range(hsv, lo, hi):
    import cv2
    return cv2.inRange(hsv, np.array(lo, np.uint8), np.array(hi, np.uint8)) > 0


def orange_mask(rgb, cfg: CteConfig):
    """Boolean mask of the orange centre-line tape in an RGB image.

    Two passes. The colour test (orange hue, beating the local floor median by ``orange_contrast``
    in saturation or value) also passes an orange-brown floor's planks, in dozens of short pieces and
    in spurs on the tape's flanks where a plank touches it. The largest piece of the first pass is
    taken for tape (a loop of tape is far longer than any plank: on every simulated floor the next
    piece is under 11% of it), so the second pass measures the tape's excess over the floor there and
    keeps only the pixels at least ``tape_share`` of the way from the floor to the tape: the planks go
    (all but the most saturated few), every piece of a broken or dashed tape stays. Where the largest
    piece is something more vivid than the tape (an orange cable, a cone), a large first-pass piece
    (a quarter of the largest or more) then fails the second pass: that is warned of, not silent.
    """
    import cv2
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    hue = _in_range(hsv, cfg.orange_lo, cfg.orange_hi)
    ds = hsv[..., 1].astype(np.int16) - cv2.medianBlur(hsv[..., 1], 15).astype(np.int16)
    dv = hsv[..., 2].astype(np.int16) - cv2.medianBlur(hsv[..., 2], 15).astype(np.int16)
    first = hue & ((ds >= cfg.orange_contrast) | (dv >= cfg.orange_contrast))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(first.astype(np.uint8), connectivity=8)
    if n < 2:
        return first
    area = stats[1:, cv2.CC_STAT_AREA]
    tape = lab == 1 + int(np.argmax(area))
    need_s = max(cfg.orange_contrast, cfg.tape_share * float(np.median(ds[tape])))
    need_v = max(cfg.orange_contrast, cfg.tape_share * float(np.median(dv[tape])))
    mask = _pieces(hue & ((ds >= need_s) | (dv >= need_v)), cfg.line_min_px)
    kept = float(mask[tape].mean())
    if kept < 0.6:          # 0.74-0.96 on the simulated floors: a glare or a duller stretch of the tape is lost
        logger.warning("only %.0f%% of the largest orange piece passes as tape: a less vivid stretch of it (glare, "
                       "another tape) may be left out - check trajectory.png", 100 * kept)
    for k in 1 + np.flatnonzero(area >= 0.25 * area.max()):
        if mask[lab == k].mean() < 0.5:
            logger.warning("an orange piece of %d px (from pixel %d,%d) is left out as less vivid than the largest "
                           "one: if it is the tape, the centre line is measured to something else - check "
                           "trajectory.png, or pass --track-image without it", int(area[k - 1]),
                           int(stats[k, cv2.CC_STAT_LEFT]), int(stats[k, cv2.CC_STAT_TOP]))
    return mask


def _encloses_the_track(mask, share=0.1):
    """Whether the tape mask closes round a region of at least ``share`` of the tape's own bounding box
    (the floor inside the loop): a loop with a stretch missing, a first-pass miss the second pass cannot
    see, does not. A tape that runs off the frame cannot be judged (the camera sees part of the loop):
    True, no warning."""
    import cv2
    ys, xs = np.nonzero(mask)
    if not len(ys):
        return False
    h, w = mask.shape
    if ys.min() == 0 or xs.min() == 0 or ys.max() == h - 1 or xs.max() == w - 1:
        return True
    found = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    contours, hierarchy = found[-2], found[-1]              # OpenCV 3 returns the image first
    if hierarchy is None:
        return False
    box = float((ys.max() - ys.min() + 1) * (xs.max() - xs.min() + 1))
    holes = [cv2.contourArea(c) for c, h in zip(contours, hierarchy[0]) if h[3] >= 0]
    return bool(holes) and max(holes) >= share * box


def _pieces(mask, min_px):
    """The connected pieces of ``mask`` of at least ``min_px`` pixels (smaller ones are glints)."""
    import cv2
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    big = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= min_px)
    return np.isin(lab, big[big != 0])


def centre_line_px(rgb, cfg: CteConfig):
    """Sub-pixel midpoints of the orange tape (M, 2 pixels): each tape pixel moved to the tape centroid around it."""
    import cv2
    mask = orange_mask(rgb, cfg)
    m = mask.astype(np.float32)
    if m.sum() < cfg.line_min_px:
        raise LatrefError("no orange centre line found (%d tape pixels); adjust --orange-lo/--orange-hi"
                          % int(m.sum()))
    pieces = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)[0] - 1
    if not _encloses_the_track(mask):
        logger.warning("the orange centre line found is not a closed loop: a stretch of the tape is missing (duller "
                       "than the rest, in glare or shadow, or a dashed tape), and the CTE near the gap is measured "
                       "to the tape beyond it - check trajectory.png; --track-image of the empty track in even "
                       "light, or a lower --orange-lo saturation, helps")
    if pieces > MANY_PIECES:
        logger.warning("the centre line comes in %d separate orange pieces: a dashed tape, or floor texture "
                       "taken for tape near it - check trajectory.png; --track-image or a higher --orange-lo "
                       "saturation helps", pieces)
    h, w = m.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    k = (5, 5)
    cnt = cv2.boxFilter(m, -1, k, normalize=False)
    sx = cv2.boxFilter(m * (xx + 0.5), -1, k, normalize=False)
    sy = cv2.boxFilter(m * (yy + 0.5), -1, k, normalize=False)
    ys, xs = np.nonzero(m > 0)
    c = cnt[ys, xs]
    return np.stack([sx[ys, xs] / c, sy[ys, xs] / c], axis=1).astype(np.float64)


def find_marker(rgb, cfg: CteConfig, prev=None):
    """(u, v) centroid of the green marker in pixels, or None when it is not there."""
    import cv2
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    m = _in_range(hsv, cfg.green_lo, cfg.green_hi).astype(np.uint8)
    n, lab, stats, cents = cv2.connectedComponentsWithStats(m, connectivity=8)
    area = stats[1:, cv2.CC_STAT_AREA]
    ok = np.flatnonzero((area >= cfg.marker_min_px) & (area <= cfg.marker_max_px)) + 1
    if not len(ok):
        return None
    if prev is not None and len(ok) > 1:
        d = np.linalg.norm(cents[ok] - np.asarray(prev), axis=1)
        j = ok[int(np.argmin(d - 0.01 * stats[ok, cv2.CC_STAT_AREA]))]
    else:
        j = ok[int(np.argmax(stats[ok, cv2.CC_STAT_AREA]))]
    ys, xs = np.nonzero(lab == j)
    return float(xs.mean() + 0.5), float(ys.mean() + 0.5)


class CentreLine(object):
    """Floor midpoints of the tape and the distance of floor points to them."""

    def __init__(self, points_m, k=8):
        from scipy.spatial import cKDTree
        self.points = np.asarray(points_m, np.float64)
        self.k = int(min(max(k, 2), len(self.points)))
        self._tree = cKDTree(self.points)

    def distance(self, xy):
        """Unsigned distance (m) of each floor point (N, 2) to the centre line (local line through k nearest)."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        d0, idx = self._tree.query(xy, k=self.k)
        out = np.empty(len(xy))
        for i in range(len(xy)):
            p = self.points[idx[i]]
            mu = p.mean(axis=0)
            _, _, vt = np.linalg.svd(p - mu, full_matrices=False)
            nrm = vt[1]
            out[i] = min(abs(float((xy[i] - mu) @ nrm)), float(d0[i][0]))
        return out


# -- video ---------------------------------------------------------------------------
def _open(video):
    import cv2
    if not os.path.exists(str(video)):
        raise LatrefError("no such video: %s" % video)
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise LatrefError("OpenCV cannot read %s" % video)
    return cap


def background(video, n_frames=31):
    """Per-pixel median of ``n_frames`` frames spread over the video (RGB): the track without the car."""
    import cv2
    cap = _open(video)
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or 0
    step = max(1, total // max(1, n_frames)) if total else 1
    frames, i = [], 0
    while len(frames) < n_frames:
        ok = cap.grab()
        if not ok:
            break
        if i % step == 0:
            ok, f = cap.retrieve()
            if ok:
                frames.append(f)
        i += 1
    cap.release()
    if not frames:
        raise LatrefError("%s has no readable frames" % video)
    return cv2.cvtColor(np.median(np.stack(frames), axis=0).astype(np.uint8), cv2.COLOR_BGR2RGB)


@dataclass
class CteResult:
    frames: np.ndarray          # frame numbers
    found: np.ndarray           # bool
    uv: np.ndarray              # N x 2 pixels (NaN where not found)
    xy: np.ndarray              # N x 2 floor metres (NaN where not found)
    cte: np.ndarray             # N metres (NaN where not found)
    centre_m: np.ndarray        # M x 2 midpoints on the floor
    background: np.ndarray = field(repr=False, default=None)

    def summary(self):
        c = self.cte[self.found]
        missing = self.frames[~self.found]
        return {"frames": int(len(self.frames)), "found": int(self.found.sum()),
                "missing": int(len(missing)), "detection_rate": float(self.found.mean()) if len(self.found) else 0.0,
                "missing_frames": [int(a) for a in missing[:1000]],
                "cte_mean_m": float(c.mean()) if len(c) else None,
                "cte_std_m": float(c.std()) if len(c) else None,
                "cte_median_m": float(np.median(c)) if len(c) else None,
                "cte_p95_m": float(np.percentile(c, 95)) if len(c) else None,
                "cte_max_m": float(c.max()) if len(c) else None,
                "centre_line_points": int(len(self.centre_m))}


def measure(video, calib: Calibration, cfg: CteConfig = None, track_image=None, max_frames=None):
    """Per-frame CTE of the car in ``video`` (see module doc); ``track_image``: an RGB frame of the empty track."""
    import cv2
    cfg = cfg or CteConfig()
    bg = track_image if track_image is not None else background(video, cfg.background_frames)
    if calib.image_size and calib.image_size[0] and tuple(bg.shape[1::-1]) != tuple(calib.image_size):
        raise LatrefError("the %s is %dx%d but the calibration was made for %dx%d"
                          % ("track image" if track_image is not None else "video", bg.shape[1], bg.shape[0],
                             calib.image_size[0], calib.image_size[1]))
    line = CentreLine(calib.to_floor(centre_line_px(bg, cfg)), cfg.k_nearest)
    cap = _open(video)
    uv, prev, i = [], None, 0
    while max_frames is None or i < max_frames:
        ok, f = cap.read()
        if not ok:
            break
        p = find_marker(cv2.cvtColor(f, cv2.COLOR_BGR2RGB), cfg, prev)
        uv.append(p if p is not None else (np.nan, np.nan))
        prev = p if p is not None else prev
        i += 1
    cap.release()
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    found = np.isfinite(uv[:, 0])
    xy = np.full_like(uv, np.nan)
    cte = np.full(len(uv), np.nan)
    if found.any():
        xy[found] = calib.marker_to_floor(uv[found], cfg.marker_height_m)
        cte[found] = line.distance(xy[found])
    return CteResult(np.arange(len(uv)), found, uv, xy, cte, line.points, bg)


def write_outputs(res: CteResult, out_dir, title=None):
    """cte.csv, summary.json and trajectory.png under ``out_dir``; returns their paths."""
    os.makedirs(str(out_dir), exist_ok=True)
    csv_path = os.path.join(str(out_dir), "cte.csv")
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "found", "u", "v", "x_m", "y_m", "cte_m"])
        for k in range(len(res.frames)):
            if res.found[k]:
                w.writerow([int(res.frames[k]), 1, "%.2f" % res.uv[k, 0], "%.2f" % res.uv[k, 1],
                            "%.4f" % res.xy[k, 0], "%.4f" % res.xy[k, 1], "%.4f" % res.cte[k]])
            else:
                w.writerow([int(res.frames[k]), 0, "", "", "", "", ""])
    js = os.path.join(str(out_dir), "summary.json")
    with open(js, "w") as fh:
        json.dump(res.summary(), fh, indent=1)
    png = os.path.join(str(out_dir), "trajectory.png")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(res.centre_m[:, 0], res.centre_m[:, 1], ".", color="orange", ms=1, label="centre line (tape)")
    f = res.found
    sc = ax.scatter(res.xy[f, 0], res.xy[f, 1], c=res.cte[f], s=3, cmap="viridis", label="car (marker)")
    fig.colorbar(sc, ax=ax, label="CTE (m)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    s = res.summary()
    ax.set_title(title or "CTE mean %.3f m, std %.3f m; car found in %d of %d frames"
                 % (s["cte_mean_m"] or float("nan"), s["cte_std_m"] or float("nan"), s["found"], s["frames"]),
                 fontsize=9)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return csv_path, js, png


def validate_on_sim(tub):
    """Run the tool on a simulated tub's overhead video; compare with the simulator's exact |CTE|.

    Returns a dict: mean_abs_error_m, max_abs_error_m, detection_rate, frames.
    """
    import pandas as pd
    from donkey_latref.sidecar import FOLDER, OVERHEAD_CALIBRATION_JSON, OVERHEAD_MP4, TRUTH_CSV
    video = os.path.join(str(tub), FOLDER, OVERHEAD_MP4)
    calib = Calibration.load(os.path.join(str(tub), FOLDER, OVERHEAD_CALIBRATION_JSON))
    res = measure(video, calib)
    truth = pd.read_csv(os.path.join(str(tub), FOLDER, TRUTH_CSV))
    n = min(len(truth), len(res.frames))
    exact = np.abs(truth["cte"].to_numpy()[:n])
    f = res.found[:n]
    err = np.abs(res.cte[:n][f] - exact[f])
    return {"frames": int(n), "detection_rate": float(f.mean()), "mean_abs_error_m": float(err.mean()),
            "max_abs_error_m": float(err.max()), "p95_abs_error_m": float(np.percentile(err, 95)),
            "mean_cte_exact_m": float(exact.mean()), "mean_cte_tool_m": float(res.cte[:n][f].mean())}
