"""`hazardnav check` reads every media file back against its sha256, and `export` copies
(issue [safe] 2): editing an exported image leaves the store's file, and its sha256, intact."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli.main import main
from labeling.formats import write_dataset
from labeling.media_verify import verify_media
from labeling.store import Store


def _filled(tmp_path: Path) -> tuple[Path, Store, list[int]]:
    db = tmp_path / "c.db"
    store = Store.open(db)
    ids = []
    for k in range(3):
        rgb = np.full((12, 16, 3), 40 * k, np.uint8)
        rgb[0, 0] = (k, 7, 7)
        ids.append(store.images.add(rgb, split="train", name=f"f{k}.png",
                                   depth=np.full((12, 16), 1000 + k, np.uint16)))
        store.boxes.add(ids[-1], "staircase", 1, 1, 9, 9)
    return db, store, ids


def test_check_finds_missing_and_edited_files_with_their_rows(tmp_path: Path, capsys) -> None:
    db, store, ids = _filled(tmp_path)
    report = verify_media(store)
    assert report.ok and report.files == 6 and report.bytes > 0
    assert main(["--db", str(db), "check"]) == 0
    assert "checked 6 files" in capsys.readouterr().out

    edited = Path(store.images.get(ids[1])["path"])
    edited.write_bytes(edited.read_bytes()[:-1] + b"\0")  # an edit in place
    Path(store.images.get(ids[2])["depth_path"]).unlink()
    mid = store.models.add("stixels", "stixelnet", None, [], "models/gone.pt")
    report = verify_media(store)
    got = {(p["kind"], p["id"], p["problem"]) for p in report.problems}
    assert got == {("image", ids[1], "mismatched"), ("depth", ids[2], "missing"),
                   ("checkpoint", mid, "missing")}
    store.close()

    assert main(["--db", str(db), "check", "--json"]) == 1
    captured = capsys.readouterr()
    data = json.loads(captured.out)
    assert not data["ok"] and data["missing"] == 2 and data["mismatched"] == 1
    assert "3 media files missing or damaged" in captured.err
    assert main(["--db", str(db), "check"]) == 1
    out = capsys.readouterr().out
    assert f"image {ids[1]}: {edited} mismatched" in out


@pytest.mark.parametrize("fmt", ["yolo", "coco", "voc", "labelme"])
def test_editing_an_exported_image_leaves_the_store_intact(tmp_path: Path, fmt: str) -> None:
    db, store, ids = _filled(tmp_path)
    stored = {im["name"]: Path(im["path"]) for im in store.images.find()}
    before = {n: p.read_bytes() for n, p in stored.items()}
    out = tmp_path / "export"
    write_dataset(fmt, store.export_records(), out)
    exported = [p for p in out.rglob("*.png")]
    assert len(exported) == 3
    for p in exported:
        assert os.stat(p).st_nlink == 1  # no hard link into the media folder
        assert not any(os.path.samefile(p, s) for s in stored.values())
        cv2.imwrite(str(p), np.zeros((12, 16, 3), np.uint8))  # the user edits the export
    assert {n: p.read_bytes() for n, p in stored.items()} == before
    assert verify_media(store).ok
    store.close()
