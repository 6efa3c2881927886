"""`app.live` is the Live map's data side: it imports, runs a source and builds a view with
viser never imported, and its modules never import the UI package."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import app.live

LIVE_DIR = Path(app.live.__file__).parent

HEADLESS = """
import sys
import app.live
from app.live import bag_replay, camera_source, robot, run, sim_drive, view
from app.live.sim_drive import SimDrive
from app.live.view import live_view

drive = SimDrive(seed=0, camera=False)
res = drive.step()
v = live_view(drive, [drive.pose[:2]], res)
assert v.pose == drive.pose, v.pose
bad = sorted(m for m in sys.modules if m == "viser" or m.startswith(("viser.", "app.ui")))
assert not bad, bad
print("ok")
"""


def test_app_live_runs_without_viser():
    out = subprocess.run([sys.executable, "-c", HEADLESS], capture_output=True, text=True,
                         timeout=300, cwd=LIVE_DIR.parents[1])
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")


def test_app_live_never_imports_the_ui():
    for path in sorted(LIVE_DIR.glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                assert not name.startswith(("app.ui", "viser")), f"{path.name} imports {name}"
