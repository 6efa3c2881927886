"""Open ROS 1 `.bag` files, ROS 2 bag folders and bare `.mcap` / `.db3` files through rosbags.

A ROS 2 bag is a folder (metadata.yaml beside its storage files); a storage file given inside
such a folder opens the folder, so every file of a split bag is read. Many tools (Foxglove,
the MCAP CLI, `ros2 bag convert`, recorders on other robots) write a bare `.mcap` with no
metadata.yaml: it is opened as the file it is (rosbags reads MCAP's own summary and schemas).
Every failure to read (missing file, not a bag, truncated, unknown message type) becomes a
BagError naming the bag, so the CLI prints one line instead of a rosbags traceback.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from labeling.errors import HazardnavError


class BagError(HazardnavError):
    """A bag could not be read, or lacks what was asked of it."""


@contextlib.contextmanager
def open_bag(path: str | Path) -> Iterator[Any]:
    """Yield an open rosbags AnyReader for a ROS1 file or a ROS2 folder."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such bag file or folder")
    if p.is_file() and p.suffix in (".db3", ".mcap") and _listed_in_metadata(p):
        p = p.parent  # a ROS 2 bag is its folder (metadata.yaml beside the storage file)
    if p.is_dir() and not (p / "metadata.yaml").is_file():
        inside = sorted(p.glob("*.mcap")) + sorted(p.glob("*.db3"))
        if len(inside) == 1:  # a folder holding one bare storage file
            p = inside[0]
        else:
            raise BagError(f"{p}: a folder without metadata.yaml is not a ROS 2 bag "
                           f"({len(inside)} .mcap/.db3 files in it; give one of them)")
    try:
        reader = AnyReader([p], default_typestore=get_typestore(Stores.ROS1_NOETIC))
        reader.open()
    except Exception as e:  # rosbags raises several unrelated types for bad input
        raise BagError(f"{p}: cannot read bag: {e}") from e
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def _listed_in_metadata(storage: Path) -> bool:
    """Whether a metadata.yaml beside `storage` names it (then the folder is the bag)."""
    meta = storage.parent / "metadata.yaml"
    if not meta.is_file():
        return False
    try:
        text = meta.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return False
    return storage.name in text


def bag_info(path: str | Path) -> dict:
    """Topics, message types and counts, start time and duration (seconds) of a bag."""
    with open_bag(path) as reader:
        topics = [
            {"topic": c.topic, "type": c.msgtype, "count": int(c.msgcount)}
            for c in sorted(reader.connections, key=lambda c: c.topic)
        ]
        return {
            "path": str(path),
            "start": reader.start_time / 1e9 if reader.connections else None,
            "duration_s": reader.duration / 1e9 if reader.connections else 0.0,
            "messages": int(sum(t["count"] for t in topics)),
            "topics": topics,
        }
