"""Simulator: a world plus its renderer, turning a camera pose into one labelled frame.

The dataset generator, the robot run and the preview all go through `Simulator.frame`, so
they share exactly the same geometry, labels and stixel rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from inference.camera import CameraMount, Intrinsics, Pose2D
from maps.sim import objects as ob
from maps.sim.faces import FaceArrays, compile_faces
from maps.sim.labels import ObjectLabel, label_objects, stixel_rows
from maps.sim.render import Renderer, RenderOptions
from maps.sim.world import World, build_world

DEFAULT_MOUNT = CameraMount(height=0.6, pitch=np.deg2rad(12.0))


@dataclass
class SimFrame:
    """Everything one frame carries. `objects` lists hazard-class objects (and people) with
    at least one visible pixel; clutter is drawn and blocks stixels but has no box."""

    rgb: np.ndarray
    depth: np.ndarray  # uint16 mm, 0 = no return
    instances: np.ndarray  # int32, front-most id incl. glass
    surface_ids: np.ndarray  # int32, the surface depth measured
    objects: list[ObjectLabel]
    stixels: list[int | None]
    pose: Pose2D
    mount: CameraMount
    intrinsics: Intrinsics
    time: float = 0.0
    people: list[dict] = field(default_factory=list)
    inv_depth: np.ndarray | None = None

    @property
    def depth_m(self) -> np.ndarray:
        out = np.zeros(self.inv_depth.shape, np.float32)
        np.divide(1.0, self.inv_depth, out=out, where=self.inv_depth > 0)
        return out


class Simulator:
    """Owns a world and a renderer; `frame()` renders and labels one view."""

    def __init__(self, world: World, *, intrinsics: Intrinsics | None = None,
                 options: RenderOptions | None = None) -> None:
        self.world = world
        self.renderer = Renderer(world.static_faces(), intrinsics, options=options,
                                 seed=world.seed)
        self.classes = {o.id: o.cls for o in world.objects if o.cls in ob.CLASSES}
        self.glassy = {o.id for o in world.objects if o.has_glass}

    @classmethod
    def from_seed(cls, seed: int, **kw) -> Simulator:
        return cls(build_world(seed), **kw)

    @property
    def intrinsics(self) -> Intrinsics:
        return self.renderer.intr

    def dynamic_faces(self, extra: list[ob.SceneObject]) -> FaceArrays:
        return compile_faces([(f, o.id) for o in extra for f in o.faces], self.world.lights)

    def frame(self, pose: Pose2D, mount: CameraMount = DEFAULT_MOUNT, *,
              extra: list[ob.SceneObject] | None = None, time: float = 0.0,
              people: list[dict] | None = None, frame_key: int = 0,
              labels: bool = True) -> SimFrame:
        """Render `pose` with `extra` dynamic objects (people, placed occluders)."""
        extra = extra or []
        dyn = self.dynamic_faces(extra) if extra else None
        raw = self.renderer.render(pose, mount, dynamic=dyn, frame_key=frame_key)
        objs: list[ObjectLabel] = []
        stix: list[int | None] = []
        if labels:
            classes = dict(self.classes)
            glassy = set(self.glassy)
            for o in extra:
                if o.cls in ob.CLASSES:
                    classes[o.id] = o.cls
                if o.has_glass:
                    glassy.add(o.id)
            objs = label_objects(raw, self.renderer, classes, glassy)
            stix = stixel_rows(raw.instances)
        return SimFrame(raw.rgb, raw.depth, raw.instances, raw.surface_ids, objs, stix, pose,
                        mount, raw.intrinsics, time, people or [], raw.inv_depth)
