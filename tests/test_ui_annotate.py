"""Annotate in a real browser: the page shows its four tabs, boxes drawn with the mouse land in
SQLite at the pixels clicked, and a second browser's stale edit is refused."""

from __future__ import annotations

import numpy as np
import pytest

from app.ui import scene as sn
from tests.browser import (
    RunningUI,
    label_drawn,
    open_browser,
    screen_point,
    screenshot,
    wait_until,
)

pytestmark = pytest.mark.browser


def _make_store(path):
    from labeling.store import Store

    s = Store.open(path)
    rng = np.random.default_rng(3)
    for i in range(3):
        img = np.full((480, 640, 3), 60 + 40 * i, np.uint8)
        img[100:300, 150:400] = rng.integers(0, 255, (200, 250, 3), dtype=np.uint8)
        depth = np.full((480, 640), 1500 + 500 * i, np.uint16)
        s.images.add(img, split="train", source="synthetic", depth=depth, name=f"frame{i}.png")
    names = s.classes.names()
    s.boxes.add(1, names[0], 20, 30, 120, 140, author="seed")
    s.boxes.add(2, names[1], 300, 200, 400, 300, author="seed")
    model = s.models.add("detector", "context", "mobilenet_v3", names, None, name="m")
    run = s.runs.add(model, "detect", name="review me")
    s.detections.add(run, 2, [
        {"class_name": names[1], "x1": 302, "y1": 198, "x2": 401, "y2": 300, "score": 0.9},
        {"class_name": names[3], "x1": 50, "y1": 50, "x2": 120, "y2": 110, "score": 0.6},
    ])
    s.close()


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    db = tmp_path_factory.mktemp("ui_annotate") / "ui.db"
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


def _click_pixel(ui, page, cid, u, v):
    x, y = screen_point(ui.client(cid), sn.pixel_to_world(sn.ANNOTATE_ORIGIN, 640, 480, u, v))
    page.mouse.click(x, y)


def test_page_shows_the_four_tabs(ui, tab):
    page, _, _ = tab
    for name in ("Annotate", "Review", "Jobs", "Live map"):
        assert page.get_by_role("tab", name=name).count() == 1, name
    screenshot(page, "annotate")


def test_two_clicks_make_exactly_that_box(ui, tab):
    page, cid, cs = tab
    store = ui.ui.state.store
    before = {b["id"] for b in store.boxes.of_image(1)}
    _click_pixel(ui, page, cid, 200, 150)
    wait_until(lambda: cs.annotate.first_corner is not None, what="first corner registered")
    _click_pixel(ui, page, cid, 330, 260)
    new = wait_until(lambda: [b for b in store.boxes.of_image(1) if b["id"] not in before], what="box saved")
    assert len(new) == 1
    b = new[0]
    assert abs(b["x1"] - 200) <= 2 and abs(b["y1"] - 150) <= 2, b
    assert abs(b["x2"] - 330) <= 2 and abs(b["y2"] - 260) <= 2, b
    assert b["author"] == "alice" and b["source"] == "human"
    assert b["class_name"] == store.classes.names()[0]


def _drag_pixels(ui, page, cid, a, b, steps: int = 10):
    w = sn.pixel_to_world
    x0, y0 = screen_point(ui.client(cid), w(sn.ANNOTATE_ORIGIN, 640, 480, *a))
    x1, y1 = screen_point(ui.client(cid), w(sn.ANNOTATE_ORIGIN, 640, 480, *b))
    page.mouse.move(x0, y0)
    page.mouse.down()
    for k in range(1, steps + 1):
        page.mouse.move(x0 + (x1 - x0) * k / steps, y0 + (y1 - y0) * k / steps)
        page.wait_for_timeout(30)
    page.mouse.up()


