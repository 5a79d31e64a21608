"""Argument types and output-path checks shared by the subcommands: bad input is refused by
argparse or before any training starts, with one line - never minutes later as a traceback.

Python 3.6-safe, standard library only (``latref export`` / ``install-template`` run on a Nano).
"""
import argparse
import math
import os
import sys

from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import is_writable, nearest_existing, read_json_object
from donkey_latref.sidecar import refuse_tub_path


def _number(kind, text, lowest, strict):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError("%r is not %s" % (text, "an integer" if kind is int else "a number"))
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError("%r is not a finite number" % text)
    if value < lowest or (strict and value == lowest):
        raise argparse.ArgumentTypeError("%r must be %s %s" % (text, ">" if strict else ">=", lowest))
    return value


class RenamedOption(argparse.Action):
    """An option's old spelling, kept working for one release: it fills the new option and says so on
    stderr (scripts in the field still pass it). ``new``: the new spelling, for the message."""

    def __init__(self, option_strings, dest, new=None, **kwargs):
        self.new = new
        kwargs.setdefault("help", argparse.SUPPRESS)
        super(RenamedOption, self).__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        print("latref: warning: %s is now %s; %s goes in the next release" % (option_string, self.new, option_string),
              file=sys.stderr)
        setattr(namespace, self.dest, values)


def positive_int(text):
    return _number(int, text, 0, True)


def non_negative_int(text):
    return _number(int, text, 0, False)


def positive_float(text):
    return _number(float, text, 0.0, True)


def non_negative_float(text):
    return _number(float, text, 0.0, False)


def finite_float(text):
    return _number(float, text, -math.inf, False)


def int_between(lowest, highest, what="value"):
    """An argparse type: an integer in [lowest, highest] (a seed numpy takes, a model that fits in memory)."""
    def check(text):
        value = _number(int, text, lowest, False)
        if value > highest:
            raise argparse.ArgumentTypeError("%r is too large for a %s (at most %d)" % (text, what, highest))
        return value
    check.__name__ = what
    return check


#: seeds go to numpy, torch and random alike: numpy's legacy seeding takes 0 .. 2**32 - 1
seed_int = int_between(0, 2 ** 32 - 1, "seed")


def _writable_parent(path):
    parent = nearest_existing(os.path.dirname(os.path.abspath(path)))   # below it, the folders to create
    if not is_writable(parent):
        raise LatrefError("cannot write %s: %s is read-only" % (path, parent))


def _check_path_text(path, what):
    path = os.path.expanduser(str(path))
    if not path.strip():
        raise LatrefError("%s is empty; give a path" % what)
    return path


def json_holds(path, key, value=None):
    """Whether ``path`` is a JSON object with ``key`` (equal to ``value`` when given): how an output
    check tells a file latref wrote (a model's config.json, a CTE summary or calibration) from
    someone else's file of the same name."""
    data = read_json_object(path)
    return data is not None and key in data and (value is None or data[key] == value)


def is_onnx_name(path):
    return str(path).lower().endswith(".onnx")


def latref_onnx(kind):
    """An ``ours`` for check_output_file: an .onnx file holding a latref model of ``kind`` ("detector",
    "pilot"), so a re-export replaces the last one and never a pilot, the other kind, or another
    program's model of the same extension."""
    def ours(path):
        from donkey_latref.model_card import META_KIND
        if not is_onnx_name(path):
            return False
        try:
            import onnx
        except ImportError as exc:
            raise LatrefError("cannot tell whether %s is a latref model to replace: %s" % (path, exc))
        try:
            model = onnx.load(str(path), load_external_data=False)
        except Exception:                  # unreadable: not a file latref can tell is its own
            return False
        return {p.key: p.value for p in model.metadata_props}.get(META_KIND) == kind
    return ours


def check_output_dir(path, what="--out", ours=None, purpose="the model"):
    """A folder latref will (re)write: refused when it is a file, a tub, cannot be created, or when
    ``ours`` (a predicate on the folder) says it holds a file of the names latref writes that latref
    did not write - someone's data is never written over."""
    path = _check_path_text(path, what)
    if os.path.exists(path) and not os.path.isdir(path):
        raise LatrefError("%s %s is a file; give a folder for %s" % (what, path, purpose))
    refuse_tub_path(path, what, folder_ok=True)
    refuse_tub_path(os.path.realpath(path), what, folder_ok=True)
    if os.path.isdir(path):
        if not is_writable(path):
            raise LatrefError("cannot write %s: the folder is read-only" % path)
        if ours is not None and not ours(path):
            raise LatrefError("%s %s holds files of the names %s is written to, not written by latref; "
                              "give a new or empty folder" % (what, path, purpose))
    else:
        _writable_parent(path)
    return path


def check_output_file(path, what="--out", kind="an ONNX model", ours=is_onnx_name, inputs=()):
    """A file latref will (re)write: refused when empty, a folder, read-only, one of the command's own
    ``inputs``, a tub's own file, or an existing file that ``ours`` (a predicate on the path) does not
    take for a previous output of the same ``kind`` - an existing file of another kind is someone's
    data, never replaced. A link is judged by its own name and by what it points to. Returns the
    path with ``~`` expanded: the one to write."""
    path = _check_path_text(path, what)
    if os.path.isdir(path):
        raise LatrefError("%s %s is a folder; give a file name such as %s" % (
            what, path, os.path.join(path, "model.onnx" if "onnx" in kind.lower() else "out.json")))
    real = os.path.realpath(path)                    # a link is judged by what it points to
    refuse_tub_path(path, what)
    refuse_tub_path(real, what)
    for given in inputs:
        if real == os.path.realpath(os.path.expanduser(str(given))):
            raise LatrefError("%s %s is this command's input %s; give another path" % (what, path, given))
    if os.path.exists(path):
        if ours is not None and not (ours(path) and ours(real)):
            raise LatrefError("%s %s exists and is not %s; it is left as it is - give another name"
                              % (what, path, kind))
        if not is_writable(path):
            raise LatrefError("cannot write %s: the file is read-only" % path)
    _writable_parent(path)
    return path
