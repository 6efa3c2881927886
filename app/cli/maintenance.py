"""`hazardnav gc` and `hazardnav check`: the media folder's clean-up and its integrity check.

Thin over labeling.media_gc (what is left over and safe to remove, dry run by default) and
labeling.media_verify (every media file read back against its sha256).
"""

from __future__ import annotations

import json

import click
from tqdm import tqdm

from app.cli.context import CliContext, pass_ctx
from labeling.errors import HazardnavError


class MediaDamaged(HazardnavError):
    """`hazardnav check` found missing or mismatched media files."""


def human_bytes(n: int) -> str:
    """1536 -> '1.5 KiB'."""
    size = float(n)
    for unit in ("bytes", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{int(size)} bytes" if unit == "bytes" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{n} bytes"


def count(n: int, thing: str) -> str:
    """'1 file', '2 files'."""
    return f"{n} {thing}" if n == 1 else f"{n} {thing}s"


_WHAT = {"orphans": ("orphaned media file", "no image row names them"),
         "staging": ("staging folder", "of imports that died"),
         "checkpoints": ("intermediate checkpoint", "of finished jobs; best.pt and last.pt kept")}


def register(cli: click.Group) -> None:
    @cli.command("gc")
    @click.option("--apply", is_flag=True, help="Remove what is found (default: only report it).")
    @click.option("--keep-checkpoints", is_flag=True,
                  help="Leave finished jobs' intermediate checkpoints alone.")
    @click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
    @pass_ctx
    def gc_cmd(ctx: CliContext, apply: bool, keep_checkpoints: bool, as_json: bool) -> None:
        """Find (and with --apply remove) what the media folder no longer needs.

        Orphaned media files, staging folders of imports that died, and intermediate
        checkpoints of finished jobs. Safe while imports run in other processes: a running
        import's files are never touched. Dry run by default.

        Example: hazardnav gc            (then: hazardnav gc --apply)"""
        from labeling.media_gc import collect

        store = ctx.open_store(create=False)
        try:
            report = collect(store, apply=apply, keep_checkpoints=keep_checkpoints)
        finally:
            store.close()
        if as_json:
            click.echo(json.dumps(report.to_dict()))
            return
        totals = report.totals()
        verb = "removed" if apply else "would remove"
        for key, (thing, why) in _WHAT.items():
            if key == "checkpoints" and keep_checkpoints:
                continue
            t = totals[key]
            click.echo(f"{verb} {count(t['files'], thing)} ({why}): {human_bytes(t['bytes'])}")
        every = totals["all"]
        click.echo(f"{'freed' if apply else 'in all'} {human_bytes(every['bytes'])}"
                   + ("" if apply or not every["files"] else "; run with --apply to remove it"))

    @cli.command("check")
    @click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
    @pass_ctx
    def check_cmd(ctx: CliContext, as_json: bool) -> None:
        """Read every media file back and compare it with its sha256.

        Reports missing and mismatched files with the row that names them (image id, or
        model id for a missing checkpoint); exits with status 1 when anything is wrong.

        Example: hazardnav check --json"""
        from labeling.media_verify import verify_media

        store = ctx.open_store(create=False)
        try:
            with tqdm(total=0, desc="checking media", unit="file", leave=False,
                      disable=as_json) as bar:

                def progress(done: int, total: int) -> None:
                    bar.total = total
                    bar.update(done - bar.n)

                report = verify_media(store, progress=progress)
        finally:
            store.close()
        if as_json:
            click.echo(json.dumps(report.to_dict()))
        else:
            for p in report.problems:
                click.echo(f"{p['kind']} {p['id']}: {p['path']} {p['problem']}"
                           + (f" ({p['detail']})" if p.get("detail") else ""))
            click.echo(f"checked {count(report.files, 'file')} ({human_bytes(report.bytes)}): "
                       + ("every one matches" if report.ok
                          else count(len(report.problems), "problem")))
        if not report.ok:
            raise MediaDamaged(f"{count(len(report.problems), 'media file')} missing or damaged")
