"""Where this installation lives: the child-process environment and the optional shared data.

The four packages (labeling, inference, maps, app) are installed together, editable in a
checkout or as a normal wheel in site-packages, so nothing may assume a repository around
them. Child processes run ``sys.executable -m <module>``; ``child_env`` adds the folder the
packages were imported from to PYTHONPATH only when the child could not find them otherwise
(a checkout), never when they are installed. The public test and benchmark data
(``shared/realdata``) is optional: ``$HAZARDNAV_SHARED``, else a ``shared`` folder beside a
checkout, and None when neither exists.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

SHARED_ENV = "HAZARDNAV_SHARED"


def package_root() -> Path:
    """The folder holding the imported packages (a checkout, or site-packages when installed)."""
    return Path(__file__).resolve().parents[1]


def is_checkout(root: Path) -> bool:
    """Whether ``root`` is a source checkout (its pyproject.toml beside the packages), not an
    installed copy."""
    return (root / "pyproject.toml").is_file() and (root / "app").is_dir()


def child_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default: this process's environment) for a ``sys.executable -m app...`` child:
    PYTHONPATH gains the package root only when the packages come from a source checkout (run
    without installing, the child would not find them from another folder); an installed copy
    is found by the interpreter itself, so its environment is left as it is."""
    env = dict(os.environ if base is None else base)
    root = package_root()
    current = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if not is_checkout(root) or any(Path(p).resolve() == root for p in current):
        return env
    env["PYTHONPATH"] = os.pathsep.join([str(root), *current])
    return env


def shared_dir() -> Path | None:
    """The shared data folder: ``$HAZARDNAV_SHARED``, else ``../shared`` beside a checkout when
    it exists, else None (an installed copy has no checkout around it)."""
    given = os.environ.get(SHARED_ENV)
    if given:
        return Path(given)
    root = package_root()
    beside = root.parent / "shared"
    return beside if is_checkout(root) and beside.is_dir() else None


def realdata_dir() -> Path | None:
    """``<shared>/realdata`` (the public test files), or None when there is no shared folder."""
    shared = shared_dir()
    return shared / "realdata" if shared is not None else None
