"""UI state in one place: what the server shares (store access, live run) and what each browser
holds (annotator name, its pages and their widget handles as typed attributes). The editing
state of Annotate lives in its editor (app/annotate/editor.py), Review's in its page.

Viser runs plain callbacks on a thread pool; the Store serialises its own SQLite access, so the
server shares one. The version column on boxes keeps concurrent edits from browsers honest.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import viser
    from viser._gui_handles import GuiModalHandle

    from app.annotate.editor import Editor
    from app.ui.annotate import AnnotatePage
    from app.ui.jobs_page import JobsPage
    from app.ui.livemap import LivePanel
    from app.ui.review import ReviewPage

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
class ClientPages:
    """One browser's pages (each page object keeps its own handles dataclass) and the
    server-level widgets around them; None until built."""

    author_md: viser.GuiMarkdownHandle | None = None  # "Annotator: **name**"
    tabs: viser.GuiTabGroupHandle | None = None
    name_modal: GuiModalHandle | None = None  # the annotator-name prompt
    annotate: AnnotatePage | None = None
    review: ReviewPage | None = None
    jobs: JobsPage | None = None
    livemap: LivePanel | None = None


@dataclass
class ClientState:
    """Everything one browser tab owns. Built on connect, dropped on disconnect."""

    client_id: int
    author: str = DEFAULT_AUTHOR
    pages: ClientPages = field(default_factory=ClientPages)

    @property
    def annotate(self) -> Editor | None:
        """This browser's Annotate editor (None until its page is built)."""
        page = self.pages.annotate
        return None if page is None else page.editor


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
