"""Annotate's "History & claims" folder: who changed which box of this image and when, and who
has claimed the image (several operators).

A read-only markdown block (the image's claim line, then its newest box edits from
`store.boxes.history`) and a "Claim next 20" button that claims the next 20 unclaimed images for
this browser's operator (`store.images.claim_next`), and "Release mine" that gives them all
back (`store.images.release`); Next skips images others hold (Images folder). The page redraws it whenever its image or
its boxes change, its own edits and other operators' synced ones alike (AnnotatePage.apply).
"""

from __future__ import annotations

from typing import Any

import viser

from app.ui.notify import guarded, notify

SHOWN = 12  # newest history rows listed
CLAIM_BATCH = 20


def build(page: Any) -> viser.GuiMarkdownHandle:
    """The folder's widgets (in the page's tab); returns the markdown refresh() fills."""
    gui = page.client.gui
    with gui.add_folder("History & claims"):
        md = gui.add_markdown("No image yet.")
        claim = gui.add_button(f"Claim next {CLAIM_BATCH}", icon=viser.Icon.HAND_GRAB,
                               hint="Take the next unclaimed images for yourself")
        release = gui.add_button("Release mine", icon=viser.Icon.HAND_STOP,
                                 hint="Give back every image you claimed")

    @claim.on_click
    @guarded(page.client)
    def _(_e: Any) -> None:
        ids = page.app.store.images.claim_next(page.cs.author, CLAIM_BATCH)
        span = f": {ids[0]}..{ids[-1]}" if ids else ""
        notify(page.client, "Claimed", f"{len(ids)} images for {page.cs.author}{span}.",
               "gray", 3.0)
        refresh(page)

    @release.on_click
    @guarded(page.client)
    def _(_e: Any) -> None:
        store, me = page.app.store, page.cs.author
        n = store.images.release(store.images.claims_of(me), me)
        notify(page.client, "Released", f"{n} images {me} held are free again.", "gray", 3.0)
        refresh(page)

    return md


def text(store: Any, image_id: int | None, me: str) -> str:
    """The markdown for one image, seen by operator `me`."""
    if image_id is None:
        return "No image yet."
    holder = store.images.claimed_by(image_id)
    lines = ["Not claimed" if holder is None else "Claimed by you" if holder == me
             else f"**Taken by {holder}**"]
    rows = store.boxes.history(image_id)
    if not rows:
        lines.append("No box edits yet.")
    for r in reversed(rows[-SHOWN:]):
        box = r["after"] or r["before"] or {}
        when = str(r["at"])[:19].replace("T", " ")
        lines.append(f"- {when} **{r['author'] or '?'}** {r['action']} box {r['box_id']} "
                     f"({box.get('class_name', '?')})")
    return "  \n".join(lines[:1]) + "\n\n" + "\n".join(lines[1:])


def refresh(page: Any) -> None:
    md = getattr(page, "history_md", None)
    if md is not None:
        md.content = text(page.app.store, page.editor.image_id, page.cs.author)
