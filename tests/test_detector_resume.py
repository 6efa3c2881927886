"""A killed training resumes from its last checkpoint exactly; 2 gloo ranks stay identical."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import torch

from inference.detection.checkpoint import read_checkpoint
from inference.detection.launch import run_spec

REPO = Path(__file__).resolve().parents[1]
CLASSES = ["stairs", "glass_door"]


def _spec(work_dir: Path, epochs: int, n: int = 2, val_n: int = 0, arch: str = "context") -> dict:
    return {
        "build": {"arch": arch, "backbone": "mobilenet_v3", "num_classes": 3,
                  "min_size": 64, "rpn_pre_nms_top_n_test": 30, "rpn_post_nms_top_n_test": 30,
                  "rpn_pre_nms_top_n_train": 100, "rpn_post_nms_top_n_train": 50,
                  "box_batch_size_per_image": 16, "representation_size": 64},
        "train": {"phases": [1], "epochs": epochs, "warmup_iters": 1, "lr": 0.01, "batch_size": 2,
                  "lr_steps": [2]},
        "classes": CLASSES, "work_dir": str(work_dir), "seed": 0, "threads": 1,
        "data": {"kind": "toy", "n": n, "val_n": val_n, "seed": 5, "width": 84, "height": 64},
    }


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}


def test_sigkilled_training_resumes_with_same_optimizer_state(tmp_path: Path) -> None:
    killed = tmp_path / "killed"
    killed.mkdir()
    spec = _spec(killed, epochs=3)
    # The child sleeps after its first checkpoint, so the kill lands between epochs 1 and 2.
    script = tmp_path / "child.py"
    script.write_text(
        "import json, sys, time\n"
        "from inference.detection.launch import run_spec\n"
        "spec = json.load(open(sys.argv[1]))\n"
        "def log(line):\n"
        "    if 'done' in line:\n"
        "        time.sleep(60)\n"
        "run_spec(spec, log=log)\n"
    )
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    child = subprocess.Popen([sys.executable, str(script), str(tmp_path / "spec.json")],
                             cwd=REPO, env=_env())
    last = killed / "last.pt"
    deadline = time.monotonic() + 120
    while not last.exists() and child.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert last.exists(), "child wrote no checkpoint"
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    saved = read_checkpoint(last)
    assert saved["train_state"]["epoch"] == 1 and "optimizer" in saved
    momentum = saved["optimizer"]["state"]
    assert momentum, "optimizer state (momentum buffers) missing from the checkpoint"

    torch.set_num_threads(1)
    logs: list[str] = []
    resumed = run_spec(spec, log=logs.append)
    assert any("resuming" in line for line in logs)
    assert [h["epoch"] for h in resumed["history"]] == [1, 2, 3]
    assert resumed["iterations"] == 3

    fresh_dir = tmp_path / "fresh"
    fresh = run_spec(_spec(fresh_dir, epochs=3))
    assert fresh["iterations"] == 3
    a = read_checkpoint(killed / "last.pt")["state_dict"]
    b = read_checkpoint(fresh_dir / "last.pt")["state_dict"]
    for k in a:
        assert torch.allclose(a[k].float(), b[k].float(), atol=1e-5), k


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_gloo_ranks_end_with_identical_weights(tmp_path: Path) -> None:
    spec = _spec(tmp_path, epochs=2, n=4)
    spec["dump_final"] = True
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    torchrun = Path(sys.executable).with_name("torchrun")
    proc = subprocess.run(
        [str(torchrun), "--nproc-per-node", "2", "--master-addr", "127.0.0.1",
         "--master-port", str(_free_port()), "-m", "inference.detection.launch", str(path)],
        cwd=REPO, env=_env(), capture_output=True, text=True, timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert r0.keys() == r1.keys()
    for k in r0:
        assert torch.equal(r0[k], r1[k]), k
    result = json.loads((tmp_path / "result.json").read_text())
    # 4 images, batch 2, 2 ranks: one step per epoch on each rank.
    assert result["iterations"] == 2
    saved = read_checkpoint(tmp_path / "last.pt")["state_dict"]  # rank 0's checkpoint
    assert all(torch.equal(saved[k], v) for k, v in r0.items())
