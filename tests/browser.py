"""Shared Playwright helpers for the UI's real-browser tests.

Why a helper module: every browser test needs the same Debian Chromium launch (flags from the
brief, a fresh profile), the same "wait until viser has connected and drawn" logic, and the same
skip-or-fail rule when Chromium is missing (skip locally, fail under CI=true so CI never passes
by skipping). Tests share one browser per module through the `browser` fixture.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from app.ui.chromium import CHROMIUM, CHROMIUM_ARGS, VIEWPORT, screen_point  # noqa: F401

# Where screenshots go: under pytest's temporary folder (set by `open_browser`), so a test run
# leaves the tree and the machine as they were; `make screenshots` points this at
# docs/screenshots (the README's pictures) to refresh them.
_SCREENSHOTS_ENV = os.environ.get("HAZARDNAV_SCREENSHOTS")
SCREENSHOTS: Path | None = Path(_SCREENSHOTS_ENV) if _SCREENSHOTS_ENV else None


def require_chromium() -> None:
    """Skip (or fail under CI=true) when the Debian Chromium or Playwright is not installed."""
    reason = None
    if not CHROMIUM.is_file():
        reason = f"Chromium not found at {CHROMIUM} (install Debian's chromium: make browser)"
    else:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError:
            reason = "python package playwright is not installed"
    if reason is None:
        return
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(reason)
    pytest.skip(reason)


class Browser:
    """One Chromium process with a fresh profile; pages are opened per test."""

    def __init__(self, root: Path) -> None:
        from playwright.sync_api import sync_playwright

        self._root = Path(root)
        self._profile = str(self._fresh_dir("profile"))
        self._pw = sync_playwright().start()
        self.context = self._pw.chromium.launch_persistent_context(
            self._profile,
            executable_path=str(CHROMIUM),
            args=CHROMIUM_ARGS,
            headless=True,
            viewport=VIEWPORT,
        )

    def _fresh_dir(self, prefix: str) -> Path:
        """A new folder under this browser's pytest temporary folder (a fresh profile)."""
        n = len(list(self._root.glob(f"{prefix}-*")))
        d = self._root / f"{prefix}-{n}"
        d.mkdir(parents=True)
        return d

    def new_page(self, url: str):
        page = self.context.new_page()
        page.goto(url)
        return page

    def new_isolated_page(self, url: str):
        """A page in a separate browser context: its own localStorage, like a second browser."""
        browser = self.context.browser
        if browser is None:  # persistent contexts have no Browser object; use a second profile
            ctx = self._pw.chromium.launch_persistent_context(
                str(self._fresh_dir("profile")),
                executable_path=str(CHROMIUM),
                args=CHROMIUM_ARGS,
                headless=True,
                viewport=VIEWPORT,
            )
            self._extra = getattr(self, "_extra", []) + [ctx]
            page = ctx.pages[0] if ctx.pages else ctx.new_page()
        else:
            page = browser.new_context(viewport=VIEWPORT).new_page()
        page.goto(url)
        return page

    def close(self) -> None:
        for ctx in getattr(self, "_extra", []):
            ctx.close()
        self.context.close()
        self._pw.stop()
        shutil.rmtree(self._profile, ignore_errors=True)


def open_browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Browser]:
    """Generator body for a module-scoped fixture: `yield from open_browser(tmp_path_factory)`.

    The browser profile and (unless `make screenshots` named a folder) the screenshots live
    under pytest's temporary folder: a test writes nowhere else."""
    global SCREENSHOTS
    require_chromium()
    if SCREENSHOTS is None:
        SCREENSHOTS = tmp_path_factory.getbasetemp() / "screenshots"
    b = Browser(tmp_path_factory.mktemp("chromium"))
    try:
        yield b
    finally:
        b.close()


