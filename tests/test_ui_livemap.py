"""Live map in a real browser: the simulated robot runs and is drawn, Pause stops it, and the
zone-coloured path renders in the canvas (green, yellow and red pixels in a screenshot)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from tests.browser import RunningUI, open_browser, screenshot, wait_until

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    from labeling.store import Store

    db = tmp_path_factory.mktemp("ui_live") / "ui.db"
    Store.open(db).close()
    r = RunningUI(db, live=True, live_fps=5.0, ask_name=False)
    yield r
    r.stop()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    yield from open_browser(tmp_path_factory)


def _zone_pixels(png: bytes) -> dict[str, int]:
    """Count saturated green / yellow / red pixels (the map is grey, the robot blue)."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return {
        "green": int(((g > r + 40) & (g > b + 40)).sum()),
        "yellow": int(((r > b + 60) & (g > b + 60) & (np.abs(r - g) < 50)).sum()),
        "red": int(((r > g + 80) & (r > b + 80)).sum()),
    }


def test_robot_runs_and_pause_stops_it(ui, browser):
    page, cid, cs = ui.connect(browser, name=None)
    live = ui.ui.live
    wait_until(lambda: live.updates > 5, timeout=60, what="live map updating")
    page.get_by_role("tab", name="Live map").click(no_wait_after=True)
    page.get_by_role("button", name="Show map").click(no_wait_after=True)
    page.get_by_text("updates/s").first.wait_for(timeout=20_000)
    page.wait_for_timeout(1500)
    screenshot(page, "livemap")
    page.get_by_role("button", name="Pause").click(no_wait_after=True)
    wait_until(lambda: not live.playing.is_set(), what="paused")
    n = live.updates
    page.wait_for_timeout(600)
    assert live.updates <= n + 1
    page.get_by_role("button", name="Play").click(no_wait_after=True)
    wait_until(lambda: live.updates > n + 3, what="playing again")
    # The closed loop: the current camera frame goes to the dataset, flagged for annotation.
    store = ui.ui.state.store
    before = store.images.count()
    page.get_by_role("button", name="Send frame to dataset").click(no_wait_after=True)

    def sent_or_refused():
        if page.get_by_text("No camera frame").count() or page.get_by_text("Could not do that").count() \
                or page.get_by_text("Internal error").count():
            raise AssertionError("the send was refused: " + page.locator(".mantine-Notification-root")
                                 .all_inner_texts().__repr__())
        last = store.images.find()[-1]
        return store.images.count() == before + 1 and last["flagged"] and last

    # a loaded 2-core machine late in the suite can take a while to run the click's callback
    sent = wait_until(sent_or_refused, timeout=60, what="frame sent to the dataset, flagged")
    assert sent["depth_file"] and sent["pose"] is not None and sent["source"] == "synthetic"
    assert store.images.count(needs_review=True) >= 1


def test_coloured_path_renders_in_the_canvas(ui, browser, tmp_path):
    from app.live.view import LiveView
    from maps.hazard_layer import Hazard
    from maps.zones import colour_path

    page, cid, cs = ui.connect(browser, name=None)
    live = ui.ui.live
    wait_until(lambda: live.updates > 2, timeout=60, what="live map built")
    live.playing.clear()
    page.wait_for_timeout(300)
    x0, y0 = live.drive.pose[:2]
    # A straight path that passes a hazard: far (green), nearer (yellow), closest (red).
    xs = np.linspace(x0 - 4.0, x0 + 4.0, 161)
    path = np.stack([xs, np.full_like(xs, y0)], axis=1)
    hazard = Hazard("person", float(x0), float(y0) + 0.5, 0.0)
    cp = colour_path(path, [hazard])
    assert {0, 1, 2} <= set(cp.zones.tolist())
    view = LiveView(pose=(x0 - 4.0, y0, 0.0), trail=np.zeros((0, 2)), segments=cp.segments,
                    segment_zones=cp.zones, hazard_xy=np.zeros((0, 2)),
                    hazard_colours=np.zeros((0, 3), np.uint8), hazard_labels=[])
    with ui.ui.server.atomic():
        live.scene.update(view)
    cam = ui.client(cid).camera
    cam.up_direction = (0.0, 0.0, 1.0)
    cam.position = (x0, y0 - 3.0, 9.0)
    cam.look_at = (x0, y0, 0.0)
    seen: list[dict] = []

    def three_colours():
        png = page.locator("canvas").first.screenshot()
        c = _zone_pixels(png)
        seen.append(c)
        (tmp_path / "canvas.png").write_bytes(png)
        return c if min(c.values()) > 30 else None

    try:
        wait_until(three_colours, timeout=30, what="green, yellow and red path pixels")
    except AssertionError as e:
        raise AssertionError(f"{e}; pixel counts seen: {seen[-3:]}; canvas in {tmp_path}") from None
    screenshot(page, "livemap_zones")
    live.playing.set()