def test_select_then_drag_a_corner_moves_it(ui, tab):
    page, cid, cs = tab
    store = ui.ui.state.store
    target = next(b for b in store.boxes.of_image(1) if b["author"] == "alice")
    page.get_by_role("button", name="Select").click()
    _click_pixel(ui, page, cid, (target["x1"] + target["x2"]) / 2, target["y1"] + 10)
    wait_until(lambda: cs.annotate.selected == target["id"], what="box selected by click")
    _drag_pixels(ui, page, cid, (target["x2"], target["y2"]), (target["x2"] + 25, target["y2"] + 30))
    moved = wait_until(lambda: (lambda b: b if b["version"] > target["version"] else None)(
        store.boxes.get(target["id"])), what="corner moved")
    assert abs(moved["x2"] - (target["x2"] + 25)) <= 2 and abs(moved["y2"] - (target["y2"] + 30)) <= 2
    assert (moved["x1"], moved["y1"]) == (target["x1"], target["y1"])
    page.get_by_role("button", name="Draw").click()
    wait_until(lambda: cs.pages.annotate.gui.tool.value == "Draw", what="draw tool")


def test_drag_makes_a_box_and_undo_removes_it(ui, tab):
    page, cid, cs = tab
    store = ui.ui.state.store
    before = {b["id"] for b in store.boxes.of_image(1)}
    w = sn.pixel_to_world
    x0, y0 = screen_point(ui.client(cid), w(sn.ANNOTATE_ORIGIN, 640, 480, 420, 300))
    x1, y1 = screen_point(ui.client(cid), w(sn.ANNOTATE_ORIGIN, 640, 480, 560, 420))
    page.mouse.move(x0, y0)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(x0 + (x1 - x0) * k / 10, y0 + (y1 - y0) * k / 10)
        page.wait_for_timeout(30)
    page.mouse.up()
    new = wait_until(lambda: [b for b in store.boxes.of_image(1) if b["id"] not in before], what="drag box")
    assert len(new) == 1
    b = new[0]
    assert abs(b["x1"] - 420) <= 2 and abs(b["y1"] - 300) <= 2, b
    assert abs(b["x2"] - 560) <= 2 and abs(b["y2"] - 420) <= 2, b
    page.get_by_role("button", name="Undo").click()
    wait_until(lambda: all(x["id"] != b["id"] for x in store.boxes.of_image(1)), what="undo deleted box")
    page.get_by_role("button", name="Redo").click()
    wait_until(lambda: len(store.boxes.of_image(1)) == len(before) + 1, what="redo re-created box")


def test_stale_edit_from_second_browser_is_refused(ui, tab, browser):
    page, cid, cs = tab
    store = ui.ui.state.store
    page2, cid2, cs2 = ui.connect(browser, name="bob", isolated=True)
    wait_until(lambda: cs2.annotate.image_id == 1, what="second client on image 1")
    ann1 = ui.ui.state.clients[cid].pages.annotate
    ann2 = ui.ui.state.clients[cid2].pages.annotate
    seed = next(b for b in store.boxes.of_image(1) if b["author"] == "seed")
    # Both browsers see the seed box at its current version; alice moves it first.
    ann1.select(seed["id"])
    ann2.select(seed["id"])
    page.get_by_role("button", name="Select").click()
    # Open pages take others' edits within a refresh period (test_ui_sync.py); this is the
    # race inside that period: bob's page has not polled since alice's edit.
    with ann2.lock:
        ann1.change_box(seed["id"], x1=25.0)
        ann2.editor.box_sig = store.boxes.signature(1)
    assert store.boxes.get(seed["id"])["version"] == seed["version"] + 1
    # Bob deletes it with the version he saw, through his browser's Delete button.
    page2.get_by_role("button", name="Delete box").click()
    page2.get_by_text("Conflict").first.wait_for(timeout=30_000)
    assert store.boxes.get(seed["id"])["x1"] == 25.0  # alice's edit kept, not silently overwritten
    wait_until(lambda: any(b["id"] == seed["id"] and b["version"] == seed["version"] + 1
                           for b in ann2.editor.boxes), what="bob's page reloaded")
    screenshot(page2, "annotate_conflict")


def test_review_shows_the_run_and_accept_adds_a_human_box(ui, tab):
    page, cid, cs = tab
    store = ui.ui.state.store
    page.get_by_role("tab", name="Review").click()
    review = cs.pages.review
    wait_until(lambda: review.rv.run_id is not None and review.items, what="run opened")
    kinds = sorted(m["kind"] for m in review.items)
    assert kinds == ["fp", "tp"]
    fp = next(i for i, m in enumerate(review.items) if m["kind"] == "fp")
    review.gui.item.value = review._label(fp, review.items[fp])
    wait_until(lambda: review.rv.selected == fp, what="item selected")
    n = len(store.boxes.of_image(2, source="human"))
    page.get_by_role("button", name="Accept").click()
    wait_until(lambda: len(store.boxes.of_image(2, source="human")) == n + 1, what="accepted box")
    review.focus()
    page.wait_for_timeout(800)
    screenshot(page, "review")
    page.get_by_role("tab", name="Annotate").click()


