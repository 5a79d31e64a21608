"""`latref cte VIDEO --calib CALIB.json` and `latref cte calibrate FRAME --points ... --out CALIB.json`."""
import math
import os

from donkey_latref.cli.checks import check_output_dir, check_output_file, json_holds, non_negative_float


def _hsv(text):
    from donkey_latref.errors import LatrefError
    try:
        vals = tuple(int(a) for a in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not (0 <= vals[0] <= 180 and 0 <= vals[1] <= 255 and 0 <= vals[2] <= 255):
        raise LatrefError("HSV thresholds are H,S,V (OpenCV: H 0-180, S and V 0-255), got %r" % text)
    return vals


def _cte_folder_ours(path):
    """False when the folder holds a cte.csv / summary.json / trajectory.png that `latref cte` did not
    write (its summary.json is the mark: TUB/latref/ has a summary.json of another kind)."""
    summary = os.path.join(path, "summary.json")
    if json_holds(summary, "cte_mean_m"):
        return True
    return not any(os.path.exists(os.path.join(path, n)) for n in ("cte.csv", "summary.json", "trajectory.png"))


def cmd_cte(args):
    from donkey_latref.errors import LatrefError
    if args.video == "calibrate":
        return cmd_calibrate(args)
    if args.frame is not None:
        raise LatrefError("unexpected argument %r (usage: latref cte VIDEO --calib CALIB.json)" % args.frame)
    if not args.calib:
        raise LatrefError("--calib CALIB.json is required (make one with `latref cte calibrate`)")
    if args.points or args.camera:
        raise LatrefError("--points and --camera make a calibration: `latref cte calibrate FRAME --points ... "
                          "--out CALIB.json`; measuring reads them from --calib")
    out = check_output_dir(args.out or os.path.splitext(args.video)[0] + "_cte", ours=_cte_folder_ours,
                           purpose="the CTE outputs (cte.csv, summary.json, trajectory.png)")
    from donkey_latref.evaluation import cross_track as cte
    cfg = cte.CteConfig(marker_height_m=args.marker_height)
    for name in ("orange_lo", "orange_hi", "green_lo", "green_hi"):
        if getattr(args, name):
            setattr(cfg, name, _hsv(getattr(args, name)))
    calib = cte.Calibration.load(args.calib)
    if args.marker_height is not None:          # before the video is read, not after
        calib.check_marker_height(args.marker_height, "--marker-height")
    track = None
    if args.track_image:
        track = _read_rgb(args.track_image)
    res = cte.measure(args.video, calib, cfg, track_image=track)
    csv_path, js, png = cte.write_outputs(res, out)
    s = res.summary()
    print("car found in %d of %d frames (%.1f%%)%s" % (s["found"], s["frames"], 100 * s["detection_rate"],
          "; %d frames without the marker are listed in %s" % (s["missing"], js) if s["missing"] else ""))
    if s["found"]:
        print("CTE mean %.4f m, std %.4f m, p95 %.4f m" % (s["cte_mean_m"], s["cte_std_m"], s["cte_p95_m"]))
    print("wrote %s, %s, %s" % (csv_path, js, png))
    return 0


def _read_rgb(path):
    import cv2
    from donkey_latref.errors import LatrefError
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise LatrefError("cannot read image %s" % path)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def cmd_calibrate(args):
    import json
    from donkey_latref.errors import LatrefError
    from donkey_latref.evaluation import cross_track as cte
    if args.frame is None:
        raise LatrefError("usage: latref cte calibrate FRAME --points u,v=x,y ... --out CALIB.json")
    if not args.out:
        raise LatrefError("--out CALIB.json is required")
    args.out = check_output_file(args.out, kind="a latref CTE calibration", inputs=[args.frame],
                                 ours=lambda path: json_holds(path, "floor_px_to_m"))
    if not args.points:
        raise LatrefError("--points needs at least 4 pairs u,v=x,y (pixel = floor metres)")
    img = _read_rgb(args.frame)
    pairs = [cte.parse_point_pair(p) for p in args.points]
    cam = None
    if args.camera:
        try:
            cam = [float(a) for a in args.camera.split(",")]
            if len(cam) != 3 or not all(math.isfinite(a) for a in cam) or not cam[2] > 0:
                raise ValueError(args.camera)
        except ValueError:
            raise LatrefError("--camera is X,Y,Z in floor metres (Z = height above the floor > 0), got %r"
                              % args.camera)
    cal = cte.calibrate([p[0] for p in pairs], [p[1] for p in pairs], (img.shape[1], img.shape[0]),
                        marker_height_m=args.marker_height or 0.0, camera_position_m=cam)
    with open(args.out, "w") as fh:
        json.dump(cal, fh, indent=1)
    e = cal["reprojection_error_m"]
    print("%s: homography from %d point pairs, reprojection error mean %.4f m, max %.4f m"
          % (args.out, len(pairs), e["mean"], e["max"]))
    return 0


def register(subparsers):
    p = subparsers.add_parser(
        "cte", help="cross-track error from an overhead video (green marker, orange centre line); "
                    "`latref cte calibrate FRAME ...` makes the calibration")
    p.add_argument("video", metavar="VIDEO|calibrate", help="overhead video, or `calibrate`")
    p.add_argument("frame", nargs="?", default=None, metavar="FRAME", help="calibrate: an image from the camera")
    p.add_argument("--calib", default=None, metavar="CALIB.json", help="from `latref cte calibrate` (or the simulator)")
    p.add_argument("--out", default=None,
                   help="folder for cte.csv, summary.json, trajectory.png (default VIDEO_cte/); calibrate: CALIB.json")
    p.add_argument("--track-image", default=None, metavar="IMG", help="a frame of the empty track (default: "
                   "the median of frames spread over the video)")
    p.add_argument("--points", nargs="+", default=None, metavar="U,V=X,Y",
                   help="calibrate: >= 4 pixel = floor-metre pairs")
    p.add_argument("--camera", default=None, metavar="X,Y,Z",
                   help="calibrate: camera lens position in floor metres (needed with --marker-height; write --camera=X,Y,Z when X is negative)")
    p.add_argument("--marker-height", type=non_negative_float, default=None,
                   help="height of the green tape above the floor (m); projects it down to the floor")
    for name, default in (("orange-lo", "4,110,120"), ("orange-hi", "24,255,255"),
                          ("green-lo", "40,90,60"), ("green-hi", "90,255,255")):
        p.add_argument("--" + name, default=None, metavar="H,S,V", help="HSV threshold (default %s)" % default)
    p.set_defaults(handler=cmd_cte)
