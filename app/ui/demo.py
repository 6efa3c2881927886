"""The demo store behind `make demo`: a small synthetic RGB-D dataset, the ground-truth world
map, and a queued fine-tune job, so the UI has something real on every page and the worker
visibly trains the model that the Live map then switches to."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

DEMO_SEED = 0
# The demo's model: the default detector (context Faster R-CNN on the pretrained
# EfficientNet-Lite0 from its pip wheel), a short budget, so the Live map and Review show a
# model's detections a few minutes after `make demo` (the worker shares the CPU with the UI).
FINETUNE_PARAMS = {
    "arch": "context", "backbone": "efficientnet_lite0", "batch_size": 4,
    "budget_minutes": 5, "promote": True, "name": "demo-context",
}


def world_dir(db_path: Path) -> Path:
    return Path(db_path).parent / "world"


def demo_ready(db_path: Path) -> bool:
    """A demo store exists with images and its fine-tune job (queued, running or finished)."""
    db_path = Path(db_path)
    if not db_path.is_file() or not (world_dir(db_path) / "map.yaml").is_file():
        return False
    from labeling.store import Store

    s = Store.open(db_path, create=False)
    try:
        return s.images.count() > 0 and bool(s.jobs.find(kind="finetune", limit=1))
    finally:
        s.close()


def build_demo(db_path: Path, n_images: int = 60, rebuild: bool = False,
               echo: Callable[[str], None] = print) -> dict:
    """Write the demo store; with rebuild, the old store and its media are removed first."""
    from tqdm import tqdm

    from labeling.store import Store
    from maps.sim.dataset import generate_dataset
    from maps.sim.world import build_world

    db_path = Path(db_path)
    if rebuild:
        for p in (db_path, db_path.with_name(db_path.stem + "_media"), world_dir(db_path),
                  Path(str(db_path) + "-wal"), Path(str(db_path) + "-shm")):
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
    db_path.parent.mkdir(parents=True, exist_ok=True)
    echo(f"building the demo store at {db_path} ({n_images} synthetic RGB-D frames)")
    store = Store.open(db_path)
    try:
        if store.images.count() == 0:
            with tqdm(total=100, desc="synthesize", unit="%") as bar:
                def progress(frac: float, msg: str = "") -> None:
                    bar.n = int(frac * 100)
                    bar.set_postfix_str(msg[:30])
                    bar.refresh()

                result = generate_dataset(store, n_images, DEMO_SEED, progress=progress)
            echo(f"  {result.get('boxes', '?')} boxes written")
        paths = build_world(DEMO_SEED).write(world_dir(db_path))
        echo(f"  world map: {paths['yaml']}")
        job_id = None
        if not store.jobs.find(kind="finetune", limit=1):
            from app.jobs.submit import submit_job

            job_id = submit_job(store, "finetune", dict(FINETUNE_PARAMS))
            echo(f"  queued fine-tune job {job_id} (the worker runs it; watch the Jobs tab)")
        return {"images": store.images.count(), "finetune_job": job_id,
                "map": str(paths["yaml"])}
    finally:
        store.close()
