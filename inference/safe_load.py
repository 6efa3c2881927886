"""Loading torch files without running code from them.

Why: ``torch.load`` with ``weights_only=False`` unpickles arbitrary objects, so a crafted
``--weights`` file runs its payload before anything can refuse it. Every checkpoint of this
project holds only tensors and plain values and loads with ``weights_only=True``. Checkpoints
written by older versions may also hold a few plain-data types (numpy scalars and dtypes,
paths); those, and only those, are allowed by name. Anything else is refused in one line
naming the file and the objects it would have needed.
"""

from __future__ import annotations

import importlib
import pickle
from pathlib import Path
from typing import Any

import torch

from labeling.errors import HazardnavError

# Globals an old checkpoint may hold that only rebuild data (no code of the file runs).
PLAIN_DATA_GLOBALS = ("numpy.dtype", "numpy._core.multiarray.scalar",
                      "numpy.core.multiarray.scalar", "pathlib.PosixPath",
                      "pathlib.PurePosixPath", "pathlib.WindowsPath", "pathlib.PureWindowsPath")


def first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0][:200] if text else type(e).__name__


def _plain_data_globals(path: Path) -> list[Any] | None:
    """The objects to allow for an old checkpoint whose only non-plain parts are plain data;
    None if it needs anything else."""
    try:
        names = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception:
        return None
    allowed = []
    for name in names:
        if name not in PLAIN_DATA_GLOBALS and not (name.startswith("numpy.dtypes.")
                                                   and name.endswith("DType")):
            return None
        module, _, attr = name.rpartition(".")
        try:
            allowed.append(getattr(importlib.import_module(module), attr))
        except (ImportError, AttributeError):
            return None
    if "numpy.dtype" in names:
        # numpy.dtype's pickle rebuilds through its concrete dtype class (Float64DType...),
        # which the scan does not list: allow those plain-data classes with it
        import numpy as np

        allowed += [getattr(np.dtypes, n) for n in dir(np.dtypes) if n.endswith("DType")]
    return allowed


def safe_load(path: Path, what: str = "torch checkpoint",
              error: type[Exception] = HazardnavError) -> Any:
    """``torch.load(weights_only=True)``; a file that would need code run to load is refused
    with one line naming it (nothing from it runs), raised as ``error``."""
    path = Path(path)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        allowed = _plain_data_globals(path)
        if allowed is None:
            names = []
            try:
                names = torch.serialization.get_unsafe_globals_in_checkpoint(path)
            except Exception:
                pass
            shown = f" ({', '.join(names[:3])})" if names else ""
            raise error(f"{path}: refused: it holds Python objects{shown} that loading would"
                        f" have to run; a {what} holds only tensors and plain values") from e
        with torch.serialization.safe_globals(allowed):
            try:
                return torch.load(path, map_location="cpu", weights_only=True)
            except Exception as e2:
                raise error(f"{path}: not a readable {what} ({first_line(e2)})") from e2
    except Exception as e:  # torch raises many types for a bad file
        raise error(f"{path}: not a readable {what} ({first_line(e)})") from e
