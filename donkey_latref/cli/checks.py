"""Argument types and output-path checks shared by the subcommands: bad input is refused by
argparse or before any training starts, with one line - never minutes later as a traceback.

Python 3.6-safe, standard library only (``latref export`` / ``install-template`` run on a Nano).
"""
import argparse
import math
import os

from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import is_writable, nearest_existing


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


def _writable_parent(path):
    parent = nearest_existing(os.path.dirname(os.path.abspath(path)))   # below it, the folders to create
    if not is_writable(parent):
        raise LatrefError("cannot write %s: %s is read-only" % (path, parent))


def check_output_dir(path, what="--out"):
    """A folder latref will (re)write: refused when it is a file or cannot be created."""
    path = os.path.expanduser(str(path))
    if os.path.exists(path) and not os.path.isdir(path):
        raise LatrefError("%s %s is a file; give a folder for the model" % (what, path))
    if os.path.isdir(path):
        if not is_writable(path):
            raise LatrefError("cannot write %s: the folder is read-only" % path)
    else:
        _writable_parent(path)
    return path


def check_output_file(path, what="--out"):
    """A file latref will (re)write: refused when it is a folder or cannot be written."""
    path = os.path.expanduser(str(path))
    if os.path.isdir(path):
        raise LatrefError("%s %s is a folder; give a file name such as %s" % (
            what, path, os.path.join(path, "model.onnx")))
    if os.path.exists(path) and not is_writable(path):
        raise LatrefError("cannot write %s: the file is read-only" % path)
    _writable_parent(path)
    return path
