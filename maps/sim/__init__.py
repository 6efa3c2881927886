"""The simulated indoor world and its RGB-D camera: labelled data for training, tests, demos.

Modules, in dependency order:
- `layout`: procedural floor plan (hall, corridor, rooms, doorways) from a seed.
- `shapes`: convex planar faces, `SceneObject`, `Builder` (the geometry kernel); `colours`:
  material colour samplers.
- `hazards` (escalator, moving walkway, elevator doors, glass door, up/down staircase, glass
  display cabinet), `furnishings` (furniture, clutter), `people`: the object builders;
  `objects` re-exports all of them as one catalogue (`from maps.sim import objects as ob`).
- `faces`: faces packed into arrays and lit; `raster`: camera transform, near clipping and
  per-face screen set-up; `appearance`: textures, vignette, reflections, sensor-noise banks.
- `render`: the per-polygon z-buffer renderer (RGB, uint16 depth, instance ids, exact edges).
- `world`: `build_world(seed)` -> World (walls, objects, walking people, occupancy grid,
  hazard list, map_server export).
- `labels`: boxes, occlusion fraction/level and stixel rows from the rendered id maps.
- `sim`: `Simulator(world).frame(pose, mount)` -> SimFrame (all of the above for one view).
- `dataset`: view planning and `generate_dataset(store, n, seed)` (CLI `hazardnav synth
  dataset`, job kind `synthesize`).
- `run`: `RobotRun(world, route, fps)` -> frames along a route with people walking.
- `preview`: contact sheets (`hazardnav synth preview`).
- `meshes`: the world as a trimesh scene (walls, stairs, furniture, translucent glass) for the
  Live map's 3D view and `.glb` export (`hazardnav synth world --export world.glb`).

Conventions: map frame metres (x, y on the floor, z up); camera as inference.camera
(optical x right, y down, z forward; depth = z); pixel (row v, col u) samples image point
(u, v). Instance ids: 0 none, 1 floor, 2 ceiling, 10.. walls, 1000.. objects, 5000.. people,
8000.. objects placed per frame (occluders, target people).
"""
