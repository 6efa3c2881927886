"""The world as meshes: `hazardnav synth world --export` writes a .glb that reloads with the
world's geometry in the map frame (walls where the grid is occupied, every object class, glass
translucent), and bad export paths fail with one clear line."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from app.cli.main import main
from maps.sim import objects as ob
from maps.sim.meshes import export_world, faces_mesh, world_scene
from maps.sim.world import build_world


@pytest.fixture(scope="module")
def world():
    return build_world(3)


def _face_bounds(faces) -> np.ndarray:
    v = np.concatenate([f.verts for f in faces])
    return np.array([v.min(0), v.max(0)])


def test_export_reloads_with_the_worlds_geometry(world, tmp_path):
    out = tmp_path / "world.glb"
    assert main(["synth", "world", "--seed", "3", "--export", str(out)]) == 0
    scene = trimesh.load(out, file_type="glb")
    assert isinstance(scene, trimesh.Scene)
    geo = scene.geometry
    present = {o.cls for o in world.objects}
    assert set(ob.CLASSES) - {"person"} <= present  # every static class is in a world
    assert {"floor", "walls", "glass", *present} == set(geo)
    assert "ceiling" not in geo  # off by default: it would hide the view from above
    # meshes in the map frame, node transforms identity
    for name in geo:
        assert np.allclose(scene.graph[name][0], np.eye(4))
    # wall extents equal the map's occupied extents (the grid paints one cell conservatively)
    grid = world.grid
    occ = np.argwhere(grid.data >= 65)
    res, (ox, oy) = grid.resolution, grid.origin[:2]
    occ_lo = np.array([ox + occ[:, 1].min() * res, oy + occ[:, 0].min() * res])
    occ_hi = np.array([ox + (occ[:, 1].max() + 1) * res, oy + (occ[:, 0].max() + 1) * res])
    wb = geo["walls"].bounds
    assert np.all(np.abs(wb[0, :2] - occ_lo) <= 2 * res)
    assert np.all(np.abs(wb[1, :2] - occ_hi) <= 2 * res)
    assert wb[1, 2] == pytest.approx(world.layout.ceiling, abs=1e-4)
    # each class mesh spans exactly its objects' non-glass faces (float32 in the file)
    for cls in present:
        faces = [f for o in world.objects if o.cls == cls for f in o.faces if not f.glass]
        assert np.allclose(geo[cls].bounds, _face_bounds(faces), atol=1e-4)
        n_tri = sum((len(f.verts) - 2) * (2 if f.two_sided else 1) for f in faces)
        assert len(geo[cls].faces) == n_tri
    panes = [f for o in world.objects for f in o.faces if f.glass]
    assert np.allclose(geo["glass"].bounds, _face_bounds(panes), atol=1e-4)
    mat = geo["glass"].visual.material
    assert mat.alphaMode == "BLEND" and mat.doubleSided
    assert 0 < mat.baseColorFactor[3] < 255
    # opaque meshes carry per-vertex material colours
    cols = np.asarray(geo["walls"].visual.vertex_colors)
    assert cols.shape == (len(geo["walls"].vertices), 4) and (cols[:, 3] == 255).all()


def test_scene_options_and_class_colours(world):
    plain = world_scene(world, floor=False, ceiling=True, people_at=1.0)
    assert "floor" not in plain.geometry and "ceiling" in plain.geometry
    assert "person" in plain.geometry
    cut = world_scene(world, wall_height=1.0).geometry["walls"]
    full = world_scene(world).geometry["walls"]
    assert cut.bounds[1, 2] == pytest.approx(1.0)
    assert np.allclose(cut.bounds[:, :2], full.bounds[:, :2])
    assert cut.area < full.area
    red = world_scene(world, class_colours={"staircase": (255, 0, 0)})
    cols = np.asarray(red.geometry["staircase"].visual.vertex_colors)
    assert (cols == (255, 0, 0, 255)).all()
    assert not (np.asarray(red.geometry["walls"].visual.vertex_colors)[:, :3]
                == (255, 0, 0)).all(1).any()


def test_object_mesh_matches_its_faces(world):
    o = world.hazards[0]
    m = o.mesh()
    assert np.allclose(m.bounds, _face_bounds(o.faces))
    assert len(faces_mesh([]).faces) == 0


@pytest.mark.parametrize("name, why", [("world.obj", "must end in .glb"),
                                       ("missing/world.glb", "does not exist")])
def test_bad_export_path_is_one_clear_error(world, tmp_path, capsys, name, why):
    target = tmp_path / name
    assert main(["synth", "world", "--seed", "3", "--export", str(target)]) == 2
    assert why in capsys.readouterr().err
    assert not target.exists()
    with pytest.raises(ValueError, match=why.split()[0]):
        export_world(world, target)


def test_world_needs_out_or_export(capsys):
    assert main(["synth", "world", "--seed", "3"]) == 2
    assert "--export" in capsys.readouterr().err
