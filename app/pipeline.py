"""The live frame pipeline: one robot frame in, everything the Live map draws out.

    frame (rgb, depth, intrinsics, pose, ground truth)
      -> detections (the active detector model if there is one, else the simulator's ground
         truth, labelled as ground truth)
      -> distances (depth in each box)          -> map-frame hazard points
      -> stixels (the active StixelNet, else the simulator's ground truth) -> map-frame
         floor-obstacle points (each stripe's nearest obstacle foot, through its depth)
      -> tracks (Kalman, per class)             -> hazards for the planner
      -> plan (hazard layer + A* + replanning + DWA, maps.navigate.Navigator)
      -> zones (path segments coloured green / yellow / red)

Each stage is a small object with `__call__(result)`: the pipeline is the list of stages, run
in order, so a source without a camera simply has no detect/distance stages, and a test can
run one stage alone. A stage that fails records its error on the result and the rest still run
(the map keeps moving; the UI shows the error).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

GROUND_TRUTH = "ground truth"
NO_MODEL = "none (no trained model active, and this source has no ground truth)"


@dataclass
class Frame:
    """One robot frame. `truth`: the simulator's visible objects, each {class_name, box (xyxy
    px) or None, x, y (map m), radius (m)}; empty for real robots."""

    t: float
    pose: tuple[float, float, float]  # x, y, yaw in the map frame
    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None  # uint16 mm
    intrinsics: Any = None  # inference.camera.Intrinsics
    mount: Any = None  # inference.camera.CameraMount
    # False when `mount` is only the default guess (a real source without --camera-* or
    # /tf_static): a model that reads depth against the floor cannot run on a guessed mount
    mount_known: bool = True
    truth: list[dict] = field(default_factory=list)
    stixels: list[int | None] | None = None


@dataclass
class FrameResult:
    frame: Frame
    detections: list[dict] = field(default_factory=list)  # {class_name, box, score, x?, y?, distance_m?}
    detection_source: str = GROUND_TRUTH
    hazards: list[Any] = field(default_factory=list)  # maps.hazard_layer.Hazard
    tracks: list[Any] = field(default_factory=list)
    command: tuple[float, float] = (0.0, 0.0)  # v (m/s), w (rad/s)
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    segment_zones: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    zone: str = "green"
    replan: str = ""
    stixel_rows: list[int | None] | None = None  # nearest obstacle row per 20-px stripe, None = free
    stixel_source: str = ""  # "model N", GROUND_TRUTH, or "" (no stixels this frame)
    obstacle_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # map frame (K, 3)
    flagged: str = ""  # why this frame should go to annotation ("" = not flagged)
    depth_m: np.ndarray | None = field(default=None, repr=False)  # `depth_metres`' once-per-frame conversion
    timings_ms: dict[str, float] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)


Stage = Callable[[FrameResult], None]


class FramePipeline:
    """Runs its stages in order on each frame, timing each one."""

    def __init__(self, stages: Sequence[tuple[str, Stage]]) -> None:
        self.stages = list(stages)

    def __call__(self, frame: Frame) -> FrameResult:
        res = FrameResult(frame=frame)
        for name, stage in self.stages:
            t0 = time.perf_counter()
            try:
                stage(res)
            except Exception as e:  # noqa: BLE001 - one broken stage must not stop the robot view
                res.errors[name] = f"{type(e).__name__}: {e}"
            res.timings_ms[name] = (time.perf_counter() - t0) * 1e3
        return res


# ---- stages ---------------------------------------------------------------------------------
class TruthDetections:
    """Boxes from the simulator's ground truth, labelled as such (no model active yet)."""

    def __call__(self, res: FrameResult) -> None:
        res.detection_source = GROUND_TRUTH if res.frame.truth else NO_MODEL
        res.detections = [dict(o, score=1.0) for o in res.frame.truth if o.get("box") is not None]


