"""Drawing the Annotate page's state: the picture plane, the boxes and the selection as line
segments, the rubber band, the stixel marks (drawn into the picture), the depth overlay, the
masks (translucent class-coloured fills as one RGBA picture just over the image, sent only when
they change, and their outlines), the mask tool's polygon and vertex handles (line segments,
redrawn alone during a vertex drag), the model's suggestions (dashed outlines over a faint
translucent fill, the selected one thicker in magenta, each labelled with its class and score),
the boxes' class labels, and the controls that mirror the editor (tool, class, occlusion, box
list, suggestion count). Each function reads the page's editor and writes scene nodes or widget
values; none of them changes the editor."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from app.annotate.editor import STRIPE
from app.annotate.polygon import points
from app.ui import scene as sn
from app.ui.render import box_segments, depth_colormap, draw_stixels, stripe_overlay
from labeling.masks import to_bitmap

if TYPE_CHECKING:
    from app.ui.annotate import AnnotatePage

SELECTED_COLOUR = (255, 255, 255)
PENDING_COLOUR = (255, 255, 0)
STIXEL_COLOUR = (255, 40, 40)
MODEL_STIXEL_COLOUR = (40, 160, 255)
MASK_ALPHA = 110  # of 255: the fill's opacity
DRAFT_COLOUR = (255, 255, 0)
PROPOSAL_COLOUR = (0, 230, 255)
ACTIVE_VERTEX_COLOUR = (255, 60, 60)
HANDLE_PX = 3.5  # half the side of a vertex handle, image pixels
SUGGEST_ALPHA = 70  # of 255: a suggestion's fill
SUGGEST_SELECTED_COLOUR = (255, 0, 255)
DASH_PX, GAP_PX = 9.0, 6.0  # a suggestion's outline: dashes and gaps, image pixels


def hide_lines(scene: Any, name: str) -> None:
    """An empty, hidden line node: keeps the name alive so later updates replace it."""
    scene.add_line_segments(name, np.zeros((1, 2, 3), np.float32), np.zeros((1, 2, 3), np.uint8),
                            thickness=0.01, thickness_units="screen", visible=False)


def ensure_plane(page: AnnotatePage, rgb: np.ndarray) -> None:
    """The picture on its plane: the same node with new pixels when the size is unchanged
    (one update message), else a new node wired to the page's pointer handlers."""
    h, w = rgb.shape[:2]
    rw, rh = w * sn.PX, h * sn.PX
    if page.image is not None and (page.image.render_width, page.image.render_height) == (rw, rh):
        page.image.image = rgb
        return
    if page.plane is None:  # the pointer-handling parent (app/ui/scene.py), once per page
        page.plane = page.client.scene.add_frame(sn.ANNOTATE_PLANE, show_axes=False)
        page._wire_pointer(page.plane)
    page.image = page.client.scene.add_image(
        sn.ANNOTATE_IMAGE, rgb, rw, rh, format="jpeg", jpeg_quality=90,
        wxyz=sn.PLANE_WXYZ, position=tuple(sn.ANNOTATE_ORIGIN),
        cast_shadow=False, receive_shadow=False,
    )


def depth_plane(page: AnnotatePage, depth: np.ndarray) -> Any:
    """The depth frame as a half-transparent colour map just in front of the picture."""
    col = depth_colormap(depth)
    rgba = np.concatenate([col, np.full(col.shape[:2] + (1,), 150, np.uint8)], axis=2)
    w, h = page.editor.width, page.editor.height
    return page.client.scene.add_image(
        sn.ANNOTATE_DEPTH, rgba, w * sn.PX, h * sn.PX, format="png",
        wxyz=sn.PLANE_WXYZ, position=tuple(sn.ANNOTATE_ORIGIN - np.array([0, 0.001, 0])),
        cast_shadow=False, receive_shadow=False,
    )


