"""What every command receives (the store's path) and the decorator that passes it.

Its own module, not main.py: a command module importing main.py started the registration of
every command while that module was itself half imported, so whichever command module was
imported first (a test importing app.cli.serve) went missing from the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import click


@dataclass
class CliContext:
    """What every command receives: where the store is. Opening it is the command's job."""

    db_path: Path

    def open_store(self, create: bool = True):  # -> labeling.store.Store
        from labeling.store import Store

        return Store.open(self.db_path, create=create)


pass_ctx = click.make_pass_decorator(CliContext)
