"""Benchmarks ship in the package (app/bench), so `hazardnav bench` works in a non-editable
install; each one is a module with `run(full) -> dict`."""

from __future__ import annotations

import importlib
import inspect

from app.cli.bench import available
from app.cli.main import main


def test_every_benchmark_is_a_package_module_with_run() -> None:
    names = available()
    assert {"live", "backbones", "detector", "store", "livemap", "planning"} <= set(names)
    for name in names:
        module = importlib.import_module(f"app.bench.{name}")
        assert module.__file__ and "/app/bench/" in module.__file__.replace("\\", "/")
        assert list(inspect.signature(module.run).parameters) == ["full"], name


def test_an_unknown_benchmark_names_the_ones_there_are(capsys) -> None:
    assert main(["bench", "nope"]) != 0
    err = capsys.readouterr().err
    assert "no benchmark named 'nope'" in err and "live" in err