class ActiveModel:
    """The store's active model of one task, as a predict function: reloaded when the active
    model changes (checked every `check_every_s`, e.g. when the demo's fine-tune finishes).
    A checkpoint that fails to load leaves `predict` None and `load_error` set, and is tried
    again at the next check. `load(model_row) -> predict` is injected, so this module does
    not depend on torch; without `active` or `load` there is never a model."""

    def __init__(self, task: str, active: Callable[[], dict | None] | None,
                 load: Callable[[dict], Callable] | None, check_every_s: float = 5.0) -> None:
        self.task, self.active, self.load = task, active, load
        self.check_every_s = check_every_s
        self.predict: Callable | None = None
        self.name = ""  # "model NAME", the result's source label
        self.load_error = ""
        self._model_id: int | None = None
        self._checked = -np.inf

    def refresh(self) -> None:
        if self.active is None or self.load is None:
            return
        now = time.monotonic()
        if now - self._checked < self.check_every_s:
            return
        self._checked = now
        row = self.active()
        mid = None if row is None else int(row["id"])
        if mid == self._model_id:
            return
        if row is None:
            self._model_id, self.predict, self.name, self.load_error = None, None, "", ""
            return
        try:
            predict = self.load(row)
        except Exception as e:  # noqa: BLE001 - a broken checkpoint: say so each frame, retry later
            self.predict, self.load_error = None, f"{self.task} model {mid} could not be loaded: {e}"
            return  # (_model_id unchanged: the next check tries again)
        self._model_id, self.predict, self.load_error = mid, predict, ""
        self.name = f"model {row.get('name') or mid}"


class ModelDetections:
    """The store's active detector on the frame's RGB; falls back to ground truth without one.

    The model is reloaded when the active model changes (e.g. the demo's fine-tune finishes).
    `load(model_row) -> predict(rgb) -> list[{class_name, box, score}]` is injected so this
    module does not depend on torch.
    """

    def __init__(self, active: Callable[[], dict | None],
                 load: Callable[[dict], Callable[[np.ndarray], list[dict]]],
                 score_threshold: float = 0.3, check_every_s: float = 5.0) -> None:
        self.model = ActiveModel("detector", active, load, check_every_s)
        self.threshold = score_threshold
        self._truth = TruthDetections()

    def __call__(self, res: FrameResult) -> None:
        m = self.model
        m.refresh()
        if m.predict is None or res.frame.rgb is None:
            self._truth(res)
            if m.load_error:  # after the fallback: ground truth (if any) still reaches the map
                raise RuntimeError(m.load_error)
            return
        dets = [d for d in m.predict(res.frame.rgb) if d.get("score", 1.0) >= self.threshold]
        res.detections = dets
        res.detection_source = m.name
        if not dets and any(o.get("box") is not None for o in res.frame.truth):
            res.flagged = "model saw nothing where the simulator has objects"
        elif dets and min(d.get("score", 1.0) for d in dets) < self.threshold + 0.15:
            res.flagged = "low-confidence detection"


def depth_metres(res: FrameResult) -> np.ndarray | None:
    """The frame's depth as float metres, NaN = no return (`inference.depth.to_metres`: the
    sensor's 0.2-10 m range, as the distance job reads it), converted once per frame for every
    stage that reads it."""
    f = res.frame
    if f.depth is None:
        return None
    if res.depth_m is None:
        from inference.depth import to_metres

        res.depth_m = to_metres(f.depth)
    return res.depth_m


class Distances:
    """Depth in each box -> distance and a map-frame point (inference.distance)."""

    def __call__(self, res: FrameResult) -> None:
        f = res.frame
        if f.depth is None or f.intrinsics is None or not res.detections:
            return
        from inference.camera import Pose2D
        from inference.distance import estimate_distances

        boxes = np.array([d["box"] for d in res.detections], float).reshape(-1, 4)
        out = estimate_distances(boxes, [d["class_name"] for d in res.detections], depth_metres(res),
                                 f.intrinsics, f.mount)
        pose = Pose2D(*f.pose)
        pts = pose.base_to_map(np.asarray(out.point_base, float))
        for i, d in enumerate(res.detections):
            row = out.row(i)
            d["distance_m"] = row["distance_m"]
            if row["point_base"] is not None:
                d["x"], d["y"] = float(pts[i, 0]), float(pts[i, 1])


