"""`latref sim record` (a simulated tub with ground truth) and `latref demo` (record, clean, score)."""
import argparse
import os
import sys

from donkey_latref.cli.checks import positive_int, seed_int

#: the longest session: a million records (14 hours at 20 per second), never a number that spins for ever
MAX_FRAMES = 1000000


def check_frames(frames):
    from donkey_latref.errors import LatrefError
    if frames is not None and frames > MAX_FRAMES:
        raise LatrefError("--frames %d is more than a session of %d records (14 hours at 20 per second)"
                          % (frames, MAX_FRAMES))

#: schedule.CORRUPTIONS, written out: building the parser must not import the simulator (cv2, and
#: dataclasses that a Nano's Python 3.6 lacks) - every command, install-template too, builds it
DEMO_CORRUPTIONS = ("none", "collision", "plastic", "raindrop", "frozen", "lag", "mixed")


def camera_side(text):
    """A simulated camera's width or height: 16-1280 pixels (a car camera, not a poster)."""
    value = positive_int(text)
    if not 16 <= value <= 1280:
        raise argparse.ArgumentTypeError("%r must be between 16 and 1280 pixels" % text)
    return value


def _add_record_args(p):
    p.add_argument("--out", required=True, metavar="TUB", help="tub directory to create")
    p.add_argument("--frames", type=int, default=4000,
                   help="records to write, 20 per second (default 4000; at most 1000000)")
    p.add_argument("--corruption", default="mixed", metavar="KIND",
                   help="none, collision, plastic, raindrop, frozen (the image stops for 1-10 s), lag (the "
                        "steering comes 0.3-1 s late) or mixed: the paper's three (default mixed)")
    p.add_argument("--ratio", type=float, default=None,
                   help="corrupted share of the frames, in [0, 0.5) (default 1/11: the paper's 10:1)")
    p.add_argument("--seed", type=seed_int, default=0, help="room, track, driver and corruptions all follow from it")
    p.add_argument("--layout", default=None, help="oval, bean, hairpin, wiggle or random (default: by seed)")
    p.add_argument("--overwrite", action="store_true", help="replace a tub already at --out")
    p.add_argument("--overhead", action="store_true",
                   help="also write the ceiling-camera video latref/overhead.mp4 and its calibration")
    p.add_argument("--width", type=camera_side, default=160, help="camera width (default 160)")
    p.add_argument("--height", type=camera_side, default=120, help="camera height (default 120)")


def cmd_record(args):
    from donkey_latref.errors import LatrefError
    from donkey_latref.evaluation.sim.camera import CameraSpec
    from donkey_latref.evaluation.sim.recorder import check_args, record_session
    from donkey_latref.evaluation.sim.schedule import PAPER_RATIO
    from donkey_latref.sidecar import FOLDER, TRUTH_CSV
    ratio = PAPER_RATIO if args.ratio is None else args.ratio
    check_frames(args.frames)
    check_args(args.out, args.frames, args.corruption, ratio, args.layout, args.overwrite)
    try:
        camera = CameraSpec(width=args.width, height=args.height)
    except ValueError as exc:
        raise LatrefError(str(exc))

    def progress(done, total):
        print("  %d/%d frames" % (done, total), flush=True)

    try:
        truth = record_session(args.out, args.frames, args.corruption, ratio, args.seed, layout=args.layout,
                               overwrite=args.overwrite, overhead=args.overhead, camera=camera,
                               progress=progress if args.frames >= 2000 else None)
    except KeyboardInterrupt:
        if os.path.exists(os.path.join(args.out, "manifest.json")):
            print("latref: %s holds a partial recording without its truth; record it again with --overwrite"
                  % args.out, file=sys.stderr)
        raise
    bad = int(truth["label"].sum())
    kinds = truth[truth["label"] == 1]["kind"].value_counts().to_dict()
    print("%s: %d records, %d corrupted (%.1f%%) %s; truth in %s"
          % (args.out, len(truth), bad, 100.0 * bad / len(truth),
             ", ".join("%s %d" % kv for kv in sorted(kinds.items())) or "", os.path.join(args.out, FOLDER, TRUTH_CSV)))
    return 0


def cmd_demo(args):
    from donkey_latref.evaluation.sim.demo import run_demo
    check_frames(args.frames)
    run_demo(out=args.out, quick=args.quick, seed=args.seed, frames=args.frames, epochs=args.epochs,
             corruption=args.corruption, overwrite=True, pilots=args.pilots)
    return 0


def register(subparsers):
    sim = subparsers.add_parser("sim", help="the built-in driving simulator")
    sim_sub = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    sim.set_defaults(handler=lambda args: (sim.print_help(), 2)[1])
    p = sim_sub.add_parser("record", help="drive a simulated track and record a tub v2 with ground truth")
    _add_record_args(p)
    p.set_defaults(handler=cmd_record)

    p = subparsers.add_parser("demo", help="record a simulated session with corruptions, clean it, score it")
    p.add_argument("--quick", action="store_true",
                   help="a smoke run under a minute (1,500 frames, one plastic-film stretch) instead of about 2.5 minutes")
    p.add_argument("--out", default="latref-demo", metavar="DIR", help="where the tub and report go")
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--frames", type=int, default=None, help="override the session length (at most 1000000)")
    p.add_argument("--epochs", type=positive_int, default=None, help="override the training epochs")
    p.add_argument("--corruption", default=None, choices=DEMO_CORRUPTIONS,
                   help="what goes wrong (default mixed; --quick: plastic)")
    p.add_argument("--no-pilots", dest="pilots", action="store_false",
                   help="skip step 4, the short Table III (three pilots trained on all / latref-filtered / truly "
                        "clean frames, one lap each; about 1 minute of the demo's 2 on an idle 2-core machine)")
    p.set_defaults(handler=cmd_demo)
