"""The Annotate editor's mask tool: drawing, editing and proposing instance masks as polygons.

`MaskEditing` is mixed into `app.annotate.editor.Editor` and uses its store, selection,
`change_box` / `create_box` (so every mask edit is one versioned, undoable store write, and a
stale one is a conflict) and its drag. With the Polygon tool a click places a vertex of a draft
polygon; clicking its first vertex (or Enter, `close_polygon`) closes it: it becomes the mask of
the selected box when that box has none, else a new box of the draw class. On the selected
box's polygon (or a proposal) a click on a vertex makes it the active vertex (shift-click
deletes it), a click on an edge inserts a vertex there, and a drag moves a vertex. The box
always follows its polygon (its extent). `propose_mask` proposes a mask for the selected box
(app/annotate/assist.py), held as an editable proposal until accepted or discarded. The pure
geometry is app/annotate/polygon.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from app.annotate import assist
from app.annotate import polygon as pg
from app.annotate.edits import MIN_BOX_PX, NOTHING, Dirty, Drag, Update


@dataclass(frozen=True)
class Proposal:
    """A proposed mask for box `box_id` not yet accepted: its rings, and where it came from."""

    box_id: int
    rings: pg.Rings
    source: str


@dataclass(frozen=True)
class PolygonView:
    """What the page draws of the mask tool: the draft's vertices (open), the rings being
    edited with any vertex drag applied, the active vertex, and whether they are a proposal."""

    draft: list[tuple[float, float]]
    rings: pg.Rings
    vertex: tuple[int, int] | None
    proposal: Proposal | None


class MaskEditing:
    """The mask tool's state and calls (see the module docstring); needs an Editor."""

    # provided by Editor
    store: Any
    image_id: int | None
    width: int
    height: int
    boxes: list[dict]
    selected: int | None
    tool: str
    drag: Drag | None

    if TYPE_CHECKING:
        def selected_box(self) -> dict | None: ...
        def change_box(self, box_id: int, **changes: Any) -> Update: ...
        def create_box(self, x1: float, y1: float, x2: float, y2: float,
                       class_name: str | None = None, mask: dict | None = None) -> Update: ...

    def _init_masks(self) -> None:
        self.draft: list[tuple[float, float]] = []  # the open polygon being clicked
        self.proposal: Proposal | None = None
        self.vertex: tuple[int, int] | None = None  # (ring, index) on the edited rings

    def _reset_masks(self) -> None:
        self.draft, self.proposal, self.vertex = [], None, None

    # ---- queries ------------------------------------------------------------------------
    def edited_rings(self) -> pg.Rings:
        """The rings vertex edits act on: the proposal's, else the selected box's mask."""
        if self.proposal is not None:
            return self.proposal.rings
        sel = self.selected_box()
        return pg.rings_of(sel.get("mask"), self.height, self.width) if sel else []

    def polygon_view(self) -> PolygonView:
        rings = self.edited_rings()
        d = self.drag
        if d is not None and d.mode == "vertex" and d.corner < len(rings[d.ring]) // 2:
            rings = pg.move_vertex(rings, d.ring, d.corner, *d.end)
        return PolygonView(list(self.draft), rings, self.vertex, self.proposal)

    # ---- pointer (Polygon tool) ---------------------------------------------------------
    def polygon_click(self, u: float, v: float, shift: bool = False) -> Update:
        """A click with the Polygon tool at image pixel (u, v), already clipped."""
        if self.draft:
            x0, y0 = self.draft[0]
            if len(self.draft) >= 3 and math.hypot(u - x0, v - y0) <= pg.VERTEX_GRAB_PX:
                return self.close_polygon()
            self.draft.append((u, v))
            return Update(Dirty.PENDING)
        rings = self.edited_rings()
        hit = pg.nearest_vertex(rings, u, v)
        if hit is not None:
            self.vertex = hit
            return self.delete_vertex() if shift else Update(Dirty.PENDING)
        edge = pg.nearest_edge(rings, u, v)
        if edge is not None and not shift:
            ri, i, (fu, fv) = edge
            up = self._set_rings(pg.insert_vertex(rings, ri, i, fu, fv))
            self.vertex = (ri, i + 1)
            return up
        self.vertex = None
        self.draft = [(u, v)]
        return Update(Dirty.PENDING)

    def polygon_drag_start(self, u: float, v: float) -> Update:
        """A drag starting on a vertex of the edited rings moves that vertex."""
        if self.draft:
            return NOTHING
        hit = pg.nearest_vertex(self.edited_rings(), u, v)
        if hit is None:
            return NOTHING
        self.vertex = hit
        sel = self.selected_box()
        self.drag = Drag("vertex", (u, v), (u, v), box=dict(sel) if sel else None,
                         corner=hit[1], ring=hit[0])
        return Update(Dirty.PENDING)

    def polygon_drag_end(self, drag: Drag) -> Update:
        rings = self.edited_rings()
        if drag.ring >= len(rings) or drag.corner >= len(rings[drag.ring]) // 2:
            return Update(Dirty.PENDING)
        return Update(Dirty.PENDING) | self._set_rings(
            pg.move_vertex(rings, drag.ring, drag.corner, *drag.end))

    # ---- edits --------------------------------------------------------------------------
    def close_polygon(self) -> Update:
        """Enter: close the draft (it becomes the selected mask-less box's mask, else a new
        box's), or accept a proposal when there is no draft."""
        if not self.draft:
            if self.proposal is not None:
                return self.accept_proposal()
            return Update(notice=("No polygon", "Click vertices with the Polygon tool first."))
        if len(self.draft) < 3:
            return Update(notice=("Polygon needs 3 vertices",
                                  "Click at least three vertices, then close it."))
        rings = [pg.flat(self.draft)]
        self.draft, self.vertex = [], None
        sel = self.selected_box()
        if sel is not None and not sel.get("mask"):
            return Update(Dirty.PENDING) | self.set_mask(sel["id"], {"polygons": rings})
        x1, y1, x2, y2 = pg.extent(rings)
        return Update(Dirty.PENDING) | self.create_box(
            x1, y1, x2, y2, mask={"polygons": rings})

    def set_mask(self, box_id: int, mask: dict | None) -> Update:
        """A box's mask as polygons (None: removed), its box set to the polygon's extent."""
        if mask is None:
            return self.change_box(box_id, mask=None)
        rings = pg.rings_of(mask, self.height, self.width)
        x1, y1, x2, y2 = pg.extent(rings)
        if x2 - x1 < MIN_BOX_PX or y2 - y1 < MIN_BOX_PX:
            return Update(notice=("Mask too small",
                                  f"A mask must be at least {MIN_BOX_PX:g} px wide and high."))
        return self.change_box(box_id, mask={"polygons": rings},
                               x1=x1, y1=y1, x2=x2, y2=y2)

    def clear_mask(self) -> Update:
        """Remove the selected box's mask (the box stays)."""
        sel = self.selected_box()
        if sel is None or not sel.get("mask"):
            return Update(notice=("No mask", "Select a box with a mask first."))
        self.vertex = None
        return self.set_mask(sel["id"], None)

    def delete_vertex(self) -> Update:
        """Backspace: the draft's last vertex, else the active vertex of the edited rings."""
        if self.draft:
            self.draft.pop()
            return Update(Dirty.PENDING)
        rings = self.edited_rings()
        if self.vertex is None or self.vertex[0] >= len(rings) \
                or self.vertex[1] >= len(rings[self.vertex[0]]) // 2:
            self.vertex = None
            return Update(notice=("No vertex", "Click a vertex of the polygon first."))
        new = pg.delete_vertex(rings, *self.vertex)
        if new is None:
            return Update(notice=(f"A polygon keeps {pg.MIN_RING} vertices",
                                  "Remove the mask instead."))
        self.vertex = None
        return self._set_rings(new)

    def _set_rings(self, rings: pg.Rings) -> Update:
        if self.proposal is not None:
            self.proposal = replace(self.proposal, rings=rings)
            return Update(Dirty.PENDING)
        sel = self.selected_box()
        if sel is None:
            return NOTHING
        return self.set_mask(sel["id"], {"polygons": rings})

    def discard(self) -> Update:
        """Escape: drop the draft and the proposal (nothing stored changes)."""
        had = bool(self.draft) or self.proposal is not None or self.vertex is not None
        self._reset_masks()
        return Update(Dirty.PENDING) if had else NOTHING

    # ---- the assist ---------------------------------------------------------------------
    def propose_mask(self) -> Update:
        """A proposed mask for the selected box (the model's, else GrabCut's), shown as an
        editable proposal with the Polygon tool on; nothing is stored until it is accepted."""
        sel = self.selected_box()
        if sel is None or self.image_id is None:
            return Update(notice=("Nothing selected", "Select a box first."))
        rgb = self.store.images.load_rgb(self.image_id)
        depth = self.store.images.load_depth_m(self.image_id)
        box = (sel["x1"], sel["y1"], sel["x2"], sel["y2"])
        mask, source = assist.propose(rgb, box, depth, self._predictions(sel))
        rings = pg.rings_of(mask, self.height, self.width, pg.TRACE_TOLERANCE)
        if not rings:
            return Update(notice=("No mask found", f"{source} found no object in the box."))
        self.draft, self.vertex = [], None
        self.proposal = Proposal(int(sel["id"]), [pg.flat(pg.points(r)) for r in rings], source)
        self.tool = "Polygon"
        return Update(Dirty.PENDING | Dirty.CLASS)

    def accept_proposal(self) -> Update:
        p = self.proposal
        if p is None:
            return Update(notice=("No proposal", "Propose a mask for a selected box first."))
        self.proposal, self.vertex = None, None
        if all(int(b["id"]) != p.box_id for b in self.boxes):
            return Update(Dirty.PENDING, notice=("Box gone", "The box was deleted meanwhile."))
        return Update(Dirty.PENDING) | self.set_mask(p.box_id, {"polygons": p.rings})

    def _predictions(self, sel: dict) -> list[dict]:
        """The active detector's masked predictions on this image: its boxes here and its
        latest run's detections (other than the selected box itself)."""
        active = self.store.models.active("detector")
        if not active:
            return []
        src = f"model:{active['id']}"
        out = [b for b in self.boxes if b.get("source") == src and b["id"] != sel["id"]]
        runs = self.store.runs.find(model_id=active["id"])
        if runs:
            run = max(runs, key=lambda r: r["id"])
            out += [{**d, "source": src}
                    for d in self.store.detections.of_run(run["id"], self.image_id)]
        return out
