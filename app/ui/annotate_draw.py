"""Drawing the Annotate page's state: the picture plane, the boxes and the selection as line
segments, the rubber band, the stixel marks (drawn into the picture), the depth overlay, and
the controls that mirror the editor (class, occlusion, box list). Each function reads the
page's editor and writes scene nodes or widget values; none of them changes the editor."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from app.annotate.editor import STRIPE
from app.ui import scene as sn
from app.ui.render import box_segments, depth_colormap, draw_stixels, stripe_overlay

if TYPE_CHECKING:
    from app.ui.annotate import AnnotatePage

SELECTED_COLOUR = (255, 255, 255)
PENDING_COLOUR = (255, 255, 0)
STIXEL_COLOUR = (255, 40, 40)
MODEL_STIXEL_COLOUR = (40, 160, 255)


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
    page.image = page.client.scene.add_image(
        sn.ANNOTATE_IMAGE, rgb, rw, rh, format="jpeg", jpeg_quality=90,
        wxyz=sn.PLANE_WXYZ, position=tuple(sn.ANNOTATE_ORIGIN),
        cast_shadow=False, receive_shadow=False,
    )
    page._wire_pointer(page.image)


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
    if g.box_list.value != want:
        g.box_list.value = want
    text = f"{len(ed.boxes)} boxes" + (f" · selected {sel['id']} ({sel['class_name']})"
                                       if sel else "")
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
