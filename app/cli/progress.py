"""One tqdm bar for library calls that report progress as a fraction (0-1) plus a message.

Library code takes `progress(fraction, message)` and `log(line)` callbacks so it can run
under the CLI (this bar) or inside a job (JobContext) unchanged.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager


@contextmanager
def fraction_bar(desc: str) -> Iterator[tuple[Callable[[float, str], None], Callable[[str], None]]]:
    """Yield (progress, log) callbacks drawing one stderr bar; log lines print above it."""
    from tqdm import tqdm

    fmt = "{desc}: {percentage:3.0f}%|{bar}| {elapsed} {postfix}"
    with tqdm(total=1000, desc=desc, file=sys.stderr, bar_format=fmt) as bar:

        def progress(frac: float, msg: str = "") -> None:
            bar.n = int(1000 * max(0.0, min(1.0, frac)))
            if msg:
                bar.set_postfix_str(msg, refresh=False)
            bar.refresh()

        yield progress, (lambda line: bar.write(line, file=sys.stderr))
