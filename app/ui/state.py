"""UI state in one place: what the server shares (store access, live run) and what each browser
holds (annotator name, current image, selection, undo history).

Viser runs plain callbacks on a thread pool; the Store serialises its own SQLite access, so the
server shares one. The version column on boxes keeps concurrent edits from browsers honest.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

DEFAULT_AUTHOR = "anonymous"


class StoreHub:
    """The server's one Store (thread-safe: it serialises its own SQLite access)."""

    def __init__(self, db_path: Path) -> None:
        self.db_path = Path(db_path)
        self._store: Any = None
        self._lock = threading.Lock()

    def get(self):  # -> labeling.store.Store
        if self._store is None:
            with self._lock:
                if self._store is None:
                    from labeling.store import Store

                    self._store = Store.open(self.db_path)
        return self._store

    def close(self) -> None:
        with self._lock:
            if self._store is not None:
                self._store.close()
                self._store = None


@dataclass
class Edit:
    """One undoable box edit. `before`/`after` are box dicts (None = box absent)."""

    before: dict | None
    after: dict | None


@dataclass
class AnnotateState:
    image_id: int | None = None
    width: int = 0
    height: int = 0
    boxes: list[dict] = field(default_factory=list)
    selected: int | None = None  # box id
    first_corner: tuple[float, float] | None = None  # pixel coords of a pending two-click box
    drag: dict | None = None  # {"mode": "new"|"corner", "start": (u, v), "corner": int}
    undo: list[Edit] = field(default_factory=list)
    redo: list[Edit] = field(default_factory=list)
    stixels: list[int | None] = field(default_factory=list)
    filters: dict = field(default_factory=dict)


@dataclass
class ReviewState:
    run_id: int | None = None
    image_id: int | None = None
    matches: list[dict] = field(default_factory=list)
    selected: int | None = None  # index into matches


@dataclass
class ClientState:
    """Everything one browser tab owns. Built on connect, dropped on disconnect."""

    client_id: int
    author: str = DEFAULT_AUTHOR
    annotate: AnnotateState = field(default_factory=AnnotateState)
    review: ReviewState = field(default_factory=ReviewState)
    pages: dict[str, Any] = field(default_factory=dict)  # page name -> its handles dataclass


@dataclass
class AppState:
    """Shared by all clients of one server."""

    stores: StoreHub
    clients: dict[int, ClientState] = field(default_factory=dict)
    lock: threading.RLock = field(default_factory=threading.RLock)
    live: Any = None  # app.ui.livemap.LiveMap once built
    # folders a job queued from the UI may write into: the store's own folder and those named
    # with --allow-write (app.jobs.submit.check_write_paths)
    write_roots: tuple[Path, ...] = ()

    @property
    def store(self):
        return self.stores.get()
