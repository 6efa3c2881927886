"""Whether the compiled kernels can run, and the one error every depth-layer kernel raises.
numba is optional at run time: each kernel has a numpy (or plain Python) path with the same
numbers, chosen by its `backend` argument, and this module is the single place that finds
out which paths are available, so the kernel modules need not each try the import.
"""

from __future__ import annotations

from labeling.errors import HazardnavError

try:  # numba is optional at run time: the kernels fall back to numpy
    import numba  # noqa: F401  (imported again, under HAVE_NUMBA, by each kernel module)

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised where numba is absent
    HAVE_NUMBA = False


class DepthLayerError(HazardnavError):
    """A bad argument to a depth-layer kernel (the backend name)."""
