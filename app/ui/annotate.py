"""Annotate page: one image on an upright plane in the 3D scene, its boxes as line segments.

What it shows: a filterable image list with previous/next (buttons and keys), drawing a box
with two clicks or one drag, choosing its class from a dropdown or number hotkeys, selecting a
box (Select tool or the box list) and moving a corner or the whole box by dragging, its
occlusion, delete, undo/redo, a depth overlay, and a stixel mode (20-px stripes as guides;
click sets a stripe's obstacle row, shift-click marks it free; model stixels shown for
correction). Masks: the Polygon tool clicks a polygon's vertices (the first vertex or Enter
closes it), drags a vertex, clicks an edge to insert one, shift-click or Backspace deletes one;
"Propose mask" proposes one for the selected box (Accept / Enter, Discard / Escape); masks are
drawn translucent in their class colour ("Show masks", key M). Boxes carry their class label
on the picture, and the active tool is named under the box list. Zoom in / out (keys I, O;
"View" buttons) moves the camera head-on toward the selected box or the view's centre; the
right mouse button pans; "Show image" (F) frames the whole picture again.

Model-assisted labelling ("Suggestions" folder, app/annotate/suggest.py): Suggest (key G; S is
one of viser's camera keys) shows the active detector's boxes and masks on this image as dashed,
translucent suggestions labelled with class and score, those at or above the "Min score"
slider. Click one with the Select tool, then Enter (or Accept) makes it a box of source
"model:<id>"; drag its corners or pick a class first to edit it; R (or Reject) rejects it for
good; Accept all / Reject all act on every suggestion shown. "Order: most useful" makes
Next/Previous follow labeling/ranking.py's usefulness (Next skips the images already seen here).

The page holds no edit logic: each browser event becomes one call on the page's
`app.annotate.editor.Editor`, and the `Update` it returns says what to redraw
(app/ui/annotate_draw.py draws it). Every edit is written to SQLite at once with the version
the editor last saw; a stale one (another browser changed the box) shows a notice, and the
editor has already taken the newest boxes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser

from app.annotate.editor import MODES, TOOLS, Dirty, Editor, Update
from app.ui import annotate_draw as draw
from app.ui import annotate_history, annotate_view
from app.ui import scene as sn
from app.ui.notify import guarded, notify
from app.ui.render import hex_to_rgb
from app.ui.state import AppState, ClientState
from labeling.errors import NotFound
from labeling.records import OCCLUSION_LEVELS

PLANE_FOV = sn.PLANE_FOV
SPLITS = ("any", "train", "val", "test")


def image_filters(values: dict) -> dict:
    """The filter widgets' values -> the store's image filters ("any" and unchecked: none)."""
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


@dataclass
class AnnotateHandles:
    """The Annotate tab's widgets of one browser."""

    info: viser.GuiMarkdownHandle
    split: viser.GuiDropdownHandle
    class_filter: viser.GuiDropdownHandle
    unlabeled: viser.GuiCheckboxHandle
    needs_review: viser.GuiCheckboxHandle
    skip_taken: viser.GuiCheckboxHandle
    nav: viser.GuiButtonGroupHandle
    image_id: viser.GuiTextHandle
    matching: viser.GuiMarkdownHandle
    mode: viser.GuiDropdownHandle
    tool: viser.GuiButtonGroupHandle
    box_class: viser.GuiDropdownHandle
    occlusion: viser.GuiDropdownHandle
    box_list: viser.GuiDropdownHandle
    info_boxes: viser.GuiMarkdownHandle
    delete: viser.GuiButtonHandle
    history: viser.GuiButtonGroupHandle
    depth_on: viser.GuiCheckboxHandle
    show: viser.GuiButtonHandle
    show_masks: viser.GuiCheckboxHandle
    propose: viser.GuiButtonHandle
    proposal: viser.GuiButtonGroupHandle
    polygon: viser.GuiButtonGroupHandle
    mask_info: viser.GuiMarkdownHandle
    order: viser.GuiDropdownHandle
    suggest: viser.GuiButtonHandle
    threshold: viser.GuiSliderHandle
    accept: viser.GuiButtonGroupHandle
    reject: viser.GuiButtonGroupHandle
    suggest_info: viser.GuiMarkdownHandle
    view: viser.GuiButtonGroupHandle


