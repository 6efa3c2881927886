"""The Annotate editor's stixel mode (mixed into app.annotate.editor.Editor): reading an
image's per-stripe obstacle rows (the human ones and the active stixel model's, shown for
correction) and setting one stripe's row with the version the editor saw, a stale one being a
conflict after which the rows are read again."""

from __future__ import annotations

from typing import Any

from app.annotate.edits import NOTHING, STRIPE, Dirty, Update, load_stixels
from labeling.errors import VersionConflict


class StixelEditing:
    """Stixel state and calls; the editor provides the store, the image and the lock."""

    store: Any
    image_id: int | None
    width: int
    height: int
    lock: Any
    author: str
    stixels: list[int | None]
    stixel_versions: dict[int, int]
    model_stixels: list[int | None]

    @property
    def stripes(self) -> int:
        return (self.width + STRIPE - 1) // STRIPE if self.width else 0

    def _load_stixels(self) -> None:
        n = self.stripes
        self.stixels, self.stixel_versions = load_stixels(self.store, self.image_id, n)
        self.model_stixels = [None] * n
        active = self.store.models.active("stixels")
        if active:
            rows, _ = load_stixels(self.store, self.image_id, n, source=f"model:{active['id']}")
            if any(r is not None for r in rows):
                self.model_stixels = rows

    def set_stixel(self, stripe: int, row: int | None) -> Update:
        """One stripe's obstacle row (None: free), saved with the version this editor saw
        (0 = not labelled yet); a stale one is a conflict and the stixels are read again."""
        with self.lock:
            if self.image_id is None or not 0 <= stripe < self.stripes:
                return NOTHING
            if len(self.stixels) != self.stripes:
                self._load_stixels()
            if row is not None:
                row = int(min(max(row, 0), self.height - 1))
            seen = self.stixel_versions.get(stripe, 0)
            try:
                version = self.store.stixels.set_stripe(self.image_id, stripe, row,
                                                expected_version=seen, author=self.author,
                                                stripe_width=STRIPE)
            except VersionConflict as e:
                self._load_stixels()
                return Update(Dirty.STIXELS, conflict=str(e))
            self.stixel_versions[stripe] = version
            self.stixels[stripe] = row
            return Update(Dirty.STIXELS)
