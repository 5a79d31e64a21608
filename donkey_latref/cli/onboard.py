"""`latref export | install-template | train-pilot`: getting models and the template onto the car.

Heavy imports (torch, onnx, donkeycar) happen inside the handlers. This file
and install-template stay Python 3.6-safe: they run on a Jetson Nano.
"""
import argparse
import os

from donkey_latref import defaults
from donkey_latref.cli.checks import (check_output_file, finite_float, int_between, latref_onnx, non_negative_int,
                                      positive_float, positive_int, seed_int)
from donkey_latref.fsutil import is_writable
from donkey_latref.sidecar import refuse_tub_path

TEMPLATE_FILES = ("latref.py", "cfg_latref.py")
TEMPLATE_MARKER = "donkey-latref-template"


# -- export ----------------------------------------------------------------------
def cmd_export(args):
    from donkey_latref import model_card
    from donkey_latref.offline import export
    # an existing file only if it is a detector latref exported: never model.pt, a pilot or another program's
    args.out = check_output_file(args.out, kind="a latref detector model (.onnx)", ours=latref_onnx("detector"))
    det, path = export.export_model_dir(args.model_dir, args.out, threshold=args.threshold,
                                        source_size=args.source_size, int8=args.weights == "int8")
    card = model_card.read(export.read_metadata(path))
    rec_diff, pcc_diff = _parity(det, path)
    import onnx
    model = onnx.load(str(path))
    print("exported %s -> %s (%.1f kB)" % (args.model_dir, path, os.path.getsize(str(path)) / 1024.0))
    print("  opset %d, IR version %d; contract %s" % (model.opset_import[0].version, model.ir_version,
                                                      card.contract.to_json()))
    print("  model %s, threshold %.9g, window %d, trained on %s frames" % (
        card.model_id, card.threshold, card.window, "%dx%d" % card.source_size if card.source_size else "unknown-size"))
    print("  onnxruntime vs torch on 8 random frames: max |diff| reconstruction %.2e, pcc %.2e (%s)"
          % (rec_diff, pcc_diff, "int8 fully connected weights; --weights float32 keeps them as trained"
             if args.weights == "int8" else "float32 weights, as trained"))
    return 0


def _parity(det, path):
    import numpy as np
    import onnxruntime
    import torch
    from donkey_latref.offline.export import ScoringGraph
    rng = np.random.RandomState(0)
    x = rng.rand(8, 3, det.cae.height, det.cae.width).astype(np.float32)
    sess = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    rec, pcc = sess.run(["reconstruction", "pcc"], {"image": x})
    with torch.no_grad():
        t_rec, t_pcc = ScoringGraph.of(det)(torch.from_numpy(x))
    return float(np.abs(rec - t_rec.numpy()).max()), float(np.abs(pcc - t_pcc.numpy()).max())


# -- install-template --------------------------------------------------------------
def template_source_dir():
    import donkey_latref
    return os.path.join(os.path.dirname(os.path.abspath(donkey_latref.__file__)), "templates")


def donkeycar_templates_dir():
    """donkeycar's installed templates folder, found without importing donkeycar (no banner, no deps)."""
    import importlib.util
    from donkey_latref.errors import LatrefError
    spec = importlib.util.find_spec("donkeycar")
    if spec is None or not spec.submodule_search_locations:
        raise LatrefError("donkeycar is not installed in this Python (%s); install it first" % _python())
    folder = os.path.join(list(spec.submodule_search_locations)[0], "templates")
    if not os.path.isdir(folder):
        raise LatrefError("donkeycar at %s has no templates folder" % os.path.dirname(folder))
    return folder


def _python():
    import sys
    return sys.executable


def is_ours(path):
    """True when ``path`` carries the latref header line (so install-template may replace it)."""
    try:
        with open(path) as f:
            head = [f.readline() for _ in range(5)]
    except (OSError, UnicodeDecodeError):
        return False
    return any(TEMPLATE_MARKER in line for line in head)


