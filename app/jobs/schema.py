"""What each job kind accepts: one schema per kind, checked when a job is submitted and again
when a worker starts it.

Why here and not in each kind: a kind used to read its params with `params.get(...)` and cast
them where it used them, so a bad value (epochs -3, lr NaN, a string for a count) was found
minutes into the run, or never (a training that hangs at 0 %), and a `TypeError` was retried
three times. A schema names every field with its type and the range its meaning allows; the
same check runs in the UI form, `hazardnav jobs submit`, the demo, and in the worker before it
starts a job queued by an older version or written straight into the database. A refusal names
the kind, the field, the value and what is allowed:
``finetune: field 'epochs' must be an integer in [1, 1000], got -3``.

The schema also carries the kind's time limits (its budget field, default maximum run time and
the grace the worker allows past a budget) and what the Jobs page shows as a form (`form=True`
fields, with the step and bounds their meaning needs, so the browser does not round 0.05 to 0).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from labeling.errors import HazardnavError

TYPES = ("int", "float", "bool", "str", "choice", "path", "list", "dict", "ref", "any")
TRAIN_NICE = 10  # a training kind's process runs at least this far below the UI


def default_train_threads() -> int:
    """torch threads of a training kind's process: half the cores (at least 1), the rest
    for the UI and the people labelling in it."""
    import os

    return max(1, (os.cpu_count() or 2) // 2)


class JobParamError(HazardnavError):
    """A job's params do not fit its kind's schema; the message names kind, field, value."""


def _num(x: float) -> str:
    """1000 -> '1000', 0.0001 -> '0.0001' (never '1e+03')."""
    if isinstance(x, bool):
        return str(x)
    if float(x).is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(float(x))


def _show(value: Any) -> str:
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


@dataclass(frozen=True)
class Field:
    """One job parameter.

    type: int, float (finite), bool, str, choice (one of `choices`), path (a non-empty string),
    list (of `item`: a type name using this field's min/max/choices, or a Field), dict (named
    sub-`fields`, or any keys with `item` values), ref (a model id >= 1 or a checkpoint path),
    any (a JSON value the kind checks itself; numbers in it must still be finite).
    min_open: the minimum itself is not allowed (a learning rate > 0).
    step: the increment a form field uses (0.01 for a threshold), so it does not round.
    form: shown on the Jobs page's form (the kind's key settings); form_value: its starting
    value there when that differs from the default (a short demo-sized training).
    writes: a path the job writes into (a job queued from the UI may only write under the
    folders the server allows: `submit_job(write_roots=...)`).
    """

    name: str
    type: str
    default: Any = None
    min: float | None = None
    max: float | None = None
    min_open: bool = False
    step: float | None = None
    choices: tuple[Any, ...] = ()
    required: bool = False
    help: str = ""
    item: str | Field | None = None
    length: tuple[int, int | None] | None = None
    fields: tuple[Field, ...] = ()
    form: bool = False
    form_value: Any = None
    writes: bool = False

    def __post_init__(self) -> None:
        if self.type not in TYPES:
            raise ValueError(f"field {self.name}: unknown type {self.type!r}")
        if self.type == "choice" and not self.choices:
            raise ValueError(f"field {self.name}: a choice needs choices")
        if self.type == "list" and self.item is None:
            raise ValueError(f"field {self.name}: a list needs an item type")

    # -- descriptions --------------------------------------------------------------------------

    def range_text(self) -> str:
        lo, hi = self.min, self.max
        if lo is not None and hi is not None:
            return f"in {'(' if self.min_open else '['}{_num(lo)}, {_num(hi)}]"
        if lo is not None:
            return f"{'>' if self.min_open else '>='} {_num(lo)}"
        if hi is not None:
            return f"<= {_num(hi)}"
        return ""

    def expects(self) -> str:
        """What a valid value is, as the tail of "must be ..."."""
        rng = self.range_text()
        if self.type == "int":
            return f"an integer {rng}".rstrip()
        if self.type == "float":
            return f"a finite number {rng}".rstrip()
        if self.type == "bool":
            return "true or false"
        if self.type == "str":
            return "a string"
        if self.type == "path":
            return "a path (a non-empty string)"
        if self.type == "choice":
            return "one of " + ", ".join(_show(c) for c in self.choices)
        if self.type == "ref":
            return "a model id (an integer >= 1) or a checkpoint path"
        if self.type == "dict":
            if self.fields:
                return "an object with keys " + ", ".join(f.name for f in self.fields)
            return "an object"
        if self.type == "list":
            n = ""
            if self.length is not None:
                lo, hi = self.length
                n = (f"{lo} " if lo == hi else f"{lo} or more " if hi is None
                     else f"{lo} to {hi} ")
            return f"a list of {n}{self._item().plural()}"
        return "a JSON value with finite numbers"

    def plural(self) -> str:
        """What each item of a list must be, in the plural ("integers >= 1")."""
        rng = self.range_text()
        words = {"int": "integers", "float": "finite numbers", "bool": "true/false values",
                 "str": "strings", "path": "paths", "ref": "model ids or paths",
                 "dict": "objects", "any": "JSON values"}
        if self.type == "choice":
            return "values among " + ", ".join(_show(c) for c in self.choices)
        if self.type == "list":
            return "lists (each " + self.expects() + ")"
        return f"{words[self.type]} {rng}".rstrip() if self.type in ("int", "float") \
            else words[self.type]

    def describe(self) -> str:
        """One line for `hazardnav jobs params KIND`."""
        text = self.expects()
        if self.default is not None:
            text += f"; default {_show(self.default)}"
        if self.required:
            text += "; required"
        return text

    def _item(self) -> Field:
        if isinstance(self.item, Field):
            return self.item
        return Field(self.name, self.item or "any", min=self.min, max=self.max,
                     min_open=self.min_open, choices=self.choices)

    # -- checking ------------------------------------------------------------------------------

    def check(self, kind: str, value: Any, where: str | None = None) -> Any:
        """The cleaned value (2000.0 -> 2000 for an integer), or JobParamError."""
        where = where or self.name
        given = value

        def bad() -> JobParamError:
            return JobParamError(f"{kind}: field '{where}' must be {self.expects()}, "
                                 f"got {_show(given)}")

        t = self.type
        if t in ("int", "float"):
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise bad()
            if isinstance(value, float) and not math.isfinite(value):
                raise bad()
            if t == "int":
                if isinstance(value, float):
                    if not value.is_integer():
                        raise bad()
                    value = int(value)
            else:
                value = float(value)
            if self.min is not None and (value < self.min or (self.min_open and value == self.min)):
                raise bad()
            if self.max is not None and value > self.max:
                raise bad()
            return value
        if t == "bool":
            if not isinstance(value, bool):
                raise bad()
            return value
        if t in ("str", "path"):
            if not isinstance(value, str) or (t == "path" and not value.strip()):
                raise bad()
            return value
        if t == "choice":
            if isinstance(value, bool) or value not in self.choices:
                raise bad()
            return value
        if t == "ref":
            if isinstance(value, str) and value.strip():
                return value
            if isinstance(value, int | float) and not isinstance(value, bool) and \
                    math.isfinite(value) and float(value).is_integer() and value >= 1:
                return int(value)
            raise bad()
        if t == "list":
            return self._check_list(kind, value, where, bad)
        if t == "dict":
            return self._check_dict(kind, value, where, bad)
        if not _all_finite(value):
            raise bad()
        return value

    def _check_list(self, kind: str, value: Any, where: str, bad: Callable) -> list:
        item = self._item()
        if isinstance(value, str) and item.type in ("int", "float", "choice"):
            # "1,2,3" from the command line (`-p phases=1,2,3` is not JSON)
            try:
                value = [json.loads(p) for p in value.replace(",", " ").split()]
            except json.JSONDecodeError:
                raise bad() from None
        if not isinstance(value, list | tuple):
            raise bad()
        if self.length is not None:
            lo, hi = self.length
            if len(value) < lo or (hi is not None and len(value) > hi):
                raise bad()
        return [item.check(kind, v, f"{where}[{i}]") for i, v in enumerate(value)]

    def _check_dict(self, kind: str, value: Any, where: str, bad: Callable) -> dict:
        if not isinstance(value, dict):
            raise bad()
        if self.fields:
            known = {f.name: f for f in self.fields}
            out = {}
            for key, v in value.items():
                if key not in known:
                    raise JobParamError(f"{kind}: field '{where}' has an unknown key "
                                        f"{_show(key)}; known: {', '.join(known)}")
                if v is not None:
                    out[key] = known[key].check(kind, v, f"{where}.{key}")
            return out
        item = self._item() if self.item is not None else Field(self.name, "any")
        return {str(k): item.check(kind, v, f"{where}.{k}") for k, v in value.items()}


def _all_finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_all_finite(v) for v in value.values())
    if isinstance(value, list | tuple):
        return all(_all_finite(v) for v in value)
    return True


@dataclass(frozen=True)
class Schema:
    """Everything a kind accepts, and how long the worker lets it run.

    budget_field: a param in minutes bounding the run (the kind stops itself there); the worker
    stops it at budget + grace_s + grace_fraction x budget (time to save its checkpoint and
    register the result). Without a budget the worker's limit is max_minutes.
    check: a cross-field check on the cleaned params (raise a HazardnavError naming the field).
    background: a training kind, long and CPU-hungry: the worker runs its process below the UI
    (nice +10 at least, fewer torch threads: app/jobs/worker.py), so people labelling on the
    same machine while a model trains keep a responsive page.
    """

    kind: str
    fields: tuple[Field, ...]
    budget_field: str | None = None
    max_minutes: float = 24 * 60.0
    grace_s: float = 60.0
    grace_fraction: float = 0.1
    check: Callable[[dict], None] | None = None
    background: bool = False

    def __post_init__(self) -> None:
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise ValueError(f"schema {self.kind}: a field is declared twice")
        if self.budget_field is not None and self.budget_field not in names:
            raise ValueError(f"schema {self.kind}: no field {self.budget_field}")

    def field(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    def names(self) -> list[str]:
        return [f.name for f in self.fields]

    def form_fields(self) -> list[Field]:
        return [f for f in self.fields if f.form]

    def validate(self, params: Any) -> dict:
        """Cleaned params: every field checked and converted; a None value means "not given"
        and is left out (the kind uses its default). Raises JobParamError."""
        if params is None:
            params = {}
        if not isinstance(params, dict):
            raise JobParamError(f"{self.kind}: params must be a JSON object, got {_show(params)}")
        known = {f.name: f for f in self.fields}
        unknown = sorted(k for k in params if k not in known)
        if unknown:
            also = f" (also {', '.join(repr(u) for u in unknown[1:])})" if unknown[1:] else ""
            close = difflib.get_close_matches(str(unknown[0]), list(known), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise JobParamError(f"{self.kind}: unknown field '{unknown[0]}'{hint}{also}; known: "
                                f"{', '.join(sorted(known))}")
        out: dict[str, Any] = {}
        for f in self.fields:
            value = params.get(f.name)
            if value is None:
                if f.required:
                    hint = f" ({f.help})" if f.help else ""
                    raise JobParamError(f"{self.kind}: field '{f.name}' is required{hint}")
                continue
            out[f.name] = f.check(self.kind, value)
        if self.check is not None:
            try:
                self.check(out)
            except JobParamError:
                raise
            except HazardnavError as e:
                raise JobParamError(f"{self.kind}: {e}") from None
        return out

    def time_limit(self, params: dict) -> tuple[float, str]:
        """(seconds the worker lets a job with these cleaned params run, how to say it)."""
        budget = params.get(self.budget_field) if self.budget_field else None
        if budget is not None:
            s = float(budget) * 60.0
            return (s + self.grace_s + self.grace_fraction * s,
                    f"its time budget of {_num(budget)} min")
        return self.max_minutes * 60.0, f"the maximum run time of {_num(self.max_minutes)} min"


def fields_from_dataclass(cls: type, *, skip: Iterable[str] = (), help: str = "") -> tuple[Field, ...]:
    """Fields for the settings of a dataclass whose own __post_init__ checks their ranges (a
    setting added there is then settable from a job without a change here). The type comes
    from the default (or, for a None default, the annotation); ranges are left to the class."""
    skip = set(skip)
    out = []
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        default = f.default if f.default is not dataclasses.MISSING else None
        ann = str(f.type)
        if isinstance(default, bool) or ann.startswith("bool"):
            typ, item = "bool", None
        elif isinstance(default, int) and not isinstance(default, bool) or ann.startswith("int"):
            typ, item = "int", None
        elif isinstance(default, float) or ann.startswith("float"):
            typ, item = "float", None
        elif isinstance(default, str) or ann.startswith("str"):
            typ, item = "str", None
        elif isinstance(default, tuple) or ann.startswith("tuple"):
            first = ann.removeprefix("tuple[").split(",")[0].split("]")[0].strip()
            typ, item = "list", {"float": "float", "int": "int", "str": "str"}.get(first, "any")
        else:
            typ, item = "any", None
        out.append(Field(f.name, typ, default=list(default) if isinstance(default, tuple)
                         else default, item=item, help=help))
    return tuple(out)


def finite_json(value: Any, where: str = "result") -> tuple[Any, list[str]]:
    """A copy of `value` that json.dumps(allow_nan=False) accepts: NaN and +-inf become None
    (numpy scalars become Python numbers). Returns it and where values were replaced, so a job
    result is always valid JSON and the log says what was not a number."""
    replaced: list[str] = []

    def walk(v: Any, path: str) -> Any:
        if hasattr(v, "item") and not isinstance(v, list | tuple | dict | str | bytes):
            try:
                v = v.item()  # numpy scalar
            except (TypeError, ValueError):
                return v
        if isinstance(v, float) and not math.isfinite(v):
            replaced.append(f"{path} ({v})")
            return None
        if isinstance(v, dict):
            return {k: walk(x, f"{path}.{k}") for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [walk(x, f"{path}[{i}]") for i, x in enumerate(v)]
        return v

    return walk(value, where), replaced
