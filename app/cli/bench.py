"""`hazardnav bench NAME`: run a benchmark from tests/bench/.

A benchmark module defines `run(full: bool) -> dict`; it prints its own readable table and
returns its figures. This command prints that dict as one JSON object on the last line, so
scripts can read the result with `tail -n1`.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import click

BENCH_DIR = Path(__file__).resolve().parents[2] / "tests" / "bench"


def available() -> list[str]:
    if not BENCH_DIR.is_dir():
        return []
    return sorted(p.stem for p in BENCH_DIR.glob("*.py") if not p.stem.startswith("_"))


def run_bench(name: str, full: bool = False) -> dict:
    path = BENCH_DIR / f"{name}.py"
    if not path.is_file():
        raise click.ClickException(
            f"no benchmark named '{name}' in {BENCH_DIR}; available: {', '.join(available())}"
        )
    spec = importlib.util.spec_from_file_location(f"hazardnav_bench_{name}", path)
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.run(full=full)


def register(cli: click.Group) -> None:
    @cli.command("bench")
    @click.argument("name", required=False)
    @click.option("--full", is_flag=True, help="The long form (minutes, not seconds).")
    def bench(name: str | None, full: bool) -> None:
        """Run benchmark NAME (no NAME: list them). Last line of output is JSON."""
        if not name:
            for n in available():
                click.echo(n)
            return
        result = run_bench(name, full=full)
        click.echo(json.dumps(result, default=float))
