"""The page at the window sizes operators use: every tab visible, on one row, and usable.

At 1400x900 the Live map tab was not on the page at all (it was added only after the slower
pages were built) and at 1280 px it wrapped onto a second row.
"""

from __future__ import annotations

import pytest

from tests.browser import RunningUI, open_browser, wait_until

pytestmark = pytest.mark.browser

TABS = {  # tab -> a control only that tab's page shows
    "Annotate": ("button", "Show image"),
    "Review": ("button", "Reload runs"),
    "Jobs": ("button", "Start job"),
    "Live map": ("button", "Send frame to dataset"),
}


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    from labeling.store import Store

    db = tmp_path_factory.mktemp("ui_layout") / "ui.db"
    Store.open(db).close()
    r = RunningUI(db, live=False, ask_name=False)
    yield r
    r.stop()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    yield from open_browser(tmp_path_factory)


@pytest.mark.parametrize("width", [1280, 1400, 1920])
def test_all_four_tabs_are_on_one_row_and_usable(ui, browser, width):
    page = browser.context.new_page()
    try:
        page.set_viewport_size({"width": width, "height": 900})
        page.goto(ui.url)
        first = page.get_by_role("tab", name="Annotate")
        first.wait_for(timeout=60_000)
        # all four arrive together (not the last one seconds later, or never)
        for name in TABS:
            page.get_by_role("tab", name=name).wait_for(timeout=5_000)
        boxes = {}
        for name in TABS:
            tab = page.get_by_role("tab", name=name)
            assert tab.count() == 1 and tab.is_visible(), f"{name} tab not shown at {width} px"
            boxes[name] = tab.bounding_box()
        rows = {round(b["y"]) for b in boxes.values()}
        assert len(rows) == 1, f"tabs wrap onto {len(rows)} rows at {width} px: {boxes}"
        for name, b in boxes.items():
            assert 0 <= b["x"] and b["x"] + b["width"] <= width, f"{name} tab off the page: {b}"
        for name, (role, label) in TABS.items():
            page.get_by_role("tab", name=name).click()
            control = page.get_by_role(role, name=label)
            wait_until(lambda c=control: c.first.is_visible(), timeout=20,
                       what=f"{name}'s page shown at {width} px")
    finally:
        page.close()
