"""Writing a large import's media files in a helper process while the store writes the rows.

An import of thousands of images spends about as long creating media files (kernel time:
inode allocation, directory updates) as inserting the rows, and neither needs the other: the
rows name files by content address, known before any file exists. So, on a machine with a
second core, a small helper process (a fresh interpreter running only `_worker` below, no
project imports) creates the files while this process writes the rows, and the store commits
only after the helper reported every file in place.

Why a process that is sent paths: a thread would hand the GIL back and forth at every system
call of both sides (several times slower, measured), and a forked child shares the import's
memory, so both processes touching the records pay copy-on-write faults that ate the overlap
(measured). The helper gets (source path or bytes, content digest, target) per file, reads
each source again (from the page cache), checks its sha256 against the digest the import
validated, and writes it as `MediaStore._put` does: one exclusive create; a file already there
is kept only when it holds exactly these bytes, else replaced through a temporary file.

All or nothing, as `MediaStore.put_many`: a helper that fails removes the files it created
and reports the error (naming the file), which the store raises; when the rows fail first, the
store waits for the helper and removes what it created.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from collections.abc import Sequence
from typing import Any

from labeling.errors import StoreError, ValidationError
from labeling.media import MediaStore

MIN_ITEMS = 1000  # below this, starting a process costs more than it saves


def worth_it(n_items: int) -> bool:
    """Whether a helper process pays for itself: enough files and a second core."""
    return n_items >= MIN_ITEMS and (os.cpu_count() or 1) > 1


class MediaCopier:
    """A started helper process; `send` gives it the files, `result` waits for its report."""

    def __init__(self, media: MediaStore) -> None:
        self.media = media
        self._rels: list[str] = []
        self._done: list[tuple[str, bool]] | None = None
        # -I -S: no site packages, no user paths: the helper imports only the standard library
        # (stderr joins stdout: a crash's traceback replaces the report, and is shown)
        self._proc = subprocess.Popen([sys.executable, "-I", "-S", "-c", _WORKER],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT)

    def send(self, items: Sequence[tuple[bytes | None, str | None, str, str, str]]) -> None:
        """items: (bytes, or None to read them from the source path; source path; ext; sha256;
        what an error message calls it)."""
        jobs = []
        for data, src, ext, digest, what in items:
            rel = self.media.rel_path(digest, ext)
            self._rels.append(rel)
            jobs.append((None if data is not None else os.fspath(src), data, digest,
                         os.path.join(self.media.root, rel), what))
        try:
            pickle.dump(jobs, self._proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self._proc.stdin.close()
        except OSError:
            pass  # the helper died: result() reports it

    def _report(self) -> tuple[str, Any]:
        out = self._proc.stdout.read()
        self._proc.stdout.close()
        self._proc.wait()
        try:
            return pickle.loads(out)
        except Exception:  # noqa: BLE001 - no readable report: the process died
            why = out.decode(errors="replace").strip().splitlines()[-1:] or [f"exit {self._proc.returncode}"]
            return "error", ("store", f"the media writer process failed: {why[0]}")

    def result(self) -> list[tuple[str, bool]]:
        """(relative path, created by this import) per item, as put_many; raises its error."""
        if self._done is None:
            kind, payload = self._report()
            if kind != "ok":
                which, message = payload
                raise (ValidationError if which == "source" else StoreError)(message)
            self._done = list(zip(self._rels, payload, strict=True))
        return self._done

    def abandon(self) -> None:
        """Wait for the helper, then remove the files it created (the import failed)."""
        try:
            done = self.result()
        except (StoreError, ValidationError):
            return  # the helper removed its own files before reporting
        self.media._undo(done)


# The helper's whole program (standard library only; run as `python -I -S -c`).
_WORKER = r'''
import hashlib, os, pickle, sys

NEW = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)

def read(path):
    with open(path, "rb", buffering=0) as f:
        return f.readall()

def write_all(fd, data):
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
    finally:
        os.close(fd)

def create(target):
    try:
        return os.open(target, NEW, 0o644)
    except FileNotFoundError:
        os.makedirs(os.path.dirname(target), exist_ok=True)
        return os.open(target, NEW, 0o644)

def holds(target, data):
    try:
        return os.stat(target).st_size == len(data) and read(target) == data
    except OSError:
        return False

def replace(target, data):
    tmp = os.path.join(os.path.dirname(target), ".tmp-%d-%s" % (os.getpid(), os.path.basename(target)))
    try:
        write_all(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), data)
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise

def main():
    jobs = pickle.load(sys.stdin.buffer)
    created, made = [], []
    try:
        for src, data, digest, target, what in jobs:
            if data is None:
                try:
                    data = read(src)
                except FileNotFoundError:
                    raise Failed("source", "%s: file %s does not exist" % (what, src))
                except OSError as e:
                    raise Failed("source", "%s: cannot read %s: %s" % (what, src, e.strerror))
                if hashlib.sha256(data).hexdigest() != digest:
                    raise Failed("source", "%s: file %s changed during the import" % (what, src))
            try:
                fd = create(target)
            except FileExistsError:
                if not holds(target, data):
                    replace(target, data)
                created.append(False)
                continue
            made.append(target)
            try:
                write_all(fd, data)
            except OSError as e:
                raise Failed("store", "cannot write media file %s: %s" % (target, e.strerror or e))
            created.append(True)
    except BaseException as e:
        for t in made:
            try:
                os.unlink(t)
            except OSError:
                pass
        if isinstance(e, Failed):
            report = ("error", (e.which, e.message))
        elif isinstance(e, OSError):
            report = ("error", ("store", "cannot write media file %s: %s" % (target, e.strerror or e)))
        else:
            report = ("error", ("store", "the media writer failed: %r" % (e,)))
        pickle.dump(report, sys.stdout.buffer)
        return
    pickle.dump(("ok", created), sys.stdout.buffer)

class Failed(Exception):
    def __init__(self, which, message):
        super().__init__(message)
        self.which, self.message = which, message

main()
'''
