"""Staging folders: where a large import's helper process writes media files before the import
holds the store's write lock, out of the media clean-up's reach.

Each import that stages has `<media>/.staging/<token>.lock`, an exclusive flock held by the
import and inherited by its helper process, and beside it the folder `<media>/.staging/<token>/`.
The lock file is created and locked first, then the folder; on the way out the folder goes
first, then the lock file. So a staging folder belongs to a live import exactly when its lock
file exists and cannot be locked: the kernel drops a flock when the last process holding it
ends, however it ends (kill -9 included), so a folder whose lock can be taken, or that has no
lock file, is left over by a dead import, and removing it is always safe (`remove_stale`,
run whenever a store is opened and by `hazardnav gc`). The one race, a clean-up that locks a
lock file its import has just created but not yet locked, is closed on both sides: a
clean-up deletes a lock file only while holding its lock, and an import checks after
locking that its lock file is still the one at that name (else it starts over).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import secrets
import shutil
from pathlib import Path

from labeling.errors import StoreError

STAGING = ".staging"
_LOCK = ".lock"
_OPEN = os.O_RDWR | getattr(os, "O_CLOEXEC", 0)


def staging_root(media_root: str | os.PathLike) -> Path:
    return Path(media_root) / STAGING


class Staging:
    """One import's staging folder and its held lock; `close()` removes both."""

    def __init__(self, folder: Path, lock_path: Path, fd: int) -> None:
        self.folder, self.lock_path, self.fd = folder, lock_path, fd

    @classmethod
    def create(cls, media_root: str | os.PathLike) -> Staging:
        root = staging_root(media_root)
        root.mkdir(parents=True, exist_ok=True)
        for _ in range(20):
            token = f"{os.getpid()}-{secrets.token_hex(6)}"
            lock_path = root / f"{token}{_LOCK}"
            try:
                fd = os.open(lock_path, _OPEN | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                if not _same_file(fd, lock_path):
                    raise BlockingIOError  # a clean-up took it for a dead one's: start over
                folder = root / token
                folder.mkdir()
            except BlockingIOError:
                os.close(fd)
                continue
            except OSError as e:
                os.close(fd)
                raise StoreError(f"cannot create a staging folder in {root}: {e.strerror}") from e
            return cls(folder, lock_path, fd)
        raise StoreError(f"cannot create a staging folder in {root}")

    def close(self) -> None:
        """Remove the folder (whatever is left in it), then the lock file, then unlock."""
        if self.fd < 0:
            return
        shutil.rmtree(self.folder, ignore_errors=True)
        with contextlib.suppress(OSError):
            os.unlink(self.lock_path)
        os.close(self.fd)
        self.fd = -1


def _same_file(fd: int, path: Path) -> bool:
    try:
        a, b = os.fstat(fd), os.stat(path)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    total = 0
    for dirpath, _dirs, files in os.walk(path):
        for f in files:
            with contextlib.suppress(OSError):
                total += os.lstat(os.path.join(dirpath, f)).st_size
    return total


def remove_stale(media_root: str | os.PathLike, apply: bool = True) -> list[tuple[Path, int]]:
    """The staging folders (and lock files) of dead imports, with their sizes in bytes;
    removed when `apply`. A live import's folder is never touched (see the module
    docstring). Cheap when there is nothing: one failed scandir."""
    root = staging_root(media_root)
    try:
        names = sorted(os.listdir(root))
    except OSError:
        return []
    found: list[tuple[Path, int]] = []
    tokens = {n[: -len(_LOCK)] for n in names if n.endswith(_LOCK)}
    tokens |= {n for n in names if (root / n).is_dir()}
    for token in sorted(tokens):
        folder, lock_path = root / token, root / f"{token}{_LOCK}"
        with _dead(lock_path) as dead:
            if not dead:
                continue
            size = _size(folder) if folder.exists() else 0
            found.append((folder if folder.exists() else lock_path, size))
            if apply:
                shutil.rmtree(folder, ignore_errors=True)
                with contextlib.suppress(OSError):
                    os.unlink(lock_path)
    return found


@contextlib.contextmanager
def _dead(lock_path: Path):
    """Yields whether the import owning lock_path is gone, holding its lock meanwhile so
    that nothing can take it over while its folder is removed."""
    try:
        fd = os.open(lock_path, _OPEN)
    except FileNotFoundError:
        yield True  # a folder without a lock file: its import removed the lock last, so it ended
        return
    except OSError:
        yield False
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            yield False  # held: the import (or its helper) is alive
            return
        yield _same_file(fd, lock_path)
    finally:
        os.close(fd)
