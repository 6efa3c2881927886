"""A recorded ROS bag replayed as the live source, looping, through the live pipeline.

`BagReplay` reads frames with `app.ros.frames.iter_frames` (a broken frame is skipped and
logged, not the end of the replay) and paces them by the bag's own clock at the Live map's
speed: frames whose time has already passed while the pipeline ran are dropped, never queued,
and counted. Without a map YAML the ground plane is the bag's own OccupancyGrid, else an empty
floor.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from app.live.camera_source import CameraSource

if TYPE_CHECKING:
    from app.pipeline import Frame, FrameResult

log = logging.getLogger("hazardnav.live")


class BagReplay(CameraSource):
    """A recorded ROS bag replayed as the live source (looping) through the same pipeline.
    Without --map the ground plane is the bag's own OccupancyGrid, else an empty floor."""

    def __init__(self, bag: str, map_yaml: str | None = None, fps: float = 10.0,
                 detect_stage: Any = None, mount: Any = None, stixel_stage: Any = None,
                 intrinsics: str | None = None) -> None:
        from app.ros.frames import read_map

        self.bag = bag
        self._setup(map_yaml, None if map_yaml else read_map(bag), fps, detect_stage, mount, stixel_stage,
                    intrinsics)
        self._clock: float | None = None  # playback time in the bag's clock
        self._wall: float | None = None
        self._it = None

    def _next(self) -> Any:
        from app.ros.frames import FrameOptions, iter_frames

        for _ in range(2):
            if self._it is None:  # a broken frame is skipped (logged), not the end of the replay
                self._it = iter_frames(self.bag, options=FrameOptions(skip_bad=True), on_warning=log.warning)
            try:
                return next(self._it)
            except StopIteration:
                self._it = None  # loop the recording
        raise RuntimeError(f"{self.bag}: no frames to replay")

    def frame(self) -> Frame:
        """The recorded frame due now. The playback clock runs at `speed` x wall time while
        playing; frames whose time has already passed (the pipeline fell behind) are
        dropped, never queued, and counted in `dropped`."""
        now = time.monotonic()
        elapsed = 0.0 if self._wall is None else min(now - self._wall, 1.0) * self.speed
        self._wall = now
        bf = self._next()
        if self._clock is None or bf.time <= self.t:  # first frame, or the loop restarted
            self._clock = bf.time
        else:
            self._clock += elapsed
            while bf.time < self._clock - 1e-6:
                nxt = self._next()
                if nxt.time <= bf.time:  # wrapped around (or a 1-frame bag): start over
                    bf, self._clock = nxt, nxt.time
                    break
                self.dropped += 1
                bf = nxt
        if self.frames_read and bf.time > self.t:
            gap = bf.time - self.t
            self.dt = float(np.clip(0.8 * self.dt + 0.2 * gap, 0.005, 1.0))
        return self._to_frame(bf)

    def step(self) -> FrameResult:
        return self.pipeline(self.frame())