class Stixels:
    """Each stripe's nearest floor obstacle -> map-frame obstacle points (Macias-Garcia et al.'s 3D
    recovery, `inference.stixels.points`): the store's active StixelNet on the frame (with
    its depth for a depth-input model), else the simulator's ground-truth stixels, labelled
    as such. `load(model_row) -> predict(frame) -> rows` is injected (as for ModelDetections)
    so this module does not depend on torch; the model is reloaded when the active one
    changes."""

    def __init__(self, active: Callable[[], dict | None] | None = None,
                 load: Callable[[dict], Callable[[Frame], list[int | None]]] | None = None,
                 check_every_s: float = 5.0, stripe_width: int = 20) -> None:
        self.model = ActiveModel("stixels", active, load, check_every_s)
        self.stripe_width = stripe_width

    def __call__(self, res: FrameResult) -> None:
        m = self.model
        m.refresh()
        f = res.frame
        if m.predict is not None and f.rgb is not None:
            res.stixel_rows, res.stixel_source = list(m.predict(f)), m.name
        elif f.stixels is not None:
            res.stixel_rows, res.stixel_source = list(f.stixels), GROUND_TRUTH
        self._points(res)
        if m.load_error:  # after the fallback: its rows and points still reach the map
            raise RuntimeError(m.load_error)

    def _points(self, res: FrameResult) -> None:
        """The stixel rows' floor-obstacle points in the map frame (needs depth and a camera)."""
        f = res.frame
        depth_m = depth_metres(res)
        if res.stixel_rows is None or depth_m is None or f.intrinsics is None or f.mount is None:
            return
        from inference.camera import Pose2D
        from inference.stixels.points import stixel_points

        # the model's own stripes (the simulator's truth is in 20-px stripes)
        w = self.stripe_width if res.stixel_source == GROUND_TRUTH else getattr(self.model.predict, "stripe_width", 20)
        rows = np.array([np.nan if r is None else float(r) for r in res.stixel_rows])
        cols = w * np.arange(len(rows)) + w / 2
        pts = stixel_points(cols, rows, depth_m, f.intrinsics, f.mount, Pose2D(*f.pose))
        res.obstacle_points = np.asarray(pts.map, float)[pts.method != "none"]


class Track:
    """Detections with a map position -> Kalman tracks; tracks become the planner's hazards."""

    def __init__(self, settings: Any = None) -> None:
        from inference.tracking import Tracker

        self.tracker = Tracker(settings) if settings is not None else Tracker()

    def __call__(self, res: FrameResult) -> None:
        placed = [d for d in res.detections if d.get("x") is not None]
        pos = np.array([[d["x"], d["y"]] for d in placed], float).reshape(-1, 2)
        # Ranges let the tracker widen a far detection's noise and gate (one track, not many).
        ranges = np.array([np.nan if d.get("distance_m") is None else d["distance_m"]
                           for d in placed], float)
        self.tracker.step(pos, [d["class_name"] for d in placed], ranges)
        res.tracks = list(self.tracker.tracks())


class Hazards:
    """What the planner avoids: confirmed tracks, plus (simulation) ground-truth objects that
    have no camera detection, e.g. behind the robot, so the map still shows every hazard."""

    def __init__(self, include_truth: bool = True) -> None:
        self.include_truth = include_truth

    def __call__(self, res: FrameResult) -> None:
        from maps.hazard_layer import Hazard

        hz = [Hazard(t.class_name, t.x, t.y, 0.25) for t in res.tracks if t.confirmed]
        if self.include_truth:
            hz += [Hazard(o["class_name"], o["x"], o["y"], float(o.get("radius", 0.0)))
                   for o in res.frame.truth if o.get("x") is not None]
        res.hazards = hz


