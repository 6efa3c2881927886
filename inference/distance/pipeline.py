"""Safe distance of detected hazards from the aligned depth image (the safe-distance function
of Jia et al., "Context-Aware Multi-Level Information Fusion"), as a short run of named
stages, each in its own module with its own settings; this module is the method, read top
to bottom:

1. Floor contact (`contact`): where the ray through each box's lower edge (v = y2 - 0.5)
   meets the floor. An object standing on the floor is nowhere beyond it, so it bounds the
   object; it is also the fallback distance for glass.
2. Read the box (`grid_read`): a fixed grid of samples over the box, each as horizontal
   range and height above the floor; floor-height samples are dropped (floor seen between
   legs is not the object), and so is what lies past the contact bound. A row read just
   below the lower edge tells occluders (they continue below) from the object. The older
   statistics read the box's inner region instead (`inner`) and skip to step 7.
3. Pick the object's layer (`choice`): the samples split into depth layers; the object is
   the FARTHEST layer holding a good share of them (an occluder or clutter is in front of
   the object, never behind it); a layer that continues below the box is something standing
   in front of it and is set aside, as is each layer taken instead that does the same; when
   all do, the object is hidden. Unless what continues below is the top the object stands
   on (`supports`): it stays at its height until its front edge, where an occluder goes
   down to the floor; its samples are not counted and the layers are chosen again.
4. The object's base (`base`): where the layer taken lies far in front of the contact and
   the box holds a surface at the contact itself, that surface is taken instead.
5. Second look (`scoring`): a learned linear scorer over every layer's share, place, range
   against the contact and continuation past the box's edges takes its best layer where
   that is not the rules' choice (heavily occluded boxes fool the rules).
6. Near part (`near`): the layer's low percentile after same-layer 3 x 3 smoothing (noise
   grows with z^2), then re-read densely around its pixel (same-layer 5 x 5 means).
7. Verdict (`verdict`): too few valid pixels, depth through or before glass (the floor
   contact is used), a contact beyond the sensor's reach, a hidden object: no distance, or
   the floor method, with the reason. A number is never made up.
8. 3D point (`point`): the read range on the ray of the pixel the near part came from, the
   hazard's near part (not the box centre); the floor method's point is the contact.
9. Refusal (`refusal`, optional): readings the refusal predictor expects more than 1 m^2 off
   get no distance.
10. Masks (`mask_read`): a box that carries an instance mask is read inside its mask
   instead (eroded, floor dropped, same-mask 5 x 5 means, a low percentile; glass that the
   mask reads through takes the floor contact at the mask's bottom); its row replaces the box
   path's before step 8, so boxes without a mask are read exactly as above.
11. Zones from the clearance between the robot's footprint edge and the point (`result`).

All of it is vectorised over boxes: a frame's boxes are one gather, one sort and a few array
operations (see `hazardnav bench distance`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from inference.camera import CameraMount, Intrinsics
from inference.distance.base import take_contact_base
from inference.distance.choice import choose_layer
from inference.distance.common import Reading
from inference.distance.contact import FloorContact, floor_contact
from inference.distance.geometry import Frame, read_frame
from inference.distance.grid_read import read_grid
from inference.distance.inner import read_inner
from inference.distance.mask_read import mask_bitmaps, overlay_masks, read_masks
from inference.distance.near import read_near_part
from inference.distance.point import place_points
from inference.distance.refusal import judge_reliability
from inference.distance.result import DistanceResult, zones_for
from inference.distance.scoring import rescore_layers
from inference.distance.settings import DistanceSettings, Stages, default_settings
from inference.distance.supports import set_aside_supports
from inference.distance.verdict import judge


def estimate_distances(
    boxes: np.ndarray,
    classes: Sequence[str],
    depth_m: np.ndarray,
    intr: Intrinsics,
    mount: CameraMount,
    settings: DistanceSettings | None = None,
    masks: Sequence[Any] | None = None,
) -> DistanceResult:
    """Distance, 3D point, bearing, method and zone for each box (xyxy pixels) of one frame.

    `depth_m` is float metres with NaN = no return (see `inference.depth.to_metres`), aligned
    with the image the boxes are in.
    """
    s = settings if settings is not None else default_settings()
    st = s.stages
    f = read_frame(boxes, classes, depth_m, intr, mount)
    c = floor_contact(f, st.contact)
    transparent = f.cls.member(s.transparent_classes)
    # the scorer's candidates are kept for the result and for the refusal predictor
    want_feats = s.keep_layer_features or (s.refuse_unreliable and s.statistic == "contact")
    if s.statistic == "contact":
        r = read_contact(f, c, transparent, want_feats, st)
    else:
        r = read_inner(f, st.inner)
    v = judge(f, c, r, transparent, st.verdict)
    bitmaps = mask_bitmaps(masks, f.n, intr.height, intr.width) if s.use_masks else None
    masked = None
    if bitmaps is not None:
        mr = read_masks(f, bitmaps, transparent, st.masks, st.contact, st.grid)
        r = overlay_masks(f, c, r, v, mr, transparent, st.masks)
        masked = mr.rows
    p = place_points(f, c, r, v)
    refusal_x, pred_sq = (judge_reliability(f, c, r, v, p, st.refusal, skip=masked) if want_feats
                          else (None, None))
    keep = s.keep_layer_features
    clearance = np.hypot(p.point_base[:, 0], p.point_base[:, 1]) - s.zones.footprint_radius_m
    return DistanceResult(
        distance_m=p.distance_m, clearance_m=clearance,
        range_m=np.where(v.enough, r.r_depth, np.nan), floor_range_m=c.r_floor,
        point_optical=p.point_optical, point_base=p.point_base,
        bearing=np.arctan2(p.point_base[:, 1], p.point_base[:, 0]),
        method=v.method, reason=v.reason, zone=zones_for(clearance, s.zones), valid_pixels=v.valid_px,
        layer_features=r.layer_features if keep else None, layer_count=r.layer_count if keep else None,
        refusal_features=refusal_x if keep else None, predicted_sq_m2=pred_sq,
    )


def read_contact(f: Frame, c: FloorContact, transparent: np.ndarray, want_feats: bool, st: Stages) -> Reading:
    """Steps 2-6: the contact statistic's reading of every box."""
    g = read_grid(f, c, st.grid)
    ch = choose_layer(f, c, g, transparent, st.layers)
    set_aside_supports(f, c, g, ch, st.supports, st.layers)
    take_contact_base(f, c, g, ch, transparent, st.base)
    feats, count = rescore_layers(f, c, g, ch, transparent, want_feats, st.scorer)
    refined_px = read_near_part(f, g, ch, st.near)
    return Reading(ch.r_depth, ch.pick, g.flat, g.area, g.n_valid, g.beyond, ch.hidden, refined_px, feats, count)