def wait_until(predicate: Callable[[], object], timeout: float = 30.0, what: str = "") -> object:
    """Poll a server-side condition (scene state, DB rows) instead of sleeping a fixed time."""
    deadline = time.monotonic() + timeout
    last_exc: Exception | None = None
    while time.monotonic() < deadline:
        try:
            value = predicate()
            if value:
                return value
        except Exception as e:  # noqa: BLE001 - keep polling; report the last failure
            last_exc = e
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout:.0f}s waiting for {what or predicate}"
                         + (f" (last error: {last_exc!r})" if last_exc else ""))


def canvas_box(page) -> dict:
    """Bounding box of viser's WebGL canvas on the page (CSS pixels)."""
    canvas = page.locator("canvas").first
    canvas.wait_for(state="visible", timeout=30_000)
    box = canvas.bounding_box()
    assert box is not None, "viser canvas has no bounding box"
    return box


def screenshot(page, name: str) -> Path:
    """Write SCREENSHOTS/NAME.png (docs/screenshots under `make screenshots`: the README's)."""
    folder = SCREENSHOTS
    assert folder is not None, "screenshot() needs a browser from open_browser() first"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.png"
    page.screenshot(path=str(path))
    return path


def click_tab(page, label: str) -> None:
    page.get_by_role("tab", name=label).click()


# ---- a running UI and a connected browser tab -----------------------------------------------
class RunningUI:
    """A real HazardnavUI in this process on a free port (viser takes the next free one)."""

    def __init__(self, db_path: Path, **options) -> None:
        from app.ui.server import HazardnavUI, UiOptions

        options.setdefault("port", 8400 + os.getpid() % 500)
        self.ui = HazardnavUI(Path(db_path), UiOptions(**options))

    @property
    def url(self) -> str:
        return self.ui.url

    def connect(self, browser: Browser, name: str | None = "tester", isolated: bool = False,
                url: str | None = None):
        """Open a tab (`url`: another link than the server's), answer the annotator-name
        prompt; returns (page, client_id, ClientState)."""
        before = set(self.ui.state.clients)
        url = url or self.url
        page = browser.new_isolated_page(url) if isolated else browser.new_page(url)
        page.get_by_role("tab", name="Annotate").wait_for(timeout=60_000)
        new = wait_until(lambda: set(self.ui.state.clients) - before, what="client connected")
        cid = max(new)
        cs = self.ui.state.clients[cid]
        if name is not None and self.ui.options.ask_name:
            dialog = page.get_by_role("dialog")
            how = wait_until(lambda: "stored" if cs.author == name else
                             ("ask" if dialog.count() and dialog.first.is_visible() else None),
                             timeout=90, what="name prompt or stored name")
            if how == "stored":  # this browser profile already gave its name
                name = None
        if name is not None and self.ui.options.ask_name:
            field = page.get_by_role("dialog").locator("input").first
            field.wait_for(timeout=30_000)
            field.fill(name)
            page.get_by_role("dialog").get_by_role("button", name="Start").click()
            wait_until(lambda: cs.author == name, what=f"author set to {name}")
        wait_until(lambda: cs.pages.livemap is not None, what="pages built")
        client = self.ui.server.get_clients()[cid]
        wait_until(lambda: _camera_ready(client), what="camera reported")
        return page, cid, cs

    def client(self, cid: int):
        return self.ui.server.get_clients()[cid]

    def stop(self) -> None:
        self.ui.stop()


def _camera_ready(client) -> bool:
    try:
        return client.camera.update_timestamp > 0
    except AssertionError:
        return False




def label_drawn(ui: RunningUI, page, cid: int, origin, u: float, v: float) -> bool:
    """A light label just above image pixel (u, v) of the picture at `origin` (a box's
    top-left corner): the labels are drawn in the canvas, not as page text, so the page's
    pixels are read. A white label with dark text reads ~165 there; a mid-grey picture ~128."""
    import io

    import numpy as np
    from PIL import Image

    from app.ui import scene as sn

    x, y = screen_point(ui.client(cid), sn.pixel_to_world(origin, 640, 480, u, v))
    png = page.screenshot(clip={"x": x + 4, "y": y - 9, "width": 20, "height": 5})
    return np.asarray(Image.open(io.BytesIO(png)).convert("L"), float).mean() > 148
