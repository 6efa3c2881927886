"""Detector checkpoints: plain ``torch.save`` dicts anyone can open without this project.

Keys: ``state_dict``, ``classes`` (store class names, in label order: label i+1 = classes[i]),
``arch``, ``backbone``, ``input_size`` (min_size), ``config`` (build settings, including the
fitted ``anchor_sizes`` / ``anchor_ratios``, ``pretrained`` and the ImageNet weights'
``backbone_sha256``), ``metrics``; training checkpoints add ``optimizer``, ``train_state``
(phase, epoch, step, best val mAP@0.5, history) and ``training`` (the TrainConfig).

Everything but the tensors is a plain JSON-safe value (``plain``), so a checkpoint loads with
``torch.load(weights_only=True)``: loading never runs code from the file. A file that needs
more is refused in one line naming it, except the few plain-data types old checkpoints held
(numpy scalars, paths), which are allowed by name.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Sequence
from pathlib import Path, PurePath
from typing import Any

import numpy as np
import torch
from torch import nn

from inference.detection.builders import build_from_config
from inference.detection.errors import BadWeights, ClassMismatch
from inference.safe_load import first_line, safe_load

FORMAT = "hazardnav-detector-2"


def plain(x: Any) -> Any:
    """A JSON-safe copy of metadata: tuples -> lists, numpy numbers -> Python, paths -> str,
    NaN / infinity -> None (so no result or checkpoint ever holds a bare NaN). Tensors (e.g.
    optimizer state) are kept as they are."""
    if x is None or isinstance(x, bool | str | torch.Tensor):
        return x
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, numbers.Integral):
        return int(x)
    if isinstance(x, numbers.Real):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, dict):
        return {(k if isinstance(k, str | int) else str(k)): plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple | set):
        return [plain(v) for v in x]
    if isinstance(x, PurePath):
        return str(x)
    if isinstance(x, np.ndarray):
        return plain(x.tolist())
    raise TypeError(f"not plain checkpoint metadata: {type(x).__name__}")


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
        "classes": [str(c) for c in classes],
        "arch": str(config["arch"]),
        "backbone": str(config["backbone"]),
        "input_size": plain(config.get("min_size")),
        "config": plain(dict(config)),
        "metrics": plain(dict(metrics or {})),
        **{k: (v if k in ("optimizer", "phase2_module") else plain(v)) for k, v in extra.items()},
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise BadWeights(f"{path}: checkpoint not found")
    ckpt = safe_load(path, "hazardnav detector checkpoint", BadWeights)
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
    path: Path, *, store_classes: Sequence[str] | None = None, for_inference: bool = False,
    **overrides: Any
) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild the model a checkpoint describes and load its weights (eval mode).
    `for_inference`: also fold the frozen batch norm into the convolutions (same outputs,
    faster on a CPU: inference.detection.fold); such a model is not trained again."""
    ckpt = read_checkpoint(path)
    if store_classes is not None:
        check_classes(ckpt["classes"], store_classes, path)
    config = dict(ckpt["config"])
    if "pretrained" not in config:  # before Lite0: frozen batch norm has no step counters
        config["pretrained"] = not any(k.startswith("backbone.") and
                                       k.endswith("num_batches_tracked")
                                       for k in ckpt["state_dict"])
    try:
        model = build_from_config(config, **overrides)
    except TypeError as e:
        raise BadWeights(f"{path}: its build settings are not this version's ({e})") from e
    try:
        model.load_state_dict(ckpt["state_dict"])
    except RuntimeError as e:
        raise BadWeights(f"{path}: weights do not fit the model it names"
                         f" ({first_line(e)})") from e
    model.eval()
    if for_inference:
        from inference.detection.fold import fold_frozen_batchnorm

        fold_frozen_batchnorm(model)
    return model, ckpt


def non_finite_tensors(state: dict[str, torch.Tensor]) -> list[str]:
    """Names of floating tensors holding NaN or infinity (such a model is never registered)."""
    return [k for k, v in state.items()
            if isinstance(v, torch.Tensor) and v.is_floating_point() and not torch.isfinite(v).all()]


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