def boxes(page: AnnotatePage) -> None:
    """Every box in its class colour, the selected one outlined on top, then the controls."""
    ed = page.editor
    coords = [[b["x1"], b["y1"], b["x2"], b["y2"]] for b in ed.boxes]
    cols = [page.class_colours.get(b["class_name"], (255, 255, 255)) for b in ed.boxes]
    segs, col = box_segments(sn.ANNOTATE_ORIGIN, ed.width, ed.height, coords, cols)
    scene = page.client.scene
    if len(segs):
        scene.add_line_segments(sn.ANNOTATE_BOXES, segs, col, thickness=2.5,
                                thickness_units="screen")
    else:
        hide_lines(scene, sn.ANNOTATE_BOXES)
    sel = ed.selected_box()
    if sel is not None:
        s, c = box_segments(sn.ANNOTATE_ORIGIN, ed.width, ed.height,
                            [[sel["x1"], sel["y1"], sel["x2"], sel["y2"]]], [SELECTED_COLOUR],
                            lift=0.004)
        scene.add_line_segments(sn.ANNOTATE_SELECTED, s, c, thickness=5.0,
                                thickness_units="screen")
    else:
        hide_lines(scene, sn.ANNOTATE_SELECTED)
    masks(page)
    polygon(page)
    suggestions(page)
    controls(page)


def controls(page: AnnotatePage) -> None:
    """The widgets that mirror the editor: box list and count, class, the selection's
    occlusion. Values are only set when they differ (a set runs the widget's callback)."""
    ed, g = page.editor, page.gui
    sel = ed.selected_box()
    opts = ["(none)"] + [f"{b['id']}: {b['class_name']}" for b in ed.boxes]
    if list(g.box_list.options) != opts:
        g.box_list.options = opts
    want = f"{sel['id']}: {sel['class_name']}" if sel else "(none)"
    if g.tool.value != ed.tool:
        g.tool.value = ed.tool
    if g.box_list.value != want:
        g.box_list.value = want
    text = f"Tool: **{ed.tool}** · {len(ed.boxes)} boxes" + (
        f" · selected {sel['id']} ({sel['class_name']})" if sel else "")
    if g.info_boxes.content != text:
        g.info_boxes.content = text
    if ed.draw_class in ed.class_names and g.box_class.value != ed.draw_class:
        g.box_class.value = ed.draw_class
    if sel is not None and sel.get("occlusion") and g.occlusion.value != sel["occlusion"]:
        g.occlusion.value = sel["occlusion"]


def pending(page: AnnotatePage) -> None:
    """The rubber band of a two-click box or a drag, or nothing."""
    ed = page.editor
    rect = ed.pending()
    scene = page.client.scene
    if rect is None:
        hide_lines(scene, sn.ANNOTATE_PENDING)
        return
    s, c = box_segments(sn.ANNOTATE_ORIGIN, ed.width, ed.height, [list(rect)],
                        [PENDING_COLOUR], lift=0.005)
    scene.add_line_segments(sn.ANNOTATE_PENDING, s, c, thickness=2.0, thickness_units="screen")


def stixels(page: AnnotatePage) -> None:
    """Stixel mode draws guides and rows INTO the picture: scene lines over the plane would
    catch the clicks that set the rows. Out of stixel mode the plain picture comes back."""
    ed = page.editor
    if page.image is None or page.rgb is None:
        return
    if ed.mode != "Stixels" or ed.width <= 0:
        if page.stixel_view:
            page.image.image = page.rgb
            page.stixel_view = False
        return
    img = stripe_overlay(page.rgb, STRIPE)
    img = draw_stixels(img, ed.model_stixels, STRIPE, MODEL_STIXEL_COLOUR)
    img = draw_stixels(img, ed.stixels, STRIPE, STIXEL_COLOUR)
    page.image.image = img
    page.stixel_view = True


