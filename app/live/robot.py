"""A robot streaming over rosbridge as the live source (`LiveRobot`).

Only the newest camera frame is kept: a slow pipeline drops frames instead of queueing them
(counted in `dropped`). Each result's zone and hazards are published back to the robot. The
map and the tracks persist across reconnects (`app.ros.live.RosbridgeSource` reconnects).
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any

from app.live.camera_source import CameraSource

if TYPE_CHECKING:
    from app.pipeline import Frame, FrameResult


class LiveRobot(CameraSource):
    """A robot streaming over rosbridge as the live source. Only the newest frame is kept
    (a slow pipeline drops frames instead of queueing them); each result's zone and hazards
    are published back to the robot. The map and tracks persist across reconnects."""

    def __init__(self, url: str, map_yaml: str | None = None, fps: float = 10.0,
                 detect_stage: Any = None, topics: Any = None, mount: Any = None,
                 stixel_stage: Any = None, intrinsics: str | None = None) -> None:
        from app.ros.live import RosbridgeSource

        self.url = url
        self._setup(map_yaml, None, fps, detect_stage, mount, stixel_stage, intrinsics)
        self._latest = None
        self._cond = threading.Condition()
        self.source = RosbridgeSource(url, self._on_frame, topics)
        self.source.start()

    def _on_frame(self, bf: Any) -> None:
        with self._cond:
            if self._latest is not None:
                self.dropped += 1
            self._latest = bf
            self._cond.notify_all()

    def frame(self, timeout: float = 5.0) -> Frame:
        with self._cond:
            if self._latest is None:
                self._cond.wait(timeout)
            bf, self._latest = self._latest, None
        if bf is None:
            raise RuntimeError(f"no camera frame from {self.url} in {timeout:.0f} s "
                               f"(connected: {self.source.connected})")
        return self._to_frame(bf)

    def step(self) -> FrameResult:
        res = self.pipeline(self.frame())
        self.source.publish_zone(res.zone, {"hazards": len(res.hazards), "t": res.frame.t})
        self.source.publish_hazards([{"x": h.x, "y": h.y, "label": h.class_name, "zone": None}
                                     for h in res.hazards])
        return res

    def close(self) -> None:
        self.source.stop()
