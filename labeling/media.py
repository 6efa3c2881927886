"""Content-addressed media files beside the database.

A file is stored under its sha256 (`ab/cdef....png`), so one image imported twice is stored
once and a dataset folder can be copied as a whole. A new file is written in place (the store
does it inside its write transaction, before committing the rows that name it, so no reader
looks at it half-written); a file already in place is kept only if it holds the expected bytes
(a crash can leave a truncated one behind) and is otherwise replaced through a temporary file
renamed into place, so a file a row names is never seen half-written.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np

from labeling.errors import StoreError, ValidationError
from labeling.media_worker import header_size, place, rel_path, sniff_ext  # noqa: F401

# (header_size and sniff_ext are not used here: they are part of this module's API)


FICLONE = 0x40049409  # linux/fs.h: share the source's blocks copy-on-write (btrfs, XFS)


def copy_file(src: str | os.PathLike, dest: str | os.PathLike) -> None:
    """An independent copy of src at dest (which must not exist): a copy-on-write clone where
    the file system offers one (instant, and a later write to either file copies the blocks
    it changes), else a plain copy. Never a hard link, which would share one file."""
    with open(src, "rb") as fi, open(dest, "xb") as fo:
        try:
            import fcntl

            fcntl.ioctl(fo.fileno(), FICLONE, fi.fileno())
            return
        except (ImportError, OSError):  # no clones here (ext4, tmpfs, another file system)
            pass
    shutil.copyfile(src, dest)


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# zlib level 1: still lossless, ~3x faster to write than OpenCV's default level 3 for camera
# frames (files ~15% larger). Bag import and dataset synthesis are bound by this encode.
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1]


def encode_png(array: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", array, PNG_PARAMS)
    if not ok:
        raise ValidationError(f"could not encode an array of shape {array.shape} as PNG")
    return buf.tobytes()


def encode_rgb(rgb: np.ndarray) -> bytes:
    """PNG bytes of an HxWx3 uint8 RGB array (lossless, so pixels read back exactly)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValidationError(
            f"an RGB image must be an HxWx3 uint8 array, got shape {rgb.shape} dtype {rgb.dtype}"
        )
    return encode_png(cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))


def decode_rgb(data: bytes, what: str = "image") -> np.ndarray:
    """HxWx3 uint8 RGB from encoded bytes (grey and RGBA are converted).

    EXIF orientation is ignored on purpose: the stored width/height and every box refer to
    the pixels as they are in the file, so what is drawn must be those same pixels.
    """
    arr = cv2.imdecode(np.frombuffer(data, np.uint8),
                       cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if arr is None:
        raise ValidationError(f"{what}: not a readable image")
    return cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)


def encode_depth(depth: np.ndarray) -> bytes:
    """16-bit single-channel PNG of a uint16 HxW depth array."""
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise ValidationError(
            f"a depth image must be an HxW uint16 array, got shape {depth.shape} "
            f"dtype {depth.dtype}"
        )
    return encode_png(np.ascontiguousarray(depth))


def decode_depth(data: bytes, what: str = "depth") -> np.ndarray:
    """HxW uint16 depth from PNG bytes exactly as stored."""
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_ANYDEPTH)
    if arr is None:
        raise ValidationError(f"{what}: not a readable depth image")
    if arr.ndim != 2:
        raise ValidationError(f"{what}: a depth image must have one channel, got {arr.shape}")
    if arr.dtype != np.uint16:
        if arr.dtype == np.uint8:
            arr = arr.astype(np.uint16)
        else:
            raise ValidationError(f"{what}: depth must be 16-bit, got {arr.dtype}")
    return arr


def metres_to_depth(depth_m: np.ndarray, scale: float) -> np.ndarray:
    """uint16 depth from float metres; NaN, inf, <= 0 and out of range become 0 (no return)."""
    d = np.asarray(depth_m, dtype=np.float64) * scale
    d = np.where(np.isfinite(d) & (d > 0) & (d <= 65535), np.rint(d), 0)
    return d.astype(np.uint16)


class MediaStore:
    """A folder of content-addressed files. Paths returned are relative to `root`."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def rel_path(self, digest: str, ext: str) -> str:
        return rel_path(digest, ext)

    def path(self, rel: str) -> Path:
        return self.root / rel

    def exists(self, rel: str) -> bool:
        return (self.root / rel).is_file()

    def put(self, data: bytes, ext: str, digest: str | None = None) -> tuple[str, bool]:
        """Store bytes; returns (relative path, True when this call created the file)."""
        digest = digest or sha256(data)
        rel = self.rel_path(digest, ext)
        return rel, self._put(data, rel)

    def put_many(self, items: Sequence[tuple[bytes | Callable[[], bytes], str, str]]
                 ) -> list[tuple[str, bool]]:
        """put() for many (data or a function returning it, ext, digest), all or nothing: when
        one fails, the files this call created are removed again. (Sequential on purpose:
        threads made it slower on a loaded 2-core box, and on ext4 file creation serialises
        in the kernel anyway.)"""
        results: list[tuple[str, bool]] = []
        rel_path, put = self.rel_path, self._put
        try:
            for data, ext, digest in items:
                rel = rel_path(digest, ext)
                results.append((rel, put(data, rel)))
        except BaseException:
            self._undo(results)
            raise
        return results

    def _put(self, data: bytes | Callable[[], bytes], rel: str) -> bool:
        """Create the file `rel` holding `data`; True when this call created it
        (`media_worker.place`: the write path and why it is safe). Errors are StoreErrors
        naming the file."""
        if callable(data):
            data = data()
        target = os.path.join(self.root, rel)
        try:
            return place(target, data, f"{os.getpid()}-{threading.get_ident()}")
        except OSError as e:
            raise StoreError(f"cannot write media file {target}: {e.strerror or e}") from e

    def _undo(self, results: Sequence[tuple[str, bool]]) -> None:
        for rel, new in results:
            if new:
                self.remove(rel)

    def read(self, rel: str) -> bytes:
        return (self.root / rel).read_bytes()

    def remove(self, rel: str) -> None:
        """Delete a file we created (used to undo a failed import); empty folders go too."""
        p = self.root / rel
        p.unlink(missing_ok=True)
        with contextlib.suppress(OSError):  # not empty: other files live there
            p.parent.rmdir()
