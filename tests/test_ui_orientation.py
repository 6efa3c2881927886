"""Which way up the pictures are, read from the page's pixels in a real browser.

Boxes, stixel marks and clicks use the stored (right-side-up) pixel coordinates; the picture
under them must be drawn the same way up, or a box drawn around what the operator sees is
stored around the mirrored region. Every check here looks at what the browser drew: an image
whose top half is red and bottom half blue must show red above blue, a stored box around the
red half must enclose red, a box dragged over the red the operator sees must be stored in the
red half; the same for stixel marks, the depth overlay, the Live map's camera picture and its
occupancy map.
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from app.ui import scene as sn
from tests.browser import RunningUI, open_browser, screen_point, wait_until

pytestmark = pytest.mark.browser

W, H = 640, 480
BOX = (100.0, 40.0, 540.0, 200.0)  # around the red half, well inside it
STIXEL_STRIPE, STIXEL_ROW = 10, 400  # a mark in the blue half (stripe 10: pixels 200..219)


def _make_store(path) -> None:
    from labeling.store import Store

    s = Store.open(path)
    img = np.zeros((H, W, 3), np.uint8)
    img[: H // 2] = (255, 0, 0)
    img[H // 2 :] = (0, 0, 255)
    depth = np.zeros((H, W), np.uint16)
    depth[: H // 2] = 800  # top: 0.8 m; bottom: no return (drawn black by the overlay)
    s.images.add(img, split="train", source="synthetic", depth=depth, name="red_over_blue.png")
    s.classes.add("probe", colour="#00ff00")
    s.boxes.add(1, "probe", *BOX, author="seed")
    s.stixels.set_stripe(1, STIXEL_STRIPE, STIXEL_ROW, expected_version=0, author="seed", stripe_width=20)
    s.close()


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    db = tmp_path_factory.mktemp("ui_orientation") / "ui.db"
    _make_store(db)
    r = RunningUI(db, live=False, ask_name=False)
    yield r
    r.stop()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    yield from open_browser(tmp_path_factory)


@pytest.fixture(scope="module")
def tab(ui, browser):
    page, cid, cs = ui.connect(browser, name=None)
    wait_until(lambda: cs.annotate.image_id == 1, what="the image shown")
    page.get_by_role("button", name="Show image").click()
    wait_until(lambda: np.linalg.norm(np.asarray(ui.client(cid).camera.look_at)
                                      - sn.ANNOTATE_ORIGIN) < 20, what="camera on the image")
    return page, cid, cs


PANEL_PX = 400  # viser's control panel on the right of the page: not part of the scene


def pixels(page) -> np.ndarray:
    """The scene as the browser drew it, HxWx3 int (the control panel's columns blanked)."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(int)
    img[:, img.shape[1] - PANEL_PX :] = 255
    return img


def red(img: np.ndarray) -> np.ndarray:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r > 170) & (g < 90) & (b < 90)


def blue(img: np.ndarray) -> np.ndarray:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (b > 170) & (r < 90) & (g < 90)


