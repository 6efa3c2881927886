"""A normal (non-editable) install runs on its own: no checkout around it, nothing on sys.path
but the installed copy.

The source is copied out of the checkout first (so the build leaves nothing in it), installed
with ``pip install --no-deps --no-build-isolation --target``, and then a benchmark runs from a
folder outside the repository with only that copy on PYTHONPATH: the packages must not find a
repository through ``__file__``, and package data (ui.js) must be installed with them.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("app", "labeling", "inference", "maps")
QUICK_BENCH = "reads"  # the quickest benchmark (a few seconds)

@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The packages installed (not editable) into a fresh folder; -> that folder."""
    base = tmp_path_factory.mktemp("installed")
    src = base / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    for package in PACKAGES:
        shutil.copytree(REPO / package, src / package,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    site = base / "site"
    done = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
         "--no-compile", "--target", str(site), str(src)],
        capture_output=True, text=True, timeout=600, cwd=base)
    assert done.returncode == 0, done.stdout + done.stderr
    return site


def _env(site: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "HAZARDNAV_SHARED"}
    env["PYTHONPATH"] = str(site)
    return env


def _python(site: Path, cwd: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=_env(site))


@pytest.mark.slow
def test_package_data_is_installed(installed: Path) -> None:
    assert (installed / "app" / "ui" / "ui.js").is_file()
    assert not (installed / "pyproject.toml").exists()  # no checkout in the installed folder


@pytest.mark.slow
def test_every_benchmark_imports_from_the_installed_copy(installed: Path, tmp_path: Path) -> None:
    code = (
        "import importlib, json, sys\n"
        "import app, labeling, inference, maps\n"
        "from app.cli.bench import available\n"
        "from inference.environment import child_env, shared_dir\n"
        "files = {m.__name__: m.__file__ for m in (app, labeling, inference, maps)}\n"
        "for name in available():\n"
        "    files['app.bench.' + name] = importlib.import_module('app.bench.' + name).__file__\n"
        "print(json.dumps({'files': files, 'path': sys.path, 'shared': str(shared_dir()),\n"
        "                  'child_pythonpath': child_env().get('PYTHONPATH')}))\n"
    )
    done = _python(installed, tmp_path, "-c", code)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    site = installed.resolve()
    assert len(out["files"]) > len(PACKAGES)
    for name, file in out["files"].items():
        assert Path(file).resolve().is_relative_to(site), (name, file)
    assert not any(Path(p).resolve() == REPO for p in out["path"] if p)
    assert out["shared"] == "None"  # no checkout, no HAZARDNAV_SHARED: no shared data
    assert out["child_pythonpath"] == str(installed)  # left as given, no repository added


@pytest.mark.slow
def test_quickest_benchmark_runs_installed(installed: Path, tmp_path: Path) -> None:
    done = _python(installed, tmp_path, "-m", "app.cli.main", "bench", QUICK_BENCH)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert isinstance(result, dict) and result


def test_a_checkout_child_gets_the_checkout_on_its_path_once() -> None:
    from inference.environment import child_env, package_root

    assert package_root() == REPO
    env = child_env({"PYTHONPATH": "elsewhere"})
    assert env["PYTHONPATH"].split(os.pathsep) == [str(REPO), "elsewhere"]
    assert child_env(env)["PYTHONPATH"] == env["PYTHONPATH"]  # not added twice


def test_shared_data_comes_from_the_environment_first(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    from inference.environment import SHARED_ENV, realdata_dir, shared_dir

    monkeypatch.setenv(SHARED_ENV, str(tmp_path))
    assert shared_dir() == tmp_path
    assert realdata_dir() == tmp_path / "realdata"
    monkeypatch.delenv(SHARED_ENV)
    beside = REPO.parent / "shared"
    assert shared_dir() == (beside if beside.is_dir() else None)
