"""`latref fit | score | clean | restore | report`: the core cleaning commands."""
import os
import sys

from donkey_latref import defaults as d
from donkey_latref.cli.checks import (RenamedOption, check_output_dir, int_between, non_negative_float,
                                      non_negative_int, positive_float, positive_int, seed_int)


PAPER_MODE = {"epochs": 100, "batch_size": 256, "lr": 5e-4, "rule": "margin", "margin": d.MARGIN,
              "decision": "pcc", "pcc_pixels": "all"}
#: the decision options -> their DecisionConfig field (``--decision`` is the config's ``signal``)
DECISION_OPTIONS = {"window": "window", "rule": "rule", "margin": "margin", "z": "z", "pcc_z": "pcc_z",
                     "colour_z": "colour_z", "spots_z": "spots_z", "lens_z": "lens_z", "decision": "signal",
                     "pcc_pixels": "pcc_pixels", "signals": "signals", "short_window": "short_window",
                     "extend_z": "extend_z"}


def _sci(x):
    return ("%.0e" % x).replace("e-0", "e-")            # 0.001 -> 1e-3


def _add_detector_args(p):
    g = p.add_argument_group("detector (defaults: see docs/method.md)")
    g.add_argument("--paper", action="store_true",
                   help="faithful mode: the paper's recipe (%(epochs)d epochs of batch %(batch_size)d, threshold "
                        "median - %(margin)g); explicit options still override" % PAPER_MODE)
    g.add_argument("--steps", type=positive_int, default=None,
                   help="training updates whatever the tub's length (default %d; a short tub gets more passes)"
                        % d.STEPS)
    g.add_argument("--epochs", type=positive_int, default=None,
                   help="train this many passes over the frames instead of a step budget (%d with --paper)"
                        % PAPER_MODE["epochs"])
    g.add_argument("--seed", type=seed_int, default=0)
    g.add_argument("--size", type=int_between(8, 256, "model input size"), default=64,
                   help="model input width = height in pixels (multiple of 8, at most 256)")
    g.add_argument("--latent", type=int_between(1, 4096, "latent dimension"), default=256,
                   help="latent dimension (Table I: 256; at most 4096)")
    g.add_argument("--lam", type=non_negative_float, default=1.0, help="weight of the latent reference loss (0 = ablation)")
    g.add_argument("--references", type=positive_int, default=200, help="reference set size M")
    g.add_argument("--ref-policy", choices=["random", "central"], default="random",
                   help="random: drawn once (paper); central: re-drawn after warm-up among typical frames")
    g.add_argument("--loss", choices=["l2", "mse"], default="l2", help="epsilon: per-sample L2 norm (paper) or MSE")
    g.add_argument("--batch-size", type=positive_int, default=None,
                   help="frames per update (default %d; %d with --paper)" % (d.BATCH_SIZE, PAPER_MODE["batch_size"]))
    g.add_argument("--lr", type=positive_float, default=None,
                   help="Adam learning rate (default %s; %s with --paper)" % (_sci(d.LR), _sci(PAPER_MODE["lr"])))
    g.add_argument("--pcc-pixels", choices=list(d.PCC_PIXEL_CHOICES), default=None,
                   help="how the PCC weighs pixels, learnt with the model: changing (default): each as much as "
                        "it changes over the training frames, so a hood or a fisheye's black corners weigh "
                        "nothing; all: every pixel the same (paper; the default with --paper)")
    g.add_argument("--threads", type=non_negative_int, default=0,
                   help="torch threads (0 = all cores; with --engine ray: each task's CPUs and threads, default 1)")


