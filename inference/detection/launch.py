"""One training run described by a JSON spec: in-process, or one rank under torchrun.

``python -m inference.detection.launch SPEC.json`` (or ``torchrun --nproc-per-node N -m
inference.detection.launch SPEC.json``) is how a fine-tune job scales out: every rank builds the
same model from the spec, DistributedDataParallel (gloo on CPU, nccl on GPU) keeps them in step,
rank 0 writes checkpoints and ``result.json`` in the work dir.

Spec keys: ``build`` (build_detector kwargs, incl. arch/backbone/num_classes), ``train``
(TrainConfig fields), ``classes``, ``work_dir``, ``data`` ({"kind": "store", "db": PATH,
"train_split": "train", "val_split": "val", "augment": true, "limit": null} or
{"kind": "toy", "n": 4, "val_n": 2, "seed": 0, "width": 128, "height": 96, "masks": false,
"unmasked": 0.0}: masks on ellipses, ``unmasked`` the share of box-only images); with
``build.masks`` a store's training targets carry its boxes' masks. Optional
``backbone_weights``, ``weights`` (one of our checkpoints to start from), ``seed``,
``threads``, ``fit_anchors`` (default true: two-stage anchor sizes and shapes, and RetinaNet's
shapes, from the training boxes unless ``build`` names them or ``weights`` has
them), ``dump_final`` (each rank saves rank<r>.pt: used by the DDP test).
The build settings written into every checkpoint add ``pretrained``, ``backbone_sha256`` and
the anchors used; the result adds ``anchor_fit``.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist

from inference.detection.anchors import box_shapes, fit_anchors
from inference.detection.augment import Augment
from inference.detection.builders import (
    DEFAULT_ANCHOR_RATIOS,
    DEFAULT_MIN_SIZE,
    TWO_STAGE,
    _levels,
    build_detector,
    default_anchor_sizes,
    is_pretrained,
)
from inference.detection.checkpoint import bare_state_dict, load_weights_into, read_checkpoint
from inference.detection.errors import DetectorError
from inference.detection.train import TrainConfig, train


def _datasets(spec: dict) -> tuple[Any, Any, Any]:
    data = spec["data"]
    if data["kind"] == "toy":
        from inference.detection.toy import toy_samples

        size = {"width": data.get("width", 128), "height": data.get("height", 96),
                "num_classes": len(spec["classes"]), "masks": bool(data.get("masks", False)),
                "unmasked": float(data.get("unmasked", 0.0))}
        return (toy_samples(data.get("n", 4), seed=data.get("seed", 0), **size),
                toy_samples(data.get("val_n", 2), seed=data.get("seed", 0) + 1, **size)
                if data.get("val_n", 2) else None, None)
    if data["kind"] == "store":
        from inference.detection.data import StoreDetections
        from labeling.store import Store

        store = Store.open(data["db"], create=False)
        aug = Augment() if data.get("augment", True) else None
        train_set = StoreDetections(store, data.get("train_split", "train"),
                                    classes=spec["classes"], augment=aug,
                                    seed=spec.get("seed", 0), limit=data.get("limit"),
                                    masks=bool(spec["build"].get("masks", False)))
        val_split = data.get("val_split", "val")
        val_set = StoreDetections(store, val_split, classes=spec["classes"],
                                  limit=data.get("val_limit")) if val_split else None
        if val_set is not None and len(val_set) == 0:
            val_set = None
        return train_set, val_set, store
    raise DetectorError(f"unknown data kind {data['kind']!r} in the training spec")


def fit_spec_anchors(spec: dict, train_set: Any) -> dict | None:
    """Fill the build's anchors from the training boxes (or the start checkpoint's anchors);
    -> the fit report, None when nothing was fitted."""
    build = spec["build"]
    arch, backbone = build["arch"], build.get("backbone", "efficientnet_lite0")
    if arch not in (*TWO_STAGE, "retinanet") or build.get("anchor_ratios") is not None:
        return None
    if spec.get("weights"):
        old = read_checkpoint(Path(spec["weights"]))["config"]
        for key in ("anchor_sizes", "anchor_ratios"):
            if old.get(key) is not None:
                build[key] = old[key]
        return None
    if not spec.get("fit_anchors", True) or not hasattr(train_set, "image_sizes"):
        return None
    min_size = int(build.get("min_size") or DEFAULT_MIN_SIZE[backbone])
    max_size = int(build.get("max_size") or round(min_size * 5 / 3))
    wh = box_shapes(train_set.boxes, train_set.image_sizes, min_size, max_size)
    levels = _levels(backbone, one_stage=False)
    fit = fit_anchors(wh, levels, default_anchor_sizes(backbone), DEFAULT_ANCHOR_RATIOS)
    if not fit.fitted:
        return fit.to_dict()
    build["anchor_ratios"] = fit.ratios
    if arch in TWO_STAGE and backbone != "mobilenet_v3":
        build["anchor_sizes"] = fit.sizes
    return fit.to_dict()


def build_for_spec(spec: dict) -> torch.nn.Module:
    """Build the spec's model; its build settings gain ``pretrained`` and ``backbone_sha256``."""
    torch.manual_seed(int(spec.get("seed", 0)))
    build = dict(spec["build"])
    if "context_dilations" in build:
        build["context_dilations"] = tuple(build["context_dilations"])
    weights = spec.get("backbone_weights")
    weights_path = Path(weights) if weights else None
    model = build_detector(**build, backbone_weights=weights_path)
    spec["build"]["pretrained"] = is_pretrained(build.get("backbone", "efficientnet_lite0"),
                                                weights_path, build.get("pretrained"))
    spec["build"]["backbone_sha256"] = getattr(model, "backbone_sha256", None)
    if spec.get("weights"):
        load_weights_into(model, Path(spec["weights"]), spec["classes"])
    return model


