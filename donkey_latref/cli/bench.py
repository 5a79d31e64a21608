"""`latref bench detect`: the detection benchmark (paper Table II, Figs 4-6) on real tubs; `latref bench redecide`:
its finished cells under other decision settings; `latref bench drive`: Table III."""
from donkey_latref.cli.checks import check_output_dir, non_negative_int


def _bench_out(args, kind):
    """--out (or its default): a folder the benchmark may write - never a tub, a file or a read-only place."""
    return check_output_dir("latref-bench/%s-%s" % (kind, args.profile) if args.out is None else args.out,
                            purpose="the benchmark's cells and table")


def cmd_detect(args):
    from donkey_latref.evaluation import bench_detect
    cells, table = bench_detect.run(profile=args.profile, out=_bench_out(args, "detect"), methods=args.methods,
                                    datasets=args.datasets, seeds=args.seeds, tubs_root=args.tubs,
                                    threads=args.threads, figures=not args.no_figures,
                                    report_only=args.report_only, draws=args.draws)
    fresh = sum(1 for c in cells if not c.get("cached"))
    print("%d cells (%d computed, %d from cache); table: %s" % (len(cells), fresh, len(cells) - fresh, table))
    return 0


def cmd_redecide(args):
    from donkey_latref.evaluation import redecide
    settings = [redecide.parse_setting(text) for text in args.set]
    print("\n".join(redecide.table(args.out, settings, clean_tubs=args.clean_tubs, per_dataset=args.per_dataset)))
    return 0


def register(subparsers):
    p = subparsers.add_parser("bench", help="benchmarks (detection: ours vs ablation vs GCL vs CleanVision)")
    sub = p.add_subparsers(dest="bench_command", metavar="BENCH")
    p.set_defaults(handler=lambda args: p.print_help() or 2)
    d = sub.add_parser("detect", help="run/resume the detection grid and write the table and figures")
    d.add_argument("--profile", default="quick",
                   choices=["tiny", "quick", "long", "injected", "heldout", "heldout_b", "heldout_c", "heldout_d",
                            "heldout_e", "heldout_f", "heldout_g", "paper"],
                   help="quick: CPU subsets, few epochs; long: quick's datasets, 30/10 epochs; "
                        "injected: quick cut to 1,320 frames (every kind on every tub on a CPU); "
                        "heldout: injected's sizes, the lens kinds written apart from the detector; "
                        "heldout_b: the same, a second family (film, drops, soft drops); "
                        "heldout_c: the same, a third (crashes, frozen and blank cameras); "
                        "heldout_d: the same, a fourth (partial frames, interference bands, a lost sync); "
                        "heldout_e: the same, a fifth (faults of a CSI link, a USB webcam, the image processor); "
                        "heldout_f: the same, a sixth (a WiFi H.264 stream, a rolling shutter, the pipeline, the sensor); "
                        "heldout_g: the same, a seventh (the car's power, its camera mount, heat and light, capture races); "
                        "paper: 16,000 + 1,600 frames, 100/10 epochs (GPU)")
    d.add_argument("--out", default=None, metavar="DIR", help="cells, datasets, table (default latref-bench/detect-PROFILE)")
    d.add_argument("--methods", nargs="+", default=None, metavar="M",
                   help="paper latref ablation gcl cleanvision stats (default: all)")
    d.add_argument("--datasets", nargs="+", default=None, metavar="D",
                   help="names or prefixes: office, tlz, cups, sim, office-raindrop, raindrop ... (default: all)")
    d.add_argument("--seeds", type=int, default=3, help="seeds per trained method (default 3)")
    d.add_argument("--draws", type=int, default=1, metavar="N",
                   help="draw each real-tub corruption N times (other stretches, looks, part of the tub; default 1)")
    d.add_argument("--tubs", default=None, metavar="DIR", help="folder of the source tubs (default ../shared/tubs)")
    d.add_argument("--threads", type=non_negative_int, default=0, help="torch threads (0 = torch's default)")
    d.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    d.add_argument("--report-only", action="store_true",
                   help="compute nothing: tabulate the finished cells already under --out")
    d.set_defaults(handler=cmd_detect)

    e = sub.add_parser("redecide", help="re-decide a finished detection grid under other decision settings (no refit)")
    e.add_argument("--out", required=True, metavar="DIR", help="the --out folder of a finished `latref bench detect` run")
    e.add_argument("--set", action="append", default=[], metavar="KEY=VALUE[,KEY=VALUE]",
                   help="a decision (DecisionConfig) setting to try, e.g. short_z=4.5 (repeatable; each is one row)")
    e.add_argument("--clean-tubs", action="store_true",
                   help="also fit the default on each full shared tub (a few minutes, cached) and count its flags")
    e.add_argument("--per-dataset", action="store_true",
                   help="one column per dataset and draw (default: the draws of a dataset pooled, mean R / P)")
    e.set_defaults(handler=cmd_redecide)

    r = sub.add_parser("drive", help="Table III: pilots on all / latref-filtered / truly clean data, closed-loop CTE")
    r.add_argument("--profile", default="quick", choices=["tiny", "quick", "paper"],
                   help="quick: 2,200-frame sessions, 24 epochs (CPU); paper: 16,000 + 1,600 frames, 100 epochs (GPU)")
    r.add_argument("--out", default=None, metavar="DIR", help="cells, sessions, table (default latref-bench/drive-PROFILE)")
    r.add_argument("--corruptions", nargs="+", default=None, metavar="C", help="collision plastic raindrop frozen lag (default: all)")
    r.add_argument("--pilots", nargs="+", default=None, metavar="P", help="h_hat_clean h h_clean h_clean_norec (default: all; h_clean_norec on "
                   "collision only)")
    r.add_argument("--seeds", type=int, default=None, help="seeds per pilot (default: the profile's: quick 16, paper 12)")
    r.add_argument("--threads", type=non_negative_int, default=1, help="torch threads (default 1)")
    r.add_argument("--report-only", action="store_true", help="compute nothing: tabulate the finished cells")
    r.set_defaults(handler=cmd_drive)


def cmd_drive(args):
    from donkey_latref.evaluation import bench_drive
    cells, table = bench_drive.run(profile=args.profile, out=_bench_out(args, "drive"), corruptions=args.corruptions,
                                   pilots=args.pilots, seeds=args.seeds, threads=args.threads,
                                   report_only=args.report_only)
    fresh = sum(1 for c in cells if not c.get("cached"))
    print("%d cells (%d computed, %d from cache); table: %s" % (len(cells), fresh, len(cells) - fresh, table))
    return 0
