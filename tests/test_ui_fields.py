"""Typed fields act when the operator presses Enter or leaves the field, never per keystroke,
and never round what was typed: in a real browser, through the page's own script.

Before: typing 9999 into the image-id field opened images 9, 99 and 999 on the way, and "2.7"
opened image 27 (the "." was dropped by the whole-number field).
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.browser import RunningUI, open_browser, wait_until

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    from labeling.store import Store

    db = tmp_path_factory.mktemp("ui_fields") / "ui.db"
    s = Store.open(db)
    for i in range(12):
        s.images.add(np.full((48, 64, 3), 10 * i, np.uint8), split="train", source="synthetic",
                    name=f"f{i}.png")
    s.close()
    r = RunningUI(db, live=False, ask_name=False)
    yield r
    r.stop()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    yield from open_browser(tmp_path_factory)


@pytest.fixture(scope="module")
def annotate(ui, browser):
    page, cid, cs = ui.connect(browser, name=None)
    ann = cs.pages.annotate
    wait_until(lambda: ann.editor.image_id == 1, what="first image")
    shown: list[int] = []
    original = ann.show_image

    def recording(image_id: int) -> None:
        shown.append(int(image_id))
        original(image_id)

    ann.show_image = recording  # record every image the page opens
    return page, ann, shown


def _type(page, text: str) -> None:
    field = page.get_by_label("Image id")
    field.click()
    field.press("Control+a")
    field.press_sequentially(text, delay=120)


def test_typing_does_nothing_until_enter(annotate):
    page, ann, shown = annotate
    shown.clear()
    _type(page, "12")
    page.wait_for_timeout(1200)
    assert shown == [] and ann.editor.image_id == 1, f"acted while typing: opened {shown}"
    page.get_by_label("Image id").press("Enter")
    wait_until(lambda: ann.editor.image_id == 12, what="Enter opens image 12")
    assert shown == [12]


def test_an_id_that_does_not_exist_opens_nothing_on_the_way(annotate):
    page, ann, shown = annotate
    shown.clear()
    _type(page, "9999")
    page.wait_for_timeout(800)
    assert shown == [], f"opened {shown} while 9999 was typed"
    page.get_by_label("Image id").press("Enter")
    page.get_by_text("There is no image 9999.").wait_for(timeout=15_000)
    assert ann.editor.image_id == 12
    wait_until(lambda: page.get_by_label("Image id").input_value() == "12",
               what="the field shows the image that is open")


def test_a_fraction_is_refused_not_rounded(annotate):
    page, ann, shown = annotate
    shown.clear()
    _type(page, "2.7")
    page.get_by_label("Image id").press("Enter")
    page.get_by_text("'2.7' is not an image id").wait_for(timeout=15_000)
    assert shown == [] and ann.editor.image_id == 12


def test_leaving_the_field_commits_it(annotate):
    page, ann, shown = annotate
    shown.clear()
    _type(page, "5")
    page.wait_for_timeout(600)
    assert shown == []
    page.get_by_label("Image id").press("Tab")
    wait_until(lambda: ann.editor.image_id == 5, what="blur opens image 5")
    assert shown == [5]