ORDERS = ("file", "most useful")
VIEWS = ("Zoom in", "Zoom out")  # "Show image" (F) fits it again


@dataclass
class AnnotatePage:
    """One browser's Annotate tab: its editor, its widgets and its scene nodes."""

    client: viser.ClientHandle
    app: AppState
    cs: ClientState
    editor: Editor
    gui: AnnotateHandles | None = None
    plane: Any = None  # scene FrameHandle the picture hangs under: it takes the pointer events
    image: Any = None  # scene ImageHandle of the picture
    depth: Any = None  # scene ImageHandle of the depth overlay
    class_colours: dict[str, tuple[int, int, int]] = field(default_factory=dict)
    rgb: np.ndarray | None = None  # the current picture, unmodified
    stixel_view: bool = False  # the picture on screen carries the stixel marks
    mask_fill: Any = None  # scene ImageHandle of the translucent mask fills
    mask_sig: tuple | None = None  # what the fills on screen show
    last_timing: dict = field(default_factory=dict)
    suggest_fill: Any = None  # scene ImageHandle of the suggestions' translucent fills
    suggest_sig: tuple | None = None
    label_handles: dict[int, Any] = field(default_factory=dict)  # class labels on the picture
    label_texts: list[str] = field(default_factory=list)
    label_pos: list[tuple[float, float]] = field(default_factory=list)
    history_md: Any = None  # the "History & claims" folder's text (app/ui/annotate_history.py)
    zoom_set: tuple | None = None  # the last zoom asked: (look_at, distance, camera stamp)

    @property
    def lock(self) -> Any:
        return self.editor.lock

    # ---- applying editor results ----------------------------------------------------------
    def apply(self, up: Update) -> Update:
        """Draw what an editor call changed and show its notice or conflict."""
        with self.editor.lock:
            if up.dirty & Dirty.IMAGE:
                self._draw_image()
            elif up.dirty:
                with self.client.atomic():  # one batch, sent now: what the operator waits on
                    self._draw_edit(up)
                self.client.flush()
            if up.dirty & (Dirty.IMAGE | Dirty.BOXES):
                annotate_history.refresh(self)  # after: the boxes do not wait on the history
        if up.conflict:
            notify(self.client, "Conflict: someone else changed this first",
                   f"{up.conflict} Reloaded.", "orange")
        elif up.notice:
            notify(self.client, up.notice[0], up.notice[1], "gray", 3.0)
        return up

    def _draw_edit(self, up: Update) -> None:
        """Redraw the layers an edit changed (the picture itself is unchanged)."""
        if up.dirty & (Dirty.BOXES | Dirty.SELECTION):
            draw.boxes(self)
        else:
            if up.dirty & Dirty.SUGGESTIONS:
                draw.suggestions(self)
            if up.dirty & Dirty.CLASS:
                draw.controls(self)
        if up.dirty & Dirty.PENDING:
            draw.pending(self)
            if not up.dirty & (Dirty.BOXES | Dirty.SELECTION):
                draw.polygon(self)  # the mask tool's (draw.boxes drew it otherwise)
        if up.dirty & Dirty.STIXELS:
            draw.stixels(self)

    def _draw_image(self) -> None:
        """Send the picture and its boxes to this client: the timed path of `bench livemap`."""
        t0 = time.perf_counter()
        ed = self.editor
        meta = self.app.store.images.get(ed.image_id)
        self.rgb = self.app.store.images.load_rgb(ed.image_id)
        self.stixel_view = False
        t1 = time.perf_counter()
        g = self.gui
        with self.client.atomic():
            draw.ensure_plane(self, self.rgb)
            draw.boxes(self)
            draw.pending(self)
            if g.depth_on.value:
                self.show_depth()
            elif self.depth is not None:
                self.depth.visible = False
            draw.stixels(self)
            g.info.content = (f"**Image {ed.image_id}** ({meta.get('split', '?')}, "
                              f"{ed.width}x{ed.height}) {meta.get('name') or ''}  \n"
                              f"{len(ed.boxes)} boxes")
            g.image_id.value = str(ed.image_id)
        self.client.flush()
        self.last_timing = {"load_ms": (t1 - t0) * 1e3,
                            "total_ms": (time.perf_counter() - t0) * 1e3}
        self.focus()

    # ---- what the controls and tests call ---------------------------------------------------
    def filters(self) -> dict:
        g = self.gui
        f = image_filters({"split": g.split.value, "class_name": g.class_filter.value,
                           "unlabeled": g.unlabeled.value,
                           "needs_review": g.needs_review.value})
        if g.skip_taken.value:  # Next and the count leave other operators' batches alone
            f["free_for"] = self.cs.author
        return f

    def go(self, direction: int) -> Update:
        order = "useful" if self.gui.order.value == "most useful" else "id"
        return self.apply(self.editor.step(direction, order=order, **self.filters()))

    def suggest(self) -> Update:
        return self.apply(self.editor.suggest(self.gui.threshold.value))

    def enter(self) -> Update:
        """Enter: accept the selected suggestion, else close the polygon / accept the mask."""
        ed = self.editor
        return self.apply(ed.accept_suggestion() if ed.selected_suggestion() is not None
                          else ed.close_polygon())

    def show_image(self, image_id: int) -> Update:
        return self.apply(self.editor.open(image_id))

    def reload(self) -> Update:
        return self.apply(self.editor.reload())

    def sync_boxes(self) -> bool:
        """Take other operators' edits of this image into the page (see Editor.sync)."""
        with self.editor.lock:
            return bool(self.apply(self.editor.sync()).dirty)

    def select(self, box_id: int | None) -> Update:
        return self.apply(self.editor.select(box_id))

    def change_box(self, box_id: int, **changes: Any) -> Update:
        return self.apply(self.editor.change_box(box_id, **changes))

    def delete_selected(self) -> Update:
        return self.apply(self.editor.delete_selected())

    def undo(self) -> Update:
        return self.apply(self.editor.undo())

    def redo(self) -> Update:
        return self.apply(self.editor.redo())

    def focus(self, force: bool = False) -> None:
        """Frame the whole picture head-on (if the camera looks elsewhere, or `force`)."""
        annotate_view.fit(self, force)

    def zoom(self, factor: float) -> None:
        """Zoom toward the selected box (or the view's centre); see annotate_view.zoom."""
        annotate_view.zoom(self, factor)

    def show_depth(self) -> None:
        depth = self.app.store.images.load_depth(self.editor.image_id)
        if depth is None:
            if self.depth is not None:
                self.depth.visible = False
            notify(self.client, "No depth", "This image has no depth frame.", "gray", 3.0)
            return
        self.depth = draw.depth_plane(self, depth)  # under the plane: its clicks are the plane's

    # ---- pointer events -------------------------------------------------------------------
    def _wire_pointer(self, node: Any) -> None:
        node.on_click(self._on_click)
        node.on_click(modifier="shift")(self._on_shift_click)
        node.on_drag("left")(self._on_drag)

    def _pixel(self, event: Any) -> tuple[float, float] | None:
        ed = self.editor
        if ed.image_id is None:
            return None
        return sn.ray_to_pixel(sn.ANNOTATE_ORIGIN, ed.width, ed.height, event.ray_origin,
                               event.ray_direction)

    async def _on_click(self, event: Any) -> None:
        self._click(event, False)

    async def _on_shift_click(self, event: Any) -> None:
        self._click(event, True)

    def _click(self, event: Any, shift: bool) -> None:
        @guarded(self.client, on_conflict=self.reload)
        def run() -> None:
            p = self._pixel(event)
            if p is not None:
                self.apply(self.editor.click(p[0], p[1], shift))

        run()

    async def _on_drag(self, event: Any) -> None:
        """Drag phases in order (async): new box in Draw, corner/whole-box move in Select."""

        @guarded(self.client, on_conflict=self.reload)
        def run() -> None:
            ed = self.editor
            if ed.image_id is None:
                return
            w, h = ed.width, ed.height
            end = sn.world_to_pixel(sn.ANNOTATE_ORIGIN, w, h, event.end_position)
            if event.phase == "start":
                start = sn.world_to_pixel(sn.ANNOTATE_ORIGIN, w, h, event.start_position)
                self.apply(ed.drag_start(*start) | ed.drag_move(*end))
            elif event.phase == "update":
                self.apply(ed.drag_move(*end))
            elif event.phase == "end":
                self.apply(ed.drag_end(*end))

        run()


