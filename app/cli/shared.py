"""Pieces several CLI modules use: a command group any module may add to, and the synthetic
benchmark the reference experiments generate or reuse. (No `register`: not a command module.)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from app.cli.progress import fraction_bar


def shared_group(cli: click.Group, name: str, help_text: str) -> click.Group:
    """The group `name`, created by whichever module registers first (modules register in name
    order, so the first one's help text is shown)."""
    grp = cli.commands.get(name)
    if isinstance(grp, click.Group):
        return grp

    @cli.group(name, help=help_text)
    def _g() -> None:
        pass

    return _g


EXPERIMENT_HELP = "Reference experiments (one command each)."


def ensure_synthetic(store: Any, images: int, seed: int) -> int:
    """Generate the synthetic benchmark into a store without synthetic frames; reuse it when
    already there (an interrupted experiment resumes on the same data)."""
    have = len(store.images.ids(source="synthetic"))
    if have:
        click.echo(f"reusing {have} synthetic images already in {store.path}", err=True)
        return have
    from maps.sim.dataset import generate_dataset

    with fraction_bar(f"generating {images} synthetic frames") as (progress, _log):
        generate_dataset(store, images, seed, progress=progress)
    return images


def ui_address(f):
    """The --host / --port / --token / --no-token / --allow-write options of every command that
    serves the UI."""
    f = click.option("--allow-write", "allow_write", multiple=True,
                     type=click.Path(file_okay=False, path_type=Path),
                     help="A folder jobs queued from the UI may write into (repeatable; the "
                          "store's own folder always may).")(f)
    f = click.option("--no-token", is_flag=True,
                     help="No access token (only with --host 127.0.0.1; any local program or "
                          "web page can then drive the UI).")(f)
    f = click.option("--token", default=None, envvar="HAZARDNAV_TOKEN",
                     help="Access token the link carries (default: a new random one per start; "
                          "env HAZARDNAV_TOKEN).")(f)
    f = click.option("--port", default=8080, show_default=True, type=int,
                     help="Port (the next free one is used if it is taken; the URL says which).")(f)
    return click.option("--host", default="127.0.0.1", show_default=True,
                        help="Interface to bind. Keep 127.0.0.1 unless you trust the network "
                             "(the token is sent unencrypted).")(f)
