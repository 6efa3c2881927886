"""Depth layers inside a box: the kernels the safe-distance estimator (inference.distance) is
built on, kept apart from its rules about floors, glass and reach so each can be tested and
compiled on its own.

A box's depth samples (rows of N boxes x grid^2 samples, horizontal ranges in metres, NaN = no
return) are sorted and split into layers: runs whose consecutive gaps stay within
tol_m + tol_rel * range, so a receding surface stays one layer and an occluder in front of it
is another. `layers` chooses the object's layer by rule (`object_layer`) and holds the older
statistics (`nearest_layer`, `robust_depth`); `near_part` reads the chosen layer's near part
through the sensor noise; `samples` is the one-pass grid read; `scorer` the learned second
look at every layer (DistanceSettings.layer_weights); `support` tells a desk or table top an
object stands on from an occluder in front of it. Everything is vectorised over boxes; the
kernels that dominate at 100 boxes also run row by row in numba when it is installed, with
the same results (tests/test_distance_noise.py and tests/test_distance_scorer.py compare them).
"""

from inference.depth_layers.backend import HAVE_NUMBA, DepthLayerError
from inference.depth_layers.layers import (
    nearest_layer,
    object_layer,
    robust_depth,
    robust_with_index,
)
from inference.depth_layers.near_part import layer_near_part, refine_near_part
from inference.depth_layers.samples import contact_samples, window_stats
from inference.depth_layers.scorer import LAYER_FEATURES, N_LAYER_FEATURES, score_layers
from inference.depth_layers.support import support_below

__all__ = [
    "HAVE_NUMBA",
    "LAYER_FEATURES",
    "N_LAYER_FEATURES",
    "DepthLayerError",
    "contact_samples",
    "layer_near_part",
    "nearest_layer",
    "object_layer",
    "refine_near_part",
    "robust_depth",
    "robust_with_index",
    "score_layers",
    "support_below",
    "window_stats",
]
