"""Review draws a mask head's masks, in a real browser: each detection's mask (and a miss's
ground-truth mask) is filled in its kind's colour on the picture, the pixels outside the
masks keep their own colour."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from app.ui import scene as sn
from tests.browser import RunningUI, label_drawn, open_browser, screen_point, wait_until

pytestmark = pytest.mark.browser


def _disc(cx: int, cy: int, r: int) -> dict:
    from labeling.masks import from_bitmap

    yy, xx = np.mgrid[:480, :640]
    return from_bitmap((xx - cx) ** 2 + (yy - cy) ** 2 <= r * r)


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    from labeling.store import Store

    db = tmp_path_factory.mktemp("ui_review_masks") / "ui.db"
    s = Store.open(db)
    s.images.add(np.full((480, 640, 3), 128, np.uint8), name="grey.png")
    names = s.classes.names()
    s.boxes.add(1, names[0], 100, 100, 260, 260, mask=_disc(180, 180, 80))
    model = s.models.add("detector", "baseline", "mobilenet_v3", names, None, name="m")
    run = s.runs.add(model, "detect", name="masks")
    s.detections.add(run, 1, [
        {"class_name": names[0], "x1": 102, "y1": 98, "x2": 262, "y2": 258, "score": 0.9,
         "mask": _disc(182, 178, 80)},  # a true positive
        {"class_name": names[1], "x1": 400, "y1": 200, "x2": 520, "y2": 320, "score": 0.8,
         "mask": _disc(460, 260, 60)},  # a false positive
    ])
    s.runs.finish(run, {})
    s.close()
    r = RunningUI(db, live=False)
    yield r
    r.stop()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    yield from open_browser(tmp_path_factory)


def _patch(ui, page, cid, u, v) -> np.ndarray:
    x, y = screen_point(ui.client(cid), sn.pixel_to_world(sn.REVIEW_ORIGIN, 640, 480, u, v))
    png = page.screenshot(clip={"x": x - 3, "y": y - 3, "width": 6, "height": 6})
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), float).reshape(-1, 3).mean(0)


def test_review_fills_each_mask_in_its_kinds_colour(ui, browser):
    page, cid, cs = ui.connect(browser, name="rita")
    page.get_by_role("tab", name="Review").click()
    review = cs.pages.review
    wait_until(lambda: review.rv.run_id is not None and review.items, what="run opened")
    assert sorted(m["kind"] for m in review.items) == ["fp", "tp"]
    review.focus()
    page.wait_for_timeout(1500)

    def tinted(u, v, channel):
        c = _patch(ui, page, cid, u, v)
        return [c] if c[channel] > c[[k for k in range(3) if k != channel]].max() + 25 else None

    (tp,) = wait_until(lambda: tinted(182, 178, 1), what="the TP mask green")  # disc centres
    (fp,) = wait_until(lambda: tinted(460, 260, 0), what="the FP mask red")
    outside = _patch(ui, page, cid, 505, 210)  # inside the FP box, outside its disc
    assert np.abs(outside - 128).max() < 10, outside
    assert tp[1] > 140 and fp[0] > 150, (tp, fp)


def test_review_names_each_item_on_the_picture_and_shows_a_legend(ui, browser):
    """Each item carries its kind, class and score at its box's top-left corner, and the info
    line names the colours, so the picture reads without the docs."""
    page, cid, cs = ui.connect(browser, name="rita")  # the profile remembers her
    page.get_by_role("tab", name="Review").click()
    review = cs.pages.review
    wait_until(lambda: review.rv.run_id is not None and review.items, what="run opened")
    names = ui.ui.state.store.classes.names()
    assert sorted(review.label_texts) == sorted([f"TP {names[0]} 0.90", f"FP {names[1]} 0.80"])
    for text in ("TP 1", "FP 1", "miss (FN) 0", "ground truth"):
        wait_until(lambda t=text: page.get_by_text(t).count() >= 1, what=f"legend {text!r}")
    review.focus()
    page.wait_for_timeout(1500)

    wait_until(lambda: label_drawn(ui, page, cid, sn.REVIEW_ORIGIN, 400, 200), what="the FP's label at its top-left corner")
    assert not label_drawn(ui, page, cid, sn.REVIEW_ORIGIN, 300, 400)  # no label where there is no box
