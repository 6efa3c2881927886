"""Open ROS 1 `.bag` files and ROS 2 bag folders (`.db3` or `.mcap`) through rosbags' AnyReader.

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
    if p.is_file() and p.suffix in (".db3", ".mcap"):
        p = p.parent  # a ROS 2 bag is its folder (metadata.yaml beside the storage file)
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
