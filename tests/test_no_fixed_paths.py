"""No test and no library code writes to a fixed absolute path.

A test that wrote a debugging copy to `/tmp/ui/canvas.png` passed only on machines where that
folder happened to exist, and failed `make test` everywhere else. This scan makes that class of
defect fail here, on every machine: string constants naming a fixed absolute folder a program
could write to are refused in tests/ and in the packages, and tests may not use the `tempfile`
module at all (pytest's `tmp_path` / `tmp_path_factory` are the only scratch space).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("app", "labeling", "inference", "maps")
# The shared scratch folders a careless write lands in. (Absolute paths that are only read, such
# as /usr/bin/chromium or the absolute image path inside a real map YAML, are not listed.)
FIXED = re.compile(r"^(/tmp|/var/tmp|/dev/shm)(/|$)")


def _python_files(folder: str) -> list[Path]:
    return sorted(p for p in (REPO / folder).rglob("*.py") if "__pycache__" not in p.parts)


def _docstring_nodes(tree: ast.AST) -> set[int]:
    """ids of string constants that are docstrings (prose may name a path as an example)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def _name(path: Path) -> str:
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else path.name


def fixed_paths(path: Path) -> list[str]:
    """`file:line: '...'` for every string constant that names a fixed absolute folder."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    docs = _docstring_nodes(tree)
    hits = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            if FIXED.match(node.value):
                hits.append(f"{_name(path)}:{node.lineno}: {node.value!r}")
    return hits


def tempfile_uses(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    hits = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import) and any(a.name == "tempfile" for a in node.names):
            hits.append(f"{_name(path)}:{node.lineno}: import tempfile")
        if isinstance(node, ast.ImportFrom) and node.module == "tempfile":
            hits.append(f"{_name(path)}:{node.lineno}: from tempfile import ...")
    return hits


@pytest.mark.parametrize("folder", ("tests", *PACKAGES))
def test_no_fixed_absolute_paths(folder: str) -> None:
    me = Path(__file__).resolve()
    hits = [h for p in _python_files(folder) if p.resolve() != me for h in fixed_paths(p)]
    assert not hits, "fixed absolute paths (use tmp_path, or a folder the user names):\n" + \
        "\n".join(hits)


def test_tests_use_only_pytest_temporary_folders() -> None:
    """Tests may not use tempfile (benchmarks, in app/bench and run outside pytest, may)."""
    hits = [h for p in _python_files("tests") for h in tempfile_uses(p)]
    assert not hits, "tests must use tmp_path / tmp_path_factory, not tempfile:\n" + "\n".join(hits)


def test_the_scan_finds_what_it_should(tmp_path: Path) -> None:
    """The guard itself: it flags the defect that broke `make test`, and not a docstring."""
    bad = tmp_path / "probe.py"
    fixed = "/" + "tmp/ui/canvas.png"  # only the probe file (under tmp_path) holds it whole
    bad.write_text('"""Writes to /tmp/ui in prose only."""\n'
                   'import tempfile\n'
                   f'open("{fixed}", "wb")\n', encoding="utf-8")
    assert fixed_paths(bad) == [f"probe.py:3: '{fixed}'"]
    assert tempfile_uses(bad) == ["probe.py:2: import tempfile"]
