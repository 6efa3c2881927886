"""Review ranks a run's images by their errors, in a real browser: the table the page shows
lists them most errors first (FP, FN, wrong class, low IoU), Next walks that order, and an
Error type / Occlusion filter picked in the page narrows the table to the images it fits."""

from __future__ import annotations

import pytest

from tests.browser import RunningUI, open_browser, wait_until
from tests.test_ui_review import _ranked_store

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    from labeling.store import Store

    db = tmp_path_factory.mktemp("ui_review_rank") / "ui.db"
    s = Store.open(db)
    _ranked_store(s)  # images 1 (clean), 2 (3 errors), 3 (2 errors)
    s.close()
    r = RunningUI(db, live=False)
    yield r
    r.stop()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    yield from open_browser(tmp_path_factory)


def _shown_ranking(page) -> list[tuple[int, int]]:
    """(image id, errors) of each row of the ranking table the page renders, in order."""
    out = []
    for row in page.locator("tr").all():
        cells = [t.strip() for t in row.locator("td").all_inner_texts()]
        if len(cells) == 7 and cells[0].isdigit():  # rank, image, errors, FP, FN, wrong, low
            out.append((int(cells[1]), int(cells[2])))
    return out


def _pick(page, label: str, option: str) -> None:
    """Choose `option` in the Review tab's dropdown `label` (Annotate, hidden, has an
    Occlusion dropdown too)."""
    def shown():
        return next((x for x in page.get_by_label(label).all() if x.is_visible()), None)

    if shown() is None:
        page.get_by_text("Filters", exact=True).first.click()  # the folder starts collapsed
    wait_until(shown, what=f"{label} dropdown shown").click()
    page.get_by_role("option", name=option, exact=True).click()


def test_ranking_order_next_and_filters_on_the_page(ui, browser):
    page, _cid, cs = ui.connect(browser, name="rita")
    page.get_by_role("tab", name="Review").click()
    review = wait_until(lambda: cs.pages.review, what="review page")
    wait_until(lambda: review.rv.run_id is not None and review.rv.image_id == 2,
               what="run opened on its most erroneous image")
    wait_until(lambda: _shown_ranking(page) == [(2, 3), (3, 2), (1, 0)], timeout=30,
               what=f"ranking shown most errors first, page shows {_shown_ranking(page)}")
    page.get_by_role("button", name="Next").click()
    wait_until(lambda: review.rv.image_id == 3, what="Next went to the second-ranked image")
    page.get_by_role("button", name="Previous").click()
    wait_until(lambda: review.rv.image_id == 2, what="Previous went back")

    _pick(page, "Error type", "low_iou")
    wait_until(lambda: _shown_ranking(page) == [(3, 1)], timeout=30,
               what=f"only the low-IoU image listed, page shows {_shown_ranking(page)}")
    wait_until(lambda: review.rv.image_id == 3 and
               [m["kind"] for m in review.items] == ["tp"], what="moved to the image it fits")
    _pick(page, "Error type", "all")
    _pick(page, "Occlusion", "high")
    wait_until(lambda: _shown_ranking(page) == [(2, 1)], timeout=30,
               what=f"only the image with the occluded miss, page shows {_shown_ranking(page)}")
    _pick(page, "Occlusion", "any")
    wait_until(lambda: _shown_ranking(page) == [(2, 3), (3, 2), (1, 0)], timeout=30,
               what="filters off: the whole ranking again")
