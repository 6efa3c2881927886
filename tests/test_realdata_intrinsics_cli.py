"""One intrinsics parser everywhere ([realdata] 4): `distance --intrinsics`, `bag replay` /
`live --intrinsics` (the Live map's source) take the same files as `import rgbd` and `mount`,
and a bad file is one line before anything starts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.cli.main import main
from app.live.bag_replay import BagReplay
from app.ros.synthetic_bag import BagSpec, write_bag
from labeling.store import Store
from tests.test_geometry_distance_job import _scene
from tests.test_geometry_scene import INTR


def _glass_y(path: Path, run: int, *extra: str) -> float:
    assert main(["--db", str(path), "distance", str(run), *extra]) == 0
    with Store.open(path, create=False) as st:
        return next(d for d in st.detections.of_run(run) if d["class_name"] == "glass_door")["y"]


def test_distance_takes_an_intrinsics_file_for_every_image(store, tmp_path: Path) -> None:
    """The image's own intrinsics written as a text K leave every reading as it is; a focal
    length twice as long (the same pixels, a narrower view) moves the glass door's position."""
    run = _scene(store)
    path = store.path
    store.close()
    own = _glass_y(path, run)
    k = tmp_path / "camera-intrinsics.txt"
    k.write_text(f"{INTR.fx} 0 {INTR.cx}\n0 {INTR.fy} {INTR.cy}\n0 0 1\n")
    assert _glass_y(path, run, "--intrinsics", str(k)) == pytest.approx(own, abs=1e-6)
    y = tmp_path / "ost.yaml"
    y.write_text(f"image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
                 f"  data: [{2 * INTR.fx}, 0, {INTR.cx}, 0, {2 * INTR.fy}, {INTR.cy}, 0, 0, 1]\n")
    far = _glass_y(path, run, "--intrinsics", str(y))
    assert abs(far - own) > 0.05
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"fx": 500, "fy": 500, "cx": 320}))
    assert main(["--db", str(path), "distance", str(run), "--intrinsics", str(bad)]) == 1


def test_bag_replay_uses_the_given_intrinsics(tmp_path: Path, capsys) -> None:
    bag = write_bag(tmp_path / "r.bag", BagSpec(frames=2))
    k = tmp_path / "k.json"
    k.write_text(json.dumps({"K": [[99.0, 0, 32.0], [0, 98.0, 24.0], [0, 0, 1]]}))
    f = BagReplay(str(bag), intrinsics=str(k)).frame()
    assert (f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.width, f.intrinsics.height) == (99.0, 98.0, 64, 48)
    assert BagReplay(str(bag)).frame().intrinsics.fx == 60.0  # the bag's own CameraInfo
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    for cmd in (["bag", "replay", str(bag)], ["live", "--rosbridge", "ws://127.0.0.1:9"]):
        assert main([*cmd, "--intrinsics", str(bad)]) == 1
        assert "bad.txt: a camera matrix as text needs 9 numbers" in capsys.readouterr().err


def test_a_replay_skips_a_broken_frame(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "b.bag", BagSpec(frames=4, compressed=True, broken={1: "truncated"}))
    r = BagReplay(str(bag))
    seen = [r.frame() for _ in range(3)]
    assert all(np.asarray(f.rgb).shape == (48, 64, 3) for f in seen)
