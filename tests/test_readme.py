"""The README is a manual that stays true: short, opening with the two commands, every CLI
command in its table, every screenshot shown, and every relative link in it and in docs/*.md
pointing at a file that exists (and, for a Markdown file, at a heading that exists)."""

from __future__ import annotations

import re
from pathlib import Path

import click
import pytest

from app.cli.main import cli

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
MAX_CHARS = 12_000
DOCS = sorted((REPO / "docs").glob("*.md"))

_FENCE = re.compile(r"^\s*```.*?^\s*```[^\n]*$", re.S | re.M)
_CODE = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def _prose(text: str) -> str:
    """The text without fenced blocks and inline code, where a bracket is not a link."""
    return _CODE.sub("", _FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces -> hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip())  # a link: its text
    text = re.sub(r"[^\w\- ]", "", text.lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading anchor of a Markdown file, repeated headings numbered as GitHub does."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    for line in _FENCE.sub("", path.read_text(encoding="utf-8")).splitlines():
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        base = slug(m.group(1))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def broken_links(path: Path) -> list[str]:
    """Relative links of `path` whose file or anchor does not exist, as 'target: why'."""
    bad = []
    for target in _LINK.findall(_prose(path.read_text(encoding="utf-8"))):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{target}: no heading '#{anchor}' in {dest.name}")
    return bad


def test_readme_is_short() -> None:
    n = len(README.read_text(encoding="utf-8"))
    assert n <= MAX_CHARS, f"README.md is {n} characters (at most {MAX_CHARS}): move detail to docs/"


def test_readme_starts_with_the_two_commands() -> None:
    lines = [ln for ln in README.read_text(encoding="utf-8").splitlines() if ln.strip()]
    assert lines[0].startswith("# "), "the README opens with its title"
    assert lines[1].startswith("```"), "the first thing after the title is the commands block"
    assert lines[2].startswith("make demo") and lines[3].startswith("make test"), lines[1:4]


@pytest.mark.parametrize("path", [README, *DOCS], ids=lambda p: p.relative_to(REPO).as_posix())
def test_relative_links_resolve(path: Path) -> None:
    assert not broken_links(path), broken_links(path)


def test_link_checker_finds_a_broken_link(tmp_path: Path) -> None:
    """The checker itself: a missing file and a missing heading are reported, good ones not."""
    (tmp_path / "other.md").write_text("# Other page\n\n## A `code` heading (x)\n")
    page = tmp_path / "page.md"
    page.write_text("# Page\n[ok](other.md#a-code-heading-x) [self](#page) [web](https://x.org)\n"
                    "[gone](missing.md) [no anchor](other.md#nope) `[in code](nowhere.md)`\n"
                    "```\n[in a block](nowhere.md)\n```\n")
    assert broken_links(page) == ["missing.md: no such file",
                                  "other.md#nope: no heading '#nope' in other.md"]


def _commands(group: click.Group, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every command path a user can run: leaves, and groups that run on their own."""
    out = []
    ctx = click.Context(group)
    for name in group.list_commands(ctx):
        cmd = group.get_command(ctx, name)
        path = prefix + (name,)
        if isinstance(cmd, click.Group):
            if cmd.invoke_without_command:
                out.append(path)
            out.extend(_commands(cmd, path))
        else:
            out.append(path)
    return out


def _table_commands(text: str) -> set[tuple[str, ...]]:
    """Command paths named in the first cells of the README's "Commands" table, where
    `import coco\\|yolo PATH` names (import, coco) and (import, yolo)."""
    section = text.split("\n## Commands\n", 1)[1].split("\n## ", 1)[0]
    found: set[tuple[str, ...]] = set()
    for line in section.splitlines():
        m = re.match(r"\|((?:[^|\\]|\\\|)*)\|", line)
        if not m:
            continue
        for span in re.findall(r"`([^`]*)`", m.group(1)):
            words = span.replace("\\|", "|").split()
            if not words:
                continue
            subs = words[1].split("|") if len(words) > 1 and re.fullmatch(r"[a-z][a-z|-]*",
                                                                          words[1]) else []
            found.update((words[0], s) for s in subs) if subs else found.add((words[0],))
    return found


def test_every_command_is_in_the_readme_table() -> None:
    listed = _table_commands(README.read_text(encoding="utf-8"))
    missing = [" ".join(p) for p in _commands(cli) if p not in listed]
    assert not missing, f"commands missing from README's Commands table: {missing}"


def test_every_screenshot_is_shown() -> None:
    text = README.read_text(encoding="utf-8")
    shots = sorted((REPO / "docs" / "screenshots").glob("*.png"))
    assert shots
    missing = [p.name for p in shots if f"docs/screenshots/{p.name}" not in text]
    assert not missing, f"screenshots not in README: {missing}"