def sync_all(app: AppState) -> None:
    """Every open Annotate page takes the store's newest boxes of its image: called by the
    server's refresh loop, so one operator's move or delete reaches every other page."""
    with app.lock:
        pages = [cs.pages.annotate for cs in app.clients.values()]
    for page in pages:
        if page is not None:
            guarded(page.client, on_conflict=page.reload)(page.sync_boxes)()


def build(client: viser.ClientHandle, app: AppState, cs: ClientState) -> AnnotatePage:
    """Build the Annotate tab's controls for one browser and show the first image."""
    classes = app.store.classes.all()
    editor = Editor(app.store, author=lambda: cs.author, class_names=[c["name"] for c in classes])
    page = AnnotatePage(client=client, app=app, cs=cs, editor=editor)
    page.class_colours = {c["name"]: hex_to_rgb(c.get("colour"), i) for i, c in enumerate(classes)}
    names = editor.class_names or ["(no classes)"]
    gui = client.gui
    info = gui.add_markdown("No image yet.")
    with gui.add_folder("Images"):
        split = gui.add_dropdown("Split", SPLITS, initial_value="any")
        class_filter = gui.add_dropdown("Has class", ["any"] + editor.class_names,
                                        initial_value="any")
        unlabeled = gui.add_checkbox("Unlabeled only", False)
        needs_review = gui.add_checkbox("Needs review only", False)
        skip_taken = gui.add_checkbox("Skip others' claims", True,
                                      hint="Leave images another operator claimed to them")
        order = gui.add_dropdown("Order", ORDERS, initial_value="file",
                                 hint="most useful: by the model's latest pre-annotate run")
        nav = gui.add_button_group("Go", ("Previous", "Next"))
        # text, not a number field: a whole-number field rounds "2.7" to 2 in the browser, and
        # the id is checked here instead (the page commits it on Enter or when it loses focus)
        image_id = gui.add_text("Image id", "", hint="Type an image id, then Enter")
        matching = gui.add_markdown("")
    with gui.add_folder("Boxes"):
        mode = gui.add_dropdown("Mode", MODES, initial_value=editor.mode)
        tool = gui.add_button_group("Tool", TOOLS)
        tool.value = editor.tool
        box_class = gui.add_dropdown("Class", names, initial_value=names[0])
        occlusion = gui.add_dropdown("Occlusion", OCCLUSION_LEVELS, initial_value="unknown",
                                     hint="Of the selected box")
        box_list = gui.add_dropdown("Box", ["(none)"], initial_value="(none)")
        info_boxes = gui.add_markdown("0 boxes")
        delete = gui.add_button("Delete box", icon=viser.Icon.TRASH, color="red")
        history = gui.add_button_group("History", ("Undo", "Redo"))
        view = gui.add_button_group("View", VIEWS)
        depth_on = gui.add_checkbox("Depth overlay", False)
        show = gui.add_button("Show image", icon=viser.Icon.PHOTO)
    with gui.add_folder("Masks"):
        show_masks = gui.add_checkbox("Show masks", True, hint="Key M")
        propose = gui.add_button("Propose mask", icon=viser.Icon.WAND,
                                 hint="A mask for the selected box: the model's, else GrabCut's")
        proposal = gui.add_button_group("Proposal", ("Accept", "Discard"))
        polygon = gui.add_button_group("Polygon", ("Close polygon", "Delete vertex",
                                                   "Remove mask"))
        mask_info = gui.add_markdown("")
    with gui.add_folder("Suggestions"):
        suggest = gui.add_button("Suggest (G)", icon=viser.Icon.SPARKLES,
                                 hint="The active detector's boxes on this image")
        threshold = gui.add_slider("Min score", 0.0, 1.0, 0.05, editor.threshold)
        accept = gui.add_button_group("Accept", ("Accept", "Accept all"))
        reject = gui.add_button_group("Reject", ("Reject", "Reject all"))
        suggest_info = gui.add_markdown("")
    page.history_md = annotate_history.build(page)
    g = page.gui = AnnotateHandles(
        info=info, split=split, class_filter=class_filter, unlabeled=unlabeled,
        needs_review=needs_review, skip_taken=skip_taken, nav=nav, image_id=image_id, matching=matching, mode=mode,
        tool=tool, box_class=box_class, occlusion=occlusion, box_list=box_list,
        info_boxes=info_boxes, delete=delete, history=history, depth_on=depth_on, show=show,
        show_masks=show_masks, propose=propose, proposal=proposal, polygon=polygon,
        mask_info=mask_info, order=order, suggest=suggest, threshold=threshold, accept=accept,
        reject=reject, suggest_info=suggest_info, view=view)
    _wire(page, g)
    _hotkeys(page)
    guarded(client)(_count_matching)(page)
    guarded(client)(page.go)(+1)
    return page


