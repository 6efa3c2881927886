"""Several operators in real browsers: one operator's box edit shows in another operator's
Annotate "History & claims" folder with the first one's name, and "Claim next 20" takes images
that the other operator's page then shows as taken."""

from __future__ import annotations

import numpy as np
import pytest

from tests.browser import RunningUI, open_browser, wait_until

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    from labeling.store import Store

    db = tmp_path_factory.mktemp("ui_operators") / "ui.db"
    s = Store.open(db)
    for i in range(3):
        s.images.add(np.full((480, 640, 3), 60 + 50 * i, np.uint8), name=f"f{i}.png")
    s.boxes.add(1, s.classes.names()[0], 20, 30, 120, 140, author="seed")
    s.close()
    r = RunningUI(db, live=False)
    yield r
    r.stop()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    yield from open_browser(tmp_path_factory)


def test_history_and_claims_between_two_operators(ui, browser):
    page, _, cs = ui.connect(browser, name="alice")
    page2, _, cs2 = ui.connect(browser, name="bob", isolated=True)
    store = ui.ui.state.store
    for p in (page, page2):
        p.get_by_role("tab", name="Annotate").click()
    ann1, ann2 = cs.pages.annotate, cs2.pages.annotate
    ann1.show_image(1)
    ann2.show_image(1)
    wait_until(lambda: ann1.editor.image_id == 1 and ann2.editor.image_id == 1,
               what="both on image 1")
    box = ann1.editor.boxes[0]
    ann1.change_box(box["id"], x1=60.0, x2=160.0)  # alice moves it (a drag's code path)
    line = f"alice** update box {box['id']}"
    wait_until(lambda: line in ann2.history_md.content, timeout=15,
               what="alice's edit in bob's History")
    page2.get_by_text(f"update box {box['id']}").first.wait_for(timeout=30_000)
    row = store.boxes.history(1)[-1]
    assert row["author"] == "alice" and row["before"]["x1"] == 20 and row["after"]["x1"] == 60
    # alice claims the next 20 (all three images); bob's page shows image 1 taken by her
    page.get_by_role("button", name="Claim next 20").click()
    wait_until(lambda: store.images.claimed_by(3) == "alice", what="alice's claims")
    assert "Claimed by you" in wait_until(lambda: ann1.history_md.content
                                          if "Claimed" in ann1.history_md.content else None)
    ann2.show_image(1)
    page2.get_by_text("Taken by alice").first.wait_for(timeout=30_000)
    assert store.images.claim_next("bob", 20) == []


def test_operator_name_rides_on_the_login_link(ui, browser):
    """`?token=T&operator=carol` signs a fresh browser in as carol: no name prompt, the page
    says who is annotating, and her edits carry her name."""
    page, _, cs = ui.connect(browser, name=None, isolated=True, url=ui.url + "&operator=carol")
    wait_until(lambda: cs.author == "carol", timeout=30, what="operator from the link")
    page.get_by_text("Annotator: carol").first.wait_for(timeout=30_000)
    assert not (page.get_by_role("dialog").count()
                and page.get_by_role("dialog").first.is_visible())
    assert "hazardnav_operator" not in page.evaluate("document.cookie")  # read once, dropped
    ann = cs.pages.annotate
    ann.show_image(2)
    wait_until(lambda: ann.editor.image_id == 2, what="image 2 open")
    store = ui.ui.state.store
    box_id = store.boxes.add(2, store.classes.names()[0], 10, 10, 50, 50, author="x")
    ann.sync_boxes()
    ann.change_box(box_id, x2=80.0)
    assert store.boxes.history(2)[-1]["author"] == "carol"


def test_a_bad_operator_in_the_link_is_refused_with_a_reason(ui):
    import urllib.error
    import urllib.request

    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(ui.url + "&operator=" + "x" * 65, timeout=10)
    assert e.value.code == 400 and "at most 64" in e.value.read().decode()


def test_next_skips_images_another_operator_claimed_and_release_frees_them(ui, browser):
    store = ui.ui.state.store
    for i in (1, 2, 3):
        store.images.release([i], store.images.claimed_by(i) or "")
    store.images.claim([2], "dave")
    page, _, cs = ui.connect(browser, name="erin", isolated=True)
    page.get_by_role("tab", name="Annotate").click()
    ann = cs.pages.annotate
    ann.show_image(1)
    wait_until(lambda: ann.editor.image_id == 1, what="image 1 open")
    page.get_by_role("button", name="Next").first.click()
    wait_until(lambda: ann.editor.image_id == 3, what="Next over dave's image 2")
    page.get_by_text("2 images match the filters").first.wait_for(timeout=30_000)
    # erin claims, then releases: her images are free for the others again
    page.get_by_role("button", name="Claim next 20").click()
    wait_until(lambda: store.images.claimed_by(3) == "erin", what="erin's claims")
    page.get_by_role("button", name="Release mine").click()
    wait_until(lambda: store.images.claims_of("erin") == [], what="erin's release")
    assert store.images.claimed_by(2) == "dave"