def ring_segments(width: int, height: int, rings, colour: tuple[int, int, int],
                  closed: bool = True, lift: float = 0.003) -> tuple[np.ndarray, np.ndarray]:
    """Polygon rings (flat pixel lists) -> line segments on the image plane, one colour."""
    starts, ends = [], []
    for ring in rings:
        pts = points(ring)
        pairs = list(zip(pts, pts[1:] + pts[:1], strict=True)) if closed else \
            list(zip(pts[:-1], pts[1:], strict=True))
        for a, b in pairs:
            starts.append(a)
            ends.append(b)
    if not starts:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    s0, s1 = np.asarray(starts, float), np.asarray(ends, float)
    p0 = sn.pixel_to_world(sn.ANNOTATE_ORIGIN, width, height, s0[:, 0], s0[:, 1])
    p1 = sn.pixel_to_world(sn.ANNOTATE_ORIGIN, width, height, s1[:, 0], s1[:, 1])
    segs = np.stack([p0, p1], axis=1)
    segs[..., 1] -= lift  # towards the camera, over the picture and the fills
    col = np.broadcast_to(np.asarray(colour, np.uint8), segs.shape).copy()
    return segs.astype(np.float32), col


def masks(page: AnnotatePage) -> None:
    """Every box's mask as a translucent fill in its class colour with an outline, or nothing
    when "Show masks" is off. The fill picture is only sent when the masks shown change."""
    ed, scene = page.editor, page.client.scene
    shown = bool(page.gui.show_masks.value) if page.gui is not None else True
    masked = [b for b in ed.boxes if b.get("mask")] if shown else []
    sig = (ed.image_id, ed.width, ed.height,
           tuple((b["id"], b["version"], b["class_name"]) for b in masked))
    if not masked:
        if page.mask_fill is not None:
            page.mask_fill.visible = False
        hide_lines(scene, sn.ANNOTATE_MASK_LINES)
        page.mask_sig = sig
        return
    w, h = ed.width, ed.height
    segs, cols = [], []
    for b in masked:
        colour = page.class_colours.get(b["class_name"], (255, 255, 255))
        rings = b["mask"].get("polygons") or []
        s, c = ring_segments(w, h, rings, colour, lift=0.0025)
        segs.append(s)
        cols.append(c)
    scene.add_line_segments(sn.ANNOTATE_MASK_LINES, np.concatenate(segs), np.concatenate(cols),
                            thickness=1.5, thickness_units="screen")
    if sig == page.mask_sig and page.mask_fill is not None:
        page.mask_fill.visible = True
        return
    rgba = np.zeros((h, w, 4), np.uint8)
    for b in masked:
        bm = to_bitmap(b["mask"], h, w)
        rgba[bm, :3] = page.class_colours.get(b["class_name"], (255, 255, 255))
        rgba[bm, 3] = MASK_ALPHA
    page.mask_fill = scene.add_image(
        sn.ANNOTATE_MASKS, rgba, w * sn.PX, h * sn.PX, format="png", wxyz=sn.PLANE_WXYZ,
        position=tuple(sn.ANNOTATE_ORIGIN - np.array([0, 0.0015, 0])),
        cast_shadow=False, receive_shadow=False)
    page.mask_sig = sig


