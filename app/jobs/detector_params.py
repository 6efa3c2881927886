"""Parameter schemas of the detector job kinds `finetune`, `evaluate` and `detect`
(app/jobs/kinds/detector.py), as inference/detection/service.py reads them.

finetune takes the build settings (`service.BUILD_KEYS`) and training settings
(`service.TRAIN_KEYS`) by name; tests/test_jobs_schema.py checks that every one of those keys is
a field here, so a setting added there and not here fails a test instead of being refused
silently at submit. Architectures and backbones are the builders' own lists.
"""

from __future__ import annotations

from app.jobs.schema import Field, JobParamError, Schema
from inference.detection.builders import ARCHS, BACKBONES, DEFAULT_BACKBONE
from labeling.records import SPLITS

_THRESH = {"min": 0, "max": 1, "step": 0.01}


def _check_finetune(p: dict) -> None:
    arch = p.get("arch", "context")
    for ph in p.get("phases") or ():
        if ph in (2, 3) and arch != "context":
            raise JobParamError(f"finetune: field 'phases' has phase {ph}, which trains the "
                                f"context encoder: it needs arch 'context', not {arch!r}")
    if p.get("masks") and arch not in ("baseline", "context"):
        raise JobParamError(f"finetune: field 'masks' needs arch 'baseline' or 'context', not"
                            f" {arch!r}")
    lo, hi = p.get("min_size"), p.get("max_size")
    if lo is not None and hi is not None and hi < lo:
        raise JobParamError(f"finetune: field 'max_size' must be >= min_size ({lo}), got {hi}")