def test_stixel_mode_click_sets_a_stripe_row_and_shift_click_frees_it(ui, tab):
    page, cid, cs = tab
    store = ui.ui.state.store
    ann = cs.pages.annotate
    page.get_by_role("button", name="Show image").click()  # the Review test looked elsewhere
    wait_until(lambda: np.linalg.norm(np.asarray(ui.client(cid).camera.look_at)
                                      - sn.ANNOTATE_ORIGIN) < 20, what="camera on the image")
    page.wait_for_timeout(500)
    ann.gui.mode.value = "Stixels"
    wait_until(lambda: ann.gui.mode.value == "Stixels", what="stixel mode")
    _click_pixel(ui, page, cid, 50, 300)  # stripe 2 (pixels 40..59)
    rows = wait_until(lambda: store.stixels.of_image(1), what="stixel saved")
    assert rows[2] is not None and abs(rows[2] - 300) <= 2
    assert store.stixels.stripes(1)[0]["author"] == "alice"
    x, y = screen_point(ui.client(cid), sn.pixel_to_world(sn.ANNOTATE_ORIGIN, 640, 480, 50, 200))
    page.keyboard.down("Shift")
    page.mouse.click(x, y)
    page.keyboard.up("Shift")
    wait_until(lambda: store.stixels.of_image(1)[2] is None, what="stripe marked free")
    ann.gui.mode.value = "Boxes"


def test_hotkeys_move_through_images_pick_a_class_and_undo(ui, tab):
    """Keys reach viser's command palette hotkeys from the page, not only the buttons."""
    page, cid, cs = tab
    store = ui.ui.state.store
    ann = cs.pages.annotate
    ann.show_image(1)
    wait_until(lambda: ann.editor.image_id == 1, what="image 1")
    page.get_by_role("tab", name="Annotate").click()  # focus on the page, not in a text field
    page.wait_for_timeout(500)
    cam0 = np.asarray(ui.client(cid).camera.position, float)
    page.keyboard.down("n")  # held as a person holds it: a camera key would slide the view
    page.wait_for_timeout(600)
    page.keyboard.up("n")
    wait_until(lambda: ann.editor.image_id == 2, what="N: next image")
    page.keyboard.press("n")
    wait_until(lambda: ann.editor.image_id == 3, what="N: next image again")
    page.keyboard.press("p")
    wait_until(lambda: ann.editor.image_id == 2, what="P: previous image")
    page.wait_for_timeout(500)
    moved = np.linalg.norm(np.asarray(ui.client(cid).camera.position, float) - cam0)
    assert moved < 1e-3, f"the image keys moved the camera by {moved:.3f}"
    names = store.classes.names()
    page.keyboard.press("3")
    wait_until(lambda: ann.gui.box_class.value == names[2], what="3: third class")
    n = len(store.boxes.of_image(2))
    ann.gui.tool.value = "Draw"
    _click_pixel(ui, page, cid, 30, 330)
    wait_until(lambda: ann.editor.first_corner is not None, what="first corner")
    _click_pixel(ui, page, cid, 90, 420)
    new = wait_until(lambda: [b for b in store.boxes.of_image(2)][n:] or None, what="box drawn")
    assert new[0]["class_name"] == names[2]
    page.keyboard.press("Control+z")
    wait_until(lambda: len(store.boxes.of_image(2)) == n, what="Ctrl+Z undid the box")
    page.keyboard.press("Control+y")
    wait_until(lambda: len(store.boxes.of_image(2)) == n + 1, what="Ctrl+Y redid it")