def polygon(page: AnnotatePage) -> None:
    """The mask tool: the draft polygon (open, yellow), the polygon being edited (the
    selection's in the Polygon tool, white; a proposal, cyan) with its vertex handles (the
    active one red), and the sentence saying what the keys do now."""
    ed, scene = page.editor, page.client.scene
    view = ed.polygon_view()
    w, h = ed.width, ed.height
    segs, cols, handles, hcols = [], [], [], []
    if view.draft:
        flat = [c for p in view.draft for c in p]
        s, c = ring_segments(w, h, [flat], DRAFT_COLOUR, closed=False, lift=0.005)
        segs.append(s)
        cols.append(c)
        handles += [(u, v, HANDLE_PX) for u, v in view.draft]
        hcols += [DRAFT_COLOUR] * len(view.draft)
    editing = view.proposal is not None or (ed.tool == "Polygon" and bool(view.rings))
    if editing:
        colour = PROPOSAL_COLOUR if view.proposal is not None else SELECTED_COLOUR
        s, c = ring_segments(w, h, view.rings, colour, lift=0.005)
        segs.append(s)
        cols.append(c)
        for ri, ring in enumerate(view.rings):
            for vi, (u, v) in enumerate(points(ring)):
                active = view.vertex == (ri, vi)
                handles.append((u, v, HANDLE_PX * (1.6 if active else 1.0)))
                hcols.append(ACTIVE_VERTEX_COLOUR if active else colour)
    if segs:
        scene.add_line_segments(sn.ANNOTATE_POLYGON, np.concatenate(segs), np.concatenate(cols),
                                thickness=2.0, thickness_units="screen")
    else:
        hide_lines(scene, sn.ANNOTATE_POLYGON)
    if handles:
        s, c = box_segments(sn.ANNOTATE_ORIGIN, w, h,
                            [[u - r, v - r, u + r, v + r] for u, v, r in handles], hcols,
                            lift=0.006)
        scene.add_line_segments(sn.ANNOTATE_VERTICES, s, c, thickness=3.0,
                                thickness_units="screen")
    else:
        hide_lines(scene, sn.ANNOTATE_VERTICES)
    if page.gui is not None:
        text = _mask_help(ed, view, editing)
        if page.gui.mask_info.content != text:
            page.gui.mask_info.content = text


def _mask_help(ed, view, editing: bool) -> str:
    if view.draft:
        return (f"Polygon: {len(view.draft)} vertices. Click the first vertex or press Enter "
                "to close it; Backspace takes back the last; Escape drops it.")
    if view.proposal is not None:
        return (f"Proposed mask ({view.proposal.source}) for box {view.proposal.box_id}: edit "
                "its vertices, then Accept (Enter) or Discard (Escape).")
    if editing:
        return ("Drag a vertex to move it, click an edge to add one, shift-click or Backspace "
                "deletes the active one.")
    if ed.tool == "Polygon":
        return "Click the vertices of a polygon: it becomes a new box's mask (or the selected "\
               "box's, if it has none)."
    return ""


