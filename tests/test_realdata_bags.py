"""Bags as real users have them ([realdata] 2, 6 bag side; [safe] 5, 7): a bare .mcap (no
metadata.yaml), `bag info` on a bag without images, topic choice by message count, bad sampling
options refused, broken frames (truncated JPEG, empty, 0x0, a 20000x20000 header) stopped with
one line or skipped with --skip-bad, all-zero depth kept out, the pixel limit before decoding."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from app.cli.main import main
from app.ros.bag_import import import_bag
from app.ros.bagfile import BagError, bag_info
from app.ros.frames import iter_frames
from app.ros.live import RosbridgeSource
from app.ros.synthetic_bag import BagSpec, forged_png, frame_rgb, write_bag
from labeling.store import Store
from tests.conftest import REALDATA, needs_shared


def bare_mcap(tmp_path: Path, spec: BagSpec) -> Path:
    """An MCAP file on its own, as Foxglove or the mcap CLI write them: written as a rosbag2
    folder by rosbags, then taken out of it (no metadata.yaml beside it)."""
    folder = write_bag(tmp_path / "rec", spec, ros2=True, mcap=True)
    (mcap,) = folder.glob("*.mcap")
    out = tmp_path / "recording.mcap"
    shutil.move(mcap, out)
    shutil.rmtree(folder)
    return out


def test_a_bare_mcap_file_opens_for_info_import_and_frames(tmp_path: Path, capsys) -> None:
    bag = bare_mcap(tmp_path, BagSpec(frames=4, compressed=True))
    assert not (bag.parent / "metadata.yaml").exists()
    info = bag_info(bag)
    assert {t["topic"]: t["count"] for t in info["topics"]}["/camera/color/image_raw/compressed"] == 4
    frames = list(iter_frames(bag))
    assert [f.index for f in frames] == [0, 1, 2, 3]
    np.testing.assert_array_equal(frames[2].rgb, frame_rgb(2, 64, 48))
    db = tmp_path / "h.db"
    assert main(["--db", str(db), "bag", "info", str(bag)]) == 0
    assert "color=/camera/color/image_raw/compressed" in capsys.readouterr().out
    assert main(["--db", str(db), "bag", "import", str(bag)]) == 0
    assert "imported 4 frames (4 new; 4 with depth" in capsys.readouterr().out
    # the .mcap inside its rosbag2 folder still opens the folder, and a folder holding one
    # bare .mcap opens that file
    folder = write_bag(tmp_path / "rec2", BagSpec(frames=2), ros2=True, mcap=True)
    assert len(list(iter_frames(next(folder.glob("*.mcap"))))) == 2
    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copy(bag, lone / "x.mcap")
    assert len(list(iter_frames(lone))) == 4


def test_bag_replay_of_a_bare_mcap(tmp_path: Path) -> None:
    from app.live.bag_replay import BagReplay

    bag = bare_mcap(tmp_path, BagSpec(frames=3, grid=True))
    replay = BagReplay(str(bag))
    assert replay.grid.data.shape == (3, 4)  # the bag's own map, read from the bare file
    assert replay.frame().rgb.shape == (48, 64, 3)


def test_importing_a_bag_without_images_names_the_bag(tmp_path: Path, capsys) -> None:
    bag = write_bag(tmp_path / "odom.bag", BagSpec(frames=2, color=False))
    assert main(["--db", str(tmp_path / "h.db"), "bag", "import", str(bag)]) == 1
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("Error")]
    assert err == [f"Error: {bag}: the bag has no colour image topic (sensor_msgs/Image or CompressedImage); "
                   "topics: /odom"]


def test_bag_info_without_images_lists_odometry_and_tf(tmp_path: Path, capsys) -> None:
    bag = write_bag(tmp_path / "odom.bag", BagSpec(frames=3, color=False, tf=True))
    assert main(["bag", "info", str(bag), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["roles"]["odometry"] == "/odom" and data["roles"]["tf"] == ["/tf"]
    assert data["roles"]["color"] is None
    assert any("no colour image topic" in n for n in data["notes"])
    assert main(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "roles: odometry=/odom, tf=['/tf']" in out and "note: no colour image topic" in out


@needs_shared
def test_real_embag_bag_without_images_lists_its_odometry(capsys) -> None:
    bag = REALDATA / "bags/embag/test.bag"
    assert main(["bag", "info", str(bag), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["roles"]["odometry"] == "/base_pose_ground_truth"


def test_the_colour_topic_with_messages_wins_over_an_empty_raw_twin(tmp_path: Path, capsys) -> None:
    bag = write_bag(tmp_path / "twin.bag", BagSpec(frames=3, compressed=True, empty_raw_twin=True))
    assert len(list(iter_frames(bag))) == 3
    assert main(["--db", str(tmp_path / "h.db"), "bag", "import", str(bag)]) == 0
    out = capsys.readouterr().out
    assert ("topics: colour: /camera/color/image_raw/compressed (3 messages) chosen over "
            "/camera/color/image_raw (0)") in out
    assert "imported 3 frames" in out


@pytest.mark.parametrize("args, message", [
    (["--hz", "-1"], "--hz must be > 0 frames per second, got -1"),
    (["--hz", "0"], "--hz must be > 0 frames per second, got 0"),
    (["--start", "5", "--end", "1"], "--end 1 must be after --start 5"),
    (["--start", "-2"], "--start must be >= 0 seconds from the bag's start, got -2"),
    (["--every", "0"], "--every must be >= 1, got 0"),
])
def test_sampling_options_that_select_nothing_are_refused(tmp_path: Path, capsys, args, message) -> None:
    bag = write_bag(tmp_path / "s.bag", BagSpec(frames=2))
    db = tmp_path / "h.db"
    assert main(["--db", str(db), "bag", "import", str(bag), *args]) == 1
    assert capsys.readouterr().err.strip() == f"Error: {message}"
    assert not db.exists()  # refused before the store was created


@pytest.mark.parametrize("compressed, jpeg, how, why", [
    (True, True, "truncated", "could not be decoded"),
    (True, False, "truncated", "could not be decoded"),
    (True, False, "empty", "is empty (0 bytes)"),
    (True, False, "huge", "20000x20000 = 400,000,000 pixels is over the limit"),
    (False, False, "zero", "empty image (0x0 pixels)"),
    (False, False, "huge", "20000x20000 = 400,000,000 pixels is over the limit"),
    (False, False, "truncated", "too short"),
])
def test_a_broken_frame_stops_the_import_with_one_line_or_is_skipped(tmp_path: Path, capsys, compressed,
                                                                     jpeg, how, why) -> None:
    bag = write_bag(tmp_path / "b.bag", BagSpec(frames=4, compressed=compressed, jpeg=jpeg, broken={2: how}))
    db = tmp_path / "h.db"
    assert main(["--db", str(db), "bag", "import", str(bag)]) == 1
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if not ln.startswith("bag frames:")]
    topic = "/camera/color/image_raw/compressed" if compressed else "/camera/color/image_raw"
    assert len(err) == 1 and err[0].startswith(f"Error: {bag}: {topic} message 2 at 0.4")
    assert why in err[0]
    with Store.open(db) as s:
        assert s.images.count() == 0  # nothing of the bag got in
    assert main(["--db", str(db), "bag", "import", str(bag), "--skip-bad"]) == 0
    cap = capsys.readouterr()
    assert "imported 3 frames (3 new;" in cap.out and "1 broken frames skipped" in cap.out
    assert f"warning: skipped frame: {bag}: {topic} message 2" in cap.err
    with Store.open(db) as s:
        assert sorted(s.images.get(i["id"])["meta"]["frame_index"] for i in s.images.find()) == [0, 1, 3]


def test_an_all_zero_depth_frame_is_no_depth(tmp_path: Path, store) -> None:
    bag = write_bag(tmp_path / "z.bag", BagSpec(frames=3, zero_depth=(1,)))
    counts = import_bag(store, bag)
    assert counts["frames"] == 3 and counts["with_depth"] == 2
    assert any("message 1 at" in w and "depth has no valid pixel" in w for w in counts["warnings"])
    bag32 = write_bag(tmp_path / "z32", BagSpec(frames=2, depth="32FC1", zero_depth=(0,)), ros2=True)
    assert [f.depth_mm is None for f in iter_frames(bag32)] == [True, False]


def test_the_pixel_limit_is_configurable_and_checked_before_decoding(tmp_path: Path, monkeypatch) -> None:
    bag = write_bag(tmp_path / "p.bag", BagSpec(frames=2, compressed=True, width=64, height=48))
    monkeypatch.setenv("HAZARDNAV_MAX_PIXELS", "3000")
    with pytest.raises(BagError, match=r"message 0 at .*: 64x48 = 3,072 pixels is over the limit of 3,000 "
                                       r"\(set HAZARDNAV_MAX_PIXELS to raise it\)"):
        list(iter_frames(bag))
    monkeypatch.setenv("HAZARDNAV_MAX_PIXELS", "4000")
    assert len(list(iter_frames(bag))) == 2


def test_bag_import_takes_intrinsics_in_every_form(tmp_path: Path, store) -> None:
    bag = write_bag(tmp_path / "i.bag", BagSpec(frames=2))
    k = tmp_path / "k.txt"
    k.write_text("70 0 31\n0 71 23\n0 0 1\n")
    counts = import_bag(store, bag, intrinsics=k)
    assert counts["with_intrinsics"] == 2
    intr = store.images.get(store.images.find()[0]["id"])["intrinsics"]
    assert (intr["fx"], intr["fy"], intr["width"], intr["height"]) == (70, 71, 64, 48)


def test_a_live_stream_drops_broken_frames_and_goes_on(tmp_path: Path) -> None:
    import base64

    got = []
    src = RosbridgeSource("ws://127.0.0.1:9", got.append)  # callbacks driven by hand: no server
    good = base64.b64encode(_png_bytes()).decode()
    src._on_color({"format": "png", "data": base64.b64encode(forged_png(20000, 20000)).decode(),
                   "header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "cam"}})
    src._on_color({"format": "png", "data": "", "header": {"stamp": {"sec": 1, "nanosec": 0}}})
    src._on_depth({"encoding": "16UC1", "height": 0, "width": 0, "step": 0, "data": ""})
    assert src.bad_frames == 3 and got == []
    src._on_color({"format": "png", "data": good, "header": {"stamp": {"sec": 2, "nanosec": 0}}})
    assert len(got) == 1 and got[0].rgb.shape == (6, 8, 3)


def _png_bytes() -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (8, 6), (1, 2, 3)).save(buf, format="PNG")
    return buf.getvalue()
