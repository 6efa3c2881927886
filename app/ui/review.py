"""Review page (being built)."""

from __future__ import annotations

from dataclasses import dataclass

import viser

from app.ui.state import AppState, ClientState


@dataclass
class ReviewPage:
    client: viser.ClientHandle
    app: AppState
    cs: ClientState

    def open_run(self, run_id: int) -> None:
        self.cs.review.run_id = run_id


def build(client: viser.ClientHandle, app: AppState, cs: ClientState) -> ReviewPage:
    client.gui.add_markdown("Pick a run to review.")
    return ReviewPage(client, app, cs)