def dashed_segments(width: int, height: int, rects, colours, lift: float = 0.0045
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Rectangles (x1, y1, x2, y2 pixels) -> dashed outlines as line segments, one colour
    each."""
    starts, ends, cols = [], [], []
    for (x1, y1, x2, y2), colour in zip(rects, colours, strict=True):
        for (a, b) in (((x1, y1), (x2, y1)), ((x2, y1), (x2, y2)), ((x2, y2), (x1, y2)),
                       ((x1, y2), (x1, y1))):
            length = float(np.hypot(b[0] - a[0], b[1] - a[1]))
            t = 0.0
            while t < length:
                t1 = min(t + DASH_PX, length)
                for tt, out in ((t, starts), (t1, ends)):
                    f = tt / length if length else 0.0
                    out.append((a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])))
                cols.append(colour)
                t = t1 + GAP_PX
    if not starts:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    s0, s1 = np.asarray(starts, float), np.asarray(ends, float)
    p0 = sn.pixel_to_world(sn.ANNOTATE_ORIGIN, width, height, s0[:, 0], s0[:, 1])
    p1 = sn.pixel_to_world(sn.ANNOTATE_ORIGIN, width, height, s1[:, 0], s1[:, 1])
    segs = np.stack([p0, p1], axis=1)
    segs[..., 1] -= lift
    c = np.asarray(cols, np.uint8)[:, None, :].repeat(2, axis=1)
    return segs.astype(np.float32), c


def suggestions(page: AnnotatePage) -> None:
    """The visible suggestions: dashed outlines in their class colour over a translucent fill
    (their mask, else their box), the selected one's outline thicker in magenta; then the
    labels (boxes' classes, suggestions' class and score) and the suggestion line."""
    ed, scene = page.editor, page.client.scene
    shown = ed.visible_suggestions()
    w, h = ed.width, ed.height
    if shown:
        rects = [[s["x1"], s["y1"], s["x2"], s["y2"]] for s in shown]
        cols = [page.class_colours.get(s["class_name"], (255, 255, 255)) for s in shown]
        segs, c = dashed_segments(w, h, rects, cols)
        scene.add_line_segments(sn.ANNOTATE_SUGGESTIONS, segs, c, thickness=2.5,
                                thickness_units="screen")
    else:
        hide_lines(scene, sn.ANNOTATE_SUGGESTIONS)
    sel = ed.selected_suggestion()
    if sel is not None:
        segs, c = dashed_segments(w, h, [[sel["x1"], sel["y1"], sel["x2"], sel["y2"]]],
                                  [SUGGEST_SELECTED_COLOUR], lift=0.0055)
        scene.add_line_segments(sn.ANNOTATE_SUGGESTION_SELECTED, segs, c, thickness=5.0,
                                thickness_units="screen")
    else:
        hide_lines(scene, sn.ANNOTATE_SUGGESTION_SELECTED)
    _suggestion_fill(page, shown)
    labels(page, shown)
    if page.gui is not None:
        n, hidden = len(shown), len(ed.suggestions) - len(shown)
        text = "" if not ed.suggestions else (
            f"{n} suggestions of model {ed.suggest_model} at score >= {ed.threshold:.2f}"
            + (f" ({hidden} below)" if hidden else "")
            + (f"  \nSelected: {sel['class_name']} {sel['score'] or 0:.2f}: Enter accepts, "
               "R rejects, drag to edit" if sel is not None else
               "  \nClick one (Select tool), then Enter accepts, R rejects"))
        if page.gui.suggest_info.content != text:
            page.gui.suggest_info.content = text


def _suggestion_fill(page: AnnotatePage, shown: list[dict]) -> None:
    ed, scene = page.editor, page.client.scene
    sig = (ed.image_id, ed.width, ed.height,
           tuple((s["id"], s["class_name"], s["x1"], s["y1"], s["x2"], s["y2"]) for s in shown))
    if not shown:
        if page.suggest_fill is not None:
            page.suggest_fill.visible = False
        page.suggest_sig = sig
        return
    if sig == page.suggest_sig and page.suggest_fill is not None:
        page.suggest_fill.visible = True
        return
    w, h = ed.width, ed.height
    rgba = np.zeros((h, w, 4), np.uint8)
    for s in shown:
        colour = page.class_colours.get(s["class_name"], (255, 255, 255))
        if s.get("mask"):
            area = to_bitmap(s["mask"], h, w)
        else:
            area = np.zeros((h, w), bool)
            area[max(int(s["y1"]), 0):int(np.ceil(s["y2"])),
                 max(int(s["x1"]), 0):int(np.ceil(s["x2"]))] = True
        rgba[area, :3] = colour
        rgba[area, 3] = SUGGEST_ALPHA
    page.suggest_fill = scene.add_image(
        sn.ANNOTATE_SUGGESTION_FILL, rgba, w * sn.PX, h * sn.PX, format="png",
        wxyz=sn.PLANE_WXYZ, position=tuple(sn.ANNOTATE_ORIGIN - np.array([0, 0.0012, 0])),
        cast_shadow=False, receive_shadow=False)
    page.suggest_sig = sig


def labels(page: AnnotatePage, shown: list[dict]) -> None:
    """A label at each box's top-left corner with its class, and at each suggestion's with
    its class and score (the first sn.MAX_LABELS); labels no longer needed are removed."""
    ed, scene = page.editor, page.client.scene
    want = [(b["x1"], b["y1"], b["class_name"]) for b in ed.boxes]
    want += [(s["x1"], s["y1"], f"{s['class_name']} {s['score'] or 0:.2f}?") for s in shown]
    want = want[:sn.MAX_LABELS]
    if [t for *_, t in want] == page.label_texts and page.label_pos == [
            (u, v) for u, v, _ in want]:
        return
    sn.place_labels(scene, sn.ANNOTATE_LABELS, sn.ANNOTATE_ORIGIN, ed.width, ed.height,
                    page.label_handles, want)
    page.label_texts, page.label_pos = [t for *_, t in want], [(u, v) for u, v, _ in want]
