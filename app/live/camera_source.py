"""What the camera-driven live sources share: a bag replay (`app.live.bag_replay`) and a live
robot (`app.live.robot`) both feed recorded or streamed camera frames through the pipeline.

`CameraSource` sets up the ground grid (a map_server YAML, else the source's own map, else an
empty floor), the pipeline without the simulator's ground truth (detections need an active
model) and turns an `app.ros.frames.BagFrame` into a pipeline `Frame`: the user's camera mount
or the source's /tf_static one, and the user's intrinsics file (per picture size) or the
source's CameraInfo.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from app.live.view import class_colours

if TYPE_CHECKING:
    from app.pipeline import Frame


class CameraSource:
    """What a bag replay and a live robot share: a ground grid (a map_server YAML, else the
    source's own map, else an empty floor), the pipeline without simulator ground truth
    (detections need an active model), and BagFrame -> pipeline Frame."""

    def _setup(self, map_yaml: str | None, own_grid: Any, fps: float, detect_stage: Any,
               mount: Any = None, stixel_stage: Any = None, intrinsics: str | None = None) -> None:
        from app.pipeline import (
            Distances,
            FramePipeline,
            Hazards,
            Stixels,
            Track,
            TruthDetections,
            Zones,
        )
        from inference.camera import CameraMount
        from maps.grid import OccupancyGrid

        # the user's mount, else the bag's /tf_static one (per frame), else the default
        self.mount_override = mount
        self.default_mount = CameraMount()
        self.intrinsics_file = intrinsics  # the user's intrinsics (--intrinsics), per frame size
        self._intrinsics: dict[tuple[int, int], Any] = {}

        self.fps = fps
        self.dt = 1.0 / fps
        if map_yaml:
            from maps.mapserver import load_map

            self.grid = load_map(map_yaml)
        else:
            self.grid = own_grid or OccupancyGrid(data=np.zeros((400, 400), np.int8),
                                                  resolution=0.05, origin=(-10.0, -10.0, 0.0))
        self.pose = (0.0, 0.0, 0.0)
        self.goal = None
        self.t = 0.0
        self.frames_read = 0
        self.dropped = 0
        self.speed = 1.0  # set by LiveMap from its speed slider
        self.colours = class_colours()
        self.pipeline = FramePipeline([
            ("detect", detect_stage or TruthDetections()),
            ("distance", Distances()),
            ("stixels", stixel_stage or Stixels()),
            ("track", Track()),
            ("hazards", Hazards(include_truth=False)),
            ("zones", Zones()),
        ])

    def set_goal(self, x: float, y: float) -> None:
        self.goal = (float(x), float(y))  # shown; the source drives itself

    def _to_frame(self, bf: Any) -> Frame:
        from app.pipeline import Frame

        self.frames_read += 1
        if bf.pose is not None:
            self.pose = tuple(float(v) for v in bf.pose)
        self.t = bf.time
        mount = self.mount_override or bf.mount
        intr = bf.intrinsics
        if self.intrinsics_file:
            from inference.intrinsics_io import load_intrinsics

            size = (bf.rgb.shape[1], bf.rgb.shape[0])
            if size not in self._intrinsics:
                self._intrinsics[size] = load_intrinsics(self.intrinsics_file, *size)
            intr = self._intrinsics[size]
        return Frame(t=bf.time, pose=self.pose, rgb=bf.rgb, depth=bf.depth_mm,
                     intrinsics=intr, mount=mount or self.default_mount,
                     mount_known=mount is not None)
