"""Which topic of a bag plays which part (colour, depth, CameraInfo, odometry, tf, map).

Auto-detection picks, for each part, among the topics of the right message type:
- colour: an Image or CompressedImage topic without "depth" in its name, the one with the
  MOST messages (a raw topic recorded empty next to its compressed twin with messages used to
  win); on a tie the raw one (lossless, no decode), then the shorter name;
- depth: an Image topic with "depth" in its name (not compressedDepth), most messages first
  (a CompressedImage one only when there is no raw one; its import is refused, naming it);
- CameraInfo: one in the colour topic's namespace and not the depth camera's, most messages first;
- odometry: the nav_msgs/Odometry topic with most messages; tf: every TFMessage topic; map: the
  first OccupancyGrid topic.
Every choice made among several candidates is said in `TopicMap.notes`, which `bag info` and
`bag import` print. Any part can be named by hand (`--color-topic` ...), which wins.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from app.ros.bagfile import BagError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
GRID = "nav_msgs/msg/OccupancyGrid"


@dataclass
class TopicMap:
    """Which topic plays which part; None = not used. `detect_topics` fills the blanks."""

    color: str | None = None
    depth: str | None = None
    camera_info: str | None = None
    odometry: str | None = None
    tf: list[str] = field(default_factory=list)
    map: str | None = None
    notes: list[str] = field(default_factory=list)  # why a topic was chosen over others

    def roles(self) -> dict:
        """The parts and their topics (what `bag info` lists)."""
        return {k: v for k, v in vars(self).items() if k != "notes"}


def _namespace(topic: str) -> str:
    parts = topic.strip("/").split("/")
    return "/".join(parts[:-1]) if len(parts) > 1 else ""


def _pick(role: str, cands: list[str], counts: dict[str, int], compressed: set[str],
          notes: list[str]) -> str | None:
    """The candidate with most messages (raw before compressed, then the shorter name), noted."""
    if not cands:
        return None
    order = sorted(cands, key=lambda t: (-counts.get(t, 0), t in compressed, len(t), t))
    best = order[0]
    if len(order) > 1:
        others = ", ".join(f"{t} ({counts.get(t, 0)})" for t in order[1:])
        notes.append(f"{role}: {best} ({counts.get(best, 0)} messages) chosen over {others}")
    if counts.get(best, 0) == 0:
        notes.append(f"{role}: {best} has no messages")
    return best


def detect_topics(connections: list[Any], overrides: TopicMap | None = None, *,
                  require_color: bool = True) -> TopicMap:
    """Pick colour, depth, CameraInfo, odometry, tf and map topics from a bag's connections.
    `require_color`: refuse a bag without a colour topic (an import needs one; `bag info` does not)."""
    o = overrides or TopicMap()
    by_type: dict[str, list[str]] = {}
    counts: dict[str, int] = {}
    for c in connections:
        if c.topic not in by_type.setdefault(c.msgtype, []):
            by_type[c.msgtype].append(c.topic)
        counts[c.topic] = counts.get(c.topic, 0) + int(getattr(c, "msgcount", 0) or 0)
    compressed = set(by_type.get(COMPRESSED, []))
    images = sorted(set(by_type.get(IMAGE, [])) | compressed)
    depth_like = [t for t in images if "depth" in t.lower() and "compresseddepth" not in t.lower()]
    colour_like = [t for t in images if "depth" not in t.lower()]
    notes: list[str] = []
    tm = TopicMap(
        color=o.color or _pick("colour", colour_like, counts, compressed, notes),
        depth=o.depth or _pick("depth", depth_like, counts, compressed, notes),
        odometry=o.odometry or _pick("odometry", by_type.get(ODOMETRY, []), counts, set(), notes),
        tf=o.tf or sorted(by_type.get(TF, [])),
        map=o.map or (sorted(by_type.get(GRID, [])) or [None])[0],
    )
    infos = sorted(by_type.get(CAMERA_INFO, []))
    if o.camera_info:
        tm.camera_info = o.camera_info
    elif infos:
        ns = _namespace(tm.color or "")
        same_ns = [t for t in infos if tm.color and ns and _namespace(t).startswith(ns.split("/")[0])
                   and "depth" not in t.lower()]
        pool = same_ns or [t for t in infos if "depth" not in t.lower()] or infos
        tm.camera_info = _pick("camera info", pool, counts, set(), notes)
    tm.notes = notes
    known = {c.topic for c in connections}
    for name in ("color", "depth", "camera_info", "odometry", "map"):
        t = getattr(tm, name)
        if t is not None and t not in known:
            raise BagError(f"topic '{t}' given for {name} is not in the bag "
                           f"(topics: {', '.join(sorted(known))})")
    if tm.color is None and require_color:
        raise BagError("the bag has no colour image topic (sensor_msgs/Image or CompressedImage); "
                       f"topics: {', '.join(sorted(known)) or 'none'}")
    return tm