def _count_matching(page: AnnotatePage) -> None:
    n = page.app.store.images.count(**page.filters())
    page.gui.matching.content = f"{n} images match the filters"


def _wire(page: AnnotatePage, g: AnnotateHandles) -> None:
    """Each control's event -> one editor call (or a page action), its Update drawn."""
    client, ed = page.client, page.editor
    edit = guarded(client, on_conflict=page.reload)  # an edit: a conflict reloads the page
    plain = guarded(client)

    @g.nav.on_click
    @edit
    def _(event) -> None:
        page.go(+1 if event.target.value == "Next" else -1)

    for handle in (g.split, g.class_filter, g.unlabeled, g.needs_review, g.skip_taken):
        handle.on_update(plain(lambda _e: _count_matching(page)))

    @g.image_id.on_update
    @plain
    def _(_e) -> None:
        text = g.image_id.value.strip()
        current = ed.image_id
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
        g.image_id.value = "" if current is None else str(current)

    g.tool.on_click(plain(lambda event: page.apply(ed.set_tool(event.target.value))))
    g.mode.on_update(plain(lambda _e: page.apply(ed.set_mode(g.mode.value))))
    g.box_class.on_update(edit(lambda _e: page.apply(ed.set_class(g.box_class.value))))

    @g.occlusion.on_update
    @edit
    def _(_e) -> None:
        sel = ed.selected_box()
        if sel is not None and sel.get("occlusion") != g.occlusion.value:
            page.apply(ed.set_occlusion(g.occlusion.value))

    @g.box_list.on_update
    @plain
    def _(_e) -> None:
        v = g.box_list.value
        box_id = None if v == "(none)" else int(v.split(":")[0])
        if box_id != ed.selected:
            page.select(box_id)

    g.delete.on_click(edit(lambda _e: page.delete_selected()))
    g.history.on_click(edit(lambda event: page.undo() if event.target.value == "Undo"
                            else page.redo()))

    @g.depth_on.on_update
    @plain
    def _(_e) -> None:
        if ed.image_id is None:
            return
        if g.depth_on.value:
            page.show_depth()
        elif page.depth is not None:
            page.depth.visible = False

    g.show.on_click(plain(lambda _e: page.focus(force=True)))
    g.view.on_click(plain(lambda event: page.zoom(
        annotate_view.ZOOM_STEP if event.target.value == "Zoom in" else 1.0 / annotate_view.ZOOM_STEP)))
    g.show_masks.on_update(plain(lambda _e: draw.masks(page)))
    g.propose.on_click(edit(lambda _e: page.apply(ed.propose_mask())))
    g.proposal.on_click(edit(lambda event: page.apply(
        ed.accept_proposal() if event.target.value == "Accept" else ed.discard())))
    g.suggest.on_click(edit(lambda _e: page.suggest()))
    g.threshold.on_update(plain(lambda _e: page.apply(ed.set_threshold(g.threshold.value))))
    g.accept.on_click(edit(lambda event: page.apply(
        ed.accept_suggestion() if event.target.value == "Accept" else ed.accept_all())))
    g.reject.on_click(edit(lambda event: page.apply(
        ed.reject_suggestion() if event.target.value == "Reject" else ed.reject_all())))
    polygon_actions = {"Close polygon": ed.close_polygon, "Delete vertex": ed.delete_vertex,
                       "Remove mask": ed.clear_mask}
    g.polygon.on_click(edit(lambda event: page.apply(polygon_actions[event.target.value]())))


