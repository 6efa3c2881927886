"""Pausing Python's cyclic garbage collector during bulk work.

Reading a 50,000-box dataset or importing it creates some 10^5 objects that all live on
(records, row tuples). CPython's cyclic collector runs every few hundred new container objects
and walks the young ones each time, and the older generations as they fill: measured on a
5,000-image COCO import, a third to a half of the whole time went to collections that found
nothing to free. The objects made here hold no reference cycles that need collecting while the
work runs, so the collector is paused for its duration and runs normally afterwards (garbage
is only delayed, never kept: reference counting still frees everything acyclic at once).
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """Disable the cyclic collector inside the block; nests, and restores the caller's state."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
