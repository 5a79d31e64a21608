"""File-system rules shared by the car's commands and the training machine's. Python 3.6-safe."""
import os
import stat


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