def _add_decision_args(p):
    g = p.add_argument_group("decision")
    g.add_argument("--window", type=positive_int, default=None,
                   help="median filter window in frames (default %d)" % d.WINDOW)
    g.add_argument("--rule", choices=["margin", "robust"], default=None,
                   help="margin: median - margin (paper); robust: median - max(floor, z * MAD-sigma)")
    g.add_argument("--margin", type=non_negative_float, default=None,
                   help="margin below the median (default %g)" % d.MARGIN)
    g.add_argument("--z", type=positive_float, default=None, help="robust rule: z (default %g)" % d.Z)
    g.add_argument("--pcc-z", type=non_negative_float, default=None,
                   help="fused: the z the PCC must cross (default %g, stricter than --z: a rare clean scene also "
                        "reconstructs badly; 5 flags more of them; 0 = the same as --z; docs/method.md)" % d.PCC_Z)
    g.add_argument("--colour-z", type=positive_float, default=None,
                   help="fused: the z the mean-colour signals (warmth, tint) must cross (default %g; docs/method.md)"
                        % d.COLOUR_Z)
    g.add_argument("--spots-z", type=positive_float, default=None,
                   help="fused: the z the round static spots (drops on the lens) must cross (default %g; "
                        "docs/method.md)" % d.SPOTS_Z)
    g.add_argument("--lens-z", type=non_negative_float, default=None,
                   help="fused: the z the lens signals' summed evidence (sharpness, static and spots together) "
                        "must cross where none of them alone does (default %g; 0 = off; docs/method.md)" % d.LENS_Z)
    g.add_argument("--decision", choices=["pcc", "fused"], default=None,
                   help="pcc: reconstruction PCC alone (paper); fused: PCC or image signals, robust z each")
    g.add_argument("--signal", dest="decision", choices=["pcc", "fused"], action=RenamedOption, new="--decision")
    g.add_argument("--signals", default=None, metavar="LIST",
                   help="fused: comma-separated signals (default %s; also %s)" % (
                       ",".join(d.FUSED_SIGNALS), ",".join(n for n in d.ALL_SIGNALS if n not in d.FUSED_SIGNALS)))
    g.add_argument("--short-window", type=non_negative_int, default=None,
                   help="fused: a second median window in frames for short crashes (default %d; 0 = off)"
                        % d.SHORT_WINDOW)
    g.add_argument("--extend-z", type=non_negative_float, default=None,
                   help="fused, offline: grow each flagged run to its stretch's edges on %d-frame medians of the "
                        "signal that decided it, never within this z of normal (default %g; 0 = off; docs/method.md)"
                        % (d.EXTEND_WINDOW, d.EXTEND_Z))


