"""Several operators on one server, in real browsers: a verdict in Review acts on the matched
ground-truth box instead of adding a second one, every view of the run (metrics, other browsers)
updates at once, a new run reaches the list without "Reload runs", and one operator's box
moves and deletes reach another operator's open Annotate page."""

from __future__ import annotations

import numpy as np
import pytest

from tests.browser import RunningUI, open_browser, wait_until

pytestmark = pytest.mark.browser

GT_A = (100.0, 100.0, 200.0, 220.0)  # class 0, matched by a wrong-class detection
GT_B = (300.0, 100.0, 400.0, 220.0)  # class 1, matched by a TP and a duplicate (an FP)
MISS = (480.0, 300.0, 600.0, 440.0)  # an FP where no human box is: a real miss


def _make_store(path) -> None:
    from labeling.store import Store

    s = Store.open(path)
    for i in range(2):
        img = np.full((480, 640, 3), 90 + 60 * i, np.uint8)
        s.images.add(img, split="val", source="synthetic", name=f"f{i}.png")
    n = s.classes.names()
    s.boxes.add(1, n[0], *GT_A, author="seed")
    s.boxes.add(1, n[1], *GT_B, author="seed")
    s.boxes.add(2, n[0], 20, 30, 120, 140, author="seed")
    s.boxes.add(2, n[1], 300, 200, 400, 300, author="seed")
    model = s.models.add("detector", "context", "mobilenet_v3", n, None, name="m")
    run = s.runs.add(model, "detect", name="verdicts")
    s.detections.add(run, 1, [
        {"class_name": n[2], "x1": 102, "y1": 98, "x2": 201, "y2": 221, "score": 0.9},
        {"class_name": n[1], "x1": 301, "y1": 101, "x2": 399, "y2": 219, "score": 0.8},
        {"class_name": n[1], "x1": 305, "y1": 104, "x2": 402, "y2": 224, "score": 0.7},
        {"class_name": n[3], "x1": MISS[0], "y1": MISS[1], "x2": MISS[2], "y2": MISS[3],
         "score": 0.6},
    ])
    s.close()


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    db = tmp_path_factory.mktemp("ui_sync") / "ui.db"
    _make_store(db)
    r = RunningUI(db, live=False)
    yield r
    r.stop()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    yield from open_browser(tmp_path_factory)


@pytest.fixture(scope="module")
def tabs(ui, browser):
    alice = ui.connect(browser, name="alice")
    bob = ui.connect(browser, name="bob", isolated=True)
    return alice, bob


def _select(review, kind: str, class_name: str | None = None) -> dict:
    i = next(i for i, m in enumerate(review.items) if m["kind"] == kind
             and (class_name is None or (m["det"] or m["gt"])["class_name"] == class_name))
    review.gui.item.value = review._label(i, review.items[i])
    wait_until(lambda: review.rv.selected == i, what=f"{kind} item selected")
    return review.items[i]


def _human(store, image_id: int = 1) -> list[dict]:
    return store.boxes.of_image(image_id, source="human")


def _open_review(page, cs):
    page.get_by_role("tab", name="Review").click()
    review = cs.pages.review
    wait_until(lambda: review.rv.run_id is not None and review.rv.image_id == 1 and review.items,
               what="run opened on image 1")
    return review


def test_correct_class_updates_the_matched_box_and_every_view(ui, tabs):
    (page, _, cs), (page2, _, cs2) = tabs
    store = ui.ui.state.store
    n = store.classes.names()
    review, review2 = _open_review(page, cs), _open_review(page2, cs2)
    page.get_by_text("Metrics").first.click()
    page2.get_by_text("Metrics").first.click()
    before = _human(store)
    wrong = _select(review, "wrong_class")
    review.gui.new_class.value = n[2]  # the detection was right: the truth is class 2
    page.get_by_role("button", name="Correct class").click()
    after = wait_until(lambda: (lambda h: h if any(b["class_name"] == n[2] for b in h) else None)(
        _human(store)), what="class corrected")
    assert len(after) == len(before), "a verdict added a second box beside the matched one"
    fixed = next(b for b in after if b["id"] == wrong["gt"]["id"])
    assert fixed["class_name"] == n[2] and fixed["author"] == "alice"
    assert (fixed["x1"], fixed["y1"], fixed["x2"], fixed["y2"]) == GT_A  # its place kept
    # what both operators see: the metrics table now counts that detection as a TP
    for p in (page, page2):
        wait_until(lambda p=p: _table_has(p, n[2], "1", "0", "0"), timeout=30,
                   what="the metrics table refreshed on the page")
    assert any(m["kind"] == "tp" and m["det"]["class_name"] == n[2] for m in review2.items)


