"""Job kinds register here by name, each with its parameter schema; the worker looks them up.

A kind is a function `fn(ctx: JobContext, params: dict) -> dict` (the dict is the job's result,
stored as JSON) declared with `@job_kind("name", schema=Schema(...))` in a module of
`app/jobs/kinds/`: a new kind is a new file there and brings its own schema (app/jobs/schema.py),
which every submit path and the worker check its params against.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from typing import Any

from app.jobs.schema import Schema

JobFn = Callable[[Any, dict], dict]
_KINDS: dict[str, JobFn] = {}
_SCHEMAS: dict[str, Schema] = {}


def job_kind(name: str, *, schema: Schema) -> Callable[[JobFn], JobFn]:
    """Register `fn` as job kind `name`, whose params `schema` describes."""
    if schema.kind != name:
        raise ValueError(f"job kind '{name}' declared with the schema of '{schema.kind}'")

    def deco(fn: JobFn) -> JobFn:
        if name in _KINDS and _KINDS[name] is not fn:
            raise ValueError(f"job kind '{name}' registered twice")
        _KINDS[name] = fn
        _SCHEMAS[name] = schema
        return fn

    return deco


def load_all_kinds() -> dict[str, JobFn]:
    import app.jobs.kinds as kinds_pkg

    for info in pkgutil.iter_modules(kinds_pkg.__path__):
        importlib.import_module(f"app.jobs.kinds.{info.name}")
    return dict(_KINDS)


def registered() -> dict[str, JobFn]:
    """Kinds registered so far, without importing the kind modules (cheap: no torch import)."""
    return dict(_KINDS)


def schema_of(name: str) -> Schema | None:
    """The schema of a kind registered so far (None: not imported or not a kind)."""
    return _SCHEMAS.get(name)