class Plan:
    """One control period of maps.navigate.Navigator: zone, replanning, path and command. The
    stixels' floor-obstacle points go into its costmap too (inflated by the robot radius,
    decaying when not seen again), so an obstacle only the stixels see diverts the path."""

    def __init__(self, navigator: Any, goal: Callable[[], tuple[float, float]]) -> None:
        self.nav = navigator
        self.goal = goal

    def __call__(self, res: FrameResult) -> None:
        from maps.dwa import RobotState
        from maps.zones import ZONE_NAMES

        x, y, yaw = res.frame.pose
        v, w, rec = self.nav.frame(res.frame.t, RobotState(x, y, yaw), res.hazards, self.goal(),
                                   obstacles=res.obstacle_points)
        res.command = (float(v), float(w))
        res.zone = ZONE_NAMES[int(rec.zone)]
        res.replan = rec.replan
        if self.nav.path is not None:
            res.path = np.asarray(self.nav.path.points, float)
        if res.zone == "red" and not res.detections:
            res.flagged = res.flagged or "red zone with no detection"


class Zones:
    """Colour the current path by clearance to the hazards (maps.zones.colour_path)."""

    def __init__(self, settings: Any = None) -> None:
        self.settings = settings

    def __call__(self, res: FrameResult) -> None:
        from maps.zones import ZoneSettings, colour_path

        if len(res.path) < 2:
            res.segments = np.zeros((0, 2, 3))
            res.segment_zones = np.zeros(0, np.int8)
            return
        cp = colour_path(res.path, res.hazards, self.settings or ZoneSettings(), z=0.03)
        res.segments, res.segment_zones = cp.segments, np.asarray(cp.zones, np.int8)


def store_stixel_loader(store: Any) -> Callable[[dict], Callable[[Frame], list[int | None]]]:
    """`load` for Stixels: a stixels model row -> predict(frame) -> rows, on the CPU, at the
    model's own free threshold; a depth-input model gets the frame's depth, mount and
    intrinsics (and reads nothing without depth: an error the pipeline shows)."""

    def load(row: dict) -> Callable[[Frame], list[int | None]]:
        import torch

        from inference.detection.service import checkpoint_path
        from inference.stixels.data import sensor_depth_m
        from inference.stixels.model import StixelError, predict_rows
        from inference.stixels.train import load_checkpoint

        net, _ = load_checkpoint(checkpoint_path(store, row))
        net.eval()
        cfg = net.config

        def predict(frame: Frame) -> list[int | None]:
            depth = None
            if cfg.depth_input != "none":
                if frame.depth is None:
                    raise StixelError(f"stixels model {row['id']} reads depth; this frame has none")
                if cfg.depth_input == "floor_ratio" and not frame.mount_known:
                    raise StixelError(f"stixels model {row['id']} reads depth against the floor and needs the "
                                      "camera mount: give --camera-height/--camera-pitch or publish /tf_static")
                # the conversion the model was trained with (not the pipeline's ranged one)
                depth = sensor_depth_m(frame.depth, 1000.0)
            with torch.inference_mode():
                pred = predict_rows(net, frame.rgb, depth=depth, mount=frame.mount,
                                    intrinsics=frame.intrinsics)[0]
            return pred.as_store_rows()

        predict.stripe_width = cfg.stripe_width  # type: ignore[attr-defined]
        return predict

    return load


def store_detector_loader(store: Any) -> Callable[[dict], Callable[[np.ndarray], list[dict]]]:
    """`load` for ModelDetections: a model row -> a CPU predict(rgb) for that checkpoint."""

    def load(row: dict) -> Callable[[np.ndarray], list[dict]]:
        import torch

        from inference.detection.checkpoint import load_detector
        from inference.detection.data import store_class_names, to_tensor
        from inference.detection.service import checkpoint_path

        names = store_class_names(store)
        # the live preset (fewer proposals and detections: `hazardnav bench live`)
        model, _ = load_detector(checkpoint_path(store, row), store_classes=names, fast=True,
                                 for_inference=True)

        def predict(rgb: np.ndarray) -> list[dict]:
            with torch.inference_mode():
                out = model([to_tensor(rgb)])[0]
            return [{"class_name": names[int(lab) - 1], "box": [float(v) for v in box],
                     "score": float(sc)}
                    for box, lab, sc in zip(out["boxes"], out["labels"], out["scores"],
                                            strict=True) if 0 < int(lab) <= len(names)]

        return predict

    return load