def run_spec(
    spec: dict,
    *,
    progress: Callable[[float, str], None] | None = None,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Train as the spec says in this process (one rank of a group if one is initialised)."""
    if spec.get("threads"):
        torch.set_num_threads(int(spec["threads"]))
    train_set, val_set, store = _datasets(spec)
    try:
        anchor_fit = fit_spec_anchors(spec, train_set)
        if anchor_fit and log is not None and anchor_fit["fitted"]:
            log(f"anchors fitted to {anchor_fit['boxes']} training boxes: sizes"
                f" {spec['build'].get('anchor_sizes')} ratios (h/w) {anchor_fit['ratios']};"
                f" best possible recall {anchor_fit['bpr']:.3f} (default anchors"
                f" {anchor_fit['default_bpr']:.3f}), mean best IoU {anchor_fit['mean_iou']:.3f}"
                f" ({anchor_fit['default_mean_iou']:.3f})")
        model = build_for_spec(spec)
        result = train(
            model, train_set, val_set, classes=spec["classes"], build_config=spec["build"],
            config=TrainConfig.from_dict(spec.get("train", {})), work_dir=Path(spec["work_dir"]),
            progress=progress, log=log,
        )
    finally:
        if store is not None:
            store.close()
    result["anchor_fit"] = anchor_fit
    result["build"] = spec["build"]
    rank = dist.get_rank() if dist.is_available() and dist.is_initialized() else 0
    if spec.get("dump_final"):
        torch.save(bare_state_dict(model), Path(spec["work_dir"]) / f"rank{rank}.pt")
    return result


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m inference.detection.launch SPEC.json", file=sys.stderr)
        return 2
    spec = json.loads(Path(args[0]).read_text())
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1:
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend)
    rank = int(os.environ.get("RANK", "0"))

    def log(line: str) -> None:
        print(line, flush=True)

    def progress(fraction: float, message: str) -> None:
        print(f"PROGRESS {fraction:.4f} {message}", flush=True)

    try:
        result = run_spec(spec, progress=progress if rank == 0 else None, log=log)
        if rank == 0:
            out = Path(spec["work_dir"]) / "result.json"
            out.write_text(json.dumps(result, default=float))
    finally:
        if world > 1:
            dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
