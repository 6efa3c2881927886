"""A helper process that writes a large import's media files while the store writes the rows.

An import of thousands of images spends about as long reading, hashing and creating media
files (kernel time: inode allocation, directory updates) as validating and inserting the rows,
and the two halves barely need each other. So, on a machine with a second core, a small helper
process (a fresh interpreter running `labeling/media_worker.py`: standard library only, plus
our standard-library module media_formats, started in milliseconds) does the file half while
this process does the row half, and the store commits only after the helper reported every
file in place.

Two requests (the protocol is in media_worker's docstring):
- `MediaCopier.write(media, items)`: write files whose bytes or digests the store already has
  (read and checked in this process), sent inside the store's write transaction;
- `MediaCopier.scan(media, sources, staging)`: read, check (format, pixel limit, a full
  decode), hash and write source files the store has not read at all, started before the
  store takes its write lock. Until the store calls `go()` (from inside its write
  transaction) the helper writes into this import's staging folder (labeling/media_staging.py),
  which no clean-up touches; then it renames those into place and writes the rest there
  directly. Decoding every file is most of this work, so on a machine with more cores the
  files are split between up to MAX_SCANNERS helpers (`scanners`), which a `ScanCopier`
  shows as one (results in record order, the first error in record order).

Why a process that is sent paths: a thread would hand the GIL back and forth at every system
call of both sides (several times slower, measured), and a forked child shares the import's
memory, so both processes touching the records pay copy-on-write faults that ate the overlap
(measured).

All or nothing, as `MediaStore.put_many`: a helper that fails removes the files it created
and reports the error (naming the file), which the store raises; when the rows fail first, the
store waits for the helper and removes what it created (`abandon`), before its transaction
rolls back, so no other writer can meanwhile take one of those files for its own.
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
from labeling.limits import max_pixels
from labeling.media import MediaStore
from labeling.media_input import BadMediaFile, checked_pixels
from labeling.media_staging import Staging

MIN_ITEMS = 1000  # below this, starting a process costs more than it saves
MAX_SCANNERS = 4  # helper processes that scan one import at most
ENV_SCANNERS = "HAZARDNAV_MEDIA_HELPERS"


def worth_it(n_items: int) -> bool:
    """Whether a helper process pays for itself: enough files and a second core."""
    return n_items >= MIN_ITEMS and (os.cpu_count() or 1) > 1


def scanners(n_items: int) -> int:
    """How many helper processes scan an import of n files: one per core beside the store's
    own, at most MAX_SCANNERS, each with at least MIN_ITEMS files (decoding every file is
    most of their work, and it spreads over cores). HAZARDNAV_MEDIA_HELPERS overrides it."""
    want = os.environ.get(ENV_SCANNERS, "").strip()
    n = int(want) if want.isdigit() and int(want) > 0 else min(MAX_SCANNERS,
                                                                (os.cpu_count() or 2) - 1)
    return max(1, min(n, n_items // MIN_ITEMS))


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


def _decoder_paths() -> list[str]:
    """Where OpenCV and numpy are installed: the helper runs without site packages (it starts
    faster) and imports them from there only when a file needs them."""
    import cv2
    import numpy

    return list(dict.fromkeys(os.path.dirname(os.path.dirname(str(m.__file__)))
                              for m in (cv2, numpy)))


class MediaCopier:
    """A started helper process; `result` waits for its report."""

    def __init__(self, media: MediaStore, request: tuple, rels: list[str] | None,
                 whats: list[str] | None = None, pass_fds: tuple[int, ...] = (),
                 go_fd: int | None = None, helper_only: tuple[int, ...] = ()) -> None:
        self.media = media
        self._rels = rels
        self._whats = whats
        self._go_fd = go_fd  # the write end of the "go" pipe (scan), closed once used
        self._claimed = False  # its files were handed over (claim) or removed (abandon)
        self._done: list[Any] | None = None
        self._error: HelperError | None = None
        # -I -S: no site packages, no user paths: the helper imports only the standard library
        # (stderr joins stdout: a crash's traceback replaces the report, and is shown)
        try:
            self._proc = subprocess.Popen([sys.executable, "-I", "-S", media_worker.__file__],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          stderr=subprocess.STDOUT, pass_fds=pass_fds)
        except BaseException:
            self._close_go()
            raise
        finally:
            for fd in helper_only:  # the helper's ends of pipes (it has its own copies now)
                os.close(fd)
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
    def scan(cls, media: MediaStore, sources: Sequence[tuple[Any, str]], staging: Staging,
             skip_bad: bool = False) -> ScanCopier:
        """sources: (path, what an error message calls it), split between `scanners()`
        helpers. Files go to `staging` until `go()`. skip_bad: a file that is not a whole
        image is reported, not an error."""
        n = scanners(len(sources))
        cuts = [len(sources) * k // n for k in range(n + 1)]
        return ScanCopier([(a, cls._scan_one(media, sources[a:b], staging, skip_bad))
                           for a, b in zip(cuts, cuts[1:], strict=False)])

    @classmethod
    def _scan_one(cls, media: MediaStore, sources: Sequence[tuple[Any, str]], staging: Staging,
                  skip_bad: bool) -> MediaCopier:
        go_r, go_w = os.pipe()
        opts = {"max_pixels": max_pixels(), "skip_bad": skip_bad, "paths": _decoder_paths(),
                "go_fd": go_r}
        jobs = [(os.fspath(p), what) for p, what in sources]
        return cls(media, ("scan", os.fspath(media.root), os.fspath(staging.folder), jobs, opts),
                   None, [w for _p, w in sources], pass_fds=(go_r, staging.fd), go_fd=go_w,
                   helper_only=(go_r,))

    def go(self) -> None:
        """The store holds its write lock: the helper may put files in place from now on."""
        self._close_go(b"g")

    def _close_go(self, word: bytes = b"") -> None:
        fd, self._go_fd = self._go_fd, None
        if fd is None:
            return
        try:
            if word:
                os.write(fd, word)
        except OSError:
            pass  # the helper is gone: its report (none, or an error) says why
        finally:
            os.close(fd)

    def _report(self) -> tuple[str, Any]:
        self._close_go()  # waiting without go(): the import failed, nothing goes in place
        stdout = self._proc.stdout
        assert stdout is not None  # started with stdout=PIPE
        out = stdout.read()
        self._feeder.join()
        stdout.close()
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
                self._error = HelperError(self._exception(which, message, index), index, before)
        if self._error is not None:
            raise self._error
        assert self._done is not None
        return self._done

    def _exception(self, which: str, message: Any, index: int) -> StoreError | ValidationError:
        if which == "store":
            return StoreError(message)
        if self._whats is None:  # write: a source changed since it was checked
            return ValidationError(message)
        return skipped_error(("pixels" if which == "pixels" else "file"), message,
                             self._whats[index])

    def result(self) -> list[Any]:
        """write: (relative path, created by this import) per item, as put_many;
        scan: (sha256, ext, (w, h), created) per source, or (None, kind, detail, False) for
        a file skipped as not a whole image (see `skipped_error`). Raises the helper's
        error."""
        try:
            done = self.outcome()
        except HelperError as e:
            raise e.error from None
        return done if self._rels is None else list(zip(self._rels, done, strict=True))

    def created(self) -> list[tuple[str, bool]]:
        """(relative path, created by this import) per file of a finished helper."""
        done = self.result()
        if self._rels is not None:
            return done
        return [(self.media.rel_path(sha, ext), new) for sha, ext, _size, new in done
                if sha is not None]

    def claim(self) -> list[tuple[str, bool]]:
        """`created()`, handing the files over to the caller (whose transaction's rollback
        then removes the new ones): `abandon` no longer touches them."""
        done = self.created()
        self._claimed = True
        return done

    def abandon(self) -> None:
        """Wait for the helper, then remove the files it created (the import failed), once.
        Call it before the store's transaction ends: until then no other writer can have
        taken one of these files for its own (afterwards one may have, so a second call, or
        one after `claim`, does nothing)."""
        if self._claimed:
            return
        self._claimed = True
        try:
            done = self.created()
        except (StoreError, ValidationError):
            return  # the helper removed its own files before reporting
        self.media._undo(done)


class ScanCopier:
    """Several scanning helpers over consecutive parts of one import, seen as one: results
    in record order, and the first error in record order."""

    def __init__(self, parts: list[tuple[int, MediaCopier]]) -> None:
        self.parts = parts  # (index of the part's first job, its helper)

    def go(self) -> None:
        for _first, part in self.parts:
            part.go()

    def outcome(self) -> list[Any]:
        """Every job's result; raises HelperError (index in the whole import, the results
        before it) for the first part that failed."""
        done: list[Any] = []
        for first, part in self.parts:
            try:
                done += part.outcome()
            except HelperError as e:
                raise HelperError(e.error, -1 if e.index < 0 else first + e.index,
                                  done + e.before) from None
        return done

    def claim(self) -> list[tuple[str, bool]]:
        return [c for _first, part in self.parts for c in part.claim()]

    def abandon(self) -> None:
        for _first, part in self.parts:
            part.abandon()


def skipped_error(kind: str, detail: Any, what: str) -> BadMediaFile:
    """The error of a file the scan refused: kind "file" (detail: the message) or "pixels"
    (detail: the (w, h) over the pixel limit, worded by labeling.limits)."""
    if kind == "pixels":
        try:
            checked_pixels(detail[0], detail[1], what)
        except BadMediaFile as e:
            return e
        return BadMediaFile(f"{what}: {detail[0]}x{detail[1]} pixels refused")
    return BadMediaFile(detail)
