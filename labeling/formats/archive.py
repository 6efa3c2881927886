"""Safe extraction of dataset zip archives.

Every entry is checked *before* anything is written: an absolute path, a drive letter, a `..`
component or a symlink entry is refused (ImportFormatError naming the entry), so a crafted
archive cannot write outside the target folder. Sizes are capped to stop zip bombs.
"""

from __future__ import annotations

import shutil
import stat
import zipfile
from pathlib import Path, PurePosixPath

from labeling.errors import ImportFormatError

MAX_TOTAL_BYTES = 50 * 2**30  # 50 GiB uncompressed
MAX_RATIO = 1000  # uncompressed / compressed for one entry


def _safe_parts(name: str) -> tuple[str, ...] | None:
    n = name.replace("\\", "/")
    if n.startswith("/") or (len(n) > 1 and n[1] == ":"):
        return None
    parts = PurePosixPath(n).parts
    if any(p == ".." for p in parts):
        return None
    return tuple(p for p in parts if p not in ("", "."))


def check_zip(zip_path: Path) -> list[zipfile.ZipInfo]:
    """The archive's entries, after refusing any that would escape the target folder."""
    try:
        zf = zipfile.ZipFile(zip_path)
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise ImportFormatError(zip_path, None, f"not a readable zip archive ({e})") from None
    with zf:
        infos = zf.infolist()
    total = 0
    for info in infos:
        if _safe_parts(info.filename) is None:
            raise ImportFormatError(zip_path, info.filename,
                                    "entry path escapes the target folder (absolute or '..'); refused")
        mode = info.external_attr >> 16
        if stat.S_ISLNK(mode):
            raise ImportFormatError(zip_path, info.filename, "entry is a symbolic link; refused")
        total += info.file_size
        if info.compress_size and info.file_size / info.compress_size > MAX_RATIO and info.file_size > 2**20:
            raise ImportFormatError(zip_path, info.filename, "compression ratio is implausible (zip bomb?)")
    if total > MAX_TOTAL_BYTES:
        raise ImportFormatError(zip_path, None, f"archive expands to {total} bytes; refused")
    return infos


def extract_zip(zip_path: Path, dest: Path) -> Path:
    """Extract a checked archive into `dest`; returns the dataset root inside it.

    When the archive holds one top-level folder (the usual `zip -r name.zip name/`), that folder
    is the root."""
    infos = check_zip(zip_path)
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    base = dest.resolve()
    with zipfile.ZipFile(zip_path) as zf:
        for info in infos:
            parts = _safe_parts(info.filename)
            if not parts:
                continue
            target = base.joinpath(*parts)
            if base not in target.resolve().parents and target.resolve() != base:
                raise ImportFormatError(zip_path, info.filename, "entry escapes the target folder; refused")
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                with zf.open(info) as src, open(target, "wb") as out:
                    shutil.copyfileobj(src, out, 1 << 20)
            except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError) as e:
                raise ImportFormatError(zip_path, info.filename, f"cannot extract entry ({e})") from None
    tops = [p for p in dest.iterdir() if p.name != "__MACOSX"]
    if len(tops) == 1 and tops[0].is_dir():
        return tops[0]
    return dest
