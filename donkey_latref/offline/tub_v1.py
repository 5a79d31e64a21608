"""A tub v1 (donkeycar 3.x and earlier: ``meta.json`` and one ``record_N.json`` per record) copied
into a new tub v2 that latref and donkey train read, keeping what the owner recorded and decided.

donkeycar's own ``scripts/convert_to_tub_v2.py`` re-encodes every image and stamps each record with
the time of the conversion; latref reads a tub's recording rate from those stamps, so a conversion
that ran at 60 records a second reads as a 60 Hz drive. This copy keeps:

* every image's bytes (copied, not decoded);
* each record's time (``meta.json``'s ``start`` plus the record's ``milliseconds``);
* the owner's exclusions (``exclude.json``, donkeycar 3's ``tubclean``) as soft-deleted records;
* a cut wherever the records on either side are not consecutive frames: a gap in the numbering (a
  record removed, the tub reopened), record times that go back (``erase last N`` numbers the
  records it records next from where the erased ones began) or jump by more than ``MAX_GAP_MS``
  (the erased seconds, a pause). A cut is one soft-deleted placeholder record, so latref never
  judges across it.

The source is only read. The new tub is written beside its final name and renamed into place
when whole: a copy cut off leaves no half tub.
"""
import json
import logging
import math
import os
import re
import shutil
import tempfile
from pathlib import Path

from donkey_latref.errors import LatrefError

logger = logging.getLogger(__name__)

RECORD_NAME = re.compile(r"^record_(\d+)\.json$")
#: types a v1 tub stores as a file beside its records, copied byte for byte
FILE_TYPES = ("image_array", "image", "gray16_array")
V2_TYPES = ("float", "str", "int", "boolean", "nparray", "list", "vector", "image_array", "gray16_array")
#: record times further apart than this are no consecutive frames of a drive loop (4 Hz at the slowest)
MAX_GAP_MS = 1000.0


def is_v1_tub(path):
    """Whether ``path`` is a folder of a tub v1: a meta.json, and record_N.json files, no manifest.json."""
    path = Path(path)
    if not path.is_dir() or (path / "manifest.json").exists() or not (path / "meta.json").is_file():
        return False
    return any(RECORD_NAME.match(name) for name in os.listdir(str(path)))


def read_meta(path):
    """(inputs, types, start in epoch seconds or None) of a v1 tub's meta.json; LatrefError when damaged."""
    try:
        meta = json.loads((path / "meta.json").read_text())
    except (OSError, ValueError) as exc:
        raise LatrefError("%s/meta.json cannot be read: %s" % (path, exc))
    meta = meta if isinstance(meta, dict) else {}
    inputs, types = meta.get("inputs"), meta.get("types")
    if not (isinstance(inputs, list) and isinstance(types, list) and len(inputs) == len(types) and inputs
            and all(isinstance(x, str) for x in inputs + types)):
        raise LatrefError("%s/meta.json is damaged: it needs lists of inputs and of their types, of one length"
                          % path)
    start = meta.get("start")
    return inputs, types, float(start) if isinstance(start, (int, float)) and not isinstance(start, bool) else None


def _numbers(path):
    numbers = sorted(int(m.group(1)) for m in (RECORD_NAME.match(n) for n in os.listdir(str(path))) if m)
    if not numbers:
        raise LatrefError("%s has no record_N.json files" % path)
    return numbers


def _excluded(path):
    try:
        value = json.loads((path / "exclude.json").read_text())
    except FileNotFoundError:
        return set()
    except (OSError, ValueError) as exc:
        raise LatrefError("%s/exclude.json cannot be read (%s): the owner's exclusions would be lost" % (path, exc))
    if not (isinstance(value, list) and all(isinstance(i, int) and not isinstance(i, bool) for i in value)):
        raise LatrefError("%s/exclude.json is not a list of record numbers" % path)
    return set(value)


def convert(src, out):
    """Copy the v1 tub ``src`` into a new tub v2 at ``out`` (which must not exist); returns a summary."""
    src, out = Path(src).expanduser(), Path(out).expanduser()
    if not src.exists():
        raise LatrefError("%s does not exist" % src)
    if not src.is_dir():
        raise LatrefError("%s is not a folder (a tub v1 is one)" % src)
    if (src / "manifest.json").exists():
        raise LatrefError("%s is a tub v2 already: latref reads it as it is" % src)
    if not is_v1_tub(src):
        raise LatrefError("%s is not a tub v1 (a meta.json and record_N.json files)" % src)
    if out.exists() or out.is_symlink():
        raise LatrefError("%s exists; give a new folder for the converted tub (the source is never written)" % out)
    if not out.parent.is_dir():
        raise LatrefError("%s is not a folder to write the new tub into" % out.parent)
    if src.resolve() == out.parent.resolve() or src.resolve() in out.parent.resolve().parents:
        raise LatrefError("%s is inside the tub it copies; give a folder outside %s (the source is never written)"
                          % (out, src))
    inputs, types, start = read_meta(src)
    if start is None:
        logger.warning("%s/meta.json has no start time: the copy's records get no time, and latref takes the "
                       "tub as recorded at 20 Hz", src)
    unknown = sorted(set(t for t in types if t not in V2_TYPES + ("image",)))
    if unknown:
        raise LatrefError("%s/meta.json has types a tub v2 cannot hold: %s" % (src, ", ".join(unknown)))
    numbers = _numbers(src)
    excluded = _excluded(src)
    partial = Path(tempfile.mkdtemp(prefix=".%s.converting-" % out.name, dir=str(out.parent)))   # this run's own
    try:
        summary = _write(src, partial / "tub", inputs, types, start, numbers, excluded)
        if out.exists() or out.is_symlink():
            raise LatrefError("%s appeared while the tub was copied; the copy is dropped" % out)
        os.rename(str(partial / "tub"), str(out))
    finally:
        shutil.rmtree(str(partial), ignore_errors=True)
    summary["tub"] = str(out)
    return summary


