"""The one way a job gets into the queue: check its params against its kind's schema, then
queue the cleaned params.

`hazardnav jobs submit`, the UI's Jobs page and the demo all call `submit_job`, so a refusal
reads the same everywhere (``finetune: field 'epochs' must be an integer in [1, 1000], got -3``)
and nothing is queued. `Store.enqueue_job` stays the store's primitive (labeling imports nothing
of ours); nothing in app/ calls it except this module. The worker checks the same schema again
before it starts a job (app/jobs/worker.py), for rows queued by an older version or by hand.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from app.jobs.queue import find_schema
from app.jobs.schema import JobParamError


def validate_params(kind: str, params: Any) -> dict:
    """Cleaned params for `kind` (UnknownJobKind, JobParamError: nothing queued)."""
    return find_schema(kind).validate(params)


def check_write_paths(kind: str, params: dict, roots: Sequence[Path]) -> None:
    """Every path the job writes (fields marked `writes`) must resolve inside one of `roots`
    (symlinks and `..` resolved first). Why: anyone at the UI, not only the person who started
    the server, can queue a job, and must not make it write into any folder this account can."""
    allowed = [Path(r).resolve() for r in roots]
    for f in find_schema(kind).fields:
        value = params.get(f.name)
        if not f.writes or value is None:
            continue
        target = Path(str(value)).expanduser().resolve()
        if not any(target == r or target.is_relative_to(r) for r in allowed):
            shown = ", ".join(str(r) for r in allowed) or "none"
            raise JobParamError(f"{kind}: field '{f.name}' is {value}, outside the folders this "
                                f"server may write into ({shown}); pick a folder under them, or "
                                "start the server with --allow-write FOLDER")


def submit_job(store: Any, kind: str, params: dict | None = None, *, max_attempts: int = 3,
               priority: int = 0, write_roots: Sequence[Path] | None = None) -> int:
    """Validate, then queue a job; returns its id. `write_roots` (the UI passes them; None: no
    restriction, as for the CLI, whose user can write those folders anyway): the folders the
    job's output paths must lie under."""
    cleaned = validate_params(kind, params)
    if write_roots is not None:
        check_write_paths(kind, cleaned, write_roots)
    return int(store.jobs.enqueue(kind, cleaned, max_attempts=max_attempts, priority=priority))
