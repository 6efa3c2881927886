"""The dataset: SQLite store, media folder, records, and format import/export.

`from labeling import Store` works; the import is lazy so `labeling.errors` and
`labeling.records` stay cheap to import (no numpy/OpenCV) for code that only needs those.
"""

from __future__ import annotations

from typing import Any

__all__ = ["Store"]


def __getattr__(name: str) -> Any:
    if name == "Store":
        from labeling.store import Store

        return Store
    raise AttributeError(f"module 'labeling' has no attribute {name!r}")
