"""The Annotate mask tool in a real browser: a polygon clicked with the mouse lands in SQLite
and is drawn translucent in its class colour (checked on the page's pixels), a vertex dragged,
inserted and deleted, undo, "Show masks" off and on, a reload shows the stored polygon, and a
proposed mask for a box accepted with Enter."""

from __future__ import annotations

import io

import numpy as np
import pytest

from app.ui import scene as sn
from app.ui.annotate_draw import MASK_ALPHA
from app.ui.render import hex_to_rgb
from tests.browser import (
    RunningUI,
    _camera_ready,
    open_browser,
    screen_point,
    screenshot,
    wait_until,
)

pytestmark = pytest.mark.browser

GREY = 100
SQUARE = [(200, 150), (330, 150), (330, 280), (200, 280)]


def _make_store(path):
    from labeling.store import Store

    s = Store.open(path)
    s.images.add(np.full((480, 640, 3), GREY, np.uint8), split="train", source="synthetic",
                 name="plain.png")
    img = np.full((480, 640, 3), GREY, np.uint8)
    yy, xx = np.mgrid[:480, :640]
    disc = (xx - 450) ** 2 + (yy - 240) ** 2 <= 50 ** 2
    img[disc] = (40, 40, 200)
    depth = np.where(disc, 2000, 5000).astype(np.uint16)
    s.images.add(img, split="train", source="synthetic", depth=depth, name="disc.png")
    s.boxes.add(2, s.classes.names()[0], 390, 180, 510, 300, author="seed")
    s.close()


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    db = tmp_path_factory.mktemp("ui_polygon") / "ui.db"
    _make_store(db)
    r = RunningUI(db, live=False)
    yield r
    r.stop()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    yield from open_browser(tmp_path_factory)


@pytest.fixture(scope="module")
def tab(ui, browser):
    page, cid, cs = ui.connect(browser, name="alice")
    wait_until(lambda: cs.annotate.image_id == 1, what="first image shown")
    return page, cid, cs


def _xy(ui, cid, u, v):
    return screen_point(ui.client(cid), sn.pixel_to_world(sn.ANNOTATE_ORIGIN, 640, 480, u, v))


def _click(ui, page, cid, u, v):
    page.mouse.click(*_xy(ui, cid, u, v))


def _drag(ui, page, cid, a, b, steps: int = 10):
    x0, y0 = _xy(ui, cid, *a)
    x1, y1 = _xy(ui, cid, *b)
    page.mouse.move(x0, y0)
    page.mouse.down()
    for k in range(1, steps + 1):
        page.mouse.move(x0 + (x1 - x0) * k / steps, y0 + (y1 - y0) * k / steps)
        page.wait_for_timeout(30)
    page.mouse.up()


def _patch(ui, page, cid, u, v):
    """Mean RGB of the page's pixels around image pixel (u, v), as the browser drew them."""
    from PIL import Image

    x, y = _xy(ui, cid, u, v)
    png = page.screenshot(clip={"x": x - 3, "y": y - 3, "width": 6, "height": 6})
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), float).reshape(-1, 3).mean(0)


def _colour(store, name):
    i, c = next((i, c) for i, c in enumerate(store.classes.all()) if c["name"] == name)
    return np.asarray(hex_to_rgb(c.get("colour"), i), float)


def _tinted(ui, page, cid, u, v, colour, base=GREY):
    """The page shows the translucent class colour at (u, v): near the blend of the picture
    and the colour, and moved from the picture towards the colour."""
    a = MASK_ALPHA / 255.0
    want = (1 - a) * np.full(3, float(base)) + a * colour
    got = _patch(ui, page, cid, u, v)
    return np.abs(got - want).max() < 30 and np.abs(got - base).max() > 25


def _plain(ui, page, cid, u, v, base=GREY):
    return np.abs(_patch(ui, page, cid, u, v) - base).max() < 8


def _ring(store, box_id):
    return store.boxes.get(box_id)["mask"]["polygons"][0]


def _close(a, b, tol=2.5):
    return len(a) == len(b) and all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


def test_clicked_polygon_is_stored_and_drawn_in_its_class_colour(ui, tab):
    page, cid, cs = tab
    store = ui.ui.state.store
    page.get_by_role("button", name="Show image").click()
    page.wait_for_timeout(800)
    assert _plain(ui, page, cid, 265, 215)
    page.get_by_role("button", name="Polygon", exact=True).click()
    wait_until(lambda: cs.annotate.tool == "Polygon", what="polygon tool")
    for k, (u, v) in enumerate(SQUARE):
        _click(ui, page, cid, u, v)
        wait_until(lambda k=k: len(cs.annotate.draft) == k + 1, what=f"vertex {k} placed")
    _click(ui, page, cid, *SQUARE[0])  # the first vertex closes it
    (box,) = wait_until(lambda: store.boxes.of_image(1), what="masked box saved")
    assert _close(_ring(store, box["id"]), [c for p in SQUARE for c in p])
    assert abs(box["x1"] - 200) <= 2.5 and abs(box["y2"] - 280) <= 2.5 and box["author"] == "alice"
    colour = _colour(store, box["class_name"])
    wait_until(lambda: _tinted(ui, page, cid, 265, 215, colour), what="mask drawn translucent")
    assert _plain(ui, page, cid, 450, 400)  # outside stays the picture
    screenshot(page, "annotate_polygon")


