"""The one SQLite connection a Store shares with its table objects, and its transaction.

Every table object (labeling/store_<table>.py) talks to SQLite through one `StoreCore`: the
connection (opened with check_same_thread=False, since viser's thread pool shares a Store), a
re-entrant lock that serialises every statement of this process, the sqlite-utils `Database`
over the same connection (whose `Table`s the table objects use for plain inserts, look-ups and
updates), and `atomic()`, the store's only transaction helper. It lives apart from store.py so
that the table modules import it and store.py imports them, never the other way round.
"""

from __future__ import annotations

import contextlib
import sqlite3
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import sqlite_utils
from sqlite_utils.db import Table

from labeling import media


class StoreCore:
    """Connection, lock, sqlite-utils Database, the transaction, and tiny SQL helpers.

    Rule for every table object: write inside `with core.atomic():`, read through
    `rows()` / `row()` / `scalar()` (each holds the lock), or hold `core.lock` yourself.
    """

    def __init__(self, conn: sqlite3.Connection, media_dir: Path) -> None:
        self.conn = conn
        self.db = sqlite_utils.Database(conn)
        self.media_dir = Path(media_dir)
        self.media = media.MediaStore(self.media_dir)
        self.lock = threading.RLock()
        self._tx_media: list[str] = []

    def table(self, name: str) -> Table:
        """The sqlite-utils Table `name` (a table, never a view, in this schema)."""
        return self.db.table(name)

    @contextlib.contextmanager
    def atomic(self) -> Iterator[sqlite_utils.Database]:
        """One transaction that takes the write lock at once (BEGIN IMMEDIATE), so a
        read-check-write (version checks, job claims) cannot interleave with another
        process's write. A nested block is sqlite-utils' `Database.atomic()`, a savepoint:
        an inner failure that is caught rolls back only the inner part. (sqlite-utils'
        own outermost BEGIN is DEFERRED, which is why the outermost level is ours.)

        Media files created inside a block (see `created_media`) are deleted again when that
        block rolls back, so a failed transaction leaves neither rows nor files behind.
        """
        with self.lock:
            mark = len(self._tx_media)
            if self.conn.in_transaction:
                try:
                    with self.db.atomic():
                        yield self.db
                except BaseException:
                    self._drop_media(mark)
                    raise
                return
            self.conn.execute("BEGIN IMMEDIATE")
            try:
                yield self.db
                self.db.commit()
            except BaseException:
                # files first, while the write lock still keeps every other writer from
                # taking one of them for its own (labeling/media_gc.py)
                self._drop_media(0)
                self.db.rollback()
                raise
            self._tx_media.clear()

    def created_media(self, rel: str, new: bool) -> str:
        """Record a media file written inside the current transaction (if `new`)."""
        if new and self.conn.in_transaction:
            self._tx_media.append(rel)
        return rel

    def _drop_media(self, mark: int) -> None:
        for rel in reversed(self._tx_media[mark:]):
            self.media.remove(rel)
        del self._tx_media[mark:]

    @contextlib.contextmanager
    def foreign_keys_off(self) -> Iterator[None]:
        """SQLite's foreign-key checks off for one bulk write (a fifth of the time of 50,000
        box inserts) whose every id comes from rows read inside its own transaction, so a
        check could only confirm them. (The pragma is a no-op inside a transaction, so an
        enclosing one keeps the checks on.) Holds the lock throughout."""
        with self.lock:
            if self.conn.in_transaction:
                yield
                return
            self.conn.execute("PRAGMA foreign_keys = OFF")
            try:
                yield
            finally:
                self.conn.execute("PRAGMA foreign_keys = ON")

    def rows(self, sql: str, params: Sequence[Any] | dict[str, Any] = ()) -> list[dict[str, Any]]:
        with self.lock:
            cur = self.conn.execute(sql, params)
            cols = [d[0] for d in cur.description]
            return [dict(zip(cols, r, strict=True)) for r in cur.fetchall()]

    def row(self, sql: str, params: Sequence[Any] | dict[str, Any] = ()) -> dict[str, Any] | None:
        rows = self.rows(sql, params)
        return rows[0] if rows else None

    def scalar(self, sql: str, params: Sequence[Any] | dict[str, Any] = ()) -> Any:
        with self.lock:
            r = self.conn.execute(sql, params).fetchone()
            return None if r is None else r[0]

    def column(self, sql: str, params: Sequence[Any] | dict[str, Any] = ()) -> list[Any]:
        """The first column of every row."""
        with self.lock:
            return [r[0] for r in self.conn.execute(sql, params)]

    def execute(self, sql: str, params: Sequence[Any] | dict[str, Any] = ()) -> sqlite3.Cursor:
        """One statement; autocommits unless inside atomic()."""
        with self.lock:
            return self.conn.execute(sql, params)

    def executemany(self, sql: str, params: Any) -> sqlite3.Cursor:
        with self.lock:
            return self.conn.executemany(sql, params)


class TableBase:
    """A table object: the core, and its sqlite-utils Table (`self.table`)."""

    name = ""

    def __init__(self, core: StoreCore) -> None:
        self._core = core
        self.table = core.table(self.name)


def where_equal(**columns: Any) -> tuple[str, list[Any]]:
    """(" WHERE a = ? AND b = ?", [a, b]) for the columns whose value is not None ("" and []
    when none is): the optional equality filters of the list methods."""
    used = {k: v for k, v in columns.items() if v is not None}
    if not used:
        return "", []
    return " WHERE " + " AND ".join(f"{k} = ?" for k in used), list(used.values())