def test_a_class_change_keeps_the_box_selected_and_its_label_follows(ui, tab):
    """The box carries its class on the picture; the tool in use is named; a class picked for
    the selected box changes it and keeps it selected (the box list must not drop it)."""
    page, cid, cs = tab
    store = ui.ui.state.store
    ann = cs.pages.annotate
    ann.show_image(2)
    wait_until(lambda: ann.editor.image_id == 2, what="image 2")
    names = store.classes.names()
    box = store.boxes.of_image(2)[0]
    ann.select(box["id"])
    wait_until(lambda: page.get_by_text("Tool: ").count() >= 1, what="the tool is named")
    other = next(n for n in names if n != box["class_name"])
    ann.gui.box_class.value = other
    wait_until(lambda: store.boxes.get(box["id"])["class_name"] == other, what="class changed")
    page.wait_for_timeout(800)
    assert ann.editor.selected == box["id"] and ann.gui.box_list.value.startswith(str(box["id"]))
    assert other in ann.label_texts
    page.get_by_role("button", name="Show image").click()
    page.wait_for_timeout(800)
    wait_until(lambda: label_drawn(ui, page, cid, sn.ANNOTATE_ORIGIN, box["x1"], box["y1"]),
               what="a label drawn at the box's top-left corner")


def _patch(ui, page, cid, u, v):
    """Mean RGB of the page's pixels around image pixel (u, v), as the browser drew them."""
    import io

    from PIL import Image

    x, y = screen_point(ui.client(cid), sn.pixel_to_world(sn.ANNOTATE_ORIGIN, 640, 480, u, v))
    png = page.screenshot(clip={"x": x - 4, "y": y - 4, "width": 8, "height": 8})
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), float).reshape(-1, 3).mean(0)


def test_depth_overlay_shows_the_frames_depth_and_hides_again(ui, tab):
    page, cid, cs = tab
    ann = cs.pages.annotate
    ann.show_image(2)
    wait_until(lambda: ann.editor.image_id == 2, what="image 2")
    page.get_by_role("button", name="Show image").click()
    page.wait_for_timeout(1500)
    before = _patch(ui, page, cid, 520, 420)  # plain grey, outside the noise patch
    page.get_by_text("Depth overlay").first.click()
    wait_until(lambda: ann.gui.depth_on.value and ann.depth is not None and ann.depth.visible,
               what="depth overlay shown")
    on = wait_until(lambda: (lambda c: [c] if np.abs(c - before).max() > 12 else None)(
        _patch(ui, page, cid, 520, 420)), what="overlay drawn over the frame")[0]
    assert np.abs(on - before).max() > 12
    screenshot(page, "annotate_depth")
    page.get_by_text("Depth overlay").first.click()
    wait_until(lambda: not ann.gui.depth_on.value and not ann.depth.visible,
               what="depth overlay hidden")
    wait_until(lambda: np.abs(_patch(ui, page, cid, 520, 420) - before).max() < 6,
               what="frame drawn without the overlay again")


def test_review_error_type_filter_picked_in_the_page_narrows_the_items(ui, tab):
    page, _, cs = tab
    page.get_by_role("tab", name="Review").click()
    review = cs.pages.review
    wait_until(lambda: review.rv.run_id is not None and review.rv.image_id == 2, what="run open")
    review.show_image(2)  # reread: the hotkey test drew a box here since the page last looked
    every = wait_until(lambda: sorted(m["kind"] for m in review.items), what="items listed")
    assert "tp" in every  # the Review test above turned its false positive into a truth
    if not page.get_by_label("Error type").is_visible():
        page.get_by_text("Filters", exact=True).first.click()  # the folder starts collapsed
    page.get_by_label("Error type").click()
    page.get_by_role("option", name="fp", exact=True).click()
    wait_until(lambda: review.gui.error.value == "fp", what="filter set in the page")
    wait_until(lambda: sorted(m["kind"] for m in review.items) == [k for k in every if k == "fp"],
               what="only false positives listed")
    page.get_by_label("Error type").click()
    page.get_by_role("option", name="all", exact=True).click()
    wait_until(lambda: sorted(m["kind"] for m in review.items) == every,
               what=f"filter off: {every}, now {review.rv.image_id} {[m['kind'] for m in review.items]}")
    page.get_by_role("tab", name="Annotate").click()


