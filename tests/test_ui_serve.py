"""`hazardnav serve` and `hazardnav demo` as a user runs them: a real process that prints its
URL, answers HTTP there, binds 127.0.0.1 by default, and stops its worker on Ctrl+C."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _start(args: list[str]) -> tuple[subprocess.Popen, str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "app.cli.main", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    lines = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"hazardnav UI: (http://\S+)", line)
        if m:
            return proc, m.group(1)
    proc.kill()
    raise AssertionError("no URL printed:\n" + "".join(lines))


def _stop(proc: subprocess.Popen) -> int:
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise


def test_serve_prints_url_answers_http_and_stops_its_worker(tmp_path):
    from labeling.store import Store

    db = tmp_path / "s.db"
    s = Store.open(db)
    s.images.add(np.zeros((48, 64, 3), np.uint8), split="train", source="synthetic")
    job = s.jobs.enqueue("sleep", {"steps": 3, "step_s": 0.05})
    s.close()
    proc, url = _start(["--db", str(db), "serve", "--port", "8470", "--with-worker", "--no-live"])
    try:
        assert url.startswith("http://127.0.0.1:") and "?token=" in url
        opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor())
        with opener.open(url, timeout=20) as r:  # the link sets the cookie and redirects
            assert r.status == 200 and b"<html" in r.read().lower()
        with pytest.raises(urllib.error.HTTPError) as refused:  # the bare address: no entry
            urllib.request.urlopen(url.split("?")[0], timeout=20)
        assert refused.value.code == 401
        s = Store.open(db)
        deadline = time.monotonic() + 60
        while s.jobs.get(job)["state"] != "done" and time.monotonic() < deadline:
            time.sleep(0.2)
        assert s.jobs.get(job)["state"] == "done"  # the --with-worker subprocess ran it
        s.close()
        assert _workers_for(db), "no worker subprocess while serving"
    finally:
        _stop(proc)
    out = proc.stdout.read()
    assert "Traceback" not in out
    deadline = time.monotonic() + 15
    while _workers_for(db) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _workers_for(db), "the worker outlived `hazardnav serve`"


def _workers_for(db: Path) -> list[int]:
    """Live `... --db DB worker` processes (read from /proc)."""
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().split(b"\0")
            state = (p / "stat").read_text().split()[2]
        except OSError:
            continue
        if str(db).encode() in cmd and b"worker" in cmd and state != "Z":
            out.append(int(p.name))
    return out


def test_demo_builds_its_store_then_reuses_it(tmp_path):
    db = tmp_path / "demo" / "hazardnav.db"
    args = [sys.executable, "-m", "app.cli.main", "--db", str(db), "demo", "--images", "4",
            "--build-only"]
    r = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    from labeling.store import Store

    s = Store.open(db, create=False)
    assert s.images.count() == 4
    assert s.images.load_depth(s.images.find()[0]["id"]) is not None
    ft = s.jobs.find(kind="finetune")
    assert len(ft) == 1 and ft[0]["state"] == "queued"
    s.close()
    assert (db.parent / "world" / "map.yaml").is_file()
    again = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "using the demo store" in again.stdout
    s = Store.open(db, create=False)
    assert len(s.jobs.find(kind="finetune")) == 1  # not queued twice
    s.close()


@pytest.mark.parametrize("cmd", ["serve", "demo"])
def test_help_says_what_it_does(cmd):
    r = subprocess.run([sys.executable, "-m", "app.cli.main", cmd, "--help"], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "--host" in r.stdout and "127.0.0.1" in r.stdout