def test_drag_insert_delete_and_undo_a_vertex(ui, tab):
    page, cid, cs = tab
    store = ui.ui.state.store
    (box,) = store.boxes.of_image(1)
    colour = _colour(store, box["class_name"])
    bx, by = _ring(store, box["id"])[4:6]  # the bottom-right vertex
    assert _plain(ui, page, cid, bx + 30, by + 30)
    _drag(ui, page, cid, (bx, by), (bx + 50, by + 50))
    wait_until(lambda: abs(_ring(store, box["id"])[4] - (bx + 50)) <= 2.5, what="vertex dragged")
    row = store.boxes.get(box["id"])
    assert abs(row["x2"] - (bx + 50)) <= 2.5 and abs(row["y2"] - (by + 50)) <= 2.5  # box follows
    wait_until(lambda: _tinted(ui, page, cid, bx + 30, by + 30, colour),
               what="the dragged-out corner filled")
    n = len(_ring(store, box["id"]))
    _click(ui, page, cid, 265, 150)  # on the top edge: a vertex inserted
    wait_until(lambda: len(_ring(store, box["id"])) == n + 2, what="vertex inserted")
    assert cs.annotate.vertex == (0, 1)
    page.get_by_role("tab", name="Annotate").click()  # keys to the page, not a text field
    page.keyboard.press("Backspace")
    wait_until(lambda: len(_ring(store, box["id"])) == n, what="Backspace deleted the vertex")
    page.get_by_role("button", name="Undo").click()
    wait_until(lambda: len(_ring(store, box["id"])) == n + 2, what="undo restored it")
    page.get_by_role("button", name="Undo").click()
    page.get_by_role("button", name="Undo").click()  # and the drag
    wait_until(lambda: abs(_ring(store, box["id"])[4] - bx) <= 0.1, what="undo of the drag")
    wait_until(lambda: _plain(ui, page, cid, bx + 30, by + 30), what="fill shrank back")


def test_show_masks_hides_and_shows_the_fill(ui, tab):
    page, cid, cs = tab
    store = ui.ui.state.store
    (box,) = store.boxes.of_image(1)
    colour = _colour(store, box["class_name"])
    ann = cs.pages.annotate
    page.get_by_text("Show masks").first.click()
    wait_until(lambda: not ann.gui.show_masks.value, what="masks off")
    wait_until(lambda: _plain(ui, page, cid, 265, 215), what="fill hidden")
    page.get_by_text("Show masks").first.click()
    wait_until(lambda: _tinted(ui, page, cid, 265, 215, colour), what="fill shown again")


def test_a_reload_shows_the_stored_polygon(ui, tab):
    page, cid, cs = tab
    store = ui.ui.state.store
    (box,) = store.boxes.of_image(1)
    colour = _colour(store, box["class_name"])
    before = set(ui.ui.state.clients)
    page.reload()
    new = wait_until(lambda: set(ui.ui.state.clients) - before, what="client reconnected")
    cid2 = max(new)
    cs2 = ui.ui.state.clients[cid2]
    wait_until(lambda: cs2.pages.annotate is not None and cs2.annotate.image_id == 1,
               what="image 1 shown after the reload")
    wait_until(lambda: _camera_ready(ui.client(cid2)), what="camera reported")
    page.get_by_role("button", name="Show image").click()
    page.wait_for_timeout(800)
    assert cs2.annotate.boxes[0]["mask"] == store.boxes.get(box["id"])["mask"]
    wait_until(lambda: _tinted(ui, page, cid2, 265, 215, colour), what="stored mask drawn")
    wait_until(lambda: _plain(ui, page, cid2, 450, 400), what="outside plain")


def test_propose_mask_for_a_box_and_accept_with_enter(ui, tab):
    page, _, _ = tab
    store = ui.ui.state.store
    cid = max(ui.ui.state.clients)  # the reloaded page
    cs = ui.ui.state.clients[cid]
    ann = cs.pages.annotate
    ann.show_image(2)
    wait_until(lambda: ann.editor.image_id == 2, what="image 2")
    (seed,) = store.boxes.of_image(2)
    ann.select(seed["id"])
    page.get_by_role("button", name="Propose mask").click()
    wait_until(lambda: ann.editor.proposal is not None, what="mask proposed")
    assert ann.gui.tool.value == "Polygon" and store.boxes.get(seed["id"])["mask"] is None
    assert 8 <= len(ann.editor.proposal.rings[0]) // 2 <= 40  # few enough vertices to edit
    # focus off the button (a focused dock tab takes Enter itself), as a click on empty space
    page.evaluate("document.activeElement && document.activeElement.blur()")
    page.keyboard.press("Enter")
    row = wait_until(lambda: (lambda b: b if b["mask"] else None)(store.boxes.get(seed["id"])),
                     what="Enter accepted the proposal")
    assert abs(row["x1"] - 400) <= 3 and abs(row["x2"] - 500) <= 3  # the box hugs the disc
    colour = _colour(store, row["class_name"])
    page.get_by_role("button", name="Show image").click()
    page.wait_for_timeout(800)
    base = np.array([40.0, 40.0, 200.0])
    a = MASK_ALPHA / 255.0
    want = (1 - a) * base + a * colour
    wait_until(lambda: np.abs(_patch(ui, page, cid, 450, 240) - want).max() < 30,
               what="accepted mask drawn over the disc")
