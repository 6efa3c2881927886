"""Live map page: the robot driving through its map, with hazards, zones and its camera.

The data side lives in `app.live` (the sources, the run loop, `LiveView`); the scene nodes in
`app.ui.live_scene`. This page wires them to viser: `LiveMap` is the shared live run drawing
each result into the shared scene and turning a click on the map into a new goal, and
`build_panel` / `refresh_status` are each browser's controls (play, pause, speed, show the map,
send the current frame to the dataset for annotation) and status line.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from app.live.run import LiveRun
from app.live.view import LiveView, live_view
from app.ui.live_scene import LiveScene
from app.ui.notify import guarded, notify
from app.ui.state import AppState, ClientState


class LiveMap(LiveRun):
    """Runs the live source in a thread and draws each frame into the shared scene."""

    def __init__(self, server: viser.ViserServer, app: AppState, fps: float = 10.0,
                 seed: int = 0, bag: str | None = None, map_yaml: str | None = None,
                 rosbridge: str | None = None, mount: Any = None, intrinsics: str | None = None) -> None:
        super().__init__(lambda: app.store, fps=fps, seed=seed, bag=bag, map_yaml=map_yaml,
                         rosbridge=rosbridge, mount=mount, intrinsics=intrinsics)
        self.server, self.app = server, app
        self.scene = LiveScene(server.scene)
        self.scene.on_map_click = self._on_map_click

    def on_source(self, drive: Any) -> None:
        self.scene.set_map(drive.grid)
        world = getattr(drive, "world", None)  # the simulated drive only
        if world is not None:
            self.scene.set_world(world, drive.colours)

    def show(self, res: Any) -> None:
        with self.server.atomic():
            self.scene.update(self.view(res))

    def view(self, res: Any) -> LiveView:
        return live_view(self.drive, self.trail, res)

    def _on_map_click(self, event: Any) -> None:
        @guarded(event.client)
        def run() -> None:
            if self.drive is None:
                return
            o, dvec = np.asarray(event.ray_origin), np.asarray(event.ray_direction)
            if abs(dvec[2]) < 1e-9:
                return
            tt = -o[2] / dvec[2]
            p = o + tt * dvec
            if self.set_goal(float(p[0]), float(p[1])):
                notify(event.client, "New goal", f"({p[0]:.1f}, {p[1]:.1f}) m: replanning",
                       "green", 3.0)

        run()


# ---- per-browser panel ----------------------------------------------------------------------
@dataclass
class LivePanel:
    """One browser's Live map controls."""

    client: viser.ClientHandle
    app: AppState
    status: viser.GuiMarkdownHandle | None = None
    play: viser.GuiButtonGroupHandle | None = None
    speed: viser.GuiSliderHandle | None = None
    show: viser.GuiButtonHandle | None = None
    send: viser.GuiButtonHandle | None = None

    def focus(self) -> None:
        """Point this browser's camera at the robot, from behind and above."""
        live = self.app.live
        if live is None or live.drive is None:
            return
        x, y, _ = live.drive.pose
        cam = self.client.camera
        cam.up_direction = (0.0, 0.0, 1.0)
        cam.fov = float(np.deg2rad(55))
        cam.position = (x - 6.0, y - 9.0, 12.0)
        cam.look_at = (x, y, 0.0)


def build_panel(client: viser.ClientHandle, app: AppState, cs: ClientState) -> LivePanel:
    gui = client.gui
    live: LiveMap | None = app.live
    panel = LivePanel(client=client, app=app)
    panel.status = gui.add_markdown(live.status if live else "Live map is off.")
    play = panel.play = gui.add_button_group("Run", ("Play", "Pause"))
    speed = panel.speed = gui.add_slider("Speed", min=0.25, max=4.0, step=0.25, initial_value=1.0)
    show = panel.show = gui.add_button("Show map", icon=viser.Icon.MAP)
    send = panel.send = gui.add_button("Send frame to dataset", icon=viser.Icon.PHOTO)
    gui.add_markdown("Click the map to set a new goal.")

    @play.on_click
    @guarded(client)
    def _(event) -> None:
        if live is None:
            return
        if event.target.value == "Play":
            live.playing.set()
        else:
            live.playing.clear()

    @speed.on_update
    @guarded(client)
    def _(_e) -> None:
        if live is not None:
            live.speed = float(speed.value)

    @show.on_click
    @guarded(client)
    def _(_e) -> None:
        panel.focus()

    @send.on_click
    @guarded(client)
    def _(_e) -> None:
        iid = live.send_frame_to_dataset() if live else None
        if iid is None:
            notify(client, "No camera frame", "This source has no camera picture to send.", "gray")
        else:
            notify(client, "Sent to annotation", f"Image {iid} (flagged) is in the dataset.",
                   "green")

    return panel


def refresh_status(app: AppState) -> None:
    """Copy the live status line into every browser's Live map panel (when it changed)."""
    live: LiveMap | None = app.live
    if live is None:
        return
    text = live.status
    with app.lock:
        panels = [cs.pages.livemap for cs in app.clients.values()]
    for p in panels:
        if p is not None and p.status is not None and p.status.content != text:
            try:
                p.status.content = text
            except Exception:  # noqa: BLE001 - client gone
                continue
