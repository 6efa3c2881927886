"""Media clean-up: what `hazardnav gc` removes, and why it never removes a file a row will name.

Three kinds of leftovers, each found by its own function and removed only when asked:
- orphaned media: content-addressed files (`ab/cdef....png`) that no image row names (after
  deletions, or an import killed after it had put files in place);
- stale staging: the staging folders of imports that died before their write transaction
  (labeling/media_staging.py; `remove_stale` runs whenever a store is opened, it is cheap);
- intermediate checkpoints of finished jobs: every `*.pt` in `<media>/jobs/<id>/` but
  best.pt and last.pt (and temporary files of interrupted checkpoint writes), of jobs that
  are done, unless the job's params say `keep_checkpoints: true`. Failed and cancelled jobs
  keep theirs: `hazardnav jobs retry` resumes from them.

Why a clean-up cannot delete a file that a running import is about to commit. The rule every
writer follows: a file reaches a content address only while its writer holds SQLite's write
lock (its `BEGIN IMMEDIATE` transaction), and stays there only if that same transaction
commits a row naming it: on failure the writer removes the files it created before it rolls
back (Store.atomic), so before any other writer can begin. The in-process import and
`add_image` write inside their transaction; the helper process of a large import, which starts
before the lock is taken, writes into its own staging folder and renames the files into place
only after the import's transaction has begun (labeling/media_copier.py, `go`). The orphan
clean-up lists candidates without the lock, then takes the write lock itself (BEGIN
IMMEDIATE) and, inside it, reads which files the committed rows name and deletes only the
others. SQLite lets one writer hold that lock at a time, so while the clean-up holds it no
import is between putting files in place and committing them: every import is either
committed (its files are named by rows the clean-up sees) or has not yet put anything in
place (its files are in staging, which this never lists) or has removed its files already.
A crash cannot break this either: an uncommitted transaction is rolled back, so its files
are named by no row and are exactly the orphans this is for. Staging folders are judged by
their locks (see labeling/media_staging.py), never by age.
"""

from __future__ import annotations

import contextlib
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from labeling import media_staging

JOBS = "jobs"  # <media>/jobs/<id>/: a job's work folder (app/jobs/worker.py job_work_dir)
KEEP_CHECKPOINTS = ("best.pt", "last.pt")
_HEX2 = re.compile(r"^[0-9a-f]{2}$")
# a content address, or the temporary file of a replacement cut short (media_worker.replace:
# such writes happen under the write lock only, so under it none is in progress)
_ADDRESS = re.compile(r"^([0-9a-f]{62}\.[a-z0-9]+|\.tmp-.+)$")


@dataclass
class GcReport:
    """What a clean-up found (and removed when `applied`): (path, bytes) per entry."""

    applied: bool
    orphans: list[tuple[str, int]] = field(default_factory=list)
    staging: list[tuple[str, int]] = field(default_factory=list)
    checkpoints: list[tuple[str, int]] = field(default_factory=list)

    def totals(self) -> dict[str, dict[str, int]]:
        out = {k: {"files": len(v), "bytes": sum(n for _p, n in v)} for k, v in
               (("orphans", self.orphans), ("staging", self.staging),
                ("checkpoints", self.checkpoints))}
        out["all"] = {"files": sum(t["files"] for t in out.values()),
                      "bytes": sum(t["bytes"] for t in out.values())}
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"applied": self.applied, "totals": self.totals(),
                "orphans": [p for p, _n in self.orphans],
                "staging": [p for p, _n in self.staging],
                "checkpoints": [p for p, _n in self.checkpoints]}


def _size(path: str | os.PathLike) -> int:
    try:
        return os.lstat(path).st_size
    except OSError:
        return 0


def content_addressed(media_root: str | os.PathLike) -> list[str]:
    """Relative paths of every content-addressed file and leftover temporary file in the
    256 fan-out folders (models/, jobs/, .staging/ and anything else are never listed)."""
    out = []
    try:
        folders = [e.name for e in os.scandir(os.fspath(media_root))
                   if _HEX2.match(e.name) and e.is_dir()]
    except OSError:
        return []
    for d in sorted(folders):
        with contextlib.suppress(OSError):
            out += [f"{d}/{e.name}" for e in os.scandir(os.path.join(media_root, d))
                    if _ADDRESS.match(e.name) and e.is_file(follow_symlinks=False)]
    return out


def orphans(store: Any, apply: bool = False) -> list[tuple[str, int]]:
    """Content-addressed files no image row names, (relative path, bytes); deleted when
    `apply`. The decision is made under the write lock (see the module docstring)."""
    root = store.media_dir
    candidates = content_addressed(root)  # no lock needed to list: only deleting needs it
    found = []
    with store.atomic():  # BEGIN IMMEDIATE: no other writer is mid-import while we decide
        used = store.images.media_in_use()
        for rel in candidates:
            if rel in used:
                continue
            path = os.path.join(root, rel)
            size = _size(path)
            if apply:
                try:
                    os.unlink(path)
                except FileNotFoundError:
                    continue
            found.append((rel, size))
    return found


def intermediate_checkpoints(work_dir: str | os.PathLike, apply: bool = False
                             ) -> list[tuple[str, int]]:
    """A job folder's checkpoints other than best.pt and last.pt, and leftover temporary
    files of checkpoint writes, (path, bytes); deleted when `apply`."""
    found = []
    try:
        entries = sorted(os.scandir(os.fspath(work_dir)), key=lambda e: e.name)
    except OSError:
        return []
    for e in entries:
        name = e.name
        if not e.is_file(follow_symlinks=False) or name in KEEP_CHECKPOINTS:
            continue
        if name.endswith(".pt") or name.endswith(".pt.tmp"):
            size = _size(e.path)
            if apply:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(e.path)
            found.append((e.path, size))
    return found


def keeps_checkpoints(params: Any) -> bool:
    """Whether a job asked to keep every checkpoint (params keep_checkpoints, or
    keep_snapshots, the stixel trainer's own flag)."""
    return isinstance(params, dict) and bool(params.get("keep_checkpoints")
                                             or params.get("keep_snapshots"))


def prune_finished_job(work_dir: str | os.PathLike, params: Any) -> list[tuple[str, int]]:
    """Called when a job is done: its intermediate checkpoints go, unless it asked to keep
    them. Best effort: a file that cannot be removed stays (a later `hazardnav gc` retries)."""
    if keeps_checkpoints(params):
        return []
    with contextlib.suppress(OSError):
        return intermediate_checkpoints(work_dir, apply=True)
    return []


def finished_job_checkpoints(store: Any, apply: bool = False) -> list[tuple[str, int]]:
    """Intermediate checkpoints of every done job that did not ask to keep them."""
    found = []
    for job in store.jobs.find(state="done", limit=-1, log_chars=1):
        if not keeps_checkpoints(job.get("params")):
            found += intermediate_checkpoints(Path(store.media_dir) / JOBS / str(job["id"]),
                                              apply)
    return found


def collect(store: Any, *, apply: bool = False, keep_checkpoints: bool = False) -> GcReport:
    """Everything `hazardnav gc` finds; removed when `apply` (dry run by default)."""
    report = GcReport(applied=apply)
    report.staging = [(str(p), n) for p, n in media_staging.remove_stale(store.media_dir, apply)]
    report.orphans = orphans(store, apply)
    if not keep_checkpoints:
        report.checkpoints = finished_job_checkpoints(store, apply)
    return report
