"""`hazardnav check`: every media file the store names, read back and held against its sha256.

A media file's name is its content's sha256 (labeling/media.py), and the images table keeps
the colour file's digest as well, so a file that was edited in place, truncated or lost is
found by reading it again: nothing else would notice (SQLite's integrity_check sees only the
database). Colour files are checked against the row's sha256 and their name, depth files
against their name. Model checkpoints are not content addressed: only that they exist.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class CheckReport:
    """Files checked, their bytes, and the problems: {kind, id, path, problem} each."""

    files: int = 0
    bytes: int = 0
    problems: list[dict] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "files": self.files, "bytes": self.bytes,
                "missing": sum(p["problem"] == "missing" for p in self.problems),
                "mismatched": sum(p["problem"] == "mismatched" for p in self.problems),
                "problems": self.problems}


def digest_of_name(rel: str) -> str:
    """The sha256 a content-addressed path names (`ab/cdef....png` -> `abcdef...`)."""
    folder, name = rel.replace("\\", "/").rsplit("/", 1)[-2:]
    return folder + name.split(".", 1)[0]


def file_sha256(path: str | os.PathLike) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def verify_media(store: Any, progress: Callable[[int, int], None] | None = None) -> CheckReport:
    """Read every media file the store names and compare it with its sha256; missing and
    mismatched files are reported with the row that names them."""
    root = Path(store.media_dir)
    jobs: list[tuple[str, int, str, str]] = []  # (kind, row id, relative path, expected sha)
    for iid, sha, rel, depth in store.images.media_rows():
        jobs.append(("image", iid, rel, sha))
        if depth:
            jobs.append(("depth", iid, depth, digest_of_name(depth)))
    models = [(m["id"], m["checkpoint"]) for m in store.models.find() if m.get("checkpoint")]
    report = CheckReport()
    total = len(jobs) + len(models)
    for k, (kind, iid, rel, sha) in enumerate(jobs):
        path = root / rel
        try:
            got = file_sha256(path)
            report.bytes += path.stat().st_size
        except FileNotFoundError:
            report.problems.append(_problem(kind, iid, path, "missing"))
        except OSError as e:
            report.problems.append(_problem(kind, iid, path, "unreadable", e.strerror))
        else:
            if got != sha or (kind == "image" and digest_of_name(rel) != sha):
                report.problems.append(_problem(kind, iid, path, "mismatched",
                                                f"sha256 {got[:12]}..., expected {sha[:12]}..."))
        report.files += 1
        if progress is not None:
            progress(k + 1, total)
    for j, (mid, ck) in enumerate(models):
        path = Path(ck) if Path(ck).is_absolute() else root / ck
        if not path.is_file():
            report.problems.append(_problem("checkpoint", mid, path, "missing"))
        else:
            report.files += 1
            report.bytes += path.stat().st_size
        if progress is not None:
            progress(len(jobs) + j + 1, total)
    return report


def _problem(kind: str, row_id: int, path: Path, problem: str, detail: str | None = None
             ) -> dict:
    out = {"kind": kind, "id": int(row_id), "path": str(path), "problem": problem}
    if detail:
        out["detail"] = detail
    return out