def _add_io_args(p):
    p.add_argument("--workdir", default=None,
                   help="keep latref files here instead of TUB/latref/ (needed for read-only tubs)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _add_engine_args(p, per_tub=False, threads=False):
    g = p.add_argument_group("fleet (docs/fleet.md)")
    g.add_argument("--engine", choices=["local", "ray"], default="local",
                   help="local: this process (default); ray: one tub per Ray task on the cluster RAY_ADDRESS names, "
                        "else a local Ray instance; each task takes --threads CPUs (default 1)")
    if per_tub:
        g.add_argument("--per-tub", action="store_true",
                       help="fit and score each tub on its own (a fleet of unrelated cars) instead of one model on all")
    if threads:
        g.add_argument("--threads", type=non_negative_int, default=0,
                       help="torch threads (0 = all cores; with --engine ray: each worker's CPUs, default 1)")


def _decision_config(args, base=None):
    from donkey_latref.offline.thresholds import DecisionConfig
    cfg = base.to_dict() if base is not None else DecisionConfig().to_dict()
    for key, field in DECISION_OPTIONS.items():
        v = getattr(args, key, None)
        if key == "signals" and v is not None:
            v = tuple(n.strip() for n in v.split(",") if n.strip())
        if v is None and getattr(args, "paper", False):
            v = PAPER_MODE.get(key)
        if v is not None:
            cfg[field] = v
    try:
        return DecisionConfig(**cfg)
    except ValueError as exc:
        from donkey_latref.errors import LatrefError
        raise LatrefError(str(exc))


def _detector(args):
    from donkey_latref.errors import LatrefError
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.model import CAEConfig
    from donkey_latref.offline.training import TrainConfig
    try:
        cae = CAEConfig(width=args.size, height=args.size, latent_dim=args.latent)
        paper = PAPER_MODE if args.paper else {}

        def pick(name):        # what was asked, else the paper's (--paper), else the default
            given = getattr(args, name, None)
            return given if given is not None else paper.get(name, getattr(TrainConfig, name))
        epochs, steps = pick("epochs"), pick("steps")
        if args.steps is not None and args.epochs is None:
            epochs = 0         # --steps asks for a budget, with --paper too
        train = TrainConfig(epochs=epochs, steps=steps, batch_size=pick("batch_size"), lr=pick("lr"),
                            lam=args.lam, n_references=args.references, loss=args.loss, seed=args.seed,
                            references=args.ref_policy,
                            threads=args.threads, per_tub_sample=getattr(args, "per_tub_sample", None) or 0)
    except ValueError as exc:
        raise LatrefError(str(exc))
    return LatrefDetector(cae=cae, train=train, decision_config=_decision_config(args))


def _print_results(results):
    from donkey_latref.sidecar import SCORES_CSV
    for r in results:
        s = r.summary
        line = "%s: %d/%d live frames flagged (threshold %.4f, median PCC %.4f)" % (
            r.path.name, s["flagged"], s["live"], s["threshold"], s["pcc_median"])
        by = (s.get("flagged_by") or {}).get("frames")
        if by:
            line += ", by " + ", ".join("%s %d" % kv for kv in sorted(by.items(), key=lambda kv: -kv[1]))
        if s["unscored"]:
            line += ", %d unscored" % len(s["unscored"])
        if s.get("applied"):
            line += ", %d newly soft-deleted" % s.get("newly_deleted", 0)
            if s.get("undeleted"):
                line += ", %d of latref's earlier deletions restored (no longer flagged)" % s["undeleted"]
        print(line)
        short = _short_tub_note(s)
        if short:
            print(short)
        print("  scores: %s" % (r.sidecar / SCORES_CSV))


#: a fused decision reads each signal's typical value and spread off the tub's own frames: under this
#: many of its median windows (2,000 records at 20 Hz) the shared tubs cut short got more than one
#: false event per 10,000 clean frames (benchmarks/tub_length.py, docs/results.md "Short tubs")
SHORT_TUB_WINDOWS = 20


def _windows(scored, recording, config):
    """(how many of the decision's median windows ``scored`` frames fill, the window in the tub's own
    records: scaled below 15 Hz, over every m-th record from 30 Hz)."""
    recording = recording or {}
    window = int((recording.get("durations") or config).get("window") or 0) * int(recording.get("judged_every") or 1)
    return (scored // window if window > 0 else 0), window


def _short_tub_note(summary):
    """One line for a tub too short for its spreads to be read reliably, or None."""
    cfg = summary.get("decision_config") or {}
    if cfg.get("signal") != "fused" or not summary.get("flagged"):
        return None                      # measured for the fused decision; nothing flagged, nothing to review
    n, window = _windows(summary["scored"], summary.get("recording"), cfg)
    if window < 1 or n >= SHORT_TUB_WINDOWS:
        return None
    return ("  note: a short tub (%d scored frames, %d windows of %d records): latref judges each frame against "
            "what is usual in the same tub, and tubs this short got more false events (latref's "
            "docs/results.md, \"Short tubs\"); review what it flagged" % (summary["scored"], n, window))


def _short_calibration_note(results, config):
    """One line when the car's calibration (pooled over the training tubs) fills few windows, or None."""
    if config.signal != "fused":
        return None
    cfg = config.to_dict()
    n = sum(_windows(int((r.anomaly >= 0).sum()), r.recording, cfg)[0] for r in results)
    if n >= SHORT_TUB_WINDOWS:
        return None
    return ("note: the model's calibration, what the car judges its frames by, was read off %d windows of "
            "the training tubs, as uncertain as a short tub's (latref's docs/results.md, \"Short tubs\"): "
            "train on more driving of the track" % n)


def _model_folder_ours(path):
    """False when the folder holds a config.json or model.pt that a latref fit did not write
    (a refit replaces its own model files, never someone else's)."""
    from donkey_latref.offline.estimator import saved_config
    files = [os.path.join(path, n) for n in ("config.json", "model.pt")]
    return not any(os.path.exists(f) for f in files) or saved_config(path) is not None   # a save cut off: ours


def cmd_fit(args):
    if args.engine == "ray":
        from donkey_latref.cli import fleet_commands as fleet
        return fleet.fit(args)
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.ledger import one_writer
    from donkey_latref.offline.training import use_threads
    args.out = check_output_dir(args.out, ours=_model_folder_ours, purpose="a latref model")   # before training
    use_threads(args.threads)           # from the first frame decoded: the features use BLAS too
    with one_writer(args.tubs, model_dirs=[args.out]):
        det, _, results = pipeline.fit(args.tubs, _detector(args), args.workdir, progress=not args.quiet)
        det.save(args.out)
    print("model %s saved to %s (offline threshold %.4f)" % (det.model_id, args.out, det.threshold_))
    short = _short_calibration_note(results, det.decision_config)
    if short:
        print(short)
    return 0


def cmd_score(args):
    if args.engine == "ray":
        from donkey_latref.cli import fleet_commands as fleet
        return fleet.score(args)
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    from donkey_latref.offline.ledger import one_writer
    from donkey_latref.offline.training import use_threads
    det = LatrefDetector.load(args.model)
    det.decision_config = _decision_config(args, det.decision_config)
    use_threads(args.threads)
    with one_writer(args.tubs):
        _print_results(pipeline.score(args.tubs, det, args.workdir, apply=args.apply, progress=not args.quiet))
    return 0


def cmd_clean(args):
    if args.engine == "ray" or args.per_tub:
        from donkey_latref.cli import fleet_commands as fleet
        return fleet.clean(args)
    from donkey_latref.offline import pipeline
    if args.model_out:
        args.model_out = check_output_dir(args.model_out, "--model-out", ours=_model_folder_ours,
                                          purpose="a latref model")
    from donkey_latref.offline.ledger import one_writer
    from donkey_latref.offline.training import use_threads
    use_threads(args.threads)           # from the first frame decoded: the features use BLAS too
    with one_writer(args.tubs, model_dirs=[args.model_out]):
        det, results = pipeline.clean(args.tubs, _detector(args), args.workdir, apply=args.apply,
                                      progress=not args.quiet, model_out=args.model_out)
        _print_results(results)
        short = _short_calibration_note(results, det.decision_config) if args.model_out else None
        if short:
            print(short)
        if args.report:
            from donkey_latref.offline.report import write_report
            for r in results:
                print("  report: %s" % write_report(r.path, workdir=args.workdir, detector=det))
    return 0


def cmd_restore(args):
    from donkey_latref.offline import ledger
    from donkey_latref.offline.tubs import check_is_tub
    from donkey_latref.sidecar import sidecar_dir
    from donkey_latref.errors import LatrefError
    failed = 0
    for tub in args.tubs:               # each tub on its own: one without a ledger stops no other
        try:
            path = check_is_tub(tub)
            with ledger.one_writer([path]):
                n = ledger.restore(path, sidecar_dir(path, args.workdir, create=False))
        except LatrefError as exc:
            print("latref: error: %s" % exc, file=sys.stderr)
            failed += 1
            continue
        print("%s: restored %d record(s) latref had soft-deleted" % (path.name, n))
    return 2 if failed else 0


def cmd_convert_v1(args):
    from donkey_latref.offline.tub_v1 import convert
    s = convert(args.tub, args.out)
    notes = ["%d excluded by the owner, soft-deleted" % s["excluded"]] if s["excluded"] else []
    if s["cuts"]:
        notes.append("%d cut(s) where records are missing or their times jump" % s["cuts"])
    if s["unreadable_records"]:
        notes.append("%d unreadable record file(s) skipped" % s["unreadable_records"])
    if s["missing_files"]:
        notes.append("%d image file(s) missing" % s["missing_files"])
    print("%s: %d records copied into the tub v2 %s%s" % (args.tub, s["records"], s["tub"],
                                                          " (%s)" % "; ".join(notes) if notes else ""))
    return 0


def cmd_report(args):
    from donkey_latref.offline.ledger import one_writer
    from donkey_latref.offline.report import write_report
    for tub in args.tubs:
        with one_writer([tub]):
            print(write_report(tub, workdir=args.workdir, model_dir=args.model))
    return 0


def register(subparsers):
    p = subparsers.add_parser("fit", help="train the detector on tubs (unlabeled)")
    p.add_argument("tubs", nargs="+", metavar="TUB")
    p.add_argument("--out", required=True, metavar="MODEL_DIR")
    p.add_argument("--per-tub-sample", type=positive_int, default=None, metavar="N",
                   help="train on at most N frames of each tub, drawn with --seed (one model for a fleet: a long tub "
                        "does not drown the others); the threshold still sees every frame")
    _add_detector_args(p)
    _add_decision_args(p)
    _add_io_args(p)
    _add_engine_args(p)
    p.set_defaults(handler=cmd_fit)

    p = subparsers.add_parser("score", help="score and tag tubs with a fitted model")
    p.add_argument("tubs", nargs="+", metavar="TUB")
    p.add_argument("--model", required=True, metavar="MODEL_DIR")
    p.add_argument("--apply", action="store_true", help="soft-delete flagged records (reversible: latref restore)")
    _add_decision_args(p)
    _add_io_args(p)
    _add_engine_args(p, threads=True)
    p.set_defaults(handler=cmd_score)

    p = subparsers.add_parser("clean", help="fit + score + tag in one go")
    p.add_argument("tubs", nargs="+", metavar="TUB")
    p.add_argument("--apply", action="store_true", help="soft-delete flagged records (reversible: latref restore)")
    p.add_argument("--model-out", default=None, metavar="MODEL_DIR", help="also save the fitted model here")
    p.add_argument("--report", action="store_true", help="also write the report")
    _add_detector_args(p)
    _add_decision_args(p)
    _add_io_args(p)
    _add_engine_args(p, per_tub=True)
    p.set_defaults(handler=cmd_clean)

    p = subparsers.add_parser("restore", help="undo exactly what latref soft-deleted")
    p.add_argument("tubs", nargs="+", metavar="TUB")
    p.add_argument("--workdir", default=None)
    p.set_defaults(handler=cmd_restore)

    p = subparsers.add_parser("convert-v1", help="copy a tub v1 (donkeycar 3: record_N.json) into a new tub v2, "
                                                 "keeping its images, record times and the owner's exclusions")
    p.add_argument("tub", metavar="TUB_V1")
    p.add_argument("--out", required=True, metavar="NEW_TUB", help="a folder that does not exist yet")
    p.set_defaults(handler=cmd_convert_v1)

    p = subparsers.add_parser("report", help="PNG + HTML report of a scored tub")
    p.add_argument("tubs", nargs="+", metavar="TUB")
    p.add_argument("--model", default=None, metavar="MODEL_DIR",
                   help="model for the reconstruction gallery (default: the one saved by clean, if any)")
    p.add_argument("--workdir", default=None)
    p.set_defaults(handler=cmd_report)
