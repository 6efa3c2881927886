"""The one way a job gets into the queue: check its params against its kind's schema, then
queue the cleaned params.

`hazardnav jobs submit`, the UI's Jobs page and the demo all call `submit_job`, so a refusal
reads the same everywhere (``finetune: field 'epochs' must be an integer in [1, 1000], got -3``)
and nothing is queued. `Store.enqueue_job` stays the store's primitive (labeling imports nothing
of ours); nothing in app/ calls it except this module. The worker checks the same schema again
before it starts a job (app/jobs/worker.py), for rows queued by an older version or by hand.
"""

from __future__ import annotations

from typing import Any

from app.jobs.queue import find_schema


def validate_params(kind: str, params: Any) -> dict:
    """Cleaned params for `kind` (UnknownJobKind, JobParamError: nothing queued)."""
    return find_schema(kind).validate(params)


def submit_job(store: Any, kind: str, params: dict | None = None, *, max_attempts: int = 3,
               priority: int = 0) -> int:
    """Validate, then queue a job; returns its id."""
    cleaned = validate_params(kind, params)
    return int(store.enqueue_job(kind, cleaned, max_attempts=max_attempts, priority=priority))