def _table_has(page, *cells: str) -> bool:
    """Whether a row of the page's rendered metrics table holds these cells, in order."""
    for row in page.locator("tr").all():
        texts = [t.strip() for t in row.locator("td").all_inner_texts()]
        if texts[:len(cells)] == list(cells):
            return True
    return False


def test_accept_on_a_duplicate_adds_nothing(ui, tabs):
    (page, _, cs), _ = tabs
    store = ui.ui.state.store
    review = cs.pages.review
    n = len(_human(store))
    dup = _select(review, "fp", store.classes.names()[1])
    assert dup["det"]["x1"] == 305  # the duplicate on GT_B, not the real miss
    page.get_by_role("button", name="Accept").click()
    page.get_by_text("Already labelled").first.wait_for(timeout=30_000)
    assert len(_human(store)) == n
    assert store.detections.of_run(review.rv.run_id, 1)[2]["review"] == "accepted"


def test_accept_on_a_real_miss_adds_one_box(ui, tabs):
    (page, _, cs), _ = tabs
    store = ui.ui.state.store
    review = cs.pages.review
    n = len(_human(store))
    miss = _select(review, "fp", store.classes.names()[3])
    page.get_by_role("button", name="Accept").click()
    added = wait_until(lambda: (lambda h: h if len(h) == n + 1 else None)(_human(store)),
                       what="the miss added")
    b = added[-1]
    assert (b["x1"], b["y1"], b["x2"], b["y2"]) == MISS and b["class_name"] == miss["det"]["class_name"]
    # the page shows it as matched now: no FP left for that class
    wait_until(lambda: not any(m["kind"] == "fp" and m["det"]["x1"] == MISS[0]
                               for m in review.items), what="the miss is a TP on the page")


def test_a_new_run_reaches_the_list_without_reload(ui, tabs):
    (page, _, cs), _ = tabs
    store = ui.ui.state.store
    review = cs.pages.review
    model = store.models.find()[0]["id"]
    run = store.runs.add(model, "detect", name="fresh run")
    wait_until(lambda: any(o.startswith(f"{run}:") for o in review.gui.run.options),
               timeout=30, what="the new run in the list")
    page.get_by_label("Run").first.click()  # open the dropdown as a user would
    page.get_by_role("option", name=f"{run}: fresh run").wait_for(timeout=30_000)
    page.keyboard.press("Escape")


def _boxes_text(ann) -> str:
    return ann.gui.info_boxes.content


def test_another_operators_move_and_delete_reach_an_open_page(ui, tabs):
    (page, _, cs), (page2, _, cs2) = tabs
    store = ui.ui.state.store
    for p in (page, page2):
        p.get_by_role("tab", name="Annotate").click()
    ann1, ann2 = cs.pages.annotate, cs2.pages.annotate
    ann1.show_image(2)
    ann2.show_image(2)
    wait_until(lambda: ann1.editor.image_id == 2 and ann2.editor.image_id == 2, what="both on image 2")
    page2.get_by_text("2 boxes").first.wait_for(timeout=30_000)
    moved = next(b for b in ann1.editor.boxes if b["x1"] == 20)
    ann1.change_box(moved["id"], x1=60.0, x2=160.0)  # alice moves it (the code path of a drag)
    wait_until(lambda: any(b["id"] == moved["id"] and b["x1"] == 60.0 for b in ann2.editor.boxes),
               timeout=15, what="the move on bob's page")
    gone = next(b for b in ann1.editor.boxes if b["x1"] == 300)
    ann1.select(gone["id"])
    page.get_by_role("button", name="Delete box").click()
    wait_until(lambda: all(b["id"] != gone["id"] for b in store.boxes.of_image(2)), what="deleted")
    # what bob sees: one box listed, the deleted one gone from his page (no ghost)
    page2.get_by_text("1 boxes").first.wait_for(timeout=30_000)
    assert [b["id"] for b in ann2.editor.boxes] == [moved["id"]]
    assert f"{gone['id']}:" not in " ".join(ann2.gui.box_list.options)
    # and bob's next edit of the moved box goes through: his page holds its new version
    ann2.change_box(moved["id"], y2=150.0)
    assert store.boxes.get(moved["id"])["y2"] == 150.0
    wait_until(lambda: any(b["id"] == moved["id"] and b["y2"] == 150.0 for b in ann1.editor.boxes),
               timeout=15, what="bob's edit on alice's page")
