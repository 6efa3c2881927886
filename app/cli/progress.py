"""The CLI's progress bars, in one place: a tqdm bar on a terminal, plain lines elsewhere.

Library code takes `progress(fraction, message)` and `log(line)` callbacks so it can run
under the CLI (these bars) or inside a job (JobContext) unchanged. When stderr is not a
terminal (CI, `nohup`, a job log, a pipe) a tqdm bar would write a carriage return per
update and a log file would hold one endless line; there `bar()` returns `PlainProgress`,
which prints one ordinary line every `HAZARDNAV_PROGRESS_EVERY` seconds (default 5) and a
last line when the work ends.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TextIO

DEFAULT_EVERY_S = 5.0
ENV_EVERY = "HAZARDNAV_PROGRESS_EVERY"


def _every_s() -> float:
    try:
        v = float(os.environ.get(ENV_EVERY, DEFAULT_EVERY_S))
    except ValueError:
        return DEFAULT_EVERY_S
    return v if v >= 0 else DEFAULT_EVERY_S


def is_terminal(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or replaced streams
        return False


class PlainProgress:
    """The part of tqdm's interface the CLI uses (n, total, update, set_postfix_str, refresh,
    write, close, a context manager), printing whole lines at most every `every_s` seconds."""

    def __init__(self, total: float | None = None, desc: str = "", unit: str = "it",
                 disable: bool = False, file: TextIO | None = None, every_s: float | None = None,
                 percent: bool = False, leave: bool = True, **_ignored: Any) -> None:
        self.total, self.desc, self.unit, self.disable = total, desc, unit, disable
        self.leave = leave  # as tqdm's: a bar that is left shows its last state
        self.n = 0
        self.file = file
        self.every_s = _every_s() if every_s is None else every_s
        self.percent = percent  # the count is a share of `total` (a fraction bar), not items
        self.postfix = ""
        self._t0 = time.monotonic()
        self._last: float | None = None
        self._closed = False

    def _out(self) -> TextIO:
        return self.file or sys.stderr

    def line(self) -> str:
        elapsed = time.monotonic() - self._t0
        if self.total:
            pct = 100.0 * self.n / self.total
            count = f"{pct:3.0f}%" if self.percent else f"{self.n}/{self.total} {self.unit} ({pct:.0f}%)"
        else:
            count = f"{self.n} {self.unit}"
        tail = f" {self.postfix}" if self.postfix else ""
        return f"{self.desc}: {count}, {elapsed:.0f} s{tail}"

    def _maybe_print(self, force: bool = False) -> None:
        if self.disable:
            return
        now = time.monotonic()
        if force or now - (self._t0 if self._last is None else self._last) >= self.every_s:
            print(self.line(), file=self._out(), flush=True)
            self._last = now

    def update(self, k: float = 1) -> None:
        self.n += k
        self._maybe_print()

    def refresh(self) -> None:
        self._maybe_print()

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self.postfix = s
        if refresh:
            self._maybe_print()

    def write(self, s: str, file: TextIO | None = None) -> None:
        print(s, file=file or self._out(), flush=True)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self._last is not None or (self.leave and self.n):  # where the work ended
                self._maybe_print(force=True)

    def __enter__(self) -> PlainProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def bar(*, total: float | None = None, desc: str = "", unit: str = "it", leave: bool = True,
        disable: bool = False, bar_format: str | None = None, percent: bool = False,
        file: TextIO | None = None) -> Any:
    """A progress bar on stderr: tqdm when stderr is a terminal, PlainProgress otherwise.
    `percent`: the count is a share of `total` (shown as a percentage on plain lines)."""
    out = file or sys.stderr
    if not is_terminal(out):
        return PlainProgress(total=total, desc=desc, unit=unit, disable=disable, file=out,
                             percent=percent, leave=leave)
    from tqdm import tqdm

    kw: dict[str, Any] = {"total": total, "desc": desc, "unit": unit, "leave": leave,
                          "disable": disable, "file": out}
    if bar_format:
        kw["bar_format"] = bar_format
    return tqdm(**kw)


@contextmanager
def fraction_bar(desc: str) -> Iterator[tuple[Callable[[float, str], None], Callable[[str], None]]]:
    """Yield (progress, log) callbacks drawing one stderr bar; log lines print above it."""
    fmt = "{desc}: {percentage:3.0f}%|{bar}| {elapsed} {postfix}"
    with bar(total=1000, desc=desc, bar_format=fmt, percent=True) as b:

        def progress(frac: float, msg: str = "") -> None:
            b.n = int(1000 * max(0.0, min(1.0, frac)))
            if msg:
                b.set_postfix_str(msg, refresh=False)
            b.refresh()

        yield progress, (lambda line: b.write(line, file=sys.stderr))
