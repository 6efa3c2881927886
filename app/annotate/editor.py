"""The Annotate page's editing as a plain state machine, with no viser in it.

An `Editor` holds one annotator's view of one image: its boxes as the store last gave them,
the selection, a pending two-click corner or a drag (new box, corner resize, whole-box move,
mask vertex), the undo/redo stacks, the tool and mode, the class for new boxes, the image's
stixels (app/annotate/stixels.py), the mask tool's draft polygon and proposal
(app/annotate/masking.py), and the model's suggestions to accept or reject
(app/annotate/suggest.py).
Every edit goes to the store at once with the version the editor last saw; a stale version
(another browser, a job or the CLI changed the box first) is a conflict: the editor takes the
store's newest boxes and says so in the `Update` it returns. Each call returns an `Update`
naming what changed (`Dirty` flags), so the page redraws only that, plus any notice for the
user. The page (app/ui/annotate.py) maps browser events to these calls and draws the state;
unit tests (tests/test_annotate_edit.py) drive the same calls against a real store.
"""

from __future__ import annotations

import functools
import itertools
import threading
from collections.abc import Callable, Sequence
from typing import Any

from app.annotate.edits import (
    COORDS,
    CORNER_GRAB_PX,
    EDIT_FIELDS,
    EVERYTHING,
    MIN_BOX_PX,
    MODES,
    NOTHING,
    STRIPE,
    TOOLS,
    Dirty,
    Drag,
    Edit,
    Update,
    drag_geometry,
    load_boxes,
    row_id,
    shift_signature,
    snapshot,
)
from app.annotate.masking import MaskEditing
from app.annotate.polygon import refit, rings_of
from app.annotate.stixels import StixelEditing
from app.annotate.suggest import SuggestEditing
from labeling.errors import NotFound, ValidationError, VersionConflict
from labeling.masks import CLEAR as CLEAR_MASK

__all__ = ["CORNER_GRAB_PX", "MIN_BOX_PX", "MODES", "STRIPE", "TOOLS", "Dirty", "Drag", "Edit",
           "Editor", "Update"]


def _area(b: dict) -> float:
    return (b["x2"] - b["x1"]) * (b["y2"] - b["y1"])


def _resyncs_on_conflict(fn: Callable[..., Update]) -> Callable[..., Update]:
    """An edit the store refuses as stale (or whose box is gone) becomes a conflict Update
    after the editor has taken the store's newest boxes."""

    @functools.wraps(fn)
    def wrapper(self: Editor, *args: Any, **kwargs: Any) -> Update:
        with self.lock:
            try:
                return fn(self, *args, **kwargs)
            except (VersionConflict, NotFound) as e:
                return self.sync(force=True) | Update(conflict=str(e))

    return wrapper