def install_templates(target=None, force=False):
    """Copy latref.py and cfg_latref.py into ``target`` (default: donkeycar's templates folder).

    Idempotent; replaces only files that carry latref's header line (an earlier
    install), refuses anything else unless ``force``. Returns [(file, action)].
    """
    import shutil
    import tempfile
    from donkey_latref.errors import LatrefError
    source = template_source_dir()
    target = target or donkeycar_templates_dir()
    if not os.path.isdir(target):
        raise LatrefError("%s is not a folder" % target)
    refuse_tub_path(target, "--target")
    plan = []
    for name in TEMPLATE_FILES:
        src, dst = os.path.join(source, name), os.path.join(target, name)
        if not os.path.isfile(src):
            raise LatrefError("this donkey-latref install lacks its template %s" % src)
        with open(src, "rb") as f:
            new = f.read()
        if os.path.exists(dst):
            with open(dst, "rb") as f:
                old = f.read()
            if old == new:
                plan.append((name, "up to date", None, dst))
                continue
            if not is_ours(dst) and not force:
                raise LatrefError("%s exists and was not installed by latref (no '%s' header); move it away or pass "
                                  "--force" % (dst, TEMPLATE_MARKER))
            plan.append((name, "upgraded", new, dst))
        else:
            plan.append((name, "installed", new, dst))
    if any(data is not None for _, _, data, _ in plan) and not is_writable(target):
        # root passes os.access: a folder without write bits is still read-only (up to date: nothing to write)
        raise LatrefError("cannot write %s: the folder is read-only; run with the rights of the Python that has "
                          "donkeycar, or pass --target" % target)
    for name, action, data, dst in plan:   # every check passed: now write
        if data is None:
            continue
        try:
            fd, tmp = tempfile.mkstemp(prefix=".latref-", dir=target)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            shutil.copymode(os.path.join(source, name), tmp)
            os.replace(tmp, dst)
        except OSError as exc:
            raise LatrefError("cannot write %s (%s); run with the rights of the Python that has donkeycar, or pass "
                              "--target" % (dst, exc.strerror or exc))
    return [(name, action, dst) for name, action, _, dst in plan]


def cmd_install_template(args):
    for name, action, dst in install_templates(args.target, force=args.force):
        print("%-12s %s -> %s" % (action, name, dst))
    print("now: donkey createcar --path ~/mycar --template latref")
    return 0


# -- train-pilot ---------------------------------------------------------------
def cmd_train_pilot(args):
    from donkey_latref.errors import LatrefError
    from donkey_latref.offline.pilot_training import PilotConfig, train_pilot_tubs
    try:
        base = PilotConfig.paper() if args.arch == "paper" else PilotConfig()
        size = args.size
        cfg = PilotConfig(width=args.width or size or base.width, height=args.height or size or base.height,
                          throttle=not args.steering_only if args.arch == "small" else args.throttle_head,
                          epochs=args.epochs or base.epochs, batch_size=args.batch_size or base.batch_size,
                          lr=args.lr or base.lr, seed=args.seed, threads=args.threads, arch=args.arch,
                          patience=args.patience)
    except ValueError as exc:
        raise LatrefError(str(exc))
    args.out = check_output_file(args.out, kind="a latref pilot model (.onnx)", ours=latref_onnx("pilot"),
                                 inputs=args.tubs)   # before training, not after
    from donkey_latref.offline.ledger import one_writer
    with one_writer(args.tubs):              # the tubs' frame caches
        path, summary = train_pilot_tubs(args.tubs, args.out, cfg, workdir=args.workdir,
                                         keep_tagged=args.keep_tagged, progress=not args.quiet)
    for t in summary["tubs"]:
        print("%s: %d records used (%d soft-deleted, %d tagged anomalous, %d unusable, %d without finite "
              "controls left out)" % (os.path.basename(t["tub"]), t["used"], t["deleted"], t["tagged_dropped"],
                                      t["unusable"], t.get("no_controls", 0)))
    history = summary["history"]
    kept = next((k for k, rec in enumerate(history) if rec.get("best")), len(history) - 1)   # early stopping's pick
    rec = history[kept]
    print("pilot (%s, %s arch, epoch %d of %d kept) saved to %s: train MSE %.4f%s" % (
        "+".join(cfg.outputs), cfg.arch, kept + 1, len(history), path, rec["train_mse"],
        ", validation MSE %.4f" % rec["val_mse"] if "val_mse" in rec else ""))
    return 0


