"""Loading a checkpoint never runs code from it: a crafted pickle is refused in one line naming
the file (from the library, `--weights` and the `weights` job parameter), nothing it carries
runs; what we write is plain (tensors and JSON-safe values); old plain-data checkpoints load."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from inference.detection.builders import build_detector
from inference.detection.checkpoint import load_detector, read_checkpoint, save_checkpoint
from inference.detection.errors import BadWeights
from inference.safe_load import safe_load

pytestmark = pytest.mark.usefixtures("one_torch_thread")
TINY = {"arch": "baseline", "backbone": "mobilenet_v3", "num_classes": 3, "min_size": 64,
        "representation_size": 32}


class _Payload:
    """What an attacker's file carries: unpickling it would create the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.makedirs, (str(self.marker),))


def _crafted(tmp_path: Path) -> tuple[Path, Path]:
    marker = tmp_path / "PWNED"
    path = tmp_path / "evil.pt"
    torch.save({"state_dict": {}, "classes": ["a"], "arch": "baseline", "backbone": "x",
                "config": {"arch": "baseline"}, "payload": _Payload(marker)}, path)
    return path, marker


def test_crafted_pickle_is_refused_and_runs_nothing(tmp_path) -> None:
    path, marker = _crafted(tmp_path)
    for load in (read_checkpoint, load_detector, lambda p: safe_load(p, error=BadWeights)):
        with pytest.raises(BadWeights) as e:
            load(path)
        message = str(e.value)
        assert str(path) in message and "refused" in message and "\n" not in message
        assert not marker.exists()
    from inference.stixels.model import StixelError
    from inference.stixels.train import load_checkpoint as load_stixels

    with pytest.raises(StixelError, match="refused"):
        load_stixels(path)
    assert not marker.exists()


def test_crafted_weights_via_cli_and_job_run_nothing(store, tmp_path, capsys) -> None:
    from app.cli.main import main
    from app.jobs.worker import Worker

    path, marker = _crafted(tmp_path)
    store.images.add(np.zeros((64, 64, 3), np.uint8), split="train", source="synthetic")
    assert main(["--db", str(store.path), "train", "--weights", str(path), "--threads", "1",
                 "--work-dir", str(tmp_path / "w")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "refused" in err[0]
    job_id = store.jobs.enqueue("finetune", {"weights": str(path)}, max_attempts=1)
    worker = Worker(store.path, lease_s=60)
    try:
        worker.run_one()
    finally:
        worker.close()
    job = store.jobs.get(job_id)
    assert job["state"] == "failed" and "refused" in (job.get("error") or "")
    assert store.models.find("detector") == []
    assert not marker.exists()


def test_saved_checkpoints_are_plain(tmp_path) -> None:
    """Our own files need no allow-listing at all: only tensors and plain values."""
    path = save_checkpoint(tmp_path / "m.pt", build_detector(**TINY), classes=["a", "b"],
                           config={**TINY, "context_dilations": (1, 2)},
                           metrics={"val_map50": np.float64(0.5), "bad": float("nan")},
                           history=[{"loss": np.float32(1.5)}])
    assert torch.serialization.get_unsafe_globals_in_checkpoint(path) == []
    ckpt = torch.load(path, weights_only=True)
    assert ckpt["metrics"] == {"val_map50": 0.5, "bad": None}
    assert ckpt["config"]["context_dilations"] == [1, 2] and ckpt["history"] == [{"loss": 1.5}]


def test_old_checkpoint_with_plain_data_types_still_loads(tmp_path) -> None:
    model = build_detector(**TINY)
    old = {"format": "hazardnav-detector-1", "state_dict": model.state_dict(),
           "classes": ["a", "b"], "arch": "baseline", "backbone": "mobilenet_v3",
           "input_size": 64, "config": dict(TINY),
           "metrics": {"val_map50": np.float64(0.25)}, "where": Path("/somewhere")}
    path = tmp_path / "old.pt"
    torch.save(old, path)
    assert torch.serialization.get_unsafe_globals_in_checkpoint(path)  # needs allow-listing
    loaded, ckpt = load_detector(path, store_classes=["a", "b"])
    assert float(ckpt["metrics"]["val_map50"]) == 0.25
    for k, v in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
