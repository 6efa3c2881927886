"""`hazardnav bench NAME`: run a benchmark from the `app.bench` package.

A benchmark module defines `run(full: bool) -> dict`; it prints its own readable table and
returns its figures. This command prints that dict as one JSON object on the last line, so
scripts can read the result with `tail -n1`. The benchmarks are part of the installed package
(not of tests/), so `hazardnav bench` works in a normal, non-editable install too; a benchmark
whose baseline library (pyastar2d, OMPL, pycocotools...) is missing says so when run.
"""

from __future__ import annotations

import importlib
import json
import pkgutil

import click


def available() -> list[str]:
    import app.bench

    return sorted(m.name for m in pkgutil.iter_modules(app.bench.__path__)
                  if not m.name.startswith("_"))


def run_bench(name: str, full: bool = False) -> dict:
    if name not in available():
        raise click.ClickException(
            f"no benchmark named '{name}'; available: {', '.join(available())}")
    module = importlib.import_module(f"app.bench.{name}")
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
