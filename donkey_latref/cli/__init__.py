"""The ``latref`` command. Each module here registers its own subcommands and
imports its room lazily inside the handler, so ``latref --help`` stays instant.

A handler returns an exit code; a LatrefError becomes one line on stderr and
exit 2; anything else is a bug and keeps its traceback (with exit 1).
"""
import argparse
import importlib
import logging
import sys

from donkey_latref import __version__
from donkey_latref.errors import LatrefError

COMMAND_MODULES = ("core", "onboard", "sim", "bench", "cte", "evaluate", "review")


def build_parser():
    parser = argparse.ArgumentParser(
        prog="latref", description="Find corrupted frames in DonkeyCar tubs without labels.")
    parser.add_argument("--version", action="version", version="donkey-latref " + __version__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module("donkey_latref.cli." + name)
        except ImportError as exc:
            if exc.name == "donkey_latref.cli." + name:
                continue  # that room is not installed in this build
            raise
        module.register(subparsers)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    for noisy in ("donkeycar", "PIL", "matplotlib"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    return dispatch(parser, args)


#: what the `[train]` / `[bench]` extras bring: a command that needs one of them on a car says so in one line
TRAINING_MACHINE_MODULES = ("torch", "onnx", "matplotlib", "scipy", "sklearn", "pandas", "tqdm", "cleanvision",
                            "threadpoolctl", "donkeycar")


def dispatch(parser, args):
    """Run the chosen handler: a LatrefError is one line and exit 2, Ctrl-C exit 130."""
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    try:
        rc = int(args.handler(args) or 0)
        sys.stdout.flush()      # a closed pipe shows here, inside the try, not as an error at exit
        return rc
    except LatrefError as exc:
        print("latref: error: %s" % exc, file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        package = (exc.name or "").split(".")[0]
        if package not in TRAINING_MACHINE_MODULES or _installed(package):
            raise                   # ours, a typo, or a too-old package: a bug or a broken install, keep the traceback
        print("latref: error: `latref %s` needs %s, which this Python lacks: it runs on the training machine "
              "(pip install \"donkey-latref[train]\"); on the car only `install-template` is needed"
              % (getattr(args, "command", "") or "", package), file=sys.stderr)
        return 2
    except BrokenPipeError as exc:
        if _stdout_closed():    # `latref ... | head`: the reader has all it wanted; no error, no traceback at exit
            return 0
        print("latref: error: %s" % exc, file=sys.stderr)       # a pipe latref writes to as an output file
        return 2
    except OSError as exc:      # a disk full, a permission, a path that vanished: one line (-v: the traceback)
        logging.getLogger(__name__).debug("I/O error", exc_info=True)
        print("latref: error: %s" % exc, file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("latref: interrupted", file=sys.stderr)
        return 130



def _installed(package):
    import importlib.util
    try:
        return importlib.util.find_spec(package) is not None
    except (ImportError, ValueError):
        return False


def _stdout_closed():
    """Whether stdout's reader has gone (then stdout writes to devnull from here, for Python's exit
    flush). Where poll() is missing (Windows) a broken pipe is taken for stdout's."""
    import os
    import select
    try:
        fd = sys.stdout.fileno()
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        closed = any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0))   # Linux / BSD
    except (AttributeError, OSError, ValueError):
        closed = True
    if closed:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return closed


if __name__ == "__main__":
    sys.exit(main())
