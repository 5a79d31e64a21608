"""File mechanics shared by the car's commands and the training machine's: writable or not, atomic
replacement, one writer at a time. Python 3.6-safe. What latref writes beside a tub: ``sidecar``."""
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


# -- atomic replacement ---------------------------------------------------------------
#: the end of every temporary file latref writes beside the one it replaces
TEMP_SUFFIX = ".latref-tmp"


def temp_beside(path):
    """A fresh temporary name in ``path``'s own folder (so the rename that replaces ``path`` is atomic):
    ``.NAME.<pid>-<random>.latref-tmp``. Its own name for each writer: two runs never share one."""
    import binascii
    folder, name = os.path.split(os.path.abspath(str(path)))
    return os.path.join(folder, ".%s.%d-%s%s" % (name, os.getpid(), binascii.hexlify(os.urandom(4)).decode(),
                                                 TEMP_SUFFIX))


def sweep_temps(path):
    """Remove what interrupted writes of ``path`` left beside it (``temp_beside`` names whose process
    is gone on this machine); a live writer's temp file is left alone."""
    folder, name = os.path.split(os.path.abspath(str(path)))
    prefix = ".%s." % name
    try:
        entries = os.listdir(folder)
    except OSError:
        return
    for entry in entries:
        if not (entry.startswith(prefix) and entry.endswith(TEMP_SUFFIX)):
            continue
        pid = entry[len(prefix):-len(TEMP_SUFFIX)].rsplit(".", 1)[-1].split("-")[0]   # .NAME[.more].PID-RANDOM
        if pid.isdigit() and not _alive(int(pid)):
            try:
                os.unlink(os.path.join(folder, entry))
            except OSError:
                pass


def _alive(pid):
    if pid == os.getpid():
        return False            # a temp of ours from an earlier write that failed: not in use now
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:             # another user's process: alive
        return True
    return True


def stage_file(path, data, tmp=None):
    """The first half of an atomic replacement: ``data`` (bytes or text) in a temporary file beside
    ``path`` (``tmp``, else a fresh ``temp_beside`` name), flushed and fsynced, with the mode and (where
    allowed) the owner of the ``path`` it will replace: `sudo latref ...` must not leave the car's user
    unable to write its own file. Returns the temporary path; LatrefError (one line, nothing left
    behind) when it cannot write - a full disk included."""
    from donkey_latref.errors import LatrefError
    path = str(path)
    tmp = str(tmp) if tmp is not None else temp_beside(path)
    if isinstance(data, str):
        data = data.encode("utf-8")
    try:
        before = os.stat(path)
    except OSError:
        before = None
    fd = None
    try:
        try:
            os.unlink(tmp)                       # a leftover of an interrupted write of the same name
        except FileNotFoundError:
            pass
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view[:1 << 20]):]
        os.fsync(fd)
        if before is not None:
            os.chmod(tmp, stat.S_IMODE(before.st_mode))
            if (before.st_uid, before.st_gid) != (os.getuid(), os.getgid()):
                try:
                    os.chown(tmp, before.st_uid, before.st_gid)   # only root may give a file away
                except (OSError, AttributeError):
                    pass
    except OSError as exc:
        if fd is not None:
            os.close(fd)
            fd = None
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise LatrefError("cannot write %s: %s" % (path, exc.strerror or exc))
    finally:
        if fd is not None:
            os.close(fd)
    return tmp


def commit_file(tmp, path):
    """The second half: rename ``tmp`` over ``path`` and fsync the folder, so ``path`` is the old
    file or the new one after a kill or a power loss, never a third thing. LatrefError when it cannot."""
    from donkey_latref.errors import LatrefError
    try:
        os.replace(str(tmp), str(path))
    except OSError as exc:
        try:
            os.unlink(str(tmp))
        except OSError:
            pass
        raise LatrefError("cannot write %s: %s" % (path, exc.strerror or exc))
    fsync_folder(os.path.dirname(os.path.abspath(str(path))))


def fsync_folder(folder):
    """Make the renames in ``folder`` durable (where the system allows opening a folder)."""
    try:
        fd = os.open(str(folder), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path, data):
    """Replace ``path`` by ``data`` (bytes or text) atomically: ``stage_file`` then ``commit_file``;
    the temporary files earlier writes of ``path`` left behind are removed first."""
    sweep_temps(path)
    commit_file(stage_file(path, data), path)


# -- one writer at a time -------------------------------------------------------------
_HELD = {}      # real path of a locked file or folder -> how deep this process holds it


class Busy(Exception):
    """Another process holds the lock (``writer_lock(..., wait=False)``); ``pid``: which, where known."""

    def __init__(self, path, pid=None):
        Exception.__init__(self, path)
        self.path, self.pid = path, pid


def writer_lock(folder, name=None, wait=True):
    """A context manager: while it is held this process alone writes ``folder`` - a POSIX advisory lock
    on ``folder/name`` (created, opened read-only, so a lock file root left behind locks nobody out) or,
    ``name`` None, on the existing folder itself (nothing is created in it). Held again by the same
    process it is a no-op: a command that holds a tub's lock calls code that takes it again.
    ``wait=False``: Busy when another process holds it, instead of waiting. Where there is no lock -
    Windows, a read-only or lock-less (NFS) folder - it goes on unlocked, with a warning."""
    import contextlib
    import logging

    @contextlib.contextmanager
    def held():
        target = os.path.join(str(folder), name) if name else str(folder)
        key = os.path.realpath(target)
        if key in _HELD:
            _HELD[key] += 1
            try:
                yield
            finally:
                _HELD[key] -= 1
            return
        try:
            import fcntl
        except ImportError:
            fcntl = None
        fd = None
        if fcntl is not None:
            try:
                if name:
                    os.makedirs(str(folder), exist_ok=True)
                    fd = os.open(target, os.O_RDONLY | os.O_CREAT, 0o666)
                else:
                    fd = os.open(target, os.O_RDONLY)
                fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
            except BlockingIOError:
                pid = _lock_holder(fd)
                os.close(fd)
                raise Busy(str(folder), pid)
            except OSError as exc:
                if fd is not None:
                    os.close(fd)
                    fd = None
                logging.getLogger(__name__).warning("latref: cannot lock %s (%s); going on without the lock",
                                                    folder, exc.strerror or exc)
        _HELD[key] = 1
        try:
            yield
        finally:
            del _HELD[key]
            if fd is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_UN)
                except OSError:
                    pass
                os.close(fd)
    return held()


def _lock_holder(fd):
    """The pid holding a flock on ``fd``'s file (Linux /proc/locks), or None."""
    try:
        st = os.fstat(fd)
        with open("/proc/locks") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return None
    for line in lines:
        parts = line.split()
        if len(parts) > 5 and parts[1] == "FLOCK" and parts[4].isdigit():
            try:
                dev, inode = parts[5].rsplit(":", 1)
                major, minor = (int(x, 16) for x in dev.split(":"))
            except ValueError:
                continue
            if int(inode) == st.st_ino and os.makedev(major, minor) == st.st_dev:
                return int(parts[4])
    return None
