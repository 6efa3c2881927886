"""Progress where stderr is not a terminal (CI, nohup, a job log) ([realdata] 9): whole lines
every few seconds, never carriage returns; a terminal still gets tqdm's bar."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys

from PIL import Image

from app.cli.progress import PlainProgress, bar, fraction_bar
from tests.conftest import REPO


def test_plain_lines_at_most_every_interval_and_a_last_one() -> None:
    out = io.StringIO()
    b = PlainProgress(total=10, desc="storing", unit="img", file=out, every_s=3600)
    for _ in range(10):
        b.update(1)
    assert out.getvalue() == ""  # an hour has not passed
    b.close()
    assert out.getvalue() == "storing: 10/10 img (100%), 0 s\n"
    out = io.StringIO()
    with PlainProgress(total=4, desc="reading", file=out, every_s=0) as b:
        for _ in range(4):
            b.update(1)
    lines = out.getvalue().splitlines()
    assert lines[0] == "reading: 1/4 it (25%), 0 s" and len(lines) == 5 and "\r" not in out.getvalue()


def test_bar_picks_by_whether_stderr_is_a_terminal() -> None:
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    assert isinstance(bar(total=3, file=io.StringIO()), PlainProgress)
    from tqdm import tqdm

    t = bar(total=3, file=Tty())
    assert isinstance(t, tqdm)
    t.close()


def test_fraction_bar_in_a_log(capsys, monkeypatch) -> None:
    monkeypatch.setenv("HAZARDNAV_PROGRESS_EVERY", "0")
    with fraction_bar("train") as (progress, log):
        progress(0.5, "epoch 1")
        log("a log line")
        progress(1.0, "done")
    err = capsys.readouterr().err
    assert "train:  50%, 0 s epoch 1\n" in err and "a log line\n" in err and "\r" not in err


def test_an_import_under_nohup_writes_lines_not_carriage_returns(tmp_path) -> None:
    d = tmp_path / "lm"
    d.mkdir()
    for i in range(3):
        Image.new("RGB", (8, 6), (i, 0, 0)).save(d / f"{i}.png")
        (d / f"{i}.json").write_text(json.dumps({"imagePath": f"{i}.png", "shapes": [], "imageWidth": 8,
                                                 "imageHeight": 6}))
    env = {**os.environ, "PYTHONPATH": str(REPO), "HAZARDNAV_PROGRESS_EVERY": "0"}
    r = subprocess.run([sys.executable, "-m", "app.cli.main", "--db", str(tmp_path / "h.db"), "import",
                        "labelme", str(d)], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "\r" not in r.stderr and "storing: " in r.stderr
    assert "imported 3 images" in r.stdout
