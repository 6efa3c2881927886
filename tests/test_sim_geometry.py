"""The renderer's geometry is exact: depth back-projects onto the named surface, boxes and
occlusion agree with the pixels, stixels agree with the depth image, the grid with the world."""

from __future__ import annotations

import numpy as np
import pytest

from inference.camera import CameraMount, Pose2D, backproject, optical_to_map
from maps.sim.dataset import DatasetOptions, ViewPlanner, plan_frame
from maps.sim.faces import FaceArrays
from maps.sim.labels import stixel_rows
from maps.sim.render import Renderer, RenderOptions
from maps.sim.sim import Simulator
from maps.sim.world import build_world

EXACT = RenderOptions(rgb_noise=False, depth_noise=False)


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator(build_world(3), options=EXACT)


@pytest.fixture(scope="module")
def frames(sim):
    planner = ViewPlanner(sim.world)
    out = []
    classes = ("escalator", "staircase", "glass_door", "display_cabinet", "elevator",
               "moving_walkway", "person", "furniture")
    for i, cls in enumerate(classes):
        rng = np.random.default_rng([11, i])
        frame, _ = plan_frame(sim, planner, rng, cls, ("low", "medium", "high")[i % 3],
                              DatasetOptions(tries=1), i)
        out.append(frame)
    return out


