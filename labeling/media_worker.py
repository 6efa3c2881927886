"""Media file primitives in the standard library only, and the media helper process's program.

One file for two uses, so the code exists once:
- `labeling.media` imports the primitives (exclusive create, full write, the content address)
  for the store's in-process writes;
- `labeling.media_copier` runs this file as a fresh interpreter (`python -I -S media_worker.py`)
  that writes a large import's media files while the store writes the rows. It must start in
  milliseconds, so nothing here imports numpy, OpenCV or the project beyond the standard
  library modules `labeling.media_formats` (file formats) and this one.

The helper reads one pickled request from stdin and writes one pickled report to stdout:
- ("write", jobs): jobs are (source path or None, bytes or None, sha256, target, what). Bytes
  given are written; else the source is read and must still hash to the digest that the
  import checked ("changed during the import"). The store sends this inside its write
  transaction, so the files go straight to their content addresses.
- ("scan", root, stage, jobs, options): jobs are (source path, what). Each source is read
  once, its format sniffed, its size read from the header and held against
  options["max_pixels"], the whole file decoded (media_formats.check_file), its sha256
  computed, and it is written -- into `stage`, this import's staging folder, until the store
  holds its write lock, and straight to root/<content address> after that. The store says so
  through a pipe (options["go_fd"]): one byte "g" once its write transaction has begun, then
  the files staged so far are renamed into place (that is why they are never seen by a
  clean-up: see labeling/media_gc.py); end of file instead means the import failed: nothing
  more is written, the staged files are removed, and the report still covers every job (the
  store picks the first error in record order from it). With options["skip_bad"], a file
  that is not a whole image is reported and skipped instead of ending the scan.
  options["paths"] are added to sys.path for OpenCV, imported only for formats the standard
  library cannot check (JPEG, BMP, TIFF, WebP).
Report: ("ok", per job: created (write) or (sha256, ext, size, created) (scan); a skipped
file is (None, "file", message, False) or (None, "pixels", (w, h), False)), or ("error",
(which, message, index, the results of the jobs before it)) where which is "source" (the
input is wrong: a ValidationError), "pixels" (message is the (w, h) over the limit) or
"store" (the media folder: a StoreError). The earlier results let the store tell whether an
earlier image has an error of its own (the first error in record order is the one an import
reports). A failing helper first removes every file it created, so the import stays all or
nothing.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import select
import sys
from typing import Any

if __name__ == "__main__":  # the helper (python -I -S this file): find our package
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from labeling.media_formats import (  # noqa: E402
    MAGIC,  # noqa: F401 - part of this module's API (labeling.media re-exports)
    NOT_AN_IMAGE,  # noqa: F401
    Refused,
    check_file,
    header_size,  # noqa: F401
    sniff_ext,  # noqa: F401
)

CREATE_NEW = (os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
              | getattr(os, "O_BINARY", 0))
_READ = os.O_RDONLY | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)


def rel_path(digest: str, ext: str) -> str:
    """A media file's path under the media folder: 256 fan-out folders by the digest's first
    two hex digits (so no folder grows to hundreds of thousands of entries)."""
    return f"{digest[:2]}/{digest[2:]}{ext}"


def spread_subfolders(folder: str) -> bool:
    """Ask the file system to place `folder`'s subfolders in block groups of their own
    (ext4's "top directory" flag, `chattr +T`: the Orlov allocator then spreads them as it
    does folders at the root). The media folder's 256 fan-out folders are such a tree. Why: a
    new file's inode is allocated in its folder's group, and ext4 skips inodes freed in the last
    minutes there, rescanning them on every create; in a group where a test suite or an old
    dataset was just deleted, creating 5,000 files took 2 s instead of 0.1-0.3 s (measured).
    Best effort: False where the flag is not supported (other file systems, other systems)."""
    try:
        import array
        import fcntl
    except ImportError:  # not a Unix
        return False
    get_flags, set_flags, topdir = 0x80086601, 0x40086602, 0x00020000  # linux/fs.h
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return False
    try:
        flags = array.array("l", [0])
        fcntl.ioctl(fd, get_flags, flags, True)
        if not flags[0] & topdir:
            flags[0] |= topdir
            fcntl.ioctl(fd, set_flags, flags, True)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)


def read_file(path: str) -> bytes:
    """A whole file with os-level calls (no file object: imports read thousands of small
    files). Raises OSError."""
    fd = os.open(path, _READ)
    try:
        n = os.fstat(fd).st_size
        data = os.read(fd, n + 1) if n else b""
        if not n or len(data) != n:  # not a plain file, grown, or a short read: to the end
            parts = [data]
            while chunk := os.read(fd, 1 << 20):
                parts.append(chunk)
            data = b"".join(parts)
    finally:
        os.close(fd)
    return data


def open_new(path: str, flags: int = CREATE_NEW) -> int:
    """os.open, creating the folder when it is missing (first file in it, or removed since)."""
    try:
        return os.open(path, flags, 0o644)
    except FileNotFoundError:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        return os.open(path, flags, 0o644)


def write_all(fd: int, data: bytes) -> None:
    """Write every byte (os.write may take fewer than it is given), then close."""
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
    finally:
        os.close(fd)


def holds(path: str, data: bytes) -> bool:
    """Whether the file at `path` holds exactly `data` (size first: a cheap stat decides most)."""
    try:
        return os.stat(path).st_size == len(data) and read_file(path) == data
    except OSError:
        return False


def replace(target: str, data: bytes, tag: str) -> None:
    """Write to a temporary name beside target, then rename into place (a file a row may
    name is never seen half-written); the temporary file never outlives a failure."""
    tmp = os.path.join(os.path.dirname(target), f".tmp-{tag}-{os.path.basename(target)}")
    try:
        write_all(open_new(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), data)
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def place(target: str, data: bytes, tag: str | None = None) -> bool:
    """Store `data` at `target`; True when this call created it. The one write path of the
    media folder (the store's, in process, and the helper's).

    Fast path (a new file): one exclusive create, write, close -- no existence check, no
    temporary name, no rename. Creating files is what bounds a large import, and on ext4 a
    rename costs about as much as a create. This is safe because a new content address is
    named by no committed row: the store writes files inside its write transaction and
    commits the rows that name them afterwards, so no reader opens a file still being
    written. A crash mid-write can leave a truncated file that no row names; hence a file
    found already in place is kept only when it holds exactly these bytes, and is otherwise
    replaced atomically (temporary name + rename, `tag` in the temporary name: default the
    process id), since a row may name it. Raises OSError; a partly written new file is
    removed first."""
    try:
        fd = open_new(target)
    except FileExistsError:
        if not holds(target, data):
            replace(target, data, tag or str(os.getpid()))
        return False
    try:
        write_all(fd, data)
    except BaseException:
        try:
            os.unlink(target)
        except OSError:
            pass
        raise
    return True


class Failed(Exception):
    """An error to report: which side is wrong ("source", "store", or "pixels", whose
    `message` is the refused (width, height)), and the job's index."""

    def __init__(self, which: str, message: str | tuple[int, int] | None, index: int) -> None:
        super().__init__(message)
        self.which, self.message, self.index = which, message, index


