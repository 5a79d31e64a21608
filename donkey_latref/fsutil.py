"""File-system rules shared by the car's commands and the training machine's. Python 3.6-safe."""
import os
import stat

#: the one folder of a tub that latref writes (scores, ledger, cache, report)
SIDECAR = "latref"


def is_writable(path) -> bool:
    """Writable for us *and* meant to be: a folder without write bits (like ../shared/tubs) is
    read-only even for root, who passes every ``os.access`` test."""
    try:
        mode = os.stat(str(path)).st_mode
    except OSError:
        return False
    return os.access(str(path), os.W_OK) and bool(mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


def tub_identity(tub_path):
    """The tub's manifest ``created_at`` as text ('' when unreadable): tells a tub from another one
    recorded later at the same path (a ``--workdir`` sidecar is named after the path only)."""
    import json
    try:
        with open(os.path.join(str(tub_path), "manifest.json")) as f:
            lines = [ln for ln in f.read().split("\n") if ln.strip()]
        return repr(float(json.loads(lines[3])["created_at"]))
    except (OSError, ValueError, KeyError, IndexError, TypeError, AttributeError):
        return ""


def nearest_existing(path):
    """``path`` itself or its closest ancestor that exists: where creating ``path`` would write."""
    parent = os.path.abspath(str(path))
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    return parent


def read_json_object(path):
    """The JSON object in ``path`` (a dict), or None when it is unreadable or not an object: how latref
    tells a file it wrote (a model's config.json, a summary) from someone else's of the same name."""
    import json
    try:
        with open(str(path)) as fh:
            data = json.load(fh)
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def tub_holding(path, folder_ok=False):
    """The tub ``path`` would write into (the tub folder itself or anything below it but inside its
    ``latref/`` sidecar, through which alone latref writes into a tub), or None. ``folder_ok``: the
    sidecar folder itself is fine as an output folder (never as a file: it would block the sidecar)."""
    path = os.path.abspath(path)
    below, deeper = None, False                    # the first part under ``folder`` on the way to path
    folder = path
    while True:
        if is_tub_folder(folder):
            return None if below == SIDECAR and (deeper or folder_ok) else folder
        parent = os.path.dirname(folder)
        if parent == folder:
            return None
        deeper = below is not None
        below, folder = os.path.basename(folder), parent


def is_tub_folder(folder):
    """A donkeycar tub v2 folder: images/ beside a manifest.json whose first line is the JSON list of
    the record's inputs (a web app's or a browser extension's manifest.json is one JSON object)."""
    import json
    if not os.path.isdir(os.path.join(folder, "images")):
        return False
    try:
        with open(os.path.join(folder, "manifest.json")) as fh:
            return isinstance(json.loads(fh.readline(65536)), list)
    except (OSError, ValueError, UnicodeDecodeError):
        return False


def refuse_tub_path(path, what, folder_ok=False):
    """LatrefError (one line) when writing ``path`` would write a tub's own files (see tub_holding)."""
    from donkey_latref.errors import LatrefError
    tub = tub_holding(path, folder_ok)
    if tub is not None:
        raise LatrefError("%s %s is %s tub %s; give a path outside it (latref never writes a tub's own files)"
                          % (what, path, "the" if os.path.abspath(path) == tub else "inside the", tub))
