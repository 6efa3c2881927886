"""`hazardnav init` / `hazardnav info` through the real CLI entry point."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from app.cli.main import main
from labeling.store import Store


def test_init_then_info_json(tmp_path: Path, capsys) -> None:
    p = tmp_path / "d" / "h.db"
    assert main(["--db", str(p), "init"]) == 0
    out = capsys.readouterr().out
    assert "created store" in out and str(p.name) in out
    assert p.is_file() and (tmp_path / "d" / "h_media").is_dir()

    s = Store.open(p)
    i = s.images.add(np.zeros((10, 10, 3), np.uint8), split="val")
    s.boxes.add(i, "staircase", 1, 1, 5, 5)
    s.close()

    assert main(["--db", str(p), "info", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["tables"]["images"] == 1 and data["tables"]["boxes"] == 1
    assert data["boxes_per_class"]["staircase"] == 1
    assert data["images_per_split"] == {"train": 0, "val": 1, "test": 0}

    assert main(["--db", str(p), "info"]) == 0
    text = capsys.readouterr().out
    assert "boxes per class" in text and "staircase" in text


def test_init_twice_says_existing(tmp_path: Path, capsys) -> None:
    p = tmp_path / "h.db"
    main(["--db", str(p), "init"])
    capsys.readouterr()
    assert main(["--db", str(p), "init"]) == 0
    assert "opened existing" in capsys.readouterr().out


def test_info_without_store_is_one_line_error(tmp_path: Path, capsys) -> None:
    p = tmp_path / "none.db"
    assert main(["--db", str(p), "info"]) == 1
    err = capsys.readouterr().err
    assert "none.db" in err and "init" in err and "Traceback" not in err
    assert not p.exists()


def test_commands_have_help(capsys) -> None:
    for cmd in ("init", "info"):
        assert main([cmd, "--help"]) == 0
        assert "Example" in capsys.readouterr().out
