"""The attributes every Store mixin relies on, declared once.

Each `labeling/store_<table>.py` mixin holds the methods of one table; `Store` (labeling/
store.py) composes them with `StoreCore`, which provides these attributes and the SQL helpers
_rows/_row/_scalar/_exec. Methods of the sibling mixins are reached through `self` as well.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any


class StorePart:
    """Base of the Store mixins: declares what StoreCore provides (for readers and checkers)."""

    db: Any
    media: Any
    media_dir: Path
    _conn: sqlite3.Connection
    _lock: Any
    atomic: Any


def where_equal(**columns: Any) -> tuple[str, list[Any]]:
    """(" WHERE a = ? AND b = ?", [a, b]) for the columns whose value is not None ("" and []
    when none is): the optional equality filters of the list methods."""
    used = {k: v for k, v in columns.items() if v is not None}
    if not used:
        return "", []
    return " WHERE " + " AND ".join(f"{k} = ?" for k in used), list(used.values())