def green(img: np.ndarray) -> np.ndarray:
    """The probe class's box lines (#00ff00, drawn about (147, 228, 89) by viser's shading)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (g > 170) & (g > r + 40) & (b < 140)


def largest(mask: np.ndarray) -> np.ndarray:
    """The largest connected part of a mask (the picture, not the red axis of viser's gizmo)."""
    from scipy import ndimage

    labels, n = ndimage.label(mask)
    if n == 0:
        return mask
    sizes = np.bincount(labels.ravel())[1:]
    return labels == 1 + int(np.argmax(sizes))


def mean_y(mask: np.ndarray) -> float:
    return float(np.nonzero(mask)[0].mean())


def extent(mask: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    return int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())


def _screen(ui, cid, u, v) -> tuple[float, float]:
    return screen_point(ui.client(cid), sn.pixel_to_world(sn.ANNOTATE_ORIGIN, W, H, u, v))


def _drawn(page, predicate, what: str) -> np.ndarray:
    """Screenshots until the page shows what `predicate` looks for (software WebGL is slow)."""
    return wait_until(lambda: (lambda img: [img] if predicate(img) else None)(pixels(page)),
                      timeout=30, what=what)[0]


def test_red_half_is_drawn_above_the_blue_half(ui, tab):
    page, cid, _ = tab
    img = _drawn(page, lambda i: red(i).sum() > 5000 and blue(i).sum() > 5000,
                 "the red and blue halves drawn")
    assert mean_y(red(img)) < mean_y(blue(img)), "the picture is drawn upside down"
    # and the stored coordinates agree with the picture: pixel (320, 120) is red on screen
    for (u, v), want in (((320, 120), red), ((320, 360), blue)):
        x, y = (int(round(c)) for c in _screen(ui, cid, u, v))
        patch = img[y - 3 : y + 4, x - 3 : x + 4]
        assert want(patch).mean() > 0.8, f"image pixel ({u}, {v}) is drawn {patch.mean((0, 1))}"


def test_a_stored_box_around_the_red_half_is_drawn_over_red(ui, tab):
    page, _, _ = tab
    img = _drawn(page, lambda i: green(i).sum() > 200, "the stored box drawn")
    x1, y1, x2, y2 = extent(largest(green(img)))
    inside = img[y1 + 6 : y2 - 5, x1 + 6 : x2 - 5]
    assert red(inside).mean() > 0.9, f"the box encloses {red(inside).mean():.0%} red"
    assert blue(inside).mean() < 0.02


def test_a_box_dragged_over_red_is_stored_in_the_red_half(ui, tab):
    page, cid, cs = tab
    store = ui.ui.state.store
    ann = cs.pages.annotate
    ann.gui.tool.value = "Draw"
    img = _drawn(page, lambda i: red(i).sum() > 5000, "the red half drawn")
    # where the operator SEES red (from the pixels, not from our own coordinates), minus the
    # stored box's lines
    rx1, ry1, rx2, ry2 = extent(largest(red(img)))
    a = (rx1 + 0.15 * (rx2 - rx1), ry1 + 0.15 * (ry2 - ry1))
    b = (rx1 + 0.85 * (rx2 - rx1), ry1 + 0.85 * (ry2 - ry1))
    before = {bx["id"] for bx in store.boxes.of_image(1)}
    page.mouse.move(*a)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(a[0] + (b[0] - a[0]) * k / 10, a[1] + (b[1] - a[1]) * k / 10)
        page.wait_for_timeout(30)
    page.mouse.up()
    new = wait_until(lambda: [bx for bx in store.boxes.of_image(1) if bx["id"] not in before],
                     what="dragged box stored")
    box = new[0]
    assert box["y2"] <= H / 2 + 2, f"a box dragged over red was stored at {box}"
    assert box["y2"] - box["y1"] > 0.5 * H / 2, box
    for bx in new:
        store.boxes.delete(bx["id"], bx["version"])
    ann.reload()


def test_stixel_marks_sit_where_they_are_stored_and_clicks_land_there(ui, tab):
    page, cid, cs = tab
    store = ui.ui.state.store
    ann = cs.pages.annotate
    ann.gui.mode.value = "Stixels"
    try:
        # the mark stored at row 400 is red on the BLUE half: it must be drawn below the
        # red/blue boundary the page shows, in the stripe's columns
        sx0, _ = _screen(ui, cid, STIXEL_STRIPE * 20 + 4, 0)
        sx1, _ = _screen(ui, cid, STIXEL_STRIPE * 20 + 15, 0)

        def mark_below_boundary(img):
            cols = red(img[:, int(sx0) : int(sx1)])
            bx = blue(img[:, int(sx0) - 30 : int(sx0) - 10])
            if not bx.any():
                return False
            boundary = np.nonzero(bx)[0].min()
            return (cols[boundary + 3 :].sum() > 10)

        img = _drawn(page, mark_below_boundary, "the stixel mark drawn in the blue half")
        boundary = np.nonzero(blue(img[:, int(sx0) - 30 : int(sx0) - 10]))[0].min()
        ys = np.nonzero(red(img[:, int(sx0) : int(sx1)])[boundary + 3 :])[0] + boundary + 3
        _, want_y = _screen(ui, cid, STIXEL_STRIPE * 20 + 10, STIXEL_ROW)
        assert abs(float(np.median(ys)) - want_y) < 6, (np.median(ys), want_y)
        # a click on the blue the operator sees sets a row in the blue half
        bx1, by1, bx2, by2 = extent(largest(blue(img)))
        def clicked_row():
            # any stripe but the one stored before: which stripe 45 px in from the picture's
            # left edge falls in depends on how large the page draws the picture
            r = store.stixels.of_image(1)
            return r if any(v is not None for i, v in enumerate(r) if i != STIXEL_STRIPE) else None

        page.mouse.click(bx1 + 45, by1 + 0.5 * (by2 - by1))
        rows = wait_until(clicked_row, what=f"a stixel row set by the click (rows {store.stixels.of_image(1)})")
        set_rows = [r for i, r in enumerate(rows) if r is not None and i != STIXEL_STRIPE]
        assert set_rows and all(r > H / 2 for r in set_rows), rows
    finally:
        ann.gui.mode.value = "Boxes"


def test_depth_overlay_is_drawn_the_same_way_up(ui, tab):
    page, cid, cs = tab
    ann = cs.pages.annotate
    ann.gui.depth_on.value = True
    try:
        # the bottom half has no depth: the overlay darkens it; the top half keeps colour
        def overlay_drawn(img):
            x, y = (int(round(c)) for c in _screen(ui, cid, 320, 360))
            return img[y - 3 : y + 4, x - 3 : x + 4, 2].mean() < 160

        img = _drawn(page, overlay_drawn, "the depth overlay over the blue half")
        xt, yt = (int(round(c)) for c in _screen(ui, cid, 320, 120))
        xb, yb = (int(round(c)) for c in _screen(ui, cid, 320, 360))
        top = img[yt - 3 : yt + 4, xt - 3 : xt + 4].reshape(-1, 3).mean(0)
        bottom = img[yb - 3 : yb + 4, xb - 3 : xb + 4].reshape(-1, 3).mean(0)
        assert bottom.sum() < 200, f"no-depth half not darkened: {bottom}"
        assert top.sum() > 200 and top[0] > 60, f"depth half drawn dark: {top}"
    finally:
        ann.gui.depth_on.value = False


def test_live_map_camera_picture_and_occupancy_map_are_the_right_way_up(ui, tab):
    """The frustum's picture (red over blue) seen from behind the camera, and the occupancy
    map seen from above with +y up: an obstacle at high y, low x is drawn top left."""
    from app.live.view import LiveView, camera_pose
    from inference.camera import CameraMount
    from maps.grid import OccupancyGrid

    page, cid, _ = tab
    live = ui.ui.live
    data = np.zeros((100, 100), np.int8)  # row 0 = lowest y
    data[70:95, 5:30] = 100  # high y, low x: top left seen from above
    grid = OccupancyGrid(data=data, resolution=0.1, origin=(20.0, 20.0, 0.0))
    frame = np.zeros((120, 160, 3), np.uint8)
    frame[:60] = (255, 0, 0)
    frame[60:] = (0, 0, 255)
    wxyz, pos = camera_pose((25.0, 25.0, 0.0), CameraMount(height=0.5, pitch=0.0, forward=0.0))
    view = LiveView(pose=(25.0, 25.0, 0.0), trail=np.zeros((0, 2)), segments=np.zeros((0, 2, 3)),
                    segment_zones=np.zeros(0, np.int64), hazard_xy=np.zeros((0, 2)),
                    hazard_colours=np.zeros((0, 3), np.uint8), hazard_labels=[],
                    frame_rgb=frame, camera_wxyz=wxyz, camera_position=pos,
                    camera_fov=1.0, camera_aspect=4 / 3)
    with ui.ui.server.atomic():
        live.scene.set_map(grid)
        live.scene.update(view)
    cam = ui.client(cid).camera
    cam.up_direction = (0.0, 0.0, 1.0)
    cam.position = (23.5, 25.0, 0.55)  # behind the camera, looking where it looks (+x)
    cam.look_at = (26.0, 25.0, 0.5)
    img = _drawn(page, lambda i: red(i).sum() > 300 and blue(i).sum() > 300,
                 "the camera picture in the frustum")
    assert mean_y(red(img)) < mean_y(blue(img)), "the Live map's camera picture is upside down"

    cam.position = (25.0, 24.99, 14.0)
    cam.look_at = (25.0, 25.0, 0.0)
    cam.up_direction = (0.0, 1.0, 0.0)

    def dark(i):
        return (i.max(axis=2) < 70) & (i.min(axis=2) > 10)

    def light(i):  # free cells (235 grey); the page around them is white
        return (i.min(axis=2) > 222) & (i.max(axis=2) < 247)

    # from the view before (behind the frustum) the map is also in sight: wait until the
    # browser reports the camera above the map, and for a frame drawn from there
    wait_until(lambda: ui.client(cid).camera.position[2] > 13.0, timeout=30,
               what="the camera above the map")
    page.wait_for_timeout(1500)
    img = _drawn(page, lambda i: dark(i).sum() > 500 and light(i).sum() > 5000,
                 "the occupancy map from above")
    ys, xs = np.nonzero(largest(dark(img)))
    lys, lxs = np.nonzero(largest(light(img)))
    assert ys.mean() < lys.mean() and xs.mean() < lxs.mean(), (
        f"obstacle drawn at ({xs.mean():.0f}, {ys.mean():.0f}), free space around "
        f"({lxs.mean():.0f}, {lys.mean():.0f}): the map is mirrored")