def _read_source(src: str, what: str, index: int) -> bytes:
    try:
        return read_file(src)
    except FileNotFoundError:
        raise Failed("source", f"{what}: file {src} does not exist", index) from None
    except OSError as e:
        raise Failed("source", f"{what}: cannot read {src}: {e.strerror}", index) from None


def _store(target: str, data: bytes, index: int) -> bool:
    try:
        return place(target, data)
    except OSError as e:
        raise Failed("store", f"cannot write media file {target}: {e.strerror or e}",
                     index) from None


def _write_jobs(jobs: list, made: list[str], created: list) -> None:
    for k, (src, data, digest, target, what) in enumerate(jobs):
        if data is None:
            data = _read_source(src, what, k)
            if hashlib.sha256(data).hexdigest() != digest:
                raise Failed("source", f"{what}: file {src} changed during the import", k)
        new = _store(target, data, k)
        if new:
            made.append(target)
        created.append(new)


class _Go:
    """The store's word through the pipe: None (not yet), "go" (it holds the write lock:
    write into place) or "dry" (the import failed: write nothing more)."""

    def __init__(self, fd: int | None) -> None:
        self.fd, self.state = fd, (None if fd is not None else "go")

    def poll(self, block: bool = False) -> str | None:
        if self.state is None and self.fd is not None and (
                block or select.select([self.fd], [], [], 0)[0]):
            self.state = "go" if os.read(self.fd, 1) == b"g" else "dry"
        return self.state


