"""Finding job kinds without importing every kind module (what the worker and the CLI use).

`registry.load_all_kinds()` imports every module in app/jobs/kinds/, and some of them import
torch at the top (seconds, and tens of seconds on a loaded machine). A worker limited to some
kinds (`--kinds sleep,count`) and `hazardnav jobs submit KIND` only need the modules that
define those kinds: they are found by reading each module's source for `@job_kind("name", ...)`.
A module that fails to import is reported with the kinds it would have provided instead of
taking every other kind down with it.
"""

from __future__ import annotations

import importlib
import logging
import pkgutil
import re
from collections.abc import Iterable
from pathlib import Path

from app.jobs import registry
from app.jobs.schema import Schema
from labeling.errors import HazardnavError

log = logging.getLogger("hazardnav.worker")

_KIND_RE = re.compile(r"""@job_kind\(\s*["']([^"']+)["']""")


class UnknownJobKind(HazardnavError):
    """No kind module registers the requested job kind."""


def _kind_modules() -> dict[str, set[str]]:
    """module name -> the kind names its source declares."""
    import app.jobs.kinds as pkg

    out: dict[str, set[str]] = {}
    for info in pkgutil.iter_modules(pkg.__path__):
        path = Path(pkg.__path__[0]) / f"{info.name}.py"
        try:
            out[info.name] = set(_KIND_RE.findall(path.read_text(encoding="utf-8")))
        except OSError:  # a package or an unreadable file: import it to find out
            out[info.name] = set()
    return out


def load_kinds(names: Iterable[str] | None = None) -> tuple[dict[str, registry.JobFn],
                                                            dict[str, str]]:
    """Import the kind modules that define `names` (all modules when None).

    Returns (kinds, import_errors): the registered kinds by name, and for each module that
    failed to import, the error line.
    """
    wanted = None if names is None else set(names)
    errors: dict[str, str] = {}
    for module, declared in sorted(_kind_modules().items()):
        if wanted is not None and declared and not (wanted & declared):
            continue
        try:
            importlib.import_module(f"app.jobs.kinds.{module}")
        except Exception as e:  # someone's broken module must not stop the other kinds
            errors[module] = f"{type(e).__name__}: {e}"
            log.error("job kind module app.jobs.kinds.%s failed to import: %s", module,
                      errors[module])
    kinds = dict(registry.registered())
    if wanted is not None:
        kinds = {k: v for k, v in kinds.items() if k in wanted}
    return kinds, errors


def declared_kinds() -> list[str]:
    """Every kind name the kind modules declare, read from their source (imports nothing)."""
    return sorted({k for names in _kind_modules().values() for k in names})


def find_kind(name: str) -> registry.JobFn:
    """The function of job kind `name`, importing only the modules that may define it;
    UnknownJobKind (naming the known kinds and any module that failed to import) if none."""
    kinds, errors = load_kinds([name])
    if name in kinds:
        return kinds[name]
    raise UnknownJobKind(unknown_kind_message(name, errors))


def find_schema(name: str) -> Schema:
    """The parameter schema of job kind `name` (importing only the modules that may define
    it); UnknownJobKind if no module declares the kind."""
    schema = registry.schema_of(name)
    if schema is None:
        find_kind(name)
        schema = registry.schema_of(name)
    assert schema is not None  # job_kind() always registers one
    return schema


def unknown_kind_message(name: str, errors: dict[str, str]) -> str:
    known = sorted(set(declared_kinds()) | set(registry.registered()))
    msg = f"unknown job kind '{name}'; known: {', '.join(known) or 'none'}"
    if errors:
        msg += "; modules that failed to import: " + "; ".join(
            f"{m} ({e})" for m, e in sorted(errors.items()))
    return msg
