"""A helper process that writes a large import's media files while the store writes the rows.

An import of thousands of images spends about as long reading, hashing and creating media
files (kernel time: inode allocation, directory updates) as validating and inserting the rows,
and the two halves barely need each other. So, on a machine with a second core, a small helper
process (a fresh interpreter running `labeling/media_worker.py`: standard library only, no
project imports, started in milliseconds) does the file half while this process does the row
half, and the store commits only after the helper reported every file in place.

Two requests (the protocol is in media_worker's docstring):
- `MediaCopier.write(media, items)`: write files whose bytes or digests the store already has
  (read and checked in this process);
- `MediaCopier.scan(media, sources)`: read, sniff, hash and write source files the store has
  not read at all; `result()` then gives each one's (sha256, ext, header size, created), from
  which the store checks the images and writes their rows.

Why a process that is sent paths: a thread would hand the GIL back and forth at every system
call of both sides (several times slower, measured), and a forked child shares the import's
memory, so both processes touching the records pay copy-on-write faults that ate the overlap
(measured).

All or nothing, as `MediaStore.put_many`: a helper that fails removes the files it created
and reports the error (naming the file), which the store raises; when the rows fail first, the
store waits for the helper and removes what it created (`abandon`).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import threading
from collections.abc import Sequence
from typing import Any

from labeling import media_worker
from labeling.errors import StoreError, ValidationError
from labeling.media import MediaStore

MIN_ITEMS = 1000  # below this, starting a process costs more than it saves


def worth_it(n_items: int) -> bool:
    """Whether a helper process pays for itself: enough files and a second core."""
    return n_items >= MIN_ITEMS and (os.cpu_count() or 1) > 1


def _feed(pipe: Any, data: bytes) -> None:
    try:
        pipe.write(data)
        pipe.close()
    except OSError:
        pass  # the helper died: its report (none) says so


class HelperError(Exception):
    """The helper's error, the index of the job it failed on (-1: not one job's), and the
    results of the jobs before it."""

    def __init__(self, error: StoreError | ValidationError, index: int, before: list) -> None:
        super().__init__(str(error))
        self.error, self.index, self.before = error, index, before


class MediaCopier:
    """A started helper process; `result` waits for its report."""

    def __init__(self, media: MediaStore, request: tuple, rels: list[str] | None) -> None:
        self.media = media
        self._rels = rels
        self._done: list[Any] | None = None
        self._error: HelperError | None = None
        # -I -S: no site packages, no user paths: the helper imports only the standard library
        # (stderr joins stdout: a crash's traceback replaces the report, and is shown)
        self._proc = subprocess.Popen([sys.executable, "-I", "-S", media_worker.__file__],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT)
        # The request is larger than a pipe's buffer, and the helper reads it only once its
        # interpreter is up (tens of milliseconds): a thread feeds it, so the store goes on.
        self._feeder = threading.Thread(
            target=_feed, args=(self._proc.stdin, pickle.dumps(request, pickle.HIGHEST_PROTOCOL)),
            name="media-copier-feed", daemon=True)
        self._feeder.start()

    @classmethod
    def write(cls, media: MediaStore,
              items: Sequence[tuple[bytes | None, Any, str, str, str]]) -> MediaCopier:
        """items: (bytes, or None to read them from the source path; source path; ext; sha256;
        what an error message calls it)."""
        rels, jobs = [], []
        for data, src, ext, digest, what in items:
            rel = media.rel_path(digest, ext)
            rels.append(rel)
            jobs.append((None if data is not None else os.fspath(src), data, digest,
                         os.path.join(media.root, rel), what))
        return cls(media, ("write", jobs), rels)

    @classmethod
    def scan(cls, media: MediaStore, sources: Sequence[tuple[Any, str]]) -> MediaCopier:
        """sources: (path, what an error message calls it)."""
        return cls(media, ("scan", os.fspath(media.root),
                           [(os.fspath(p), what) for p, what in sources]), None)

    def _report(self) -> tuple[str, Any]:
        out = self._proc.stdout.read()
        self._feeder.join()
        self._proc.stdout.close()
        self._proc.wait()
        try:
            return pickle.loads(out)
        except Exception:  # noqa: BLE001 - no readable report: the process died
            why = out.decode(errors="replace").strip().splitlines()[-1:] or [f"exit {self._proc.returncode}"]
            return "error", ("store", f"the media writer process failed: {why[0]}", -1, [])

    def outcome(self) -> list[Any]:
        """The report's per-job results; raises HelperError (its error and job index)."""
        if self._done is None and self._error is None:
            kind, payload = self._report()
            if kind == "ok":
                self._done = payload
            else:
                which, message, index, before = payload
                err = (ValidationError if which == "source" else StoreError)(message)
                self._error = HelperError(err, index, before)
        if self._error is not None:
            raise self._error
        return self._done

    def result(self) -> list[Any]:
        """write: (relative path, created by this import) per item, as put_many;
        scan: (sha256, ext, (w, h) or None, created) per source. Raises the helper's error."""
        try:
            done = self.outcome()
        except HelperError as e:
            raise e.error from None
        return done if self._rels is None else list(zip(self._rels, done, strict=True))

    def created(self) -> list[tuple[str, bool]]:
        """(relative path, created by this import) per job of a finished helper."""
        done = self.result()
        if self._rels is not None:
            return done
        return [(self.media.rel_path(sha, ext), new) for sha, ext, _size, new in done]

    def abandon(self) -> None:
        """Wait for the helper, then remove the files it created (the import failed)."""
        try:
            done = self.created()
        except (StoreError, ValidationError):
            return  # the helper removed its own files before reporting
        self.media._undo(done)