def _checked(data: bytes, src: str, what: str, k: int, max_pixels: int) -> tuple[str, tuple]:
    try:
        return check_file(data, what, src, max_pixels)
    except Refused as e:
        if e.kind == "pixels":
            raise Failed("pixels", e.size, k) from None
        raise Failed("source", e.message, k) from None


def _move_staged(staged: list[tuple[int, str]], root: str, out: list, made: list[str]) -> None:
    """Rename the staged files into place (the store holds its write lock now, so no other
    writer touches a content address): each one's `created` is whether its address was
    free. A file already there is replaced by these, equal, bytes (a crash may have left a
    truncated one)."""
    while staged:
        k, src = staged[-1]
        digest, ext, size, _ = out[k]
        target = os.path.join(root, rel_path(digest, ext))
        existed = os.path.lexists(target)
        try:
            os.replace(src, target)
        except FileNotFoundError:
            os.makedirs(os.path.dirname(target), exist_ok=True)
            os.replace(src, target)
        staged.pop()
        if not existed:
            made.append(target)
        out[k] = (digest, ext, size, not existed)


def _scan_jobs(root: str, stage: str, jobs: list, opts: dict, made: list[str],
               staged: list[tuple[int, str]], out: list) -> None:
    """The scan request (module docstring). `made`: content addresses this helper created;
    `staged`: (job, file) it staged and has not moved yet; both are removed on failure."""
    sha = hashlib.sha256
    join = os.path.join
    sys.path.extend(p for p in opts.get("paths", ()) if p not in sys.path)
    go = _Go(opts.get("go_fd"))
    limit, skip_bad = opts["max_pixels"], opts.get("skip_bad", False)
    for k, (src, what) in enumerate(jobs):
        try:
            data = _read_source(src, what, k)
            ext, size = _checked(data, src, what, k, limit)
        except Failed as e:
            if not skip_bad or e.which not in ("source", "pixels"):
                raise
            out.append((None, "pixels" if e.which == "pixels" else "file", e.message, False))
            continue
        digest = sha(data).hexdigest()
        state = go.state or go.poll()
        if state == "dry":
            out.append((digest, ext, size, False))
            continue
        if state == "go":
            if staged:
                _move_staged(staged, root, out, made)
            new = _store(join(root, rel_path(digest, ext)), data, k)
            if new:
                made.append(join(root, rel_path(digest, ext)))
        else:
            target = join(stage, digest + ext)
            new = False  # (decided when it is moved into place)
            if _store(target, data, k):
                staged.append((k, target))
        out.append((digest, ext, size, new))
    if go.poll(block=True) == "go":
        _move_staged(staged, root, out, made)
    else:  # the import failed: its staged files go now, the report is still wanted
        for _k, t in staged:
            _unlink(t)
        staged.clear()


def _unlink(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def serve() -> None:
    """The helper's main: one request in, one report out (see the module docstring)."""
    request = pickle.load(sys.stdin.buffer)
    made: list[str] = []
    staged: list[tuple[int, str]] = []
    result: list = []
    try:
        if request[0] == "scan":
            _scan_jobs(request[1], request[2], request[3], request[4], made, staged, result)
        else:
            _write_jobs(request[1], made, result)
        report: tuple[str, Any] = ("ok", result)
    except BaseException as e:  # noqa: BLE001 - every failure is reported, files removed
        for t in made + [t for _k, t in staged]:
            _unlink(t)
        if isinstance(e, Failed):
            report = ("error", (e.which, e.message, e.index, result))
        else:
            report = ("error", ("store", f"the media writer failed: {e!r}", -1, result))
    pickle.dump(report, sys.stdout.buffer, protocol=pickle.HIGHEST_PROTOCOL)


if __name__ == "__main__":
    serve()
