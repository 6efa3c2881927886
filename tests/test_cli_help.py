"""Every CLI command documents itself: `--help` works and says something for each one."""

from __future__ import annotations

import click

from app.cli.main import cli


def _walk(group: click.Group, prefix: tuple[str, ...] = ()):
    ctx = click.Context(group)
    for name in group.list_commands(ctx):
        cmd = group.get_command(ctx, name)
        yield prefix + (name,), cmd
        if isinstance(cmd, click.Group):
            yield from _walk(cmd, prefix + (name,))


def test_every_command_has_help_text():
    missing = [" ".join(path) for path, cmd in _walk(cli) if not (cmd.help or "").strip()]
    assert not missing, f"commands without help text: {missing}"


def test_every_option_has_help_text():
    missing = []
    for path, cmd in _walk(cli):
        for p in cmd.params:
            if isinstance(p, click.Option) and not p.hidden and not (p.help or "").strip() \
                    and p.name != "help":
                missing.append(f"{' '.join(path)} {p.opts[0]}")
    assert not missing, f"options without help text: {missing}"


def test_top_level_commands_present():
    names = set(cli.list_commands(click.Context(cli)))
    for expected in ("init", "info", "import", "export", "jobs", "worker", "bench", "synth",
                     "train", "eval", "detect", "model", "serve", "demo", "map", "bag"):
        assert expected in names