def _point_polygon_dist(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of points p (N, 3) to a planar convex polygon (n, 3)."""
    a, b = poly[1] - poly[0], poly[2] - poly[0]
    n = np.cross(a, b)
    if np.linalg.norm(n) < 1e-12:
        return np.full(len(p), np.inf)
    n /= np.linalg.norm(n)
    d = (p - poly[0]) @ n
    q = p - d[:, None] * n
    inside = np.ones(len(p), bool)
    m = len(poly)
    sgn = None
    for i in range(m):
        e = poly[(i + 1) % m] - poly[i]
        s = np.cross(e, q - poly[i]) @ n
        sgn = s if sgn is None else sgn
        inside &= s >= -1e-9
    edge = np.full(len(p), np.inf)
    for i in range(m):
        a0, a1 = poly[i], poly[(i + 1) % m]
        e = a1 - a0
        t = np.clip(((p - a0) @ e) / max(e @ e, 1e-12), 0, 1)
        edge = np.minimum(edge, np.linalg.norm(p - (a0 + t[:, None] * e), axis=1))
    return np.where(inside, np.abs(d), edge)


def _surface_dist(faces: FaceArrays, inst: int, pts: np.ndarray) -> np.ndarray:
    best = np.full(len(pts), np.inf)
    for k in np.nonzero(faces.inst == inst)[0]:
        poly = faces.verts[k, :faces.nverts[k]]
        best = np.minimum(best, _point_polygon_dist(pts, poly))
    return best


def test_backprojection_lands_on_named_surface(sim):
    rng = np.random.default_rng(0)
    planner = ViewPlanner(sim.world)
    checked = 0
    for _ in range(6):
        p = planner.free_xy[int(rng.integers(len(planner.free_xy)))]
        pose = Pose2D(float(p[0]), float(p[1]), float(rng.uniform(-np.pi, np.pi)))
        mount = CameraMount(float(rng.uniform(0.4, 0.8)), float(rng.uniform(0.0, 0.4)))
        people = sim.world.people(float(rng.uniform(0, 100)))
        raw = sim.renderer.render(pose, mount, dynamic=sim.dynamic_faces(people))
        vv, uu = np.nonzero(raw.depth > 0)
        pick = rng.choice(len(vv), size=min(150, len(vv)), replace=False)
        v, u = vv[pick], uu[pick]
        z = raw.depth[v, u] / 1000.0
        pts = optical_to_map(backproject(raw.intrinsics, u, v, z), mount, pose)
        ids = raw.surface_ids[v, u]
        for inst in np.unique(ids):
            sel = ids == inst
            d = _surface_dist(raw.faces, int(inst), pts[sel])
            assert d.max() < 0.01, f"instance {inst}: {d.max():.4f} m off its surface"
            checked += int(sel.sum())
    assert checked > 500


def test_boxes_contain_exactly_their_visible_pixels(sim, frames):
    n = 0
    for f in frames:
        for o in f.objects:
            m = (f.instances if o.id in sim.glassy or o.cls == "glass_door" else f.surface_ids)
            m = m == o.id
            assert int(m.sum()) == o.visible_px
            vv, uu = np.nonzero(m)
            x1, y1, x2, y2 = o.box
            assert (uu.min(), vv.min(), uu.max() + 1, vv.max() + 1) == (x1, y1, x2, y2)
            n += 1
    assert n >= 8


def test_occlusion_fraction_matches_rendering_alone(sim, frames):
    faces = sim.renderer.static
    checked = 0
    for f in frames[:5]:
        for o in f.objects[:4]:
            idx = np.nonzero(faces.inst == o.id)[0]
            if not len(idx):
                continue  # a dynamic object (person, occluder)
            alone = FaceArrays(*(getattr(faces, k)[idx] for k in FaceArrays.__dataclass_fields__))
            r = Renderer(alone, options=EXACT)
            raw = r.render(f.pose, f.mount)
            area = int((raw.instances == o.id).sum())
            assert area == o.alone_px
            assert o.occlusion == pytest.approx(1 - o.visible_px / area)
            checked += 1
    assert checked >= 5
    levels = {o.level for f in frames for o in f.objects}
    assert {"low", "medium", "high"} <= levels


def _depth_stixels(f, h_ceiling: float) -> list[int | None]:
    h, w = f.depth.shape
    vv, uu = np.mgrid[0:h, 0:w]
    z = f.depth / 1000.0
    pts = optical_to_map(backproject(f.intrinsics, uu, vv, z), f.mount, f.pose)
    height = pts[..., 2]
    valid = f.depth > 0
    # floor: the point lies on the floor plane (1 mm: depth is rounded to 1 mm, which moves a floor point < 0.5 mm in height)
    floor = valid & (np.abs(height) < 0.001)
    ids = np.zeros((h, w), np.int32)  # reuse the GT rule on a depth-derived id map
    ids[floor] = 1
    ids[valid & ~floor & (height < h_ceiling - 0.05)] = 3
    ids[valid & (height >= h_ceiling - 0.05)] = 2
    return stixel_rows(ids)


def test_stixels_agree_with_depth_boundary(sim, frames):
    compared = 0
    for f in frames:
        gt = stixel_rows(f.surface_ids)  # opaque obstacles: what depth can see
        dep = _depth_stixels(f, sim.world.layout.ceiling)
        for a, b in zip(gt, dep, strict=True):
            if a is None or b is None:
                continue
            assert abs(a - b) <= 1, (gt, dep)
            compared += 1
        # glass only adds obstacles: the labelled rows are never above the opaque ones
        for a, b in zip(f.stixels, gt, strict=True):
            if b is not None:
                assert a is not None and a >= b
    assert compared > 100


def test_occupancy_marks_walls_and_footprints_and_frees_robot_poses(sim):
    w = sim.world
    g = w.grid

    n_cells = 0
    for o in w.objects:
        for poly in o.footprints:
            r, c = g.world_to_cell(poly[:, 0], poly[:, 1])
            assert (g.data[r, c] == 100).all(), f"{o.cls} {o.id} footprint corner not occupied"
            cx, cy = poly.mean(0)
            rr, cc = g.world_to_cell(np.array([cx]), np.array([cy]))
            assert g.data[rr[0], cc[0]] == 100
            n_cells += len(r)
    for wall in w.walls:
        pts = np.array([f.verts for f in wall.faces]).reshape(-1, 3)
        if pts[:, 2].min() > 1.0:
            continue  # a lintel over a doorway
        xs = np.linspace(pts[:, 0].min() + 1e-3, pts[:, 0].max() - 1e-3, 7)
        ys = np.linspace(pts[:, 1].min() + 1e-3, pts[:, 1].max() - 1e-3, 3)
        gx, gy = np.meshgrid(xs, ys)
        r, c = g.world_to_cell(gx.ravel(), gy.ravel())
        assert (g.data[r, c] == 100).all()
    planner = ViewPlanner(w)
    rng = np.random.default_rng(1)
    for _ in range(20):
        f, _ = plan_frame(sim, planner, rng, "furniture", "low", DatasetOptions(tries=1), 0)
        r, c = g.world_to_cell(np.array([f.pose.x]), np.array([f.pose.y]))
        assert g.data[r[0], c[0]] == 0
        rr, cc = np.nonzero(g.data == 100)
        ox, oy = g.cell_to_world(rr, cc)
        assert np.hypot(ox - f.pose.x, oy - f.pose.y).min() > 0.3
    assert n_cells > 0


def test_same_seed_same_bytes_different_seed_different_world():
    a, b, c = build_world(5), build_world(5), build_world(6)
    assert a.hazards_json() == b.hazards_json()
    assert a.hazards_json() != c.hazards_json()
    assert np.array_equal(a.grid.data, b.grid.data)
    sa, sb = Simulator(a), Simulator(b)
    pose = Pose2D(*ViewPlanner(a).free_xy[100], 0.7)
    fa = sa.frame(pose, extra=a.people(3.0), frame_key=4)
    fb = sb.frame(pose, extra=b.people(3.0), frame_key=4)
    assert fa.rgb.tobytes() == fb.rgb.tobytes()
    assert fa.depth.tobytes() == fb.depth.tobytes()
    assert [o.to_json() for o in fa.objects] == [o.to_json() for o in fb.objects]
    fc = sa.frame(pose, extra=a.people(3.0), frame_key=5)
    assert fc.rgb.tobytes() != fa.rgb.tobytes()  # the sensor noise changes frame to frame


@pytest.mark.parametrize("seed", [0, 7])
def test_every_world_has_every_hazard_class(seed):
    from maps.sim.objects import CLASSES

    w = build_world(seed)
    assert {o.cls for o in w.hazards} | {"person"} == set(CLASSES)
    assert len(w.walkers) >= 1
    assert any(o.attrs.get("direction") == "down" for o in w.hazards if o.cls == "staircase")
