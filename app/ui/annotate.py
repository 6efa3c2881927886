"""Annotate page: one image on an upright plane in the 3D scene, its boxes as line segments.

What it shows: a filterable image list with previous/next (buttons and keys), drawing a box
with two clicks or one drag, choosing its class from a dropdown or number hotkeys, selecting a
box (Select tool or the box list) and moving a corner or the whole box by dragging, delete,
undo/redo, a depth overlay, and a stixel mode (20-px stripes as guides; click sets a stripe's
obstacle row, shift-click marks it free; model stixels shown for correction).

Every edit is written to SQLite at once with the version the client last saw; a stale version
(another browser changed the box) raises VersionConflict, which shows a notice and reloads.
"""

from __future__ import annotations

import itertools
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser

from app.ui import scene as sn
from app.ui.notify import guarded, notify
from app.ui.render import (
    box_segments,
    depth_colormap,
    draw_stixels,
    hex_to_rgb,
    stripe_overlay,
)
from app.ui.state import AppState, ClientState, Edit
from labeling.errors import NotFound

PLANE_FOV = sn.PLANE_FOV
STRIPE = 20
MIN_BOX_PX = 2.0
CORNER_GRAB_PX = 12.0
SPLITS = ("any", "train", "val", "test")
_keys = itertools.count(1)


# ---- store adapters (rows may be dicts or dataclasses) --------------------------------------
def as_dict(row: Any) -> dict:
    if row is None:
        return {}
    if isinstance(row, dict):
        return dict(row)
    if hasattr(row, "__dataclass_fields__"):
        return {k: getattr(row, k) for k in row.__dataclass_fields__}
    if hasattr(row, "_asdict"):
        return dict(row._asdict())
    return dict(row)


def class_table(store) -> list[dict]:
    return [as_dict(c) for c in store.classes.all()]


def load_boxes(store, image_id: int) -> list[dict]:
    """Human/ground-truth boxes of an image, normalised to the fields this page uses."""
    names = {c["id"]: c["name"] for c in class_table(store) if "id" in c}
    out = []
    for b in store.boxes.of_image(image_id):
        d = as_dict(b)
        if str(d.get("source", "human")).startswith("model:") and d.get("review") == "rejected":
            continue
        d.setdefault("class_name", names.get(d.get("class_id"), "?"))
        out.append(d)
    return out


def image_filters(values: dict) -> dict:
    f: dict = {}
    if values.get("split") and values["split"] != "any":
        f["split"] = values["split"]
    if values.get("class_name") and values["class_name"] != "any":
        f["class_name"] = values["class_name"]
    if values.get("unlabeled"):
        f["unlabeled"] = True
    if values.get("needs_review"):
        f["needs_review"] = True
    return f


def _row_id(row: Any) -> int | None:
    if row is None:
        return None
    if isinstance(row, int | np.integer):
        return int(row)
    return int(as_dict(row)["id"])


