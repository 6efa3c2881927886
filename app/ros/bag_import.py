"""Bag frames into the store for annotation: RGB, depth, intrinsics, pose, time.

The whole import is one transaction: a frame that fails to decode half-way rolls back every
row written before it, and media files written for them are removed, so a bad bag imports
nothing (or, with FrameOptions.skip_bad, the broken frames are skipped and listed). Re-importing the same bag adds no duplicates because the store is content-addressed
(the same colour bytes map to the existing image).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from app.ros.frames import FrameOptions, TopicMap, iter_frames


def import_bag(store, path: str | Path, *, topics: TopicMap | None = None,
               options: FrameOptions | None = None, split: str = "train",
               progress: Callable[[int, int], None] | None = None, mount: Any = None,
               intrinsics: str | Path | None = None) -> dict:
    """Import a bag's camera frames; returns counts {"frames", "new", "with_depth", ...}.

    `progress(done, total)` is called after each frame (tqdm in the CLI, job progress in a job).
    The camera mount stored with every frame (`camera_mount`, which the distance job reads) is
    `mount` (an inference.camera.CameraMount) when given, else the bag's /tf_static one, else
    none (the job then uses the default mount); counts["mount"] says which. `intrinsics` (a file
    in any form inference.intrinsics_io.load_intrinsics reads) replaces the bag's CameraInfo.
    counts["warnings"] lists the frames skipped (FrameOptions.skip_bad) and the depth frames
    without a valid pixel; counts["skipped"] counts the frames skipped.
    """
    from inference.intrinsics_io import load_intrinsics

    total = {"n": 0}
    counts: dict[str, Any] = {"frames": 0, "new": 0, "with_depth": 0, "with_pose": 0,
                              "with_intrinsics": 0, "skipped": 0, "warnings": []}
    before = store.images.count()
    name = Path(path).name
    given: dict[tuple[int, int], Any] = {}

    def warn(line: str) -> None:
        counts["warnings"].append(line)
        counts["skipped"] += line.startswith("skipped")

    try:
        with store.atomic():
            def chosen(tm: TopicMap) -> None:
                counts["topics"] = tm.roles()
                counts["topic_notes"] = list(tm.notes)

            for frame in iter_frames(path, topics, options, on_warning=warn, on_topics=chosen,
                                     on_total=lambda n: total.__setitem__("n", n)):
                if intrinsics is not None:
                    size = (frame.rgb.shape[1], frame.rgb.shape[0])
                    if size not in given:
                        given[size] = load_intrinsics(intrinsics, *size)
                    frame.intrinsics = given[size]
                m = mount or frame.mount
                camera = {} if m is None else {"camera_mount": m.to_dict()}
                if "mount" not in counts:
                    counts["mount"] = _mount_source(mount, frame)
                store.images.add(
                    frame.encoded if frame.encoded is not None else frame.rgb,
                    split=split, source="bag", name=f"{name}#{frame.index:06d}",
                    depth=frame.depth_mm, depth_scale=1000.0,
                    intrinsics=frame.intrinsics.to_dict() if frame.intrinsics else None,
                    capture_time=frame.time, pose=frame.pose,
                    meta={"bag": str(path), "frame_index": frame.index, **camera},
                )
                counts["frames"] += 1
                counts["with_depth"] += frame.depth_mm is not None
                counts["with_pose"] += frame.pose is not None
                counts["with_intrinsics"] += frame.intrinsics is not None
                if progress:
                    progress(counts["frames"], total["n"])
    except BaseException:
        store.gc_media()
        raise
    counts["new"] = store.images.count() - before
    return counts


def _mount_source(given: Any, frame: Any) -> str:
    """Where the stored camera mount comes from, for the import's summary."""
    if given is not None:
        return "the --camera options"
    if frame.mount is not None:
        return frame.mount_note
    return f"none stored, the distance job uses the default ({frame.mount_note})"
