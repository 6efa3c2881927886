"""Shared fixtures: a fresh store on disk and in memory, and the path to ../shared/."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("HAZARDNAV_SHARED", REPO.parent / "shared"))
REALDATA = SHARED / "realdata"

needs_shared = pytest.mark.skipif(
    not REALDATA.is_dir(), reason=f"real public test files not present at {REALDATA}"
)


@pytest.fixture
def store(tmp_path: Path):
    from labeling.store import Store

    s = Store.open(tmp_path / "test.db")
    yield s
    s.close()


@pytest.fixture
def mem_store():
    from labeling.store import Store

    s = Store.memory()
    yield s
    s.close()


@pytest.fixture
def one_torch_thread():
    """torch on one thread for the test (detector tests are faster so on 2 shared cores), then
    the previous setting back."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@contextmanager
def scratch_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A fresh folder under pytest's temporary folder for one hypothesis example, removed after
    it: hypothesis runs many examples per test, and tmp_path is one folder per test."""
    d = tmp_path_factory.mktemp("example")
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)
