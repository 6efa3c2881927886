"""What the Annotate editor (app/annotate/editor.py) returns and remembers, and how it reads
the store: the `Dirty` flags and `Update` each call returns, an undoable `Edit`, a `Drag` in
progress, box snapshots, and the box and stixel reads. Plain data, no viser and no state."""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any

STRIPE = 20  # px: stixel stripe width
MIN_BOX_PX = 2.0  # a new box narrower or lower than this is refused
CORNER_GRAB_PX = 12.0  # a drag starting this close to a corner of the selection resizes it
TOOLS = ("Draw", "Select")
MODES = ("Boxes", "Stixels")
COORDS = ("x1", "y1", "x2", "y2")
# what an undo keeps of a box: everything add_box can write back, so undoing a delete
# restores the same box data (the store may give it a new id)
SNAPSHOT_FIELDS = ("class_name", *COORDS, "occlusion", "occlusion_fraction", "review", "source",
                   "score", "author")
# what an edit may change (through update_box)
EDIT_FIELDS = ("class_name", *COORDS, "occlusion", "occlusion_fraction", "review")


class Dirty(enum.Flag):
    """What a call changed, for the page to redraw."""

    NONE = 0
    IMAGE = enum.auto()  # another image (or the same one reloaded): redraw everything
    BOXES = enum.auto()  # the boxes (list, geometry, classes)
    SELECTION = enum.auto()
    PENDING = enum.auto()  # the rubber band of a two-click box or a drag
    STIXELS = enum.auto()
    CLASS = enum.auto()  # the class new boxes get (`draw_class`)


EVERYTHING = Dirty.IMAGE | Dirty.BOXES | Dirty.SELECTION | Dirty.PENDING | Dirty.STIXELS \
    | Dirty.CLASS


@dataclass(frozen=True)
class Update:
    """The result of one editor call. `notice` is (title, text) when the call did nothing the
    user asked for (box too small, nothing selected); `conflict` is the store's sentence when
    someone else changed the row first (the editor has already taken the newest rows)."""

    dirty: Dirty = Dirty.NONE
    notice: tuple[str, str] | None = None
    conflict: str | None = None
    box: dict | None = None  # the box made or changed, if one was

    def __or__(self, other: Update) -> Update:
        return Update(self.dirty | other.dirty, other.notice or self.notice,
                      other.conflict or self.conflict, other.box or self.box)


NOTHING = Update()


@dataclass
class Edit:
    """One undoable box edit: box `key` went from `before` to `after` (snapshots of
    SNAPSHOT_FIELDS; None = the box absent). The key stays with a box across undo/redo of its
    deletion, when the store gives it a new id."""

    key: int
    before: dict | None
    after: dict | None


@dataclass
class Drag:
    """A drag in progress: a new box from `start`, a corner of `box` (0..3 clockwise from the
    top left), or the whole `box` moved by end - start."""

    mode: str  # "new" | "corner" | "move"
    start: tuple[float, float]
    end: tuple[float, float]
    box: dict | None = None
    corner: int = 0


# ---- store reads ---------------------------------------------------------------------------
def load_boxes(store: Any, image_id: int) -> list[dict]:
    """The boxes the page edits, in id order: human ones and model ones not rejected."""
    out = []
    for b in store.boxes.of_image(image_id):
        d = dict(b)
        if str(d.get("source", "human")).startswith("model:") and d.get("review") == "rejected":
            continue
        out.append(d)
    return out


def load_stixels(store: Any, image_id: int, n: int, source: str = "human"
                 ) -> tuple[list[int | None], dict[int, int]]:
    """Per-stripe obstacle rows (None = free or not labelled) and each stripe's version."""
    rows: list[int | None] = [None] * n
    versions: dict[int, int] = {}
    for r in store.stixels.stripes(image_id, source):
        s = int(r["stripe"])
        if 0 <= s < n:
            rows[s] = None if r["row"] is None else int(r["row"])
            versions[s] = int(r["version"])
    return rows, versions


def row_id(row: Any) -> int | None:
    if row is None:
        return None
    if isinstance(row, int):
        return row
    return int(row["id"])


def snapshot(row: dict | None) -> dict | None:
    return None if row is None else {k: row.get(k) for k in SNAPSHOT_FIELDS}
