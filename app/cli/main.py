"""Entry point of the `hazardnav` console script.

Library errors (HazardnavError) become one readable line and exit code 1 here, in one place,
so no command has to catch them itself.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
from pathlib import Path

import click

import app.cli as cli_pkg
from app.cli.context import CliContext, pass_ctx  # noqa: F401 - pass_ctx re-exported
from labeling.errors import HazardnavError


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option(
    "--db",
    "db_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("hazardnav.db"),
    show_default=True,
    envvar="HAZARDNAV_DB",
    help="SQLite store to work on (media files live in a folder beside it).",
)
@click.pass_context
def cli(ctx: click.Context, db_path: Path) -> None:
    """hazardnav: see and avoid indoor hazards. Label, train, evaluate, plan, operate."""
    ctx.obj = CliContext(db_path=db_path)


def _register_commands() -> None:
    for info in sorted(pkgutil.iter_modules(cli_pkg.__path__), key=lambda m: m.name):
        if info.name == "main":
            continue
        module = importlib.import_module(f"app.cli.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(cli)


_register_commands()


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (also used by tests that call it in-process)."""
    try:
        cli.main(args=argv, prog_name="hazardnav", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("Aborted.", err=True)
        return 1
    except click.ClickException as e:
        e.show()
        return e.exit_code
    except HazardnavError as e:
        click.echo(f"Error: {e}", err=True)
        return 1
    except KeyboardInterrupt:
        click.echo("Interrupted.", err=True)
        return 130
    return 0


if __name__ == "__main__":
    # `python -m app.cli.main` runs this file as __main__; hand over to the importable module
    # so commands and CliContext are the same objects the command modules imported.
    from app.cli.main import main as _main

    sys.exit(_main())
