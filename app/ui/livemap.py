"""Live map page (being built)."""

from __future__ import annotations

import viser

from app.ui.state import AppState, ClientState


class LiveMap:
    def __init__(self, server: viser.ViserServer, app: AppState, fps: float = 10.0) -> None:
        self.server, self.app, self.fps = server, app, fps

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass


def build_panel(client: viser.ClientHandle, app: AppState, cs: ClientState):
    return client.gui.add_markdown("Live map")