def _write(src, dst, inputs, types, start, numbers, excluded):
    import contextlib
    import io
    with contextlib.redirect_stdout(io.StringIO()):
        from donkeycar.parts.tub_v2 import Tub
    v2_types = ["image_array" if t == "image" else t for t in types]
    tub = Tub(str(dst), inputs=inputs, types=v2_types,
              metadata=["converted_by:latref convert-v1",
                        "converted_from:%s" % src.name.replace(":", "_")])   # donkeycar splits key:value once
    kinds = dict(zip(inputs, types))
    deleted, copied, unreadable, no_file, cuts, dropped = [], 0, 0, 0, 0, {}
    previous = previous_ms = None
    try:
        manifest = tub.manifest
        session = manifest.session_id[1]
        for number in numbers:
            try:
                record = json.loads((src / ("record_%d.json" % number)).read_text())
                if not isinstance(record, dict):
                    raise ValueError("not a JSON object")
            except (OSError, ValueError) as exc:
                logger.warning("%s: record_%d.json skipped (%s); a soft-deleted placeholder keeps its place",
                               src.name, number, exc)
                deleted.append(_write_placeholder(manifest, session))
                unreadable += 1
                previous = number
                continue
            ms = _finite(record.get("milliseconds"))
            if previous is not None and (number != previous + 1 or (
                    ms is not None and previous_ms is not None and not 0 <= ms - previous_ms <= MAX_GAP_MS)):
                deleted.append(_write_placeholder(manifest, session))    # not the frame after the last: a cut
                cuts += 1
            previous, previous_ms = number, ms
            index = manifest.current_index
            contents = {}
            for key, value in record.items():
                kind = kinds.get(key)
                if kind is None:
                    if key != "milliseconds":
                        dropped[key] = dropped.get(key, 0) + 1
                    continue
                if value is None or (isinstance(value, float) and not math.isfinite(value)):
                    continue        # as donkeycar leaves a None out of a record (JSON has no NaN)
                if kind in FILE_TYPES:
                    name, found = _copy_file(src, tub, index, key, value)
                    no_file += not found
                    contents[key] = name
                else:
                    contents[key] = value
            if start is not None and ms is not None:
                contents["_timestamp_ms"] = int(round(start * 1000.0 + ms))
            contents["_index"] = index
            contents["_session_id"] = session
            manifest.write_record(contents)
            copied += 1
            if number in excluded:
                deleted.append(index)
        if deleted:
            tub.delete_records(deleted)
    finally:
        tub.close()
    for key, n in sorted(dropped.items()):
        logger.warning("%s: %s is in %d record(s) but not among meta.json's inputs: left out, as donkeycar's Tub "
                       "leaves it out", src.name, key, n)
    return {"records": copied, "excluded": len(excluded & set(numbers)), "cuts": cuts,
            "unreadable_records": unreadable, "missing_files": no_file}


def _finite(value):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value) if math.isfinite(value) else None


def _write_placeholder(manifest, session):
    """A record that holds nothing but its place, to be soft-deleted (its _index)."""
    index = manifest.current_index
    manifest.write_record({"_index": index, "_session_id": session})
    return index


def _copy_file(src, tub, index, key, value):
    """(the v2 file name, whether the v1 file was there): its bytes under donkeycar's v2 name. An
    absolute path (the ``image`` type's) of another machine is looked for in the tub by its name."""
    source = Path(str(value))
    if source.is_absolute() and not source.is_file():
        source = src / source.name
    elif not source.is_absolute():
        source = src / source
    name = tub._image_file_name(index, key, extension=source.suffix or ".jpg")
    try:
        reader = open(str(source), "rb")
    except (OSError, ValueError):
        # the record keeps its actions and names a file that is not there: latref reports it unscored,
        # its filter keeps it out of donkey train, `--apply` soft-deletes it
        return name, False
    with reader, open(os.path.join(tub.images_base_path, name), "wb") as writer:
        shutil.copyfileobj(reader, writer)          # a full disk here stops the copy: no half tub
    return name, True
