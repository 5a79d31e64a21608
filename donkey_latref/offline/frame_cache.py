"""Decode each JPEG of a tub once into a memory-mapped uint8 cache at model size.

The cache is ``<sidecar>/cache/frames_WxH.u8`` (N x H x W x 3, record order, all
records including soft-deleted ones, so restoring needs no re-decode) plus a
JSON key. It is reused while the tub's catalogs and images are unchanged
(sizes and mtimes of every file). Frames that cannot be used - missing, zero-byte or truncated
JPEG, an image Pillow opens as neither RGB nor grey, a size or a colour depth other than the tub's
(the most common among the records the owner keeps, judged at every load) - are logged when
decoded, marked invalid and reported as "unscored", never as clean. A grayscale camera's tub
(donkeycar's ``IMAGE_DEPTH = 1``) is cached as R = G = B (``contract.as_rgb``), as the car's part
sees its frames.
"""
import contextlib
import errno
import hashlib
import json
import logging
import os
import stat
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from donkey_latref.contract import FrameContract, as_rgb, frame_depth
from donkey_latref.errors import LatrefError
from donkey_latref.fsutil import atomic_write
from donkey_latref.offline.tubs import TubIndex
from donkey_latref.onboard.train_filter import image_unloadable
from donkey_latref.sidecar import CACHE_DIR

logger = logging.getLogger(__name__)

CACHE_VERSION = 7   # 2: frames resized by contract.AreaResize (cv2's bytes, up to rounding ties); 3: an
#                     image donkey train's loader reads as other than RGB is unusable; 4: one with bytes
#                     after its end-of-image marker usable (train_filter.image_unloadable decides both);
#                     5: a cut JPEG whose headers hold FF D9 truncated (an older OpenCV decodes half of it)
#                     6: a grayscale camera's frames cached as R = G = B (they were all unusable)
#                     7: each frame's raw shape kept, the tub's camera judged on the live records at each load


@dataclass
class FrameCache:
    """Frames of one tub at model size; ``valid[i]`` False for unusable frames."""
    frames: np.ndarray      # memmap uint8 N x H x W x 3 (RGB)
    valid: np.ndarray       # bool N
    problems: dict          # record position -> reason
    source_size: tuple      # (width, height) of the tub's camera frames
    reused: bool
    source_depth: int = 3   # 3: an RGB camera's tub; 1: a grayscale camera's (cached as R = G = B)


def fingerprint(tub: TubIndex, contract: FrameContract) -> str:
    """Changes whenever a catalog or an image file changes (size or mtime)."""
    h = hashlib.sha1()
    h.update(json.dumps([CACHE_VERSION, contract.to_dict()], sort_keys=True).encode())
    for p in sorted(tub.path.glob("catalog_*.catalog")):
        st = p.stat()
        h.update(os.fsencode(p.name) + (":%d:%d;" % (st.st_size, st.st_mtime_ns)).encode())
    for img in tub.images:          # fsencode: a path of any bytes, under any locale (LC_ALL=C too)
        try:
            st = os.stat(img)
            h.update(os.fsencode(img) + (":%d:%d;" % (st.st_size, st.st_mtime_ns)).encode())
        except OSError:
            h.update(os.fsencode(img) + b":missing;")
    return h.hexdigest()


def _read_jpeg(path):
    """(uint8 RGB HxWx3 or grey HxW array, None) or (None, reason)."""
    if not path:
        return None, "record has no image"
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            return None, "not an image file (a folder, a pipe or a device)"   # a FIFO would block the read
        data = np.fromfile(path, dtype=np.uint8)
    except (OSError, ValueError):
        return None, "image file missing"
    if data.size == 0:
        return None, "zero-byte image"
    why = image_unloadable(path, depth=None)   # donkey train's loader's verdict, one home (the train filter's)
    if why and why.startswith("a truncated"):
        return None, why                # before decoding: OpenCV would decode half a picture
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        return None, "undecodable image"
    if img.dtype != np.uint8:
        return None, "%s image (cameras give 8-bit frames)" % img.dtype
    if why:                  # a CMYK JPEG, an alpha or palette PNG: OpenCV makes BGR of it, donkey
        return None, why     # train's loader (Pillow) hands on other channels
    if frame_depth(img) == 1:
        return img.reshape(img.shape[:2]), None          # a grayscale camera's frame (IMAGE_DEPTH = 1)
    if img.shape[2] != 3:
        return None, "a %d-channel image" % img.shape[2]
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB), None


def _allocate(path, size):
    """The cache file at its full size, its blocks reserved: on a full disk this is one line, where a
    memory map over blocks the disk cannot give kills the process (SIGBUS) halfway through decoding."""
    try:
        fd = os.open(str(path), os.O_RDWR | os.O_CREAT, 0o666)
        try:
            os.ftruncate(fd, size)
            if hasattr(os, "posix_fallocate"):
                try:
                    os.posix_fallocate(fd, 0, size)
                except OSError as exc:
                    if exc.errno not in (errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):
                        raise
        finally:
            os.close(fd)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(str(path))
        raise LatrefError("cannot write the frame cache %s: %s" % (path, exc.strerror or exc))