FINETUNE = Schema("finetune", (
    # the Jobs page's form: a short, budgeted run
    Field("arch", "choice", "context", choices=ARCHS, form=True),
    Field("backbone", "choice", DEFAULT_BACKBONE, choices=BACKBONES, form=True),
    Field("epochs", "int", 12, min=1, max=1000, step=1, form=True, form_value=2,
          help="epochs per phase"),
    Field("batch_size", "int", 4, min=1, max=256, step=1, form=True),
    Field("budget_minutes", "float", min=0, min_open=True, max=7 * 24 * 60, step=0.5,
          form=True, form_value=5.0,
          help="training time budget; the worker stops the job soon after it"),
    Field("limit", "int", min=1, max=10_000_000, step=1, form=True,
          help="train on the first N images (0 on the form: all)"),
    Field("promote", "bool", True, form=True,
          help="activate the model if its val mAP@0.5 beats the active one"),
    # what the model starts from and is called
    Field("name", "str", help="model name (default arch-backbone)"),
    Field("weights", "ref", help="start from this model id or checkpoint of ours"),
    Field("parent_id", "int", min=1, help="the model this one is fine-tuned from"),
    Field("backbone_weights", "path",
          help="local file of ImageNet backbone weights (torchvision; a timm state_dict for"
               " efficientnet_lite0)"),
    Field("pretrained", "bool",
          help="ImageNet weights (default: yes for efficientnet_lite0, from its pip wheel)"),
    # data
    Field("train_split", "choice", "train", choices=SPLITS),
    Field("val_split", "choice", "val", choices=(*SPLITS, ""), help='"": no validation'),
    Field("val_limit", "int", min=1, help="validate on the first N images"),
    Field("augment", "bool", True),
    Field("fit_anchors", "bool", True,
          help="fit anchor sizes and shapes to the training boxes (else the defaults)"),
    # how it runs
    Field("nproc", "int", 1, min=1, max=64, help="torchrun ranks"),
    Field("threads", "int", min=1, max=1024, help="torch threads per process"),
    Field("budget_split", "list", item="float", min=0, length=(1, 3),
          help="share of the budget for each phase"),
    # training (TrainConfig, inference/detection/train.py)
    Field("phases", "list", item=Field("phases", "choice", choices=(1, 2, 3)), length=(1, 3),
          help="default [1, 2, 3] for context, [1] otherwise"),
    Field("lr", "float", 0.02, min=0, min_open=True, max=10, step=0.0001,
          help="SGD peak learning rate"),
    Field("momentum", "float", 0.9, min=0, max=1, step=0.01),
    Field("weight_decay", "float", 1e-4, min=0, max=1),
    Field("schedule", "choice", "cosine", choices=("cosine", "step"),
          help="cosine: warm-up then cosine decay over the (budgeted) phase; step: lr_steps"),
    Field("warmup_iters", "int", min=0, max=1_000_000,
          help="warm-up steps per phase (default: warmup_frac of the phase)"),
    Field("warmup_frac", "float", 0.1, min=0, max=1),
    Field("warmup_factor", "float", 0.001, min=0, min_open=True, max=1),
    Field("final_lr_factor", "float", 0.02, min=0, max=1,
          help="cosine: the lr at the end of a phase, as a share of lr"),
    Field("lr_steps", "list", [8, 11], item="int", min=1,
          help="schedule step: epochs where lr *= gamma"),
    Field("gamma", "float", 0.1, min=0, min_open=True, max=1),
    Field("grad_clip", "float", 10.0, min=0, min_open=True),
    Field("max_iters_per_epoch", "int", min=1),
    Field("val_points", "int", 6, min=1, max=1000,
          help="validations per budgeted phase (the best is kept)"),
    Field("val_score_thresh", "float", 0.5, **_THRESH),
    Field("eval_every", "int", 1, min=1, help="epochs between validations"),
    Field("seed", "int", 0, min=0, max=2**31 - 1),
    Field("log_every", "int", 10, min=1, help="iterations between loss lines"),
    # build settings (build_detector, inference/detection/builders.py)
    Field("min_size", "int", min=32, max=4096,
          help="default by backbone (416 efficientnet_lite0, 320 mobilenet_v3, 480 resnet)"),
    Field("max_size", "int", min=32, max=8192),
    Field("trainable_backbone_layers", "int", min=0, max=6),
    Field("box_detections_per_img", "int", 100, min=1, max=10_000),
    Field("box_score_thresh", "float", 0.05, **_THRESH),
    Field("box_nms_thresh", "float", 0.5, **_THRESH),
    Field("rpn_pre_nms_top_n_test", "int", min=1),
    Field("rpn_post_nms_top_n_test", "int", min=1),
    Field("anchor_sizes", "list", item="int", min=1,
          help="one anchor size (px) per FPN level (default: fitted to the training boxes)"),
    Field("anchor_ratios", "list", item="float", min=0, help="anchor shapes h/w (default: fitted)"),
    Field("rpn_pre_nms_top_n_train", "int", min=1, help="default by backbone (600 or 2000)"),
    Field("rpn_post_nms_top_n_train", "int", min=1, help="default by backbone (300 or 2000)"),
    Field("rpn_batch_size_per_image", "int", 256, min=1),
    Field("box_batch_size_per_image", "int", min=1, help="default by backbone (128 or 512)"),
    Field("representation_size", "int", 1024, min=1),
    Field("roi_sampling_ratio", "int", 2, min=0, max=16),
    Field("context_level", "str", "pool", help="feature level the context encoder reads"),
    Field("context_dilations", "list", [1, 2], item="int", min=1, length=(2, 2)),
    Field("fast", "bool", False, help="the live preset: fewer proposals"),
    Field("masks", "bool", False,
          help="add a Mask R-CNN head (baseline/context): trained on the boxes that have masks"),
    Field("keep_checkpoints", "bool", False,
          help="keep every intermediate checkpoint when done (default: best.pt and last.pt)"),
), budget_field="budget_minutes", max_minutes=48 * 60.0, grace_s=120.0, grace_fraction=0.25,
    check=_check_finetune, background=True)

EVALUATE = Schema("evaluate", (
    Field("model", "ref", step=1, form=True, help="model id or checkpoint (0: the active one)"),
    Field("split", "choice", "test", choices=SPLITS, form=True),
    Field("score_thresh", "float", 0.5, **_THRESH, form=True),
    Field("limit", "int", min=1, step=1, form=True, help="first N images (0 on the form: all)"),
    Field("threads", "int", min=1, max=1024),
), max_minutes=12 * 60.0)

DETECT = Schema("detect", (
    Field("model", "ref", step=1, form=True, help="model id or checkpoint (0: the active one)"),
    Field("split", "choice", choices=SPLITS, form=True, form_value="val",
          help="images of this split (default: all)"),
    Field("score_thresh", "float", 0.5, **_THRESH, form=True),
    Field("nms_thresh", "float", 0.5, **_THRESH),
    Field("source", "str", help='images of this source ("bag": a bag\'s frames)'),
    Field("image_ids", "list", item="int", min=1, help="these images instead of a split"),
    Field("batch_size", "int", 4, min=1, max=1024),
    Field("proposals", "int", min=1, max=100_000, help="RPN proposals kept per image"),
    Field("threads", "int", min=1, max=1024),
), max_minutes=12 * 60.0)