class Editor(MaskEditing, SuggestEditing, StixelEditing):
    """One annotator's editing state for one image at a time (see the module docstring).

    `author` is a name or a function giving it (the page's annotator can change after the
    page is built). The page's callbacks and the server's refresh loop (`sync`) run on
    different threads: every store write and `sync` hold `lock`, and so does the page while it
    draws the state."""

    def __init__(self, store: Any, author: str | Callable[[], str] = "anonymous",
                 class_names: Sequence[str] | None = None) -> None:
        self.store = store
        self._author = author
        self.class_names = (list(class_names) if class_names is not None
                            else [c["name"] for c in store.classes.all()])
        self.draw_class = self.class_names[0] if self.class_names else ""
        self.tool = "Draw"
        self.mode = "Boxes"
        self.image_id: int | None = None
        self.width = 0
        self.height = 0
        self.boxes: list[dict] = []  # as the store last gave them, in id order
        self.selected: int | None = None  # box id
        self.first_corner: tuple[float, float] | None = None  # of a pending two-click box
        self.drag: Drag | None = None
        self.undo_stack: list[Edit] = []
        self.redo_stack: list[Edit] = []
        self.stixels: list[int | None] = []
        self.stixel_versions: dict[int, int] = {}
        self.model_stixels: list[int | None] = []
        self.box_sig: tuple | None = None  # the store's box_signature when the editor agreed
        self.lock = threading.RLock()
        self._current: dict[int, dict | None] = {}  # edit key -> the box's row (None = absent)
        self._key_of: dict[int, int] = {}  # box id -> edit key
        self._keys = itertools.count(1)
        self._init_masks()
        self._init_suggestions()
        self.visited: set[int] = set()  # images this editor has shown ("most useful" skips)

    # ---- queries ----------------------------------------------------------------------
    @property
    def author(self) -> str:
        return self._author() if callable(self._author) else self._author

    def selected_box(self) -> dict | None:
        return next((b for b in self.boxes if b["id"] == self.selected), None)

    def box_at(self, u: float, v: float) -> dict | None:
        """The smallest box containing (u, v), or None."""
        inside = [b for b in self.boxes if b["x1"] <= u <= b["x2"] and b["y1"] <= v <= b["y2"]]
        if not inside:
            return None
        return min(inside, key=lambda b: (b["x2"] - b["x1"]) * (b["y2"] - b["y1"]))

    def pending(self) -> tuple[float, float, float, float] | None:
        """The rubber band to draw (x1, y1, x2, y2): a drag's box, a small mark at a first
        corner, or None."""
        if self.drag is not None:
            return (None if self.drag.mode == "vertex"
                    else drag_geometry(self.drag, self.width, self.height))
        if self.first_corner is not None:
            u, v = self.first_corner
            return u - 2, v - 2, u + 2, v + 2
        return None

    # ---- images -----------------------------------------------------------------------
    def open(self, image_id: int) -> Update:
        """Show an image: its boxes (and stixels in stixel mode), empty undo history.
        NotFound for a missing image, with nothing changed."""
        meta = self.store.images.get(int(image_id))
        with self.lock:
            self.image_id = int(image_id)
            self.width, self.height = int(meta["width"]), int(meta["height"])
            self.selected, self.first_corner, self.drag = None, None, None
            self._reset_masks()
            self._reset_suggestions()
            self.visited.add(self.image_id)
            self.undo_stack.clear()
            self.redo_stack.clear()
            self._load_boxes()
            self.stixels, self.stixel_versions, self.model_stixels = [], {}, []
            if self.mode == "Stixels":
                self._load_stixels()
        return Update(EVERYTHING)

    def step(self, direction: int, order: str = "id", **filters: Any) -> Update:
        """The next (direction > 0) or previous image matching the filters (the first one
        when none is open yet). order "useful": by labeling/ranking.py's usefulness, Next
        skipping the images this editor has shown; a notice when there is no run to rank by."""
        store = self.store
        cur = self.image_id
        if order == "useful":
            try:
                row = (store.images.next(cur, order="useful", skip=self.visited, **filters)
                       if direction > 0 else store.images.prev(cur, order="useful", **filters))
            except ValidationError as e:
                return Update(notice=("Cannot order by usefulness", str(e)))
            target = row_id(row)
        elif cur is None:
            rows = store.images.find(limit=1, **filters)
            target = row_id(rows[0]) if rows else None
        elif direction > 0:
            target = row_id(store.images.next(cur, **filters))
        else:
            target = row_id(store.images.prev(cur, **filters))
        if target is None:
            return Update(notice=("No more images",
                                  "No image in that direction matches the filters."))
        return self.open(target)

    def reload(self) -> Update:
        return NOTHING if self.image_id is None else self.open(self.image_id)

    def sync(self, force: bool = False) -> Update:
        """Take others' edits of this image (another browser, a job, the CLI) without losing
        this editor's own state: the selection is kept while its box exists, the undo history
        is kept (it replays onto the newest versions). Skipped during a drag unless forced;
        a cheap signature read when nothing changed."""
        with self.lock:
            if self.image_id is None or (self.drag is not None and not force):
                return NOTHING
            sig = self.store.boxes.signature(self.image_id)
            if sig == self.box_sig and not force:
                return NOTHING
            self.box_sig = sig
            boxes = load_boxes(self.store, self.image_id)
            by_id = {int(b["id"]): b for b in boxes}
            for box_id, key in list(self._key_of.items()):
                self._current[key] = by_id.get(box_id)
                if box_id not in by_id:
                    del self._key_of[box_id]
            for box_id, b in by_id.items():
                if box_id not in self._key_of:
                    key = next(self._keys)
                    self._current[key], self._key_of[box_id] = b, key
            self.boxes = boxes
            if self.selected is not None and int(self.selected) not in by_id:
                self.selected = None
            if self.proposal is not None and self.proposal.box_id not in by_id:
                self.proposal = None
            self.vertex = None
            return Update(Dirty.BOXES | Dirty.SELECTION)

    def _load_boxes(self) -> None:
        self.box_sig = self.store.boxes.signature(self.image_id)
        self.boxes = load_boxes(self.store, self.image_id)
        self._current.clear()
        self._key_of.clear()
        for b in self.boxes:
            key = next(self._keys)
            self._current[key], self._key_of[int(b["id"])] = b, key

    # ---- tool, mode, selection, class -------------------------------------------------
    def set_tool(self, tool: str) -> Update:
        if tool not in TOOLS:
            raise ValueError(f"tool must be one of {', '.join(TOOLS)}, not {tool!r}")
        self.tool, self.first_corner = tool, None
        if tool != "Polygon":
            self.draft, self.vertex = [], None
        return Update(Dirty.PENDING)

    def set_mode(self, mode: str) -> Update:
        """Boxes or Stixels; entering stixel mode reads the image's stixels again."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, not {mode!r}")
        with self.lock:
            self.mode, self.first_corner, self.drag = mode, None, None
            if mode == "Stixels" and self.image_id is not None:
                self._load_stixels()
        return Update(Dirty.STIXELS | Dirty.PENDING)

    def select(self, box_id: int | None) -> Update:
        """Select a box (None: nothing); the class for new boxes follows the selection."""
        ids = {int(b["id"]) for b in self.boxes}
        self.selected = int(box_id) if box_id is not None and int(box_id) in ids else None
        if self.selected is not None:
            self.suggest_selected = None
        self.vertex = None
        if self.proposal is not None and self.proposal.box_id != self.selected:
            self.proposal = None
        sel = self.selected_box()
        if sel is not None and sel["class_name"] in self.class_names:
            self.draw_class = sel["class_name"]
        return Update(Dirty.SELECTION | Dirty.CLASS)

    @_resyncs_on_conflict
    def set_class(self, name: str) -> Update:
        """The class for new boxes; a selected box of another class changes to it."""
        if name not in self.class_names:
            return NOTHING
        self.draw_class = name
        sug = self.selected_suggestion()
        if sug is not None:
            return Update(Dirty.CLASS) | (self.edit_suggestion(sug["id"], class_name=name)
                                          if sug["class_name"] != name else NOTHING)
        sel = self.selected_box()
        if sel is not None and sel["class_name"] != name:
            return Update(Dirty.CLASS) | self.change_box(sel["id"], class_name=name)
        return Update(Dirty.CLASS)

    def set_class_index(self, index: int) -> Update:
        """Hotkeys 1..9: the index-th class."""
        if 0 <= index < len(self.class_names):
            return self.set_class(self.class_names[index])
        return NOTHING

    @_resyncs_on_conflict
    def set_occlusion(self, level: str) -> Update:
        sel = self.selected_box()
        if sel is None:
            return Update(notice=("Nothing selected", "Select a box first."))
        return self.change_box(sel["id"], occlusion=level)

    # ---- pointer ----------------------------------------------------------------------
    def _clip(self, u: float, v: float) -> tuple[float, float]:
        return (float(min(max(u, 0.0), self.width)), float(min(max(v, 0.0), self.height)))

    def click(self, u: float, v: float, shift: bool = False) -> Update:
        """A click at image pixel (u, v): in stixel mode it sets the stripe's obstacle row
        (shift: marks it free); with Select it selects the box under it; with Draw the first
        click marks a corner and the second makes the box."""
        if self.image_id is None:
            return NOTHING
        u, v = self._clip(u, v)
        if self.mode == "Stixels":
            return self.set_stixel(int(u // STRIPE), None if shift else int(round(v)))
        if self.tool == "Select":
            hit, sug = self.box_at(u, v), self.suggestion_at(u, v)
            if sug is not None and (hit is None or _area(sug) <= _area(hit)):
                return self.select(None) | self.select_suggestion(sug["id"])
            return self.select_suggestion(None) | self.select(hit["id"] if hit else None)
        if self.tool == "Polygon":
            return self.polygon_click(u, v, shift)
        if self.first_corner is None:
            self.first_corner = (u, v)
            return Update(Dirty.PENDING)
        (u0, v0), self.first_corner = self.first_corner, None
        return Update(Dirty.PENDING) | self.create_box(u0, v0, u, v)

    def drag_start(self, u: float, v: float) -> Update:
        """A drag begins at (u, v): a new box with Draw; with Select a corner of the selected
        (or clicked) box when it starts near one, else the whole box when inside it."""
        if self.image_id is None or self.mode == "Stixels":
            return NOTHING
        start = self._clip(u, v)
        self.first_corner, self.drag = None, None
        if self.tool == "Draw":
            self.drag = Drag("new", start, start)
            return Update(Dirty.PENDING)
        if self.tool == "Polygon":
            return self.polygon_drag_start(*start)
        up = Update(Dirty.PENDING)
        sel = self.selected_suggestion() or self.selected_box() or self.box_at(*start)
        if sel is None:
            return up
        if sel["id"] >= 0 and sel["id"] != self.selected:
            up = up | self.select(sel["id"])
        corners = [(sel["x1"], sel["y1"]), (sel["x2"], sel["y1"]), (sel["x2"], sel["y2"]),
                   (sel["x1"], sel["y2"])]
        d = [((start[0] - cu) ** 2 + (start[1] - cv) ** 2) ** 0.5 for cu, cv in corners]
        i = min(range(4), key=d.__getitem__)
        if d[i] <= CORNER_GRAB_PX:
            self.drag = Drag("corner", start, start, box=dict(sel), corner=i)
        elif sel["x1"] <= start[0] <= sel["x2"] and sel["y1"] <= start[1] <= sel["y2"]:
            self.drag = Drag("move", start, start, box=dict(sel))
        return up

    def drag_move(self, u: float, v: float) -> Update:
        if self.drag is None:
            return NOTHING
        self.drag.end = self._clip(u, v)
        return Update(Dirty.PENDING)

    def drag_end(self, u: float, v: float) -> Update:
        """The drag ends at (u, v): the new box is made, or the box resized or moved."""
        if self.drag is None:
            return NOTHING
        self.drag.end = self._clip(u, v)
        drag, self.drag = self.drag, None
        if drag.mode == "vertex":
            return self.polygon_drag_end(drag)
        x1, y1, x2, y2 = drag_geometry(drag, self.width, self.height)
        if drag.mode == "new":
            return Update(Dirty.PENDING) | self.create_box(x1, y1, x2, y2)
        assert drag.box is not None
        if drag.box["id"] < 0:  # a suggestion, edited before it is accepted
            return Update(Dirty.PENDING) | self.edit_suggestion(
                drag.box["id"], x1=x1, y1=y1, x2=x2, y2=y2)
        return Update(Dirty.PENDING) | self.change_box(drag.box["id"], x1=x1, y1=y1, x2=x2,
                                                       y2=y2)

    def drag_cancel(self) -> Update:
        self.drag = None
        return Update(Dirty.PENDING)

    # ---- edits (each saved at once, undoable) -------------------------------------------
    @_resyncs_on_conflict
    def create_box(self, x1: float, y1: float, x2: float, y2: float,
                   class_name: str | None = None, mask: dict | None = None) -> Update:
        """A new human box of `class_name` (default: the draw class), selected; `mask`: its
        polygons (the box given is their extent)."""
        x1, x2 = sorted((float(x1), float(x2)))
        y1, y2 = sorted((float(y1), float(y2)))
        if x2 - x1 < MIN_BOX_PX or y2 - y1 < MIN_BOX_PX:
            return Update(notice=("Box too small",
                                  f"Draw a box at least {MIN_BOX_PX:g} px wide and high."))
        target = {"class_name": class_name or self.draw_class, "x1": round(x1, 1),
                  "y1": round(y1, 1), "x2": round(x2, 1), "y2": round(y2, 1),
                  "occlusion": "unknown", "occlusion_fraction": None, "review": "unreviewed",
                  "source": "human", "score": None, "author": self.author, "mask": mask}
        key = next(self._keys)
        self._current[key] = None
        new = self._transition(key, target, EDIT_FIELDS)
        self._record(key, None, snapshot(new))
        self.selected = new["id"] if new else None
        return Update(Dirty.BOXES | Dirty.SELECTION, box=new)

    @_resyncs_on_conflict
    def change_box(self, box_id: int, **changes: Any) -> Update:
        """Change fields of a box (EDIT_FIELDS: class, coordinates, occlusion, review, mask).
        New coordinates without a new mask carry the box's mask along (moved or scaled, as
        polygons)."""
        bad = set(changes) - set(EDIT_FIELDS)
        if bad:
            raise ValueError(f"cannot change box field(s) {', '.join(sorted(bad))}")
        key = self._key_of.get(int(box_id))
        if key is None:
            return Update(notice=("No such box", f"Box {box_id} is not on this image."))
        before = snapshot(self._current[key])
        assert before is not None
        target = dict(before)
        target.update({k: (round(float(v), 1) if k in COORDS else v) for k, v in changes.items()})
        if before.get("mask") and "mask" not in changes and set(COORDS) & set(changes):
            rings = rings_of(before["mask"], self.height, self.width)
            target["mask"] = {"polygons": refit(rings, [before[k] for k in COORDS],
                                                [target[k] for k in COORDS])}
        if target == before:
            return NOTHING
        new = self._transition(key, target, EDIT_FIELDS)
        self._record(key, before, snapshot(new))
        return Update(Dirty.BOXES | Dirty.SELECTION, box=new)

    @_resyncs_on_conflict
    def delete_box(self, box_id: int) -> Update:
        key = self._key_of.get(int(box_id))
        if key is None:
            return Update(notice=("No such box", f"Box {box_id} is not on this image."))
        before = snapshot(self._current[key])
        self._transition(key, None, ())
        self._record(key, before, None)
        if self.selected == int(box_id):
            self.selected = None
        return Update(Dirty.BOXES | Dirty.SELECTION)

    def delete_selected(self) -> Update:
        sel = self.selected_box()
        if sel is None:
            return Update(notice=("Nothing selected", "Select a box first."))
        return self.delete_box(sel["id"])

    @_resyncs_on_conflict
    def undo(self) -> Update:
        if self.draft:  # while drafting a polygon, undo takes back its last vertex
            return self.delete_vertex()
        return self._replay(self.undo_stack, self.redo_stack, undo=True)

    @_resyncs_on_conflict
    def redo(self) -> Update:
        return self._replay(self.redo_stack, self.undo_stack, undo=False)

    def _replay(self, source: list[Edit], sink: list[Edit], undo: bool) -> Update:
        if not source:
            return Update(notice=("Nothing to " + ("undo" if undo else "redo"), ""))
        edit = source[-1]
        target = edit.before if undo else edit.after
        # only the fields this edit changed: a field someone else changed since stays theirs
        fields = ([k for k in EDIT_FIELDS if edit.before[k] != edit.after[k]]
                  if edit.before is not None and edit.after is not None else EDIT_FIELDS)
        new = self._transition(edit.key, target, fields)
        source.pop()
        sink.append(edit)
        self.selected = new["id"] if new else None
        if edit.suggestion is not None:  # an accepted suggestion: it comes back / goes again
            self._replay_suggestion(edit, undo)
            return Update(Dirty.BOXES | Dirty.SELECTION | Dirty.SUGGESTIONS, box=new)
        return Update(Dirty.BOXES | Dirty.SELECTION, box=new)

    def _record(self, key: int, before: dict | None, after: dict | None,
                suggestion: dict | None = None) -> None:
        self.undo_stack.append(Edit(key=key, before=before, after=after, suggestion=suggestion))
        self.redo_stack.clear()

    def _transition(self, key: int, target: dict | None, fields: Sequence[str]) -> dict | None:
        """Move box `key` from its row as last seen to `target` (None = absent): add it,
        delete it, or update `fields`, each with the version last seen. Returns the new row."""
        with self.lock:
            store = self.store
            cur = self._current.get(key)
            if cur is None and target is None:
                return None
            if cur is None:
                assert target is not None
                box_id = store.boxes.add(
                    self.image_id, target["class_name"], target["x1"], target["y1"],
                    target["x2"], target["y2"], source=target.get("source") or "human",
                    score=target.get("score"), occlusion=target.get("occlusion") or "unknown",
                    occlusion_fraction=target.get("occlusion_fraction"),
                    review=target.get("review") or "unreviewed",
                    author=target.get("author") or self.author, by=self.author,
                    prefer_id=target.get("id"),
                    **({"mask": target["mask"]} if target.get("mask") else {}))
                new: dict | None = dict(store.boxes.get(box_id))
            elif target is None:
                store.boxes.delete(int(cur["id"]), int(cur["version"]), author=self.author)
                new = None
            else:
                changes = {k: target[k] for k in fields if cur.get(k) != target[k]}
                if not changes:
                    return cur
                if "mask" in changes and changes["mask"] is None:
                    changes["mask"] = CLEAR_MASK
                new = dict(store.boxes.update(int(cur["id"]), int(cur["version"]),
                                            author=self.author, **changes))
            self._current[key] = new
            if cur is not None:
                self._key_of.pop(int(cur["id"]), None)
                self.boxes = [b for b in self.boxes if b["id"] != cur["id"]]
            if new is not None:
                self._key_of[int(new["id"])] = key
                self.boxes = sorted([*self.boxes, new], key=lambda b: b["id"])
            self.box_sig = shift_signature(self.box_sig, cur, new)
            return new
