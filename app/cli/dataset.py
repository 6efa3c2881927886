"""`hazardnav init` and `hazardnav info`: create a store, and say what is in it.

Thin on purpose: open the store, call one method, print. Errors are HazardnavErrors that
app/cli/main.py turns into one line.
"""

from __future__ import annotations

import json

import click

from app.cli.context import CliContext, pass_ctx


def _section(title: str, counts: dict) -> list[str]:
    if not counts:
        return [f"{title}: none"]
    width = max(len(str(k)) for k in counts)
    return [f"{title}:"] + [f"  {str(k).ljust(width)}  {v:>8}" for k, v in counts.items()]


def format_info(info: dict) -> str:
    """The readable form of Store.info() (tables, then per class / split / source)."""
    lines = [f"store   {info['path']}", f"media   {info['media_dir']}",
             f"schema  version {info['schema_version']}", ""]
    lines += _section("rows per table", info["tables"])
    lines += _section("boxes per class", info["boxes_per_class"])
    lines += _section("images per split", info["images_per_split"])
    lines += _section("images per source", info["images_per_source"])
    lines += _section("boxes per source", info["boxes_per_source"])
    lines += _section("boxes per review state", info["boxes_per_review"])
    lines += _section("images", {"with depth": info["images_with_depth"],
                                 "unlabeled": info["images_unlabeled"],
                                 "need review": info["images_need_review"]})
    if info.get("active_models"):
        lines += _section("active model per task", info["active_models"])
    if info.get("jobs_per_state"):
        lines += _section("jobs per state", info["jobs_per_state"])
    return "\n".join(lines)


def register(cli: click.Group) -> None:
    @cli.command("init")
    @pass_ctx
    def init(ctx: CliContext) -> None:
        """Create the store (the --db file and its media folder) if it does not exist.

        Example: hazardnav --db data/hazards.db init
        """
        existed = ctx.db_path.exists()
        store = ctx.open_store(create=True)
        try:
            verb = "opened existing" if existed else "created"
            click.echo(f"{verb} store {store.path} (schema version {store.schema_version})")
            click.echo(f"media folder {store.media_dir}")
            click.echo(f"classes: {', '.join(store.classes.names())}")
        finally:
            store.close()

    @cli.command("info")
    @click.option("--json", "as_json", is_flag=True, help="One JSON object, for scripts.")
    @pass_ctx
    def info(ctx: CliContext, as_json: bool) -> None:
        """Counts per table, boxes per class, images per split and source.

        Example: hazardnav info --json
        """
        store = ctx.open_store(create=False)
        try:
            data = store.info()
        finally:
            store.close()
        click.echo(json.dumps(data, indent=2) if as_json else format_info(data))
