"""Detector checkpoints: plain ``torch.save`` dicts anyone can open without this project.

Keys: ``state_dict``, ``classes`` (store class names, in label order: label i+1 = classes[i]),
``arch``, ``backbone``, ``input_size`` (min_size), ``config`` (build + training settings),
``metrics``; training checkpoints add ``optimizer``, ``scheduler``, ``epoch``, ``phase``,
``best_map50``, ``history``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from inference.detection.builders import build_from_config
from inference.detection.errors import BadWeights, ClassMismatch

FORMAT = "hazardnav-detector-1"


def bare_state_dict(model: nn.Module) -> dict[str, torch.Tensor]:
    """The model's weights without a DistributedDataParallel ``module.`` wrapper."""
    inner = getattr(model, "module", model)
    return {k: v.detach().cpu() for k, v in inner.state_dict().items()}


def save_checkpoint(path: Path, model: nn.Module, *, classes: Sequence[str], config: dict,
                    metrics: dict | None = None, **extra: Any) -> Path:
    """Write atomically (temp file + rename) so a kill mid-write leaves the previous file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "state_dict": bare_state_dict(model),
        "classes": list(classes),
        "arch": config["arch"],
        "backbone": config["backbone"],
        "input_size": config.get("min_size"),
        "config": dict(config),
        "metrics": dict(metrics or {}),
        **extra,
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise BadWeights(f"{path}: checkpoint not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:
        raise BadWeights(f"{path}: not a readable torch checkpoint ({e})") from e
    for key in ("state_dict", "classes", "arch", "backbone", "config"):
        if not isinstance(ckpt, dict) or key not in ckpt:
            raise BadWeights(f"{path}: not a hazardnav detector checkpoint (no '{key}')")
    return ckpt


def check_classes(ckpt_classes: Sequence[str], store_classes: Sequence[str], source: object) -> None:
    """Refuse a class list that differs from the store's, saying exactly how."""
    a, b = list(ckpt_classes), list(store_classes)
    if a == b:
        return
    only_ckpt = [c for c in a if c not in b]
    only_store = [c for c in b if c not in a]
    parts = []
    if only_ckpt:
        parts.append(f"only in checkpoint: {only_ckpt}")
    if only_store:
        parts.append(f"only in store: {only_store}")
    if not parts:
        parts.append(f"same names in a different order: checkpoint {a} vs store {b}")
    raise ClassMismatch(f"{source}: classes differ from the store's: " + "; ".join(parts))


def load_detector(
    path: Path, *, store_classes: Sequence[str] | None = None, **overrides: Any
) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild the model a checkpoint describes and load its weights (eval mode)."""
    ckpt = read_checkpoint(path)
    if store_classes is not None:
        check_classes(ckpt["classes"], store_classes, path)
    model = build_from_config(ckpt["config"], **overrides)
    try:
        model.load_state_dict(ckpt["state_dict"])
    except RuntimeError as e:
        raise BadWeights(f"{path}: weights do not fit the model it names ({e})") from e
    model.eval()
    return model, ckpt


def load_weights_into(model: nn.Module, path: Path, store_classes: Sequence[str]) -> dict:
    """``--weights PATH``: start from one of our checkpoints (same classes, same arch parts).

    Keys whose shapes differ (e.g. another arch's heads) are skipped and reported.
    """
    ckpt = read_checkpoint(path)
    check_classes(ckpt["classes"], store_classes, path)
    own = model.state_dict()
    take = {k: v for k, v in ckpt["state_dict"].items() if k in own and own[k].shape == v.shape}
    if not take:
        raise BadWeights(f"{path}: no weights fit this model ({ckpt['arch']}/{ckpt['backbone']})")
    model.load_state_dict(take, strict=False)
    return {"loaded": len(take), "skipped": len(own) - len(take)}
