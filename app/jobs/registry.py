"""Job kinds register here by name; the worker looks them up.

A kind is a function `fn(ctx: JobContext, params: dict) -> dict` (the dict is the job's result,
stored as JSON). Modules in `app/jobs/kinds/` are imported by `load_all_kinds()`, so a new kind
is a new file there, decorated with `@job_kind("name")`.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from typing import Any

JobFn = Callable[[Any, dict], dict]
_KINDS: dict[str, JobFn] = {}


def job_kind(name: str) -> Callable[[JobFn], JobFn]:
    def deco(fn: JobFn) -> JobFn:
        if name in _KINDS and _KINDS[name] is not fn:
            raise ValueError(f"job kind '{name}' registered twice")
        _KINDS[name] = fn
        return fn

    return deco


def load_all_kinds() -> dict[str, JobFn]:
    import app.jobs.kinds as kinds_pkg

    for info in pkgutil.iter_modules(kinds_pkg.__path__):
        importlib.import_module(f"app.jobs.kinds.{info.name}")
    return dict(_KINDS)


def get_kind(name: str) -> JobFn:
    kinds = load_all_kinds()
    if name not in kinds:
        from labeling.errors import HazardnavError

        raise HazardnavError(f"unknown job kind '{name}'; known: {', '.join(sorted(kinds))}")
    return kinds[name]


def registered() -> dict[str, JobFn]:
    """Kinds registered so far, without importing the kind modules (cheap: no torch import)."""
    return dict(_KINDS)