def load_stixels(store, image_id: int, n: int, source: str = "human"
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


# ---- the page ------------------------------------------------------------------------------
@dataclass
class AnnotatePage:
    client: viser.ClientHandle
    app: AppState
    cs: ClientState
    gui: dict = field(default_factory=dict)
    image: Any = None  # scene ImageHandle
    depth: Any = None
    class_names: list[str] = field(default_factory=list)
    class_colours: dict[str, tuple[int, int, int]] = field(default_factory=dict)
    current: dict[int, dict | None] = field(default_factory=dict)  # edit key -> DB state
    key_of: dict[int, int] = field(default_factory=dict)  # box id -> edit key
    last_timing: dict = field(default_factory=dict)
    stixel_versions: dict[int, int] = field(default_factory=dict)
    rgb: Any = None  # the current picture, unmodified
    _stixel_view: bool = False
    model_stixels: list = field(default_factory=list)
    box_sig: tuple | None = None  # the store's box_signature when this page last agreed
    lock: Any = field(default_factory=threading.RLock)  # callbacks vs the refresh thread

    # -- loading ------------------------------------------------------------------------
    @property
    def ann(self):
        return self.cs.annotate

    def filters(self) -> dict:
        return image_filters(
            {
                "split": self.gui["split"].value,
                "class_name": self.gui["class_filter"].value,
                "unlabeled": self.gui["unlabeled"].value,
                "needs_review": self.gui["needs_review"].value,
            }
        )

    def go(self, direction: int) -> None:
        store = self.app.store
        f = self.filters()
        cur = self.ann.image_id
        if cur is None:
            rows = store.images.find(limit=1, **f)
            target = _row_id(rows[0]) if rows else None
        elif direction > 0:
            target = _row_id(store.images.next(cur, **f))
        else:
            target = _row_id(store.images.prev(cur, **f))
        if target is None:
            notify(self.client, "No more images", "No image in that direction matches the filters.",
                   "gray", 3.0)
            return
        self.show_image(target)

    def show_image(self, image_id: int) -> None:
        """Send the image and its boxes to this client: the timed path of `bench livemap`."""
        t0 = time.perf_counter()
        store = self.app.store
        meta = as_dict(store.images.get(image_id))
        rgb = store.images.load_rgb(image_id)
        h, w = rgb.shape[:2]
        self.rgb = rgb
        self._stixel_view = False
        ann = self.ann
        ann.image_id, ann.width, ann.height = image_id, w, h
        ann.selected, ann.first_corner, ann.drag = None, None, None
        ann.undo.clear()
        ann.redo.clear()
        self.box_sig = store.boxes.signature(image_id)
        boxes = load_boxes(store, image_id)
        t1 = time.perf_counter()
        with self.client.atomic():
            self._ensure_plane(rgb)
            self._set_boxes(boxes)
            self._clear_pending()
            if self.gui["depth_on"].value:
                self._show_depth()
            elif self.depth is not None:
                self.depth.visible = False
            self._refresh_stixels()
            self.gui["info"].content = (
                f"**Image {image_id}** ({meta.get('split', '?')}, {w}x{h}) "
                f"{meta.get('name') or ''}  \n{len(boxes)} boxes"
            )
            self.gui["image_id"].value = str(image_id)
        self.client.flush()
        self.last_timing = {"load_ms": (t1 - t0) * 1e3, "total_ms": (time.perf_counter() - t0) * 1e3}
        self.focus()

    def reload(self) -> None:
        if self.ann.image_id is not None:
            self.show_image(self.ann.image_id)

    def sync_boxes(self) -> bool:
        """Take other operators' edits of this image (another browser, a job, the CLI) into
        the page without losing its own state: selection kept while the box exists, undo kept
        (it replays onto the newest version). Skipped during a drag. True if anything changed."""
        with self.lock:
            ann = self.ann
            if ann.image_id is None or ann.drag is not None:
                return False
            store = self.app.store
            sig = store.boxes.signature(ann.image_id)
            if sig == self.box_sig:
                return False
            self.box_sig = sig
            boxes = load_boxes(store, ann.image_id)
            by_id = {int(b["id"]): b for b in boxes}
            for box_id, key in list(self.key_of.items()):
                self.current[key] = by_id.get(box_id)
                if box_id not in by_id:
                    del self.key_of[box_id]
            for box_id, b in by_id.items():
                if box_id not in self.key_of:
                    key = next(_keys)
                    self.current[key], self.key_of[box_id] = b, key
            ann.boxes = boxes
            if ann.selected is not None and int(ann.selected) not in by_id:
                ann.selected = None
            self._draw_boxes()
            return True

    def focus(self, force: bool = False) -> None:
        """Point this client's camera at the image plane (if it looks elsewhere)."""
        try:
            look = np.asarray(self.client.camera.look_at)
        except AssertionError:  # camera not reported yet: the initial camera is ours
            return
        if force or np.linalg.norm(look - sn.ANNOTATE_ORIGIN) > 20.0:
            pos, look, up = sn.plane_camera(sn.ANNOTATE_ORIGIN, self.ann.width or 640,
                                            self.ann.height or 480)
            self.client.camera.up_direction = tuple(up)
            self.client.camera.position = tuple(pos)
            self.client.camera.look_at = tuple(look)
            self.client.camera.fov = float(PLANE_FOV)

    # -- scene ----------------------------------------------------------------------------
    def _ensure_plane(self, rgb: np.ndarray) -> None:
        h, w = rgb.shape[:2]
        rw, rh = w * sn.PX, h * sn.PX
        if self.image is not None and (self.image.render_width, self.image.render_height) == (rw, rh):
            self.image.image = rgb  # same node, new pixels: one update message
            return
        self.image = self.client.scene.add_image(
            sn.ANNOTATE_IMAGE, rgb, rw, rh, format="jpeg", jpeg_quality=90,
            wxyz=sn.PLANE_WXYZ, position=tuple(sn.ANNOTATE_ORIGIN),
            cast_shadow=False, receive_shadow=False,
        )
        self.image.on_click(self._on_click)
        self.image.on_click(modifier="shift")(self._on_shift_click)
        self.image.on_drag("left")(self._on_drag)

    def _show_depth(self) -> None:
        depth = self.app.store.images.load_depth(self.ann.image_id)
        if depth is None:
            if self.depth is not None:
                self.depth.visible = False
            notify(self.client, "No depth", "This image has no depth frame.", "gray", 3.0)
            return
        col = depth_colormap(depth)
        rgba = np.concatenate([col, np.full(col.shape[:2] + (1,), 150, np.uint8)], axis=2)
        w, h = self.ann.width, self.ann.height
        self.depth = self.client.scene.add_image(
            sn.ANNOTATE_DEPTH, rgba, w * sn.PX, h * sn.PX, format="png",
            wxyz=sn.PLANE_WXYZ, position=tuple(sn.ANNOTATE_ORIGIN - np.array([0, 0.001, 0])),
            cast_shadow=False, receive_shadow=False,
        )
        self.depth.on_click(self._on_click)
        self.depth.on_click(modifier="shift")(self._on_shift_click)
        self.depth.on_drag("left")(self._on_drag)

    def _set_boxes(self, boxes: list[dict]) -> None:
        self.ann.boxes = boxes
        self.current.clear()
        self.key_of.clear()
        for b in boxes:
            k = next(_keys)
            self.current[k] = b
            self.key_of[int(b["id"])] = k
        self._draw_boxes()

    def _draw_boxes(self) -> None:
        ann = self.ann
        coords = [[b["x1"], b["y1"], b["x2"], b["y2"]] for b in ann.boxes]
        cols = [self.class_colours.get(b["class_name"], (255, 255, 255)) for b in ann.boxes]
        segs, col = box_segments(sn.ANNOTATE_ORIGIN, ann.width, ann.height, coords, cols)
        scene = self.client.scene
        if len(segs):
            scene.add_line_segments(sn.ANNOTATE_BOXES, segs, col, thickness=2.5, thickness_units="screen")
        else:
            _hide_lines(scene, sn.ANNOTATE_BOXES)
        sel = self.selected_box()
        if sel is not None:
            s, c = box_segments(sn.ANNOTATE_ORIGIN, ann.width, ann.height,
                                [[sel["x1"], sel["y1"], sel["x2"], sel["y2"]]], [(255, 255, 255)],
                                lift=0.004)
            scene.add_line_segments(sn.ANNOTATE_SELECTED, s, c, thickness=5.0, thickness_units="screen")
        else:
            _hide_lines(scene, sn.ANNOTATE_SELECTED)
        self._refresh_box_list()

    def _draw_pending(self, u0: float, v0: float, u1: float, v1: float) -> None:
        ann = self.ann
        s, c = box_segments(sn.ANNOTATE_ORIGIN, ann.width, ann.height,
                            [[min(u0, u1), min(v0, v1), max(u0, u1), max(v0, v1)]],
                            [(255, 255, 0)], lift=0.005)
        self.client.scene.add_line_segments(sn.ANNOTATE_PENDING, s, c, thickness=2.0, thickness_units="screen")

    def _clear_pending(self) -> None:
        _hide_lines(self.client.scene, sn.ANNOTATE_PENDING)

    def _refresh_box_list(self) -> None:
        opts = ["(none)"] + [f"{b['id']}: {b['class_name']}" for b in self.ann.boxes]
        dd = self.gui["box_list"]
        dd.options = opts
        sel = self.selected_box()
        dd.value = f"{sel['id']}: {sel['class_name']}" if sel else "(none)"
        self.gui["info_boxes"].content = (
            f"{len(self.ann.boxes)} boxes" + (f" · selected {sel['id']} ({sel['class_name']})"
                                              if sel else "")
        )

    def _refresh_stixels(self) -> None:
        """Reload this image's stixels (human and model) and draw them, or hide them."""
        ann = self.ann
        on = self.gui["mode"].value == "Stixels"
        n = (ann.width + STRIPE - 1) // STRIPE if ann.width else 0
        if on and n:
            ann.stixels, self.stixel_versions = load_stixels(self.app.store, ann.image_id, n)
            self.model_stixels = self._model_stixels(n)
        self._draw_stixels()

    def _draw_stixels(self) -> None:
        """Stixel mode draws guides and rows INTO the picture: scene lines over the plane
        would catch the clicks that set the rows."""
        ann = self.ann
        if self.image is None or self.rgb is None:
            return
        on = self.gui["mode"].value == "Stixels" and ann.width > 0
        if not on:
            if self._stixel_view:
                self.image.image = self.rgb
                self._stixel_view = False
            return
        img = stripe_overlay(self.rgb, STRIPE)
        img = draw_stixels(img, self.model_stixels, STRIPE, (40, 160, 255))
        img = draw_stixels(img, ann.stixels, STRIPE, (255, 40, 40))
        self.image.image = img
        self._stixel_view = True

    def _model_stixels(self, n: int) -> list[int | None]:
        """Stixels a model predicted (source 'model:<id>'), shown in blue for correction."""
        store = self.app.store
        active = store.models.active("stixels")
        sources = [f"model:{active['id']}"] if active else []
        for source in sources:
            rows, _ = load_stixels(store, self.ann.image_id, n, source=source)
            if any(r is not None for r in rows):
                return rows
        return [None] * n

    # -- selection ------------------------------------------------------------------------
    def selected_box(self) -> dict | None:
        for b in self.ann.boxes:
            if b["id"] == self.ann.selected:
                return b
        return None

    def box_at(self, u: float, v: float) -> dict | None:
        inside = [b for b in self.ann.boxes if b["x1"] <= u <= b["x2"] and b["y1"] <= v <= b["y2"]]
        if not inside:
            return None
        return min(inside, key=lambda b: (b["x2"] - b["x1"]) * (b["y2"] - b["y1"]))

    def select(self, box_id: int | None) -> None:
        self.ann.selected = box_id
        sel = self.selected_box()
        if sel is not None and sel["class_name"] in self.class_names:
            self.gui["class"].value = sel["class_name"]
        self._draw_boxes()

    # -- pointer events ---------------------------------------------------------------------
    def _pixel(self, event) -> tuple[float, float] | None:
        ann = self.ann
        if ann.image_id is None:
            return None
        p = sn.ray_to_pixel(sn.ANNOTATE_ORIGIN, ann.width, ann.height, event.ray_origin,
                            event.ray_direction)
        if p is None:
            return None
        return float(np.clip(p[0], 0, ann.width)), float(np.clip(p[1], 0, ann.height))

    def _clip(self, u: float, v: float) -> tuple[float, float]:
        return float(np.clip(u, 0, self.ann.width)), float(np.clip(v, 0, self.ann.height))

    def on_click(self, u: float, v: float, shift: bool = False) -> None:
        """A click at image pixel (u, v): the logic behind the scene callback (testable alone)."""
        ann = self.ann
        if self.gui["mode"].value == "Stixels":
            self.set_stixel(int(u // STRIPE), None if shift else int(round(v)))
            return
        if self.gui["tool"].value == "Select":
            hit = self.box_at(u, v)
            self.select(hit["id"] if hit else None)
            return
        if ann.first_corner is None:
            ann.first_corner = (u, v)
            self._draw_pending(u - 2, v - 2, u + 2, v + 2)
            return
        (u0, v0), ann.first_corner = ann.first_corner, None
        self._clear_pending()
        self.create_box(u0, v0, u, v)

    async def _on_click(self, event) -> None:
        await self._guarded_click(event, False)

    async def _on_shift_click(self, event) -> None:
        await self._guarded_click(event, True)

    async def _guarded_click(self, event, shift: bool) -> None:
        @guarded(self.client, on_conflict=self.reload)
        def run() -> None:
            p = self._pixel(event)
            if p is not None:
                self.on_click(p[0], p[1], shift)

        run()

    async def _on_drag(self, event) -> None:
        """Drag phases in order (async): new box in Draw, corner/whole-box move in Select."""

        @guarded(self.client, on_conflict=self.reload)
        def run() -> None:
            ann = self.ann
            if ann.image_id is None or self.gui["mode"].value == "Stixels":
                return
            w, h = ann.width, ann.height
            start = self._clip(*sn.world_to_pixel(sn.ANNOTATE_ORIGIN, w, h, event.start_position))
            end = self._clip(*sn.world_to_pixel(sn.ANNOTATE_ORIGIN, w, h, event.end_position))
            if event.phase == "start":
                ann.first_corner = None
                ann.drag = self._drag_begin(start)
            if ann.drag is None:
                return
            if event.phase in ("update", "start"):
                self._drag_preview(ann.drag, end)
            elif event.phase == "end":
                drag, ann.drag = ann.drag, None
                self._clear_pending()
                self._drag_finish(drag, end)

        run()

    def _drag_begin(self, start: tuple[float, float]) -> dict | None:
        if self.gui["tool"].value == "Draw":
            return {"mode": "new", "start": start}
        sel = self.selected_box() or self.box_at(*start)
        if sel is None:
            return None
        if sel["id"] != self.ann.selected:
            self.select(sel["id"])
        corners = [(sel["x1"], sel["y1"]), (sel["x2"], sel["y1"]), (sel["x2"], sel["y2"]),
                   (sel["x1"], sel["y2"])]
        d = [np.hypot(start[0] - cu, start[1] - cv) for cu, cv in corners]
        i = int(np.argmin(d))
        if d[i] <= CORNER_GRAB_PX:
            return {"mode": "corner", "corner": i, "box": dict(sel), "start": start}
        if sel["x1"] <= start[0] <= sel["x2"] and sel["y1"] <= start[1] <= sel["y2"]:
            return {"mode": "move", "box": dict(sel), "start": start}
        return None

    def _drag_geometry(self, drag: dict, end: tuple[float, float]) -> tuple[float, ...]:
        if drag["mode"] == "new":
            (u0, v0), (u1, v1) = drag["start"], end
            return min(u0, u1), min(v0, v1), max(u0, u1), max(v0, v1)
        b = drag["box"]
        if drag["mode"] == "move":
            du, dv = end[0] - drag["start"][0], end[1] - drag["start"][1]
            du = float(np.clip(du, -b["x1"], self.ann.width - b["x2"]))
            dv = float(np.clip(dv, -b["y1"], self.ann.height - b["y2"]))
            return b["x1"] + du, b["y1"] + dv, b["x2"] + du, b["y2"] + dv
        xs = [b["x1"], b["x2"]]
        ys = [b["y1"], b["y2"]]
        i = drag["corner"]
        xs[0 if i in (0, 3) else 1] = end[0]
        ys[0 if i in (0, 1) else 1] = end[1]
        return min(xs), min(ys), max(xs), max(ys)

    def _drag_preview(self, drag: dict, end: tuple[float, float]) -> None:
        self._draw_pending(*self._drag_geometry(drag, end))

    def _drag_finish(self, drag: dict, end: tuple[float, float]) -> None:
        x1, y1, x2, y2 = self._drag_geometry(drag, end)
        if drag["mode"] == "new":
            self.create_box(x1, y1, x2, y2)
        else:
            self.change_box(drag["box"]["id"], x1=x1, y1=y1, x2=x2, y2=y2)

    # -- edits (each one saved at once, undoable) -------------------------------------------
    def _fields(self, b: dict | None) -> dict | None:
        if b is None:
            return None
        return {k: b[k] for k in ("class_name", "x1", "y1", "x2", "y2")}

    def _transition(self, key: int, target: dict | None) -> dict | None:
        """Move box `key` from its current DB state to `target` fields (None = absent)."""
        with self.lock:
            new = self._transition_locked(key, target)
            if self.ann.image_id is not None:
                self.box_sig = self.app.store.boxes.signature(self.ann.image_id)
            return new

    def _transition_locked(self, key: int, target: dict | None) -> dict | None:
        store = self.app.store
        ann = self.ann
        cur = self.current.get(key)
        if cur is None and target is None:
            return None
        if cur is None:
            box_id = store.boxes.add(ann.image_id, target["class_name"], target["x1"], target["y1"],
                                   target["x2"], target["y2"], source="human",
                                   author=self.cs.author)
            new = self._fetch(box_id)
        elif target is None:
            store.boxes.delete(int(cur["id"]), int(cur["version"]))
            new = None
        else:
            changes = {k: v for k, v in target.items() if cur.get(k) != v}
            if not changes:
                return cur
            new = dict(store.boxes.update(int(cur["id"]), int(cur["version"]),
                                        author=self.cs.author, **changes))
        self.current[key] = new
        if cur is not None:
            self.key_of.pop(int(cur["id"]), None)
        if new is not None:
            self.key_of[int(new["id"])] = key
        ann.boxes = [b for b in ann.boxes if cur is None or b["id"] != cur["id"]]
        if new is not None:
            ann.boxes.append(new)
            ann.boxes.sort(key=lambda b: b["id"])
        return new

    def _fetch(self, box_id: int) -> dict:
        return dict(self.app.store.boxes.get(int(box_id)))

    def _record(self, key: int, before: dict | None, after: dict | None) -> None:
        edit = Edit(before=before, after=after)
        edit.key = key  # type: ignore[attr-defined]
        self.ann.undo.append(edit)
        self.ann.redo.clear()

    def create_box(self, x1: float, y1: float, x2: float, y2: float) -> dict | None:
        x1, x2 = sorted((x1, x2))
        y1, y2 = sorted((y1, y2))
        if x2 - x1 < MIN_BOX_PX or y2 - y1 < MIN_BOX_PX:
            notify(self.client, "Box too small", "Draw a box at least 2 px wide and high.", "gray",
                   3.0)
            return None
        key = next(_keys)
        self.current[key] = None
        target = {"class_name": self.gui["class"].value, "x1": round(x1, 1), "y1": round(y1, 1),
                  "x2": round(x2, 1), "y2": round(y2, 1)}
        new = self._transition(key, target)
        self._record(key, None, target)
        self.ann.selected = new["id"] if new else None
        self._draw_boxes()
        return new

    def change_box(self, box_id: int, **changes: Any) -> None:
        key = self.key_of.get(int(box_id))
        if key is None:
            return
        before = self._fields(self.current[key])
        target = dict(before)
        target.update({k: (round(float(v), 1) if k != "class_name" else v)
                       for k, v in changes.items()})
        self._transition(key, target)
        self._record(key, before, target)
        self._draw_boxes()

    def delete_selected(self) -> None:
        sel = self.selected_box()
        if sel is None:
            notify(self.client, "Nothing selected", "Select a box first.", "gray", 3.0)
            return
        key = self.key_of[int(sel["id"])]
        before = self._fields(sel)
        self._transition(key, None)
        self._record(key, before, None)
        self.ann.selected = None
        self._draw_boxes()

    def undo(self) -> None:
        self._replay(self.ann.undo, self.ann.redo, "before")

    def redo(self) -> None:
        self._replay(self.ann.redo, self.ann.undo, "after")

    def _replay(self, source: list, sink: list, which: str) -> None:
        if not source:
            notify(self.client, "Nothing to " + ("undo" if which == "before" else "redo"), "", "gray",
                   2.0)
            return
        edit = source[-1]
        new = self._transition(edit.key, getattr(edit, which))
        source.pop()
        sink.append(edit)
        self.ann.selected = new["id"] if new else None
        self._draw_boxes()

    def set_stixel(self, stripe: int, row: int | None) -> None:
        """One stripe, saved with the version this client saw (0 = not labelled yet)."""
        ann = self.ann
        n = (ann.width + STRIPE - 1) // STRIPE
        if not 0 <= stripe < n:
            return
        if row is not None:
            row = int(np.clip(row, 0, ann.height - 1))
        seen = self.stixel_versions.get(stripe, 0)
        new_version = self.app.store.stixels.set_stripe(ann.image_id, stripe, row, expected_version=seen,
                                                author=self.cs.author, stripe_width=STRIPE)
        self.stixel_versions[stripe] = new_version
        if stripe < len(ann.stixels):
            ann.stixels[stripe] = row
        self._draw_stixels()

    def set_class_hotkey(self, index: int) -> None:
        if 0 <= index < len(self.class_names):
            self.gui["class"].value = self.class_names[index]  # on_update applies to selection


def sync_all(app: AppState) -> None:
    """Every open Annotate page takes the store's newest boxes of its image: called by the
    server's refresh loop, so one operator's move or delete reaches every other page."""
    with app.lock:
        pages = [cs.pages.get("annotate") for cs in app.clients.values()]
    for page in pages:
        if isinstance(page, AnnotatePage):
            guarded(page.client, on_conflict=page.reload)(page.sync_boxes)()


def build(client: viser.ClientHandle, app: AppState, cs: ClientState) -> AnnotatePage:
    """Build the Annotate tab's controls for one browser and show the first image."""
    page = AnnotatePage(client=client, app=app, cs=cs)
    classes = class_table(app.store)
    page.class_names = [c["name"] for c in classes]
    page.class_colours = {c["name"]: hex_to_rgb(c.get("colour"), i) for i, c in enumerate(classes)}
    gui = client.gui
    g = page.gui
    g["info"] = gui.add_markdown("No image yet.")
    with gui.add_folder("Images"):
        g["split"] = gui.add_dropdown("Split", SPLITS, initial_value="any")
        g["class_filter"] = gui.add_dropdown("Has class", ["any"] + page.class_names,
                                             initial_value="any")
        g["unlabeled"] = gui.add_checkbox("Unlabeled only", False)
        g["needs_review"] = gui.add_checkbox("Needs review only", False)
        g["nav"] = gui.add_button_group("Go", ("Previous", "Next"))
        # text, not a number field: a whole-number field rounds "2.7" to 2 in the browser, and
        # the id is checked here instead (the page commits it on Enter or when it loses focus)
        g["image_id"] = gui.add_text("Image id", "", hint="Type an image id, then Enter")
        g["matching"] = gui.add_markdown("")
    with gui.add_folder("Boxes"):
        g["mode"] = gui.add_dropdown("Mode", ("Boxes", "Stixels"), initial_value="Boxes")
        g["tool"] = gui.add_button_group("Tool", ("Draw", "Select"))
        g["tool"].value = "Draw"
        g["class"] = gui.add_dropdown("Class", page.class_names or ["(no classes)"],
                                      initial_value=(page.class_names or ["(no classes)"])[0])
        g["box_list"] = gui.add_dropdown("Box", ["(none)"], initial_value="(none)")
        g["info_boxes"] = gui.add_markdown("0 boxes")
        g["delete"] = gui.add_button("Delete box", icon=viser.Icon.TRASH, color="red")
        g["history"] = gui.add_button_group("History", ("Undo", "Redo"))
        g["depth_on"] = gui.add_checkbox("Depth overlay", False)
        g["show"] = gui.add_button("Show image", icon=viser.Icon.PHOTO)

    @g["nav"].on_click
    @guarded(client, on_conflict=page.reload)
    def _(event) -> None:
        page.go(+1 if event.target.value == "Next" else -1)

    def count_matching() -> None:
        n = page.app.store.images.count(**page.filters())
        g["matching"].content = f"{n} images match the filters"

    for key in ("split", "class_filter", "unlabeled", "needs_review"):
        @g[key].on_update
        @guarded(client)
        def _(_e) -> None:
            count_matching()

    @g["image_id"].on_update
    @guarded(client)
    def _(_e) -> None:
        text = g["image_id"].value.strip()
        current = page.ann.image_id
        if not text or text == str(current):
            return
        if not text.isdigit() or int(text) < 1:
            notify(client, "Not an image id", f"'{text}' is not an image id (a whole number "
                   "from 1).", "orange", 4.0)
        else:
            try:
                page.show_image(int(text))
                return
            except NotFound:
                notify(client, "No such image", f"There is no image {text}.", "orange", 4.0)
        g["image_id"].value = "" if current is None else str(current)

    @g["tool"].on_click
    @guarded(client)
    def _(_e) -> None:
        page.ann.first_corner = None
        page._clear_pending()

    @g["mode"].on_update
    @guarded(client)
    def _(_e) -> None:
        page._refresh_stixels()

    @g["class"].on_update
    @guarded(client, on_conflict=page.reload)
    def _(_e) -> None:
        sel = page.selected_box()
        if sel is not None and sel["class_name"] != g["class"].value \
                and g["class"].value in page.class_names:
            page.change_box(sel["id"], class_name=g["class"].value)

    @g["box_list"].on_update
    @guarded(client)
    def _(_e) -> None:
        v = g["box_list"].value
        box_id = None if v == "(none)" else int(v.split(":")[0])
        if box_id != page.ann.selected:
            page.select(box_id)

    @g["delete"].on_click
    @guarded(client, on_conflict=page.reload)
    def _(_e) -> None:
        page.delete_selected()

    @g["history"].on_click
    @guarded(client, on_conflict=page.reload)
    def _(event) -> None:
        page.undo() if event.target.value == "Undo" else page.redo()

    @g["depth_on"].on_update
    @guarded(client)
    def _(_e) -> None:
        if page.ann.image_id is None:
            return
        if g["depth_on"].value:
            page._show_depth()
        elif page.depth is not None:
            page.depth.visible = False

    @g["show"].on_click
    @guarded(client)
    def _(_e) -> None:
        page.focus(force=True)

    _hotkeys(page)
    guarded(client)(count_matching)()
    guarded(client)(page.go)(+1)
    return page


def _hide_lines(scene, name: str) -> None:
    """An empty, hidden line node: keeps the name alive so later updates replace it."""
    scene.add_line_segments(name, np.zeros((1, 2, 3), np.float32), np.zeros((1, 2, 3), np.uint8),
                            thickness=0.01, thickness_units="screen", visible=False)


def _hotkeys(page: AnnotatePage) -> None:
    """Number keys pick a class; N/P move through images; Delete; Ctrl+Z / Ctrl+Y. Not the
    arrow keys, and not W/A/S/D/Q/E: viser's camera controls move the camera while those are
    held, so "next image" on D also slid the image sideways (a browser test found both).
    Ctrl+K opens the palette listing every command."""
    gui = page.client.gui
    client = page.client

    def command(label: str, key: str, fn, modifier: str | None = None) -> None:
        try:
            cmd = gui.add_command(label, hotkey=key, modifier=modifier)
        except Exception:  # noqa: BLE001 - the command palette is experimental in viser 1.1
            return
        cmd.on_trigger(guarded(client, on_conflict=page.reload)(lambda _e: fn()))

    for i, name in enumerate(page.class_names[:9]):
        command(f"Class: {name}", str(i + 1), lambda i=i: page.set_class_hotkey(i))
    command("Next image (N)", "N", lambda: page.go(+1))
    command("Previous image (P)", "P", lambda: page.go(-1))
    command("Delete selected box", "delete", page.delete_selected)
    command("Undo", "Z", page.undo, modifier="cmd/ctrl")
    command("Redo", "Y", page.redo, modifier="cmd/ctrl")
