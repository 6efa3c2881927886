"""The shared live run: one live source stepped in a background thread, paced, with its status.

`LiveRun` picks the source (a live robot over rosbridge, a ROS bag replay, else the simulated
robot), builds its model stages on the store's active detector and stixels models, and steps
it at the source's frame rate times `speed` while `playing` is set. It keeps the robot's trail,
the last result, the update rate and a status line (`describe`), and sends the current camera
frame to the dataset for annotation (the closed loop). It draws nothing: a page subclasses it
and overrides `on_source` (the source is ready: send its map) and `show` (draw one result);
`app.ui.livemap.LiveMap` is that page. Headless, it runs and is tested without viser.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

log = logging.getLogger("hazardnav.live")

TRAIL_MAX = 2000


class LiveRun:
    """Steps one live source in a thread; `store` returns the label store (called when the run
    starts and when a frame is sent to the dataset)."""

    def __init__(self, store: Callable[[], Any], fps: float = 10.0, seed: int = 0,
                 bag: str | None = None, map_yaml: str | None = None,
                 rosbridge: str | None = None, mount: Any = None,
                 intrinsics: str | None = None) -> None:
        self._store = store
        self.bag, self.map_yaml, self.rosbridge = bag, map_yaml, rosbridge
        self.mount = mount  # the real camera's CameraMount for a bag or robot (None: the default)
        self.intrinsics = intrinsics  # an intrinsics file replacing the source's CameraInfo
        self.fps = fps
        self.seed = seed
        self.drive: Any = None  # SimDrive, BagReplay or LiveRobot once started
        self.playing = threading.Event()
        self.playing.set()
        self.speed = 1.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.trail: deque = deque(maxlen=TRAIL_MAX)
        self.last: Any = None
        self.status = "Live map: starting the simulated robot..."
        self.updates = 0
        self.update_fps = 0.0
        self.error = ""

    # ---- hooks for a page -------------------------------------------------------------------
    def on_source(self, drive: Any) -> None:
        """The source is ready (its `grid` is the map to draw)."""

    def show(self, res: Any) -> None:
        """Draw one pipeline result (called from the run's thread)."""

    # ---- running ------------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="live-map", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
        close = getattr(self.drive, "close", None)
        if close is not None:
            close()

    def open_source(self) -> Any:
        """The live source this run was asked for, its model stages on the store's active
        detector and stixels models (ground truth / none until one is active)."""
        from app.pipeline import (
            ModelDetections,
            Stixels,
            store_detector_loader,
            store_stixel_loader,
        )

        store = self._store()
        detect = ModelDetections(active=lambda: store.models.active("detector"),
                                 load=store_detector_loader(store))
        stixels = Stixels(active=lambda: store.models.active("stixels"), load=store_stixel_loader(store))
        if self.rosbridge:
            from app.live.robot import LiveRobot

            return LiveRobot(self.rosbridge, self.map_yaml, fps=self.fps, detect_stage=detect,
                             mount=self.mount, stixel_stage=stixels, intrinsics=self.intrinsics)
        if self.bag:
            from app.live.bag_replay import BagReplay

            return BagReplay(self.bag, self.map_yaml, fps=self.fps, detect_stage=detect,
                             mount=self.mount, stixel_stage=stixels, intrinsics=self.intrinsics)
        from app.live.sim_drive import SimDrive

        return SimDrive(seed=self.seed, fps=self.fps, detect_stage=detect, stixel_stage=stixels)

    def _run(self) -> None:
        try:
            self.drive = self.open_source()
            self.on_source(self.drive)
        except Exception as e:  # noqa: BLE001 - show why instead of a blank map
            log.exception("live map could not start")
            self.error = f"{type(e).__name__}: {e}"
            self.status = f"Live map unavailable: {self.error}"
            return
        t_last = time.monotonic()
        n_window, t_window = 0, time.monotonic()
        while not self._stop.is_set():
            if not self.playing.is_set():
                self._stop.wait(0.1)
                t_last = time.monotonic()
                continue
            if hasattr(self.drive, "speed"):
                self.drive.speed = self.speed
            try:
                res = self.drive.step()
            except Exception as e:  # noqa: BLE001 - a lost robot or bad frame: say so, retry
                log.warning("live source: %s", e)
                self.status = f"Live map source error: {e}"
                self._stop.wait(1.0)
                continue
            self.trail.append(self.drive.pose[:2])
            self.last = res
            self.show(res)
            self.updates += 1
            n_window += 1
            now = time.monotonic()
            if now - t_window >= 1.0:
                self.update_fps = n_window / (now - t_window)
                n_window, t_window = 0, now
            self.status = self.describe(res)
            period = self.drive.dt / max(self.speed, 0.05)
            t_last += period
            delay = t_last - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                t_last = time.monotonic()

    # ---- what the page asks -------------------------------------------------------------------
    def describe(self, res: Any) -> str:
        """The status line (markdown) for one result: zone, rate, hazards, source, models."""
        src = res.detection_source
        truth_note = " (no trained model active yet: showing the simulator's ground truth)" \
            if src == "ground truth" else ""
        if self.rosbridge:
            origin = f"source: live robot {self.rosbridge}"
        elif self.bag:
            origin = f"source: ROS bag {self.bag}"
        else:
            origin = "source: simulated robot"
        m = res.frame.mount
        if m is not None and (self.rosbridge or self.bag):
            origin += f" · camera {m.height:.2f} m up, {np.degrees(m.pitch):.1f}° down"
        dropped = getattr(self.drive, "dropped", 0)
        if dropped:
            origin += f" ({dropped} frames dropped to keep up)"
        err = "" if not res.errors else "  \nerrors: " + "; ".join(
            f"{k}: {v}" for k, v in res.errors.items())
        return (f"**Zone: {res.zone.upper()}** · {self.update_fps:.1f} updates/s · "
                f"{len(res.hazards)} hazards  \n{origin}  \ndetections: {src}{truth_note}"
                + (f" · stixels: {res.stixel_source}, {len(res.obstacle_points)} obstacle points"
                   if res.stixel_source else "")
                + (f"  \nreplanned: {res.replan}" if res.replan else "")
                + (f"  \nflagged: {res.flagged}" if res.flagged else "") + err)

    def set_goal(self, x: float, y: float) -> bool:
        """A new goal in map metres (the simulated robot replans); False before the source runs."""
        if self.drive is None:
            return False
        self.drive.set_goal(float(x), float(y))
        return True

    def send_frame_to_dataset(self) -> int | None:
        """The closed loop: the current camera frame becomes an image to annotate (flagged);
        its id, or None when there is no camera frame yet."""
        res = self.last
        if res is None or res.frame.rgb is None:
            return None
        f = res.frame
        store = self._store()
        mount = None if f.mount is None else f.mount.to_dict()
        iid = store.images.add(f.rgb, split="train", source="synthetic", depth=f.depth,
                              intrinsics=f.intrinsics.to_dict() if f.intrinsics else None,
                              pose=f.pose, capture_time=time.time(),
                              meta={"from": "live map", "flag": res.flagged or "operator",
                                    "camera_mount": mount})
        store.images.set_flag(iid, True)
        return iid
