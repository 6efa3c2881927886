"""The operator UI: one viser server, four tabs (Annotate, Review, Jobs, Live map) per browser.

Each browser gets its own GUI and its own Annotate/Review scene nodes (two annotators look at
different images); the Live map is one shared robot run drawn in the shared scene. Each browser
is asked once for an annotator name, kept in its localStorage, so every edit has an author.

viser listens on an internal loopback port; browsers reach it through the gateway
(app/ui/gateway.py) on the public one, which lets in only holders of the server's token.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import viser

from app.ui import annotate, jobs_page, livemap, review
from app.ui.gateway import LOOPBACK, Gateway, guard_viser, new_token
from app.ui.notify import guarded, notify
from app.ui.scene import ANNOTATE_ORIGIN, plane_camera
from app.ui.state import DEFAULT_AUTHOR, AppState, ClientState, StoreHub

log = logging.getLogger("hazardnav.ui")

TAB_NAMES = ("Annotate", "Review", "Jobs", "Live map")
AUTHOR_KEY = "hazardnav.author"


@dataclass
class UiOptions:
    host: str = "127.0.0.1"
    port: int = 8080
    live: bool = True  # run the simulated robot on the Live map
    live_fps: float = 10.0
    ask_name: bool = True
    refresh_s: float = 0.5  # how often the Jobs list polls the store
    bag: str | None = None  # replay this ROS bag on the Live map instead of the simulator
    map_yaml: str | None = None  # map_server YAML for the bag replay's ground plane
    rosbridge: str | None = None  # ws://HOST:9090 of a live robot (instead of the simulator)
    mount: Any = None  # the bag's / robot's CameraMount (None: the default mount)
    token: str | None = None  # the access token (None: a fresh random one)
    no_token: bool = False  # no token at all (refused unless host is loopback)
    intrinsics: str | None = None  # an intrinsics file used instead of the source's CameraInfo
    allow_write: tuple[str, ...] = ()  # folders UI jobs may write into, besides the store's


class HazardnavUI:
    """Owns the viser server, the shared state and the background refresh thread."""

    def __init__(self, db_path: Path, options: UiOptions | None = None) -> None:
        self.options = options or UiOptions()
        self.state = AppState(stores=StoreHub(Path(db_path)), write_roots=(
            Path(db_path).resolve().parent, *(Path(p).resolve() for p in self.options.allow_write)))
        self.state.stores.get()  # open (and migrate) now: a bad path fails before serving
        opts = self.options
        if opts.no_token and opts.host not in LOOPBACK:
            from labeling.errors import HazardnavError

            raise HazardnavError(f"--no-token is only allowed on 127.0.0.1, not on {opts.host}")
        self.token = None if opts.no_token else (opts.token or new_token())
        secret = new_token()
        # viser on an OS-chosen loopback port, refusing all but the gateway; the gateway on
        # the address the operator asked for (the next free port if it is taken)
        self.server = viser.ViserServer(host="127.0.0.1", port=0, label="hazardnav",
                                        verbose=False)
        guard_viser(self.server, secret)
        self.gateway = Gateway(upstream_port=self.server.get_port(), host=opts.host,
                               port=opts.port, token=self.token, gateway_secret=secret)
        self.gateway.start()
        pos, look, up = plane_camera(ANNOTATE_ORIGIN, 640, 480)
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.up = tuple(pos), tuple(look), tuple(up)
        cam.fov = float(annotate.PLANE_FOV)
        # The wide panel keeps the four tabs on one row at 1280 px and up (at "medium" the
        # Live map tab wrapped onto a second row, or was not drawn at all).
        self.server.gui.configure_theme(control_width="large", show_share_button=False)
        self.server.scene.set_up_direction("+z")
        # Flat, unshadowed lighting: everything here is maps and pictures, and shadow maps make
        # software-WebGL browsers (no GPU) crawl.
        self.server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.server.scene.configure_environment_map(hdri=None)
        self._stop = threading.Event()
        self.live = livemap.LiveMap(self.server, self.state, fps=self.options.live_fps,
                                    bag=self.options.bag, map_yaml=self.options.map_yaml,
                                    rosbridge=self.options.rosbridge, mount=self.options.mount,
                                    intrinsics=self.options.intrinsics)
        self.state.live = self.live
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._refresher = threading.Thread(target=self._refresh_loop, name="ui-refresh", daemon=True)
        self._refresher.start()
        if self.options.live:
            self.live.start()

    # ---- public -------------------------------------------------------------------------
    @property
    def port(self) -> int:
        """The public port (the gateway's), which may differ from the one asked for."""
        return self.gateway.port

    @property
    def base_url(self) -> str:
        host = self.options.host
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{shown}:{self.port}"

    @property
    def url(self) -> str:
        """The link to open: it carries the token (a browser keeps it in a cookie after)."""
        return self.base_url + (f"/?token={self.token}" if self.token else "/")

    def stop(self) -> None:
        self._stop.set()
        self.live.stop()
        self.gateway.stop()
        self.server.stop()
        self._refresher.join(timeout=2.0)
        self.state.stores.close()

    # ---- per client ---------------------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        cs = ClientState(client_id=client.client_id)
        with self.state.lock:
            self.state.clients[client.client_id] = cs
        try:
            self._build_client(client, cs)
        except Exception as e:  # noqa: BLE001 - a broken page must not kill the connection
            log.exception("building the UI for client %s failed", client.client_id)
            notify(client, "Internal error", f"building the UI failed: {e}", "red", None)
        if self.options.ask_name:
            threading.Thread(target=self._ask_name, args=(client, cs), daemon=True).start()

    def _build_client(self, client: viser.ClientHandle, cs: ClientState) -> None:
        pages = cs.pages
        pages.author_md = client.gui.add_markdown(f"Annotator: **{cs.author}**")
        tabs = client.gui.add_tab_group()
        # Every tab first, then the pages in them: a page that is slow to build (the first
        # Jobs page imports the job kinds) must not keep the later tabs off the page.
        icons = (viser.Icon.PENCIL, viser.Icon.CHECKLIST, viser.Icon.LIST_CHECK, viser.Icon.MAP)
        annotate_tab, review_tab, jobs_tab, live_tab = (
            tabs.add_tab(name, icon) for name, icon in zip(TAB_NAMES, icons, strict=True))
        with annotate_tab:
            pages.annotate = annotate.build(client, self.state, cs)
        with review_tab:
            pages.review = review.build(client, self.state, cs)
        with jobs_tab:
            pages.jobs = jobs_page.build(client, self.state, cs)
        with live_tab:  # last: tests take the Live map panel as "all pages built"
            pages.livemap = livemap.build_panel(client, self.state, cs)
        pages.tabs = tabs

    def _ask_name(self, client: viser.ClientHandle, cs: ClientState) -> None:
        """Use the name this browser gave before; else ask once in a modal."""
        try:
            name = client.local_storage.get_item(AUTHOR_KEY, timeout=10.0)
        except Exception:  # noqa: BLE001 - no storage: just ask
            name = None
        if name:
            self._set_author(client, cs, name)
            return
        with client.gui.add_modal("Who is annotating?") as modal:
            client.gui.add_markdown("Your name is saved with every edit you make.")
            text = client.gui.add_text("Annotator name", initial_value="")
            ok = client.gui.add_button("Start")

        @ok.on_click
        @guarded(client)
        def _(_event) -> None:
            value = text.value.strip()
            if not value:
                notify(client, "Name needed", "Type a name so your edits carry it.", "orange")
                return
            client.local_storage.set_item(AUTHOR_KEY, value)
            self._set_author(client, cs, value)
            modal.close()

        cs.pages.name_modal = modal

    def _set_author(self, client: viser.ClientHandle, cs: ClientState, name: str) -> None:
        cs.author = name or DEFAULT_AUTHOR
        md = cs.pages.author_md
        if md is not None:
            md.content = f"Annotator: **{cs.author}**"

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self.state.lock:
            self.state.clients.pop(client.client_id, None)

    # ---- background ---------------------------------------------------------------------
    def _refresh_loop(self) -> None:
        """Poll the store and push what changed to every page: jobs, other operators' box edits,
        new detection runs, the live status."""
        while not self._stop.wait(self.options.refresh_s):
            try:
                jobs_page.refresh_all(self.server, self.state)
                annotate.sync_all(self.state)
                review.refresh_runs_all(self.state)
                livemap.refresh_status(self.state)
            except Exception:  # noqa: BLE001 - keep refreshing; log once per failure
                log.exception("jobs refresh failed")


def serve(db_path: Path, options: UiOptions | None = None) -> HazardnavUI:
    """Start the UI (non-blocking); the caller keeps the process alive and calls stop()."""
    return HazardnavUI(db_path, options)
