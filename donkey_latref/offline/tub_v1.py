"""A tub v1 (donkeycar 3.x and earlier: ``meta.json`` and one ``record_N.json`` per record) copied
into a new tub v2 that latref and donkey train read, keeping what the owner recorded and decided.

donkeycar's own ``scripts/convert_to_tub_v2.py`` re-encodes every image and stamps each record with
the time of the conversion; latref reads a tub's recording rate from those stamps, so a conversion
that ran at 60 records a second reads as a 60 Hz drive. This copy keeps:

* every image's bytes (copied, not decoded);
* each record's time (``meta.json``'s ``start`` plus the record's ``milliseconds``);
* the owner's exclusions (``exclude.json``, donkeycar 3's ``tubclean``) as soft-deleted records;
* the gaps ``erase last N`` left in the numbering: one soft-deleted placeholder record per gap, so
  the records on either side are not consecutive frames (latref never judges across it).

The source is only read. The new tub is written beside its final name and renamed into place
when whole: a copy cut off leaves no half tub.
"""
import json
import logging
import os
import re
import shutil
from pathlib import Path

from donkey_latref.errors import LatrefError

logger = logging.getLogger(__name__)

RECORD_NAME = re.compile(r"^record_(\d+)\.json$")
#: types a v1 tub stores as a file beside its records, copied byte for byte
FILE_TYPES = ("image_array", "image", "gray16_array")
V2_TYPES = ("float", "str", "int", "boolean", "nparray", "list", "vector", "image_array", "gray16_array")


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
    if not src.is_dir():
        raise LatrefError("%s does not exist" % src)
    if (src / "manifest.json").exists():
        raise LatrefError("%s is a tub v2 already: latref reads it as it is" % src)
    if not is_v1_tub(src):
        raise LatrefError("%s is not a tub v1 (a meta.json and record_N.json files)" % src)
    if out.exists() or out.is_symlink():
        raise LatrefError("%s exists; give a new folder for the converted tub (the source is never written)" % out)
    if not out.parent.is_dir():
        raise LatrefError("%s does not exist" % out.parent)
    inputs, types, start = read_meta(src)
    unknown = sorted(set(t for t in types if t not in V2_TYPES + ("image",)))
    if unknown:
        raise LatrefError("%s/meta.json has types a tub v2 cannot hold: %s" % (src, ", ".join(unknown)))
    numbers = _numbers(src)
    excluded = _excluded(src)
    partial = out.parent / (".%s.converting" % out.name)
    if partial.exists():
        shutil.rmtree(str(partial))
    try:
        summary = _write(src, partial, inputs, types, start, numbers, excluded)
        os.rename(str(partial), str(out))
    except BaseException:
        shutil.rmtree(str(partial), ignore_errors=True)
        raise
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
    deleted, unreadable, no_file, gaps, previous = [], 0, 0, 0, None
    try:
        manifest = tub.manifest
        session = manifest.session_id[1]
        for number in numbers:
            if previous is not None and number != previous + 1:
                deleted.append(_write_placeholder(manifest, session))    # an erased run: a cut
                gaps += 1
            previous = number
            try:
                record = json.loads((src / ("record_%d.json" % number)).read_text())
                if not isinstance(record, dict):
                    raise ValueError("not a JSON object")
            except (OSError, ValueError) as exc:
                logger.warning("%s: record_%d.json skipped (%s); a soft-deleted placeholder keeps its place",
                               src.name, number, exc)
                deleted.append(_write_placeholder(manifest, session))
                unreadable += 1
                continue
            index = manifest.current_index
            contents = {}
            for key, value in record.items():
                kind = kinds.get(key)
                if kind is None or value is None:
                    continue
                if kind in FILE_TYPES:
                    name, copied = _copy_file(src, tub, index, key, value)
                    no_file += not copied
                    contents[key] = name
                else:
                    contents[key] = value
            ms = record.get("milliseconds")
            if start is not None and isinstance(ms, (int, float)) and not isinstance(ms, bool):
                contents["_timestamp_ms"] = int(round(start * 1000.0 + ms))
            contents["_index"] = index
            contents["_session_id"] = session
            manifest.write_record(contents)
            if number in excluded:
                deleted.append(index)
        if deleted:
            tub.delete_records(deleted)
    finally:
        tub.close()
    return {"records": len(numbers), "excluded": len(excluded & set(numbers)), "erased_gaps": gaps,
            "unreadable_records": unreadable, "missing_files": no_file}


def _write_placeholder(manifest, session):
    """A record that holds nothing but its place, to be soft-deleted (its _index)."""
    index = manifest.current_index
    manifest.write_record({"_index": index, "_session_id": session})
    return index


def _copy_file(src, tub, index, key, value):
    """(the v2 file name, whether a file was copied): the v1 file's bytes under donkeycar's v2 name."""
    source = Path(str(value))
    if not source.is_absolute():
        source = src / source
    ext = source.suffix or ".jpg"
    name = tub._image_file_name(index, key, extension=ext)
    try:
        shutil.copyfile(str(source), os.path.join(tub.images_base_path, name))
        return name, True
    except (OSError, ValueError):
        # the record keeps its actions and names a file that is not there: latref reports it unscored,
        # its filter keeps it out of donkey train, `--apply` soft-deletes it
        return name, False