def register(subparsers):
    p = subparsers.add_parser("export", help="export a fitted detector to ONNX for the car (CAE + PCC)")
    p.add_argument("model_dir", metavar="MODEL_DIR")
    p.add_argument("--out", required=True, metavar="DETECTOR.onnx")
    p.add_argument("--threshold", type=finite_float, default=None,
                   help="decision threshold on the median PCC (default: the model's offline threshold)")
    p.add_argument("--source-size", default=None, metavar="WxH",
                   help="camera frame size it was trained on (default: read from its training tubs)")
    p.add_argument("--weights", choices=defaults.WEIGHTS, default=defaults.EXPORT_WEIGHTS,
                   help="int8 (default): the fully connected layers' weights in int8, what keeps the car's part "
                        "within 1.0 ms on a CPU, PCC within about 1e-3 of torch; float32: every weight as trained, "
                        "for a car that runs the model on its GPU (docs/car.md)")
    p.add_argument("--int8", dest="weights", action="store_const", const="int8",
                   help=argparse.SUPPRESS)      # what it meant before int8 became the default
    p.set_defaults(handler=cmd_export)

    p = subparsers.add_parser("install-template", help="add the latref car template to donkeycar (createcar)")
    p.add_argument("--target", default=None, metavar="DIR",
                   help="templates folder (default: the installed donkeycar's)")
    p.add_argument("--force", action="store_true", help="replace files latref did not install")
    p.set_defaults(handler=cmd_install_template)

    p = subparsers.add_parser("train-pilot", help="train a small steering(+throttle) CNN and export it to ONNX")
    p.add_argument("tubs", nargs="+", metavar="TUB")
    p.add_argument("--out", required=True, metavar="PILOT.onnx")
    p.add_argument("--arch", default="small", choices=["small", "paper"],
                   help="small: 4-conv CNN, 64x64, steering+throttle (defaults 10 epochs, batch 128, lr 1e-3); "
                        "paper: Table I controller, 160x120, steering only (100 epochs, batch 512, lr 5e-5)")
    p.add_argument("--epochs", type=positive_int, default=None, help="default: by --arch")
    pixels = int_between(8, 640, "pilot input size")     # a camera frame at most: a model that fits in memory
    p.add_argument("--size", type=pixels, default=None, help="model input width = height (default: by --arch; at most 640)")
    p.add_argument("--width", type=pixels, default=None)
    p.add_argument("--height", type=pixels, default=None)
    p.add_argument("--steering-only", action="store_true", help="small arch: learn steering only (throttle from config)")
    p.add_argument("--throttle-head", action="store_true", help="paper arch: add a second (throttle) head")
    p.add_argument("--patience", type=non_negative_int, default=0,
                   help="early stopping on the held-out last 10%% of records: epochs without improvement (0 = off)")
    p.add_argument("--batch-size", type=positive_int, default=None, help="default: by --arch")
    p.add_argument("--lr", type=positive_float, default=None, help="default: by --arch")
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--threads", type=non_negative_int, default=0, help="torch threads (0 = all cores)")
    p.add_argument("--keep-tagged", action="store_true", help="also train on records latref tagged anomalous")
    p.add_argument("--workdir", default=None, help="frame cache / scores folder for read-only tubs")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(handler=cmd_train_pilot)


def main(argv=None):
    """`python -m donkey_latref.cli.onboard install-template`: these commands alone, for a car
    whose Python (3.6 on a Jetson Nano) cannot import every room of the full `latref` command."""
    import argparse
    from donkey_latref.cli import dispatch
    parser = argparse.ArgumentParser(prog="python -m donkey_latref.cli.onboard")
    register(parser.add_subparsers(dest="command", metavar="COMMAND"))
    return dispatch(parser, parser.parse_args(argv))


if __name__ == "__main__":
    import sys
    sys.exit(main())
