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
TOOLS = ("Draw", "Select", "Polygon")
MODES = ("Boxes", "Stixels")
COORDS = ("x1", "y1", "x2", "y2")
# what an undo keeps of a box: everything add_box can write back, so undoing a delete
# restores the same box (its id too, while no other box has taken it)
SNAPSHOT_FIELDS = ("id", "class_name", *COORDS, "occlusion", "occlusion_fraction", "review",
                   "source", "score", "author", "mask")
# what an edit may change (through update_box)
EDIT_FIELDS = ("class_name", *COORDS, "occlusion", "occlusion_fraction", "review", "mask")


class Dirty(enum.Flag):
    """What a call changed, for the page to redraw."""

    NONE = 0
    IMAGE = enum.auto()  # another image (or the same one reloaded): redraw everything
    BOXES = enum.auto()  # the boxes (list, geometry, classes)
    SELECTION = enum.auto()
    PENDING = enum.auto()  # the rubber band of a two-click box or a drag
    STIXELS = enum.auto()
    CLASS = enum.auto()  # the class new boxes get (`draw_class`)
    SUGGESTIONS = enum.auto()  # the model's suggestions shown (app/annotate/suggest.py)


EVERYTHING = Dirty.IMAGE | Dirty.BOXES | Dirty.SELECTION | Dirty.PENDING | Dirty.STIXELS \
    | Dirty.CLASS | Dirty.SUGGESTIONS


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
    deletion, also when its id was taken meanwhile and the store gives it a new one."""

    key: int
    before: dict | None
    after: dict | None
    suggestion: dict | None = None  # the model suggestion this edit accepted (undo restores it)


@dataclass
class Drag:
    """A drag in progress: a new box from `start`, a corner of `box` (0..3 clockwise from the
    top left), the whole `box` moved by end - start, or vertex `corner` of mask ring `ring`."""

    mode: str  # "new" | "corner" | "move" | "vertex"
    start: tuple[float, float]
    end: tuple[float, float]
    box: dict | None = None
    corner: int = 0
    ring: int = 0


def drag_geometry(drag: Drag, width: int, height: int) -> tuple[float, float, float, float]:
    """The box (x1, y1, x2, y2) a new-box, corner or move drag gives so far (a move stops at
    the image's edge)."""
    (u0, v0), (u1, v1) = drag.start, drag.end
    if drag.mode == "new":
        return min(u0, u1), min(v0, v1), max(u0, u1), max(v0, v1)
    b = drag.box
    assert b is not None
    if drag.mode == "move":
        du = min(max(u1 - u0, -b["x1"]), width - b["x2"])
        dv = min(max(v1 - v0, -b["y1"]), height - b["y2"])
        return b["x1"] + du, b["y1"] + dv, b["x2"] + du, b["y2"] + dv
    xs, ys = [b["x1"], b["x2"]], [b["y1"], b["y2"]]
    xs[0 if drag.corner in (0, 3) else 1] = u1
    ys[0 if drag.corner in (0, 1) else 1] = v1
    return min(xs), min(ys), max(xs), max(ys)


def shift_signature(sig: tuple[int, int, int] | None, old: dict | None, new: dict | None
                    ) -> tuple[int, int, int] | None:
    """A box signature (count, sum of ids, sum of versions) moved by one write, old -> new."""
    if sig is None:
        return None
    n, ids, versions = sig
    for row, sign in ((old, -1), (new, +1)):
        if row is not None:
            n, ids, versions = n + sign, ids + sign * int(row["id"]), \
                versions + sign * int(row["version"])
    return n, ids, versions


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
