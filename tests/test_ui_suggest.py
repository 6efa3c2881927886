"""Model-assisted labelling in a real browser: Suggest shows the active detector's boxes from its
pre-annotate run as translucent, dashed suggestions (checked on the page's pixels); one clicked
and accepted with Enter becomes a stored box whose source is the model; one rejected with R
stores nothing and does not come back, neither on Suggest again nor after reopening the image."""

from __future__ import annotations

import io

import numpy as np
import pytest

from app.ui import scene as sn
from app.ui.annotate_draw import SUGGEST_ALPHA
from app.ui.render import hex_to_rgb
from tests.browser import RunningUI, open_browser, screen_point, screenshot, wait_until

pytestmark = pytest.mark.browser

GREY = 100
A = (150, 120, 300, 260)  # accepted
B = (400, 250, 560, 400)  # rejected


def _make_store(path):
    from labeling.store import Store

    s = Store.open(path)
    for i in range(2):
        img = np.full((480, 640, 3), GREY, np.uint8)
        img[0, 0] = i  # two pictures, not one stored twice
        s.images.add(img, split="train", source="synthetic", name=f"plain{i}.png")
    names = s.classes.names()
    model = s.models.add("detector", "baseline", "mobilenet_v3", names, None, name="m")
    s.models.activate(model)
    run = s.runs.add(model, "pre-annotate", name="pre-annotate")
    s.detections.add(run, 1, [
        {"class_name": names[0], "x1": A[0], "y1": A[1], "x2": A[2], "y2": A[3], "score": 0.9},
        {"class_name": names[1], "x1": B[0], "y1": B[1], "x2": B[2], "y2": B[3], "score": 0.8},
        {"class_name": names[1], "x1": 420, "y1": 40, "x2": 500, "y2": 100,
         "score": 0.1},
    ])
    s.runs.finish(run, {})
    s.close()


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    db = tmp_path_factory.mktemp("ui_suggest") / "ui.db"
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


def _patch(ui, page, cid, u, v):
    from PIL import Image

    x, y = _xy(ui, cid, u, v)
    png = page.screenshot(clip={"x": x - 3, "y": y - 3, "width": 6, "height": 6})
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), float).reshape(-1, 3).mean(0)


def _colour(store, name):
    i, c = next((i, c) for i, c in enumerate(store.classes.all()) if c["name"] == name)
    return np.asarray(hex_to_rgb(c.get("colour"), i), float)


def _tinted(ui, page, cid, u, v, colour):
    a = SUGGEST_ALPHA / 255.0
    want = (1 - a) * GREY + a * colour
    got = _patch(ui, page, cid, u, v)
    return np.abs(got - want).max() < 30 and np.abs(got - GREY).max() > 12


def _plain(ui, page, cid, u, v):
    return np.abs(_patch(ui, page, cid, u, v) - GREY).max() < 8


def _centre(r):
    return (r[0] + r[2]) / 2, (r[1] + r[3]) / 2


def _press(page, key):
    page.evaluate("document.activeElement && document.activeElement.blur()")
    page.keyboard.press(key)


def test_suggest_accept_and_reject(ui, tab):
    page, cid, cs = tab
    store = ui.ui.state.store
    names = store.classes.names()
    page.get_by_role("button", name="Show image").click()
    page.wait_for_timeout(800)
    assert _plain(ui, page, cid, *_centre(A)) and _plain(ui, page, cid, *_centre(B))
    page.get_by_role("button", name="Suggest (G)").click()
    wait_until(lambda: len(cs.annotate.visible_suggestions()) == 2, what="two suggestions")
    wait_until(lambda: _tinted(ui, page, cid, *_centre(A), _colour(store, names[0])),
               what="suggestion A drawn translucent")
    assert _tinted(ui, page, cid, *_centre(B), _colour(store, names[1]))
    assert _plain(ui, page, cid, 460, 70)  # the 0.1 one is under the threshold
    # the dashed outline: along A's bottom edge some pixels are coloured and some are not
    row = [np.abs(_patch(ui, page, cid, u, A[3]) - GREY).max() for u in range(170, 280, 3)]
    assert max(row) > 40 and min(row) < 30, row
    screenshot(page, "annotate_suggest")
    assert store.core.scalar("SELECT COUNT(*) FROM boxes") == 0
    # accept A: Select, click it, Enter
    page.get_by_role("button", name="Select").click()
    wait_until(lambda: cs.annotate.tool == "Select", what="select tool")
    page.mouse.click(*_xy(ui, cid, *_centre(A)))
    wait_until(lambda: (cs.annotate.selected_suggestion() or {}).get("score") == 0.9,
               what="suggestion A selected")
    _press(page, "Enter")
    (box,) = wait_until(lambda: store.boxes.of_image(1), what="A accepted")
    model = store.models.active("detector")["id"]
    assert box["source"] == f"model:{model}" and box["score"] == pytest.approx(0.9)
    assert box["author"] == "alice" and box["class_name"] == names[0]
    assert abs(box["x1"] - A[0]) < 1 and abs(box["y2"] - A[3]) < 1
    # reject B: click it, R
    page.mouse.click(*_xy(ui, cid, *_centre(B)))
    wait_until(lambda: (cs.annotate.selected_suggestion() or {}).get("score") == 0.8,
               what="suggestion B selected")
    _press(page, "R")
    wait_until(lambda: cs.annotate.visible_suggestions() == [], what="B rejected")
    wait_until(lambda: _plain(ui, page, cid, *_centre(B)), what="B no longer drawn")
    assert len(store.boxes.of_image(1)) == 1
    # Suggest again, and after reopening the image: B does not come back
    page.get_by_role("button", name="Suggest (G)").click()
    page.wait_for_timeout(500)
    assert cs.annotate.visible_suggestions() == []
    ann = cs.pages.annotate
    ann.show_image(2)
    wait_until(lambda: cs.annotate.image_id == 2, what="image 2")
    ann.show_image(1)
    wait_until(lambda: cs.annotate.image_id == 1, what="image 1 again")
    _press(page, "G")
    page.wait_for_timeout(800)
    assert cs.annotate.visible_suggestions() == []
    assert _plain(ui, page, cid, *_centre(B))
    assert len(store.boxes.of_image(1)) == 1


def test_order_most_useful_steps_by_the_ranking(ui, tab):
    """Order "most useful": N goes to the most useful image not yet seen here; with every
    image seen, a notice and no move."""
    page, cid, cs = tab
    ann = cs.pages.annotate
    ann.show_image(1)
    wait_until(lambda: cs.annotate.image_id == 1, what="image 1")
    ann.gui.order.value = "most useful"
    ann.editor.visited.discard(2)
    _press(page, "n")
    wait_until(lambda: cs.annotate.image_id == 2, what="N: the most useful unseen image")
    _press(page, "n")
    page.wait_for_timeout(800)
    assert cs.annotate.image_id == 2
    assert page.get_by_text("No more images").count() >= 1
    ann.gui.order.value = "file"