def build_or_load(tub: TubIndex, contract: FrameContract, sidecar: Path, progress=True) -> FrameCache:
    """Return the tub's frame cache, decoding only when the tub has changed."""
    if tub.camera_missing:
        raise LatrefError(tub.camera_missing)
    cache_dir = sidecar / CACHE_DIR
    if cache_dir.exists() and not cache_dir.is_dir():
        raise LatrefError("%s is a file, not latref's frame-cache folder; move it away" % cache_dir)
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LatrefError("cannot create the frame cache %s: %s (pass --workdir DIR for a read-only tub)"
                          % (cache_dir, exc.strerror or exc))
    stem = "frames_%dx%d" % (contract.width, contract.height)
    data_path, key_path = cache_dir / (stem + ".u8"), cache_dir / (stem + ".json")
    fp = fingerprint(tub, contract)
    n = len(tub)
    shape = (n, contract.height, contract.width, 3)
    if key_path.is_file() and data_path.is_file():
        try:
            key = json.loads(key_path.read_text())
        except ValueError:
            key = {}
        whole = data_path.stat().st_size == int(np.prod(shape))     # a truncated cache is decoded again
        read = _read_key(key, n) if key.get("fingerprint") == fp and key.get("n") == n and whole else None
        if read is not None:                                          # else (a damaged key): decoded again
            frames = np.memmap(data_path, dtype=np.uint8, mode="r", shape=shape) if n else np.zeros(shape, np.uint8)
            valid, problems, size, depth = _one_camera(tub, *read, log=False)
            return FrameCache(frames, valid, problems, size, reused=True, source_depth=depth)
    if key_path.exists():
        key_path.unlink()               # the frames are rewritten in place: no key may vouch for them meanwhile
    decoded, problems, shapes = _decode_all(tub, contract, data_path, shape, progress)
    by_shape = {}
    for i, sh in enumerate(shapes):
        if sh is not None:
            by_shape.setdefault("x".join(map(str, sh)), []).append(i)
    key = {"fingerprint": fp, "n": n, "problems": {str(k): v for k, v in problems.items()}, "shapes": by_shape}
    atomic_write(key_path, json.dumps(key))  # the key is written last: a half-built cache is never reused
    mm = np.memmap(data_path, dtype=np.uint8, mode="r", shape=shape) if n else np.zeros(shape, np.uint8)
    valid, problems, size, depth = _one_camera(tub, decoded, problems, shapes, log=True)
    return FrameCache(mm, valid, problems, size, reused=False, source_depth=depth)


def _read_key(key, n):
    """(decoded, problems, raw shapes) of a cache key, None where it is damaged: the decoded frames are
    those with a shape."""
    try:
        decoded = np.zeros(n, dtype=bool)
        shapes = [None] * n
        for text, positions in key["shapes"].items():
            h, w, d = (int(v) for v in text.split("x"))
            for i in positions:
                shapes[int(i)] = (h, w, d)
                decoded[int(i)] = True
        return decoded, {int(k): str(v) for k, v in key["problems"].items()}, shapes
    except (KeyError, TypeError, ValueError, IndexError, AttributeError):
        return None


def _one_camera(tub, decoded, problems, shapes, log):
    """(valid, problems, (width, height), depth): the tub's camera is the most common size and kind (grey
    or RGB) among the decoded frames of the records the owner keeps (``tub.live``, judged on every call,
    so a deletion or a restore after the decode counts; all records where no live one decodes); a frame of
    another is a different camera's, unusable. The cache keeps each frame's raw shape, not this verdict."""
    problems = dict(problems)
    valid = decoded.copy()
    sizes, depths = Counter(), Counter()
    for counted in (decoded & tub.live, decoded):
        for i in np.flatnonzero(counted):
            sizes[shapes[i][:2]] += 1
            depths[shapes[i][2]] += 1
        if sizes:
            break
    (h, w), _ = sizes.most_common(1)[0] if sizes else ((0, 0), 0)
    depth = max((3, 1), key=lambda d: depths[d])       # a tie (or no frame) reads as RGB
    for i in np.flatnonzero(decoded):
        if shapes[i][:2] != (h, w):
            valid[i] = False
            problems[int(i)] = "frame is %dx%d, the tub's camera is %dx%d" % (shapes[i][1], shapes[i][0], w, h)
        elif shapes[i][2] != depth:
            valid[i] = False
            problems[int(i)] = ("a grey frame, the tub's camera is RGB" if depth == 3
                                else "an RGB frame, the tub's camera is grayscale")
    if log:
        for i, reason in sorted(problems.items())[:20]:
            logger.warning("%s: record _index %d skipped: %s", tub.path.name, tub.indexes[i], reason)
        if len(problems) > 20:
            logger.warning("%s: ... and %d more skipped frames", tub.path.name, len(problems) - 20)
    return valid, problems, (w, h), depth


def _decode_all(tub, contract, data_path, shape, progress):
    """(decoded, problems, raw shapes): each record's frame at model size into the cache, its raw
    (height, width, depth) where it decodes, the reason where it does not."""
    n = shape[0]
    decoded = np.zeros(n, dtype=bool)
    problems, shapes = {}, [None] * n
    if n == 0:
        return decoded, problems, shapes
    _allocate(data_path, int(np.prod(shape)))
    out = np.memmap(data_path, dtype=np.uint8, mode="r+", shape=shape)
    iterator = range(n)
    if progress:
        from tqdm import tqdm
        iterator = tqdm(iterator, desc="decode %s" % tub.path.name, unit="frame", leave=False)
    for i in iterator:
        img, reason = _read_jpeg(tub.images[i])
        if img is None:
            problems[i] = reason
            continue
        shapes[i] = img.shape[:2] + (frame_depth(img),)
        out[i] = contract.resize(as_rgb(img))   # the car's resize, so offline and live frames are the same bytes
        decoded[i] = True
    out.flush()
    del out
    return decoded, problems, shapes