def _noise_extent(page, y: float) -> tuple[int, int]:
    """First and last canvas column of the picture's noise patch on the screen row y."""
    import io

    from PIL import Image

    # left of viser's panel (its text is sharp too); one row: the picture is filtered when drawn
    png = page.screenshot(clip={"x": 0, "y": y, "width": 860, "height": 1})
    row = np.asarray(Image.open(io.BytesIO(png)).convert("L"), float)[0]
    win = np.lib.stride_tricks.sliding_window_view(row, 7)
    noisy = np.flatnonzero(win.std(axis=1) > 10) + 3  # texture; grey is flat
    # the patch is one long run; the picture's borders are short ones
    runs = np.split(noisy, np.flatnonzero(np.diff(noisy) > 12) + 1)
    patch = max(runs, key=len)
    return int(patch[0]), int(patch[-1])


def test_zoom_in_enlarges_the_picture_around_the_selected_box_and_show_image_fits_it(ui, tab):
    page, cid, cs = tab
    ann = cs.pages.annotate
    ann.show_image(2)
    wait_until(lambda: ann.editor.image_id == 2, what="image 2")
    page.get_by_role("button", name="Show image").click()
    page.wait_for_timeout(1500)
    box = next(b for b in ann.editor.boxes if b["x1"] == 300)
    ann.select(box["id"])
    y = screen_point(ui.client(cid), sn.pixel_to_world(sn.ANNOTATE_ORIGIN, 640, 480, 350, 250))[1]
    a0, b0 = _noise_extent(page, y)
    dist0 = float(np.linalg.norm(np.subtract(ui.client(cid).camera.position,
                                             ui.client(cid).camera.look_at)))
    for _ in range(2):
        page.get_by_role("button", name="Zoom in").click()
    wait_until(lambda: np.linalg.norm(np.subtract(ui.client(cid).camera.position,
                                                  ui.client(cid).camera.look_at)) < dist0 / 2,
               what="the browser's camera zoomed in")
    page.wait_for_timeout(1500)
    cam = ui.client(cid)
    # the selected box's centre is now where the view looks, and the patch is 1.5^2 as wide
    cx, cy = screen_point(cam, sn.pixel_to_world(sn.ANNOTATE_ORIGIN, 640, 480, 350, 250))
    assert abs(cx - 640) < 3 and abs(cy - 400) < 3  # the middle of the 1280 x 800 canvas
    a1, b1 = _noise_extent(page, cy)
    assert (b1 - a1) / (b0 - a0) == pytest.approx(2.25, rel=0.12), (a0, b0, a1, b1)
    # on the screen, the view's centre is the box's centre: 80% across the patch (u 150..400)
    assert (640 - a1) / (b1 - a1) == pytest.approx(0.8, abs=0.06)
    page.get_by_role("button", name="Show image").click()
    wait_until(lambda: np.linalg.norm(np.subtract(ui.client(cid).camera.position,
                                                  ui.client(cid).camera.look_at)) > dist0 * 0.95,
               what="the whole image framed again")
    page.wait_for_timeout(1500)
    assert _noise_extent(page, y) == pytest.approx((a0, b0), abs=3)
    ann.select(None)


def test_the_picture_under_the_pointer_keeps_its_colours(ui, tab):
    """Hovering the picture draws no highlight over it. viser outlines a hovered clickable
    mesh (a 10-px yellow hull: on the flat picture a wash, shifted); the picture is not
    clickable itself, its parent takes the clicks and drags, so viser has no outline to
    draw. (Chromium's software WebGL here did not draw the outline even on a clickable
    picture, so the pixels alone cannot show the difference: the bindings are checked too.)"""
    page, cid, cs = tab
    ann = cs.pages.annotate
    ann.show_image(3)
    wait_until(lambda: ann.editor.image_id == 3, what="image 3")
    page.get_by_role("button", name="Show image").click()
    page.mouse.move(3, 797)  # off the picture
    page.wait_for_timeout(1500)
    away = _patch(ui, page, cid, 520, 420)
    x, y = screen_point(ui.client(cid), sn.pixel_to_world(sn.ANNOTATE_ORIGIN, 640, 480, 560, 440))
    for k in range(4):
        page.mouse.move(x + 3 * k, y + 2 * k)
        page.wait_for_timeout(100)
    page.wait_for_timeout(1500)
    over = _patch(ui, page, cid, 520, 420)
    assert np.abs(over - away).max() < 4, (away, over)
    assert not ann.editor.boxes and np.abs(away - 140).max() < 8  # the frame's grey, no tint
    assert ann.image._impl.click_cb == [] and ann.plane._impl.click_cb  # clicks: the parent's