def _hotkeys(page: AnnotatePage) -> None:
    """Number keys pick a class; N/P move through images; Delete; Ctrl+Z / Ctrl+Y; G suggests,
    Enter accepts the selected suggestion and R rejects it; for masks Enter (close the polygon /
    accept the proposal), Escape (drop them), Backspace (delete a vertex), M (show or hide
    masks). Not the
    arrow keys, and not W/A/S/D/Q/E: viser's camera controls move the camera while those are
    held, so "next image" on D also slid the image sideways (a browser test found both).
    Ctrl+K opens the palette listing every command."""
    gui = page.client.gui
    ed = page.editor

    def command(label: str, key: str, fn, modifier: str | None = None) -> None:
        try:
            cmd = gui.add_command(label, hotkey=key, modifier=modifier)
        except Exception:  # noqa: BLE001 - the command palette is experimental in viser 1.1
            return
        cmd.on_trigger(guarded(page.client, on_conflict=page.reload)(lambda _e: fn()))

    for i, name in enumerate(ed.class_names[:9]):
        command(f"Class: {name}", str(i + 1), lambda i=i: page.apply(ed.set_class_index(i)))
    command("Next image (N)", "N", lambda: page.go(+1))
    command("Previous image (P)", "P", lambda: page.go(-1))
    command("Delete selected box", "delete", page.delete_selected)
    command("Undo", "Z", page.undo, modifier="cmd/ctrl")
    command("Redo", "Y", page.redo, modifier="cmd/ctrl")
    command("Accept suggestion / close polygon / accept proposed mask", "enter", page.enter)
    command("Suggest: the model's boxes (G)", "G", page.suggest)
    command("Reject the selected suggestion (R)", "R", lambda: page.apply(ed.reject_suggestion()))
    command("Discard polygon or proposed mask", "escape", lambda: page.apply(ed.discard()))
    command("Delete vertex", "backspace", lambda: page.apply(ed.delete_vertex()))

    def toggle_masks() -> None:
        page.gui.show_masks.value = not page.gui.show_masks.value

    command("Show or hide masks (M)", "M", toggle_masks)
    command("Zoom in (I)", "I", lambda: page.zoom(annotate_view.ZOOM_STEP))
    command("Zoom out (O)", "O", lambda: page.zoom(1.0 / annotate_view.ZOOM_STEP))
    command("Show the whole image (F)", "F", lambda: page.focus(force=True))
